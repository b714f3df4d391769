"""The assembled model: structure of the mesh, rigid-body mode, units, equilibrium."""

import dataclasses

import jax
import numpy as np
import pytest

import wormjax
from wormjax._model import mesh
from wormjax._model import params as params_mod

import numpy_reference

MUS = [0.0, 0.03, 0.05, 0.08]
FORMULATIONS = ["consistent", "paper"]


@pytest.fixture(scope="module")
def paper():
    return wormjax.paper_preset()


def test_float64_everywhere(paper):
    a = wormjax.assemble(paper)
    assert jax.config.jax_enable_x64
    for name in ("M", "C", "Kc", "Kt", "F"):
        assert np.asarray(getattr(a, name)).dtype == np.float64, name


def test_dof_order_is_that_of_equation_34(paper):
    a = wormjax.assemble(paper)
    assert a.dof_names == ("x1", "y1", "z1", "x2", "y2", "z2", "theta_wx", "theta_wz", "theta_gy",
                           "theta_gz", "theta_wy", "theta_M", "theta_gx", "theta_R")
    M = np.diag(np.asarray(a.M))
    assert M[mesh.dof_index("theta_M")] == paper.I_M
    assert M[mesh.dof_index("theta_gx")] == paper.I_gx
    assert M[mesh.dof_index("x2")] == paper.m2


@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.parametrize("mu", MUS)
def test_mesh_stiffness_is_rank_one(paper, formulation, mu):
    Kt = np.asarray(wormjax.assemble(paper.replace(mu=mu), formulation=formulation).Kt)
    s = np.linalg.svd(Kt, compute_uv=False)
    assert s[0] > 0
    assert s[1] < 1e-12 * s[0]


def test_consistent_mesh_is_symmetric_psd_without_friction(paper):
    a = wormjax.assemble(paper.replace(mu=0.0))
    Kt = np.asarray(a.Kt)
    np.testing.assert_allclose(Kt, Kt.T, rtol=0, atol=1e-12 * np.abs(Kt).max())
    eig = np.linalg.eigvalsh(0.5 * (Kt + Kt.T))
    assert eig.min() >= -1e-9 * eig.max()
    for level in (1.0, 2.0):
        K = np.asarray(a.K(level))
        ev = np.linalg.eigvalsh(0.5 * (K + K.T))
        assert ev.min() >= -1e-9 * ev.max()


def test_friction_makes_the_mesh_non_symmetric(paper):
    Kt = np.asarray(wormjax.assemble(paper.replace(mu=0.05)).Kt)
    assert np.abs(Kt - Kt.T).max() > 1e-3 * np.abs(Kt).max()


@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.parametrize("mu", MUS)
def test_exactly_one_rigid_body_mode(paper, formulation, mu):
    m = wormjax.modes(paper.replace(mu=mu), formulation=formulation)
    for state in m.states.values():
        assert len(state.rigid) == 1
        shape = state.shapes[:, state.rigid[0]].real
        # the rigid rotation moves only the rotating chain
        chain = [mesh.dof_index(n) for n in ("theta_wy", "theta_M", "theta_gx", "theta_R")]
        others = np.delete(np.abs(shape), chain)
        assert others.max() < 1e-6 * np.abs(shape).max()


def test_rigid_mode_turns_at_the_kinematic_speed_ratio():
    for p in (wormjax.paper_preset(), wormjax.consistent_preset()):
        a = wormjax.assemble(p)
        r = np.asarray(a.rigid_mode)
        np.testing.assert_allclose(np.asarray(a.K(2.0)) @ r, 0.0, atol=1e-9 * np.abs(a.K(2.0)).max())
        ratio = r[mesh.dof_index("theta_M")] / r[mesh.dof_index("theta_R")]
        expected = float(p.wheel_pitch_radius / (p.worm_pitch_radius * np.tan(p.lead_angle)))
        np.testing.assert_allclose(ratio, expected, rtol=1e-12)
    # only the consistent geometry turns at z2 / z1
    assert wormjax.load_report(wormjax.consistent_preset())["speed_ratio"] == pytest.approx(50.0, rel=1e-12)
    assert wormjax.load_report(wormjax.paper_preset())["speed_ratio"] == pytest.approx(45.07, rel=1e-3)


def test_literal_mesh_has_negative_stiffness_on_x2_and_theta_gx(paper):
    """MODEL_NOTES note 10: the literal signs put negative mesh stiffness on theta_gx and x2."""
    a = wormjax.assemble(paper, formulation="paper")
    diag = np.diag(np.asarray(a.Kt))
    assert diag[mesh.dof_index("x2")] < 0
    assert diag[mesh.dof_index("theta_gx")] < 0
    consistent = np.diag(np.asarray(wormjax.assemble(paper.replace(mu=0.0)).Kt))
    assert (consistent >= -1e-9 * consistent.max()).all()
    # the literal mesh is not symmetric even without friction
    Kt0 = np.asarray(wormjax.assemble(paper.replace(mu=0.0), formulation="paper").Kt)
    assert np.abs(Kt0 - Kt0.T).max() > 1e-2 * np.abs(Kt0).max()


