"""The periodic steady state (wormjax._periodic.orbit, wormjax.steady_state, response="steady").

References: a numpy Newmark loop (acceleration form) propagating the state columns over
one period with the orbit found by an SVD least-squares solve of the constrained system;
long time stepping; a Mathieu oscillator's periodic solution by a converged harmonic
series; central finite differences.
"""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import numpy_reference
import wormjax
from wormjax._model import fluctuation
from wormjax._design import metrics
from wormjax._periodic import orbit as steady
from wormjax._integrate.newmark import Save, integrate

DT = 2e-5   # 2000 steps per mesh period of the paper preset


@pytest.fixture(scope="module")
def paper():
    return wormjax.paper_preset()


@pytest.fixture(scope="module")
def operating(paper):
    return wormjax.steady_state(paper, dt=DT)


def numpy_orbit(params, dt):
    """The orbit by an independent route: P and c from a numpy loop over one period, the
    constrained system [[I - P, -U], [W^T, 0]] [z; drift] = [c; 0] by least squares, one
    period from z. Returns the vibration (P_rigid (q - q_static)) and F_n over the period."""
    a = wormjax.assemble(params)
    M, C, Kc, Kt, F = numpy_reference.arrays(a.system)
    n = M.shape[0]
    steps, dt = numpy_reference.steps_per_period(a.system, dt)
    f = numpy_reference.fluctuation_values(a.system, steps, dt)
    eye = np.eye(2 * n)
    q, v = numpy_reference.newmark(M, C, Kc, Kt, np.zeros(n), f, dt, eye[:n], eye[n:])
    P = np.vstack([q[-1], v[-1]])
    q, v = numpy_reference.newmark(M, C, Kc, Kt, F, f, dt, np.zeros(n), np.zeros(n))
    c = np.concatenate([q[-1], v[-1]])
    K_mean = Kc + float(a.mean_fluctuation) * Kt
    r, l = numpy_reference.null_vectors(K_mean)
    m = M.T @ l
    zero = np.zeros(n)
    U = np.stack([np.concatenate([r, zero]), np.concatenate([zero, r])], axis=1)
    W = np.stack([np.concatenate([m, zero]), np.concatenate([zero, m])], axis=1)
    scale = np.concatenate([np.ones(n), np.full(n, dt)])    # (q, dt v): entries of one order
    S = np.diag(scale)
    A = np.block([[S @ (eye - P) @ np.linalg.inv(S), -S @ U], [W.T @ np.linalg.inv(S), np.zeros((2, 2))]])
    x = np.linalg.lstsq(A, np.concatenate([S @ c, np.zeros(2)]), rcond=None)[0]
    z0 = np.linalg.inv(S) @ x[: 2 * n]
    q, v = numpy_reference.newmark(M, C, Kc, Kt, F, f, dt, z0[:n], z0[n:])
    static = numpy_reference.static_state(K_mean, F, M)
    proj = numpy_reference.rigid_projector(K_mean, M)
    k_wg = float(params.k_w) * float(params.k_g) / (float(params.k_w) + float(params.k_g))
    F_n = f[1:] * k_wg * (q[1:] @ np.asarray(a.deflection_vector))
    return dict(vib=(q[1:] - static) @ proj.T, F_n=F_n, z0=z0, closure=np.concatenate([q[-1], v[-1]]) - z0)


@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_orbit_matches_an_independent_numpy_orbit(paper, operating):
    ref = numpy_orbit(paper, DT)
    for i, dof in enumerate(wormjax.DOF_NAMES):
        expected = np.abs(ref["vib"][:, i]).max()
        assert float(operating.peak(dof)) == pytest.approx(expected, rel=1e-6), dof
    lo, hi = operating.extremes("F_n")
    assert float(lo) == pytest.approx(ref["F_n"].min(), rel=1e-6)
    assert float(hi) == pytest.approx(ref["F_n"].max(), rel=1e-6)
    # in operation the flanks stay loaded, unlike the start-up from rest
    assert float(lo) > 0.0
    assert float(operating.closure) < 1e-8
    assert operating.n_steps == 2000 and operating.t.shape == (2000,)



