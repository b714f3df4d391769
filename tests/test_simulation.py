"""One run of the drive: channels, equilibrium, rigid-body motion, defaults, warnings."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wormjax
from wormjax._model import fluctuation as fl
from wormjax._model import mesh
from wormjax._defaults import DT as DEFAULT_DT

import numpy_reference

# End-to-end and sweep cases: each compiles its own programs; run with -m slow.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def paper():
    return wormjax.paper_preset()


@pytest.fixture(scope="module")
def short_run(paper):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return wormjax.simulate(paper, t_end=0.08, dt=1e-5, settle_time=0.0)


def test_channels_are_what_they_say(paper, short_run):
    r = short_run
    a = wormjax.assemble(paper)
    q = np.asarray(r.q)
    f = np.asarray(wormjax.mesh_fluctuation(paper, r.t))
    d = np.asarray(a.deflection_vector)
    k = float(a.pair_stiffness)
    np.testing.assert_allclose(r.channel("F_n"), f * k * (q @ d), rtol=1e-12)
    np.testing.assert_allclose(r.channel("delta"), q @ d, rtol=1e-12)
    t11, t12, t13 = (float(x) for x in mesh.projections(paper, paper.mu))
    np.testing.assert_allclose(r.channel("F_y"), t12 * np.asarray(r.channel("F_n")), rtol=1e-12)
    i = mesh.dof_index("theta_gx")
    M, _, Kc, Kt, _ = numpy_reference.arrays(a.system)
    P = numpy_reference.rigid_projector(Kc + float(a.mean_fluctuation) * Kt, M)
    vib = (q - np.asarray(r.static)) @ P.T
    np.testing.assert_allclose(r.channel("theta_gx"), vib[:, i], rtol=1e-9, atol=1e-12 * np.abs(vib[:, i]).max())
    # the rigid rotation is not vibration: no vibration channel sees it
    rows = np.asarray(wormjax._response.drive.drive_observables(paper, a).matrix)[: mesh.N_DOF]
    assert np.abs(rows @ np.asarray(a.rigid_mode)).max() < 1e-12
    np.testing.assert_allclose(r.channel("bearing_y2"), paper.k_y2 * q[:, mesh.dof_index("y2")], rtol=1e-12)
    # reductions agree with the histories
    assert float(r.peak("theta_gx")) == pytest.approx(np.abs(np.asarray(r.channel("theta_gx"))).max(), rel=1e-12)
    lo, hi = r.extremes("F_n")
    assert float(hi) == pytest.approx(float(np.max(r.channel("F_n"))), rel=1e-12)


def test_transmission_error_vanishes_for_the_rigid_rotation(paper):
    a = wormjax.assemble(paper)
    obs = wormjax._response.drive.drive_observables(paper, a)
    row = np.asarray(obs.matrix)[list(obs.names).index("transmission_error")]
    assert abs(row @ np.asarray(a.rigid_mode)) < 1e-15
    assert np.abs(row).max() > 0


def test_run_starts_at_rest_in_static_equilibrium(paper):
    """With a constant mesh stiffness the static state is a solution: nothing moves."""
    p = paper.replace(fluctuation=fl.Constant(1.5))
    r = wormjax.simulate(p, t_end=0.02, dt=1e-5, settle_time=0.0, floquet=False)
    scale = np.abs(np.asarray(r.static)).max()
    assert np.abs(np.asarray(r.q) - np.asarray(r.static)).max() < 1e-9 * scale  # round-off over 2000 steps
    assert float(r.extremes("F_n")[0]) == pytest.approx(float(r.extremes("F_n")[1]), rel=1e-8)
    assert float(r.extremes("F_n")[0]) > 0


def test_no_rigid_body_drift(paper, short_run):
    """l^T M q is conserved (zero from the static start): the vibration carries no drift."""
    a = wormjax.assemble(paper)
    momentum = np.asarray(short_run.q) @ (np.asarray(a.M) @ np.asarray(a.left_null))
    scale = np.abs(np.asarray(short_run.q)).max() * np.abs(np.asarray(a.M)).max()
    assert np.abs(momentum).max() < 1e-10 * scale


def test_every_run_reports_its_floquet_radius(paper, short_run):
    """The report's radius is that of a numpy monodromy with the rigid mode deflated, and
    its growth is that radius raised to the number of periods of the run."""
    report = short_run.floquet
    assert report is not None
    radius = numpy_reference.floquet_radius(wormjax.assemble(paper).system, 1e-5)
    assert report.radius == pytest.approx(radius, abs=1e-10)
    period = 2.0 * np.pi / (float(paper.worm_starts) * float(paper.worm_speed))   # one tooth pair
    assert report.period == pytest.approx(period, rel=1e-14)
    assert report.steps == round(period / 1e-5)
    assert report.growth == pytest.approx(radius ** (0.08 / period), rel=1e-9)
    assert report.stable == (radius < 1.0)
    assert short_run.summary()["floquet"]["radius"] == report.radius


def test_unstable_set_is_reported_with_its_growth(paper):
    """mu = 0.08 at 1500 rpm: the first torsional mode reaches the mesh frequency."""
    with pytest.warns(UserWarning, match="unstable: Floquet radius"):
        r = wormjax.simulate(paper.replace(mu=0.08), t_end=0.04, dt=1e-5, settle_time=0.0, history=False)
    assert not r.floquet.stable
    assert any("not meaningful" in w for w in r.warnings)


def test_simulate_is_differentiable_and_vmappable(paper):
    def peak(mu):
        r = wormjax.simulate(paper.replace(mu=mu), t_end=0.01, dt=1e-5, settle_time=0.0,
                             history=False, floquet=False)
        return r.peak("theta_gx")
    g = float(jax.grad(peak)(0.05))
    h = 1e-6
    fd = (float(peak(0.05 + h)) - float(peak(0.05 - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-4)
    batch = jax.vmap(peak)(jnp.array([0.05, 0.06]))
    np.testing.assert_allclose(batch, [float(peak(0.05)), float(peak(0.06))], rtol=1e-12)


def test_default_time_step_is_converged(paper):
    """Halving the default step changes every peak amplitude by less than 1 %."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        coarse = wormjax.simulate(paper, dt=DEFAULT_DT, history=False, floquet=False)
        fine = wormjax.simulate(paper, dt=DEFAULT_DT / 2, history=False, floquet=False)
    for dof in wormjax.DOF_NAMES:
        a, b = float(coarse.peak(dof)), float(fine.peak(dof))
        assert abs(a / b - 1) < 0.01, (dof, a, b)


def test_unknown_channel_names_the_known_ones(short_run):
    with pytest.raises(KeyError, match="theta_gx"):
        short_run.peak("theta_xx")