def test_literal_mesh_goes_unstable_where_it_outweighs_the_bearings(paper):
    """At Table 2's stiffnesses the bearings hide the negative mesh terms (real, positive
    eigenvalues); a stiffer mesh makes the literal model flutter, then diverge. The
    consistent mesh stays real and positive at the same levels."""
    literal = wormjax.assemble(paper, formulation="paper")
    consistent = wormjax.assemble(paper.replace(mu=0.0))
    from wormjax._model.modal import eigen
    assert not eigen(literal.M, literal.K(1.0)).flutter
    assert eigen(literal.M, literal.K(5.0)).flutter
    assert eigen(literal.M, literal.K(20.0)).divergent
    for level in (5.0, 20.0):
        state = eigen(consistent.M, consistent.K(level))
        assert not state.flutter and not state.divergent


def _in_millimetres(p):
    """The same drive written in (mm, kg, s): each field times 1000**length_power."""
    changes = {
        info["name"]: float(getattr(p, info["name"])) * 1000.0 ** info["length_power"]
        for info in params_mod.field_info() if info["name"] != "fluctuation"
    }
    return dataclasses.replace(p, **changes)


@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_units_scale_as_their_dimensions(paper, formulation):
    """In (mm, kg, s) a matrix entry (i, j) scales as length**(2 - p_i - p_j), p = 1 for a
    translation, 0 for a rotation; loads as length**(2 - p_i)."""
    a = wormjax.assemble(paper, formulation=formulation)
    b = wormjax.assemble(_in_millimetres(paper), formulation=formulation)
    p = np.array([0 if n.startswith("theta") else 1 for n in mesh.DOF_NAMES])
    factor = 1000.0 ** (2 - p[:, None] - p[None, :])
    for name in ("M", "C", "Kc", "Kt"):
        A, B = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        np.testing.assert_allclose(B, A * factor, rtol=1e-11, atol=1e-11 * np.abs(B).max(), err_msg=name)
    np.testing.assert_allclose(np.asarray(b.F), np.asarray(a.F) * 1000.0 ** (2 - p), rtol=1e-11)
    fa = wormjax.modes(paper, formulation=formulation).states["mean"].frequencies
    fb = wormjax.modes(_in_millimetres(paper), formulation=formulation).states["mean"].frequencies
    np.testing.assert_allclose(fb[1:], fa[1:], rtol=1e-8)


@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_modal_frequencies_agree_with_an_independent_eigensolve(paper):
    scipy_linalg = pytest.importorskip("scipy.linalg")
    for mu in (0.0, 0.06):
        p = paper.replace(mu=mu)
        a = wormjax.assemble(p)
        state = wormjax.modes(p).states["max"]
        w = scipy_linalg.eig(np.asarray(a.K(2.0)), np.asarray(a.M), right=False)
        expected = np.sort(np.sqrt(np.abs(w.real)) / (2 * np.pi))
        np.testing.assert_allclose(np.sort(state.frequencies)[1:], expected[1:], rtol=1e-8)


def test_modes_report_the_rigid_mode_at_each_level(paper):
    m = wormjax.modes(paper)
    assert set(m.states) == {"min", "mean", "max"}
    assert m.states["min"].level == 1.0 and m.states["max"].level == 2.0
    assert m.warnings() == []


def test_efficiency_is_one_without_friction_and_falls_with_it(paper):
    assert float(wormjax.efficiency(paper.replace(mu=0.0))) == pytest.approx(1.0, abs=1e-12)
    etas = [float(wormjax.efficiency(paper.replace(mu=mu))) for mu in np.linspace(0, 0.1, 11)]
    assert all(b < a for a, b in zip(etas, etas[1:]))


@pytest.mark.parametrize("mu", [0.02, 0.05, 0.08])
def test_efficiency_matches_the_classical_worm_formula(paper, mu):
    """Two routes: the model's quasi-static equilibrium and the textbook closed form."""
    lam, phi = float(paper.lead_angle), float(paper.pressure_angle)
    forward = (np.cos(phi) - mu * np.tan(lam)) / (np.cos(phi) + mu / np.tan(lam))
    back = (np.cos(phi) - mu / np.tan(lam)) / (np.cos(phi) + mu * np.tan(lam))
    p = paper.replace(mu=mu)
    assert float(wormjax.efficiency(p)) == pytest.approx(forward, rel=1e-10)
    assert float(wormjax.back_driving_efficiency(p)) == pytest.approx(back, rel=1e-10)