@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_metrics_stats_of_the_orbit_match_the_independent_numpy_orbit(paper):
    """The metrics take the period's stats from matrix powers (steady.orbit_stats), not a
    scan: every DOF's peak and RMS, the smooth peak and the F_n extremes against the numpy
    orbit's samples."""
    ref = numpy_orbit(paper, DT)
    steps = 2000
    for i, dof in enumerate(wormjax.DOF_NAMES):
        y = ref["vib"][:, i]
        assert float(metrics.peak_amplitude(paper, dof, dt=DT)) == pytest.approx(np.abs(y).max(), rel=1e-6), dof
        assert float(metrics.rms_amplitude(paper, dof, dt=DT)) == pytest.approx(np.sqrt(np.mean(y * y)), rel=1e-6), dof
    y = ref["vib"][:, wormjax.DOF_NAMES.index("theta_gy")]
    smooth = numpy_reference.power_mean(y, metrics.DEFAULT_SHARPNESS)
    got = metrics.peak_amplitude(paper, "theta_gy", dt=DT, smooth="lse")
    assert float(got) == pytest.approx(smooth, rel=1e-6)
    lo, hi = metrics.metrics(paper, ("min_mesh_force", "max_mesh_force"), steps_per_period=steps)
    assert float(lo) == pytest.approx(ref["F_n"].min(), rel=1e-6)
    assert float(hi) == pytest.approx(ref["F_n"].max(), rel=1e-6)


def numpy_period_samples(sysm, steps, z0, rows, ref):
    """One period of a numpy Newmark loop from z0: the channels rows @ q - ref at t_1..t_N."""
    M, C, Kc, Kt, F = numpy_reference.arrays(sysm)
    n = M.shape[0]
    dt = 1.0 / (float(sysm.mesh_frequency) * steps)
    f = numpy_reference.fluctuation_values(sysm, steps, dt)
    q, _ = numpy_reference.newmark(M, C, Kc, Kt, F, f, dt, z0[:n], z0[n:])
    return q[1:] @ rows.T - ref


@pytest.mark.parametrize("shape", ["switch between samples", "no switch", "switch on the last step"])
@pytest.mark.parametrize("steps", [37, pytest.param(200, marks=pytest.mark.slow)])
def test_orbit_stats_equal_a_numpy_loop_from_the_orbit(shape, steps):
    """orbit_stats (matrix powers of the two repeated steps) against a numpy Newmark loop
    over the period from the same z0: peak, max, min, RMS, mean of two channels."""
    sysm = rigid_chain_system(alpha=0.5)
    if shape == "no switch":
        sysm = dataclasses.replace(sysm, fluctuation=fluctuation.Constant(1.0))
    elif shape == "switch on the last step":
        # f at the two levels with the switch on the period's last sample
        sysm = dataclasses.replace(sysm, fluctuation=fluctuation.Rectangular(1.0 + (steps - 1.5) / steps))
    orbit = steady.periodic_orbit(sysm, steps_per_period=steps)
    assert float(orbit.radius) < 1.0
    rows = np.array([[1.0, -2.0, 0.5], [0.0, 3.0, 1.0]])
    ref = np.array([0.1, -0.2])
    obs = wormjax._integrate.newmark.observables(("a", "b"), rows, ref)
    stats = steady.orbit_stats(sysm, orbit, obs)
    y = numpy_period_samples(sysm, steps, np.asarray(orbit.z0), rows, ref)
    scale = np.abs(y).max(axis=0)
    expected = dict(peak=np.abs(y).max(axis=0), max=y.max(axis=0), min=y.min(axis=0),
                    rms=np.sqrt(np.mean(y * y, axis=0)), mean=y.mean(axis=0))
    for name, value in expected.items():
        np.testing.assert_allclose(np.asarray(getattr(stats, name)), value, rtol=0, atol=1e-10 * scale.max(),
                                   err_msg=name)

def rigid_chain_system(alpha=0.0):
    """Three inertias turning freely, a nonsymmetric rank-one mesh with a rectangular f, a
    mesh damper (couples the rigid rotation), a balanced load."""
    r1, r2, a1, a2, k_mesh, k_shaft = 0.05, 0.2, 0.06, 0.2, 1e6, 2e4
    w = np.array([r1, -r2, 0.0])
    u = k_mesh * np.array([a1, -a2, 0.0])
    Kc = k_shaft * np.array([[0, 0, 0], [0, 1, -1], [0, -1, 1.0]])
    M = np.diag([1e-3, 2e-2, 5e-2])
    # a contact ratio whose switch falls between samples (1.4 would put it on a sample,
    # where round-off of the phase decides the level period by period)
    K = Kc + 1.4123 * np.outer(u, w)
    C = alpha * M + 2e-4 * K + 5.0 * np.outer(u, w) / k_mesh
    base = wormjax._model.system.from_matrices(M, C, Kc, np.outer(u, w), np.zeros(3), fluctuation.Rectangular(1.4123),
                                        mesh_frequency=40.0)
    _, l = numpy_reference.null_vectors(K)
    F = np.array([1.0, 0.0, -l[0] / l[2]])      # l . F = 0
    return dataclasses.replace(base, F=jnp.asarray(F))


@pytest.mark.slow
def test_long_time_stepping_converges_to_the_orbit():
    sysm = rigid_chain_system()
    steps = 200
    orbit = steady.periodic_orbit(sysm, steps_per_period=steps)
    assert float(orbit.radius) < 0.9
    periods = 60
    dt = float(orbit.dt)
    out = integrate(sysm, t_end=periods * steps * dt, dt=dt, save=Save(t_start=(periods - 1) * steps * dt),
                    check_dt=False)
    proj = np.asarray(wormjax._model.statics.rigid_projector(sysm))
    last = np.asarray(out.q)[1:] @ proj.T
    period = np.asarray(steady.orbit_response(sysm, orbit).q) @ proj.T
    np.testing.assert_allclose(last, period, rtol=0, atol=1e-9 * np.abs(period).max())
    # the rigid rotation the run picks up (mesh damper coupling) is not in the vibration
    assert abs(float(orbit.drift[1])) > 0.0


def mathieu_periodic_solution(t, *, w0, zeta, eps, fm, F, harmonics=40):
    """q'' + 2 zeta w0 q' + w0^2 (1 + eps cos(2 pi fm t)) q = F: the periodic solution by a
    harmonic series (Galerkin in exp(i k W t), |k| <= harmonics, converged)."""
    W = 2.0 * np.pi * fm
    ks = np.arange(-harmonics, harmonics + 1)
    size = ks.size
    A = np.zeros((size, size), dtype=complex)
    for row, k in enumerate(ks):
        A[row, row] = -(k * W) ** 2 + 2j * zeta * w0 * k * W + w0**2
        for shift in (-1, 1):
            col = row - shift
            if 0 <= col < size:
                A[row, col] += 0.5 * eps * w0**2
    rhs = np.zeros(size, dtype=complex)
    rhs[harmonics] = F
    coeff = np.linalg.solve(A, rhs)
    return np.real(np.exp(1j * np.outer(t, ks * W)) @ coeff)