@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_self_locking_threshold_lies_inside_the_papers_friction_range(paper):
    mu_lock = wormjax.self_locking_friction(paper)
    assert mu_lock == pytest.approx(np.cos(paper.pressure_angle) * np.tan(paper.lead_angle), rel=1e-9)
    assert 0.05 < mu_lock < 0.08
    assert not wormjax.load_report(paper.replace(mu=0.05))["self_locking"]
    assert wormjax.load_report(paper.replace(mu=0.08))["self_locking"]


@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_efficiency_gradient_matches_finite_differences(paper):
    def eta(mu):
        return wormjax.efficiency(paper.replace(mu=mu))
    g = float(jax.grad(eta)(0.06))
    h = 1e-6
    fd = (float(eta(0.06 + h)) - float(eta(0.06 - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-7)


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_balanced_load_has_a_static_equilibrium_that_presses_the_flank(paper, formulation):
    a = wormjax.assemble(paper, formulation=formulation)
    l = np.asarray(a.left_null)
    F = np.asarray(a.F)
    assert abs(l @ F) < 1e-12 * np.abs(F).max()
    q = np.asarray(wormjax.static_equilibrium(a))
    K = np.asarray(a.K(a.mean_fluctuation))
    np.testing.assert_allclose(K @ q, F, atol=1e-9 * np.abs(F).max())
    assert abs(l @ np.asarray(a.M) @ q) < 1e-12 * np.abs(q).max() * np.abs(np.asarray(a.M)).max()
    normal_load = float(a.pair_stiffness * a.mean_fluctuation * a.deflection_vector @ q)
    assert normal_load > 0


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_torque_balance_carries_the_efficiency(paper, formulation):
    """Virtual power in numpy: the receiver torque is the reaction of a clamped receiver
    under the motor torque, and output over input power along the rigid rotation (the null
    vector of K by SVD) is the efficiency."""
    p = paper.replace(mu=0.07)
    a = wormjax.assemble(p, formulation=formulation)
    K = np.asarray(a.K(a.mean_fluctuation))
    i_m, i_r = mesh.dof_index("theta_M"), mesh.dof_index("theta_R")
    free = [i for i in range(mesh.N_DOF) if i != i_r]
    load = np.zeros(mesh.N_DOF)
    load[i_m] = float(a.motor_torque)
    q = np.zeros(mesh.N_DOF)
    q[free] = np.linalg.solve(K[np.ix_(free, free)], load[free])
    reaction = K[i_r] @ q
    assert float(a.receiver_torque) == pytest.approx(reaction, rel=1e-9)
    omega = np.linalg.svd(K)[2][-1]
    omega *= np.sign(float(a.motor_torque) * omega[i_m])   # the motor turns the way it pushes
    power_in = float(a.motor_torque) * omega[i_m]
    power_out = -reaction * omega[i_r]
    assert power_out / power_in == pytest.approx(float(wormjax.efficiency(p, formulation=formulation)), rel=1e-9)
    if formulation == "consistent":   # the literal mesh turns the wheel backwards: no physical bound
        assert 0.0 < power_out < power_in
        assert power_out / power_in == pytest.approx(numpy_reference.worm_efficiency(p), rel=1e-9)


def test_static_normal_load_matches_the_motor_torque(paper):
    """F_n t11 R_w balances the motor torque on the worm chain."""
    a = wormjax.assemble(paper)
    q = wormjax.static_equilibrium(a)
    fn = float(a.pair_stiffness * a.mean_fluctuation * a.deflection_vector @ q)
    t11, _, _ = mesh.projections(paper, paper.mu)
    assert fn * float(t11) * float(paper.worm_pitch_radius) == pytest.approx(float(paper.motor_torque), rel=1e-9)


def test_unknown_formulation_is_refused(paper):
    with pytest.raises(ValueError, match="formulation.*'literal'"):
        wormjax.assemble(paper, formulation="literal")


@pytest.mark.slow
def test_modal_damping_derivatives_at_zero_ratio_match_finite_differences(paper):
    """At zeta = 0 the JVP skips the square root's own tangent (it is multiplied by 0):
    d/d zeta is the modal shape and d/d K vanishes, as central differences of the damping
    matrix say."""
    from wormjax._model import assembly as model
    a = wormjax.assemble(paper)
    K = a.K(float(a.mean_fluctuation))
    weights = np.random.RandomState(1).randn(*np.shape(a.M))

    def damping(K, zeta):
        return np.sum(weights * model.modal_damping(a.M, K, a.rigid_mode, a.left_null, zeta))

    g_K, g_zeta = jax.grad(damping, argnums=(0, 1))(K, 0.0)
    h = 1e-6
    fd = (damping(K, h) - damping(K, -h)) / (2 * h)
    assert float(g_zeta) == pytest.approx(float(fd), rel=1e-7)
    assert float(g_zeta) != 0.0
    assert np.all(np.asarray(g_K) == 0.0)