@pytest.mark.slow
@pytest.mark.parametrize("fm", [0.7, 3.1])
def test_mathieu_orbit_converges_to_the_harmonic_series_at_second_order(fm):
    w0, zeta, eps, F = 2.0 * np.pi, 0.05, 0.4, 3.0
    f = fluctuation.Harmonic(0.0, jnp.array([1.0]), jnp.array([0.0]))   # K = w0^2 (1 + eps cos)
    sysm = wormjax._model.system.from_matrices(np.eye(1), np.full((1, 1), 2 * zeta * w0), np.full((1, 1), w0**2),
                                        np.full((1, 1), eps * w0**2), np.full(1, F), f, mesh_frequency=fm)
    errors = []
    for steps in (200, 400, 800):
        orbit = steady.periodic_orbit(sysm, steps_per_period=steps)
        q = np.asarray(steady.orbit_response(sysm, orbit).q)[:, 0]
        t = np.arange(1, steps + 1) / (fm * steps)
        exact = mathieu_periodic_solution(t, w0=w0, zeta=zeta, eps=eps, fm=fm, F=F)
        errors.append(np.abs(q - exact).max() / np.abs(exact).max())
    slopes = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[-1] < 1e-4
    np.testing.assert_allclose(slopes, 2.0, atol=0.1)


# The orbit solve is ill-conditioned (a multiplier at 0.999: 1 - Phi is near singular), so
# the differences' round-off grows as the step shrinks; each step is where truncation and
# round-off of the difference are both below the tolerance.
@pytest.mark.slow
@pytest.mark.parametrize("name, rel_step", [("mu", 1e-4), ("k_w", 1e-5), ("k_g", 1e-5), ("rayleigh_beta", 1e-4),
                                            ("worm_speed", 1e-6), ("I_wy", 1e-3)])
def test_gradient_of_the_steady_peak_matches_finite_differences(paper, name, rel_step):
    steps = 2000

    def peak(p):
        return metrics.peak_amplitude(p, "theta_gy", steps_per_period=steps)

    g = getattr(jax.grad(peak)(paper), name)
    x = float(getattr(paper, name))
    h = rel_step * abs(x)
    fd = (peak(paper.replace(**{name: x + h})) - peak(paper.replace(**{name: x - h}))) / (2 * h)
    assert float(g) == pytest.approx(float(fd), rel=1e-4)


@pytest.mark.slow
def test_vmap_over_parameter_sets_equals_a_loop(paper):
    mus = jnp.array([0.04, 0.055, 0.065])

    def peak(mu):
        return metrics.peak_amplitude(paper.replace(mu=mu), "theta_wy", steps_per_period=2000)

    batched = jax.vmap(peak)(mus)
    for mu, value in zip(mus, batched):
        assert float(value) == pytest.approx(float(peak(float(mu))), rel=1e-12)


@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_an_unstable_drive_has_no_operating_state(paper):
    unstable = paper.replace(mu=0.075)      # bronze: parametrically unstable from mu = 0.069
    with pytest.warns(UserWarning, match="no operating state"):
        r = wormjax.steady_state(unstable, dt=DT)
    assert r.floquet.radius > 1.0 and not r.floquet.stable
    assert np.isnan(float(r.peak("theta_gx")))
    assert np.isnan(float(metrics.peak_amplitude(unstable, "theta_gx", dt=DT)))
    assert float(metrics.metric(unstable, "floquet_radius", dt=DT)) > 1.0


def test_run_options_belong_to_the_transient_response(paper):
    with pytest.raises(ValueError, match="t_end applies to response='transient'"):
        metrics.peak_amplitude(paper, "theta_gx", t_end=0.1)
    with pytest.raises(ValueError, match="response must be one of"):
        metrics.peak_amplitude(paper, "theta_gx", response="periodic")


@pytest.mark.slow
def test_a_400_s_run_reaches_the_orbit_peaks(paper, operating):
    """The start-up decays over ~40 s; after 400 s every DOF's vibration over the last
    period is the orbit's to 1e-3 (the rigid drift removed from every sample)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        period = 1.0 / 25.0
        r = wormjax.simulate(paper, t_end=400.0, dt=DT, history=False, floquet=False,
                             settle_time=400.0 - period)
    for dof in wormjax.DOF_NAMES:
        assert float(r.peak(dof)) == pytest.approx(float(operating.peak(dof)), rel=1e-3), dof
