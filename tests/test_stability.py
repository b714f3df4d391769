"""Tests of wormjax.stability: unit radius without damping, the Newmark amplification
matrix of a damped oscillator, Mathieu growth seen in simulation, rigid-mode deflation,
gradients and vmap."""

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wormjax
from wormjax._model import fluctuation
from wormjax._periodic import orbit, stability
from wormjax._model import statics
from wormjax._integrate.newmark import Save, integrate

import numpy_reference


def amplification_matrix(m, c, k, dt, gamma, beta):
    """Newmark (q, v, a) -> (q', v', a') for m a + c v + k q = 0, from the scheme's three
    equations written out (independent of wormjax's operators)."""
    lhs = np.array([[1.0, 0.0, -beta * dt**2], [0.0, 1.0, -gamma * dt], [k, c, m]])
    rhs = np.array([[1.0, dt, (0.5 - beta) * dt**2], [0.0, 1.0, (1.0 - gamma) * dt], [0.0, 0.0, 0.0]])
    return np.linalg.solve(lhs, rhs)


def one_dof(m, c, k, *, kt=0.0, f=None, mesh_frequency=1.0):
    return wormjax._model.system.from_matrices(np.full((1, 1), m), np.full((1, 1), c), np.full((1, 1), k),
                                        np.full((1, 1), kt), np.zeros(1), f, mesh_frequency=mesh_frequency)


def test_undamped_constant_stiffness_has_unit_radius():
    rng = np.random.default_rng(0)
    n = 5
    K = rng.standard_normal((n, n))
    K = K @ K.T + n * np.eye(n)
    w = rng.standard_normal(n)
    sysm = wormjax._model.system.from_matrices(np.diag(rng.uniform(0.5, 2, n)), np.zeros((n, n)), K,
                                        np.outer(w, w), np.zeros(n), fluctuation.Constant(1.3),
                                        mesh_frequency=2.0)
    lam = np.asarray(stability.multipliers(sysm, 1e-3))
    assert lam.shape == (2 * n,)
    np.testing.assert_allclose(np.abs(lam), 1.0, atol=1e-10)
    assert float(stability.radius(sysm, 1e-3)) == pytest.approx(1.0, abs=1e-10)


@pytest.mark.parametrize("gamma,beta", [(0.5, 0.25), (0.6, 0.3025), (0.5, 1.0 / 6.0)])
def test_damped_sdof_radius_is_newmark_amplification_spectral_radius(gamma, beta):
    m, k, zeta, freq = 2.0, 2.0 * (2 * np.pi * 3.0) ** 2, 0.04, 7.0
    c = 2.0 * zeta * np.sqrt(k * m)
    sysm = one_dof(m, c, k, mesh_frequency=freq)
    steps = 50
    dt = 1.0 / freq / steps
    rho = np.max(np.abs(np.linalg.eigvals(amplification_matrix(m, c, k, dt, gamma, beta))))
    radius = float(stability.radius(sysm, dt, gamma=gamma, beta=beta))
    assert radius == pytest.approx(rho**steps, rel=1e-11)
    # and the (q, v) monodromy is the textbook (q, v, a) matrix power entered with the
    # acceleration of the equation of motion, read on (q, v)
    Phi = np.asarray(stability.monodromy(sysm, dt, gamma=gamma, beta=beta).matrix)
    enter = np.array([[1.0, 0.0], [0.0, 1.0], [-k / m, -c / m]])
    power = np.linalg.matrix_power(amplification_matrix(m, c, k, dt, gamma, beta), steps)
    np.testing.assert_allclose(Phi, power[:2] @ enter, rtol=1e-9, atol=1e-9 * np.abs(Phi).max())


def test_monodromy_adjusts_dt_and_warns():
    sysm = one_dof(1.0, 0.1, 40.0, mesh_frequency=3.0)
    with pytest.warns(UserWarning, match="dt adjusted"):
        mono = stability.monodromy(sysm, 1e-2)
    assert mono.steps == 33 and float(mono.dt) == pytest.approx(1.0 / 99.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert stability.monodromy(sysm, 1.0 / 300.0).steps == 100


def mathieu(eps, zeta, ratio):
    """q'' + 2 zeta w0 q' + w0^2 (1 + eps cos(2 pi fm t)) q = 0 with fm = ratio * f0, f0 = 1 Hz."""
    w0 = 2.0 * np.pi
    f = fluctuation.Harmonic(0.0, jnp.array([1.0]), jnp.array([0.0]))
    return one_dof(1.0, 2.0 * zeta * w0, w0**2, kt=eps * w0**2, f=f, mesh_frequency=ratio)


@pytest.mark.slow
def test_parametric_instability_grows_at_the_predicted_rate():
    sysm = mathieu(0.3, 0.01, 2.0)   # principal tongue: f_mesh = 2 f0
    steps = 400
    T = 0.5
    radius = float(stability.radius(sysm, T / steps))
    assert radius > 1.05
    periods = 60
    out = integrate(sysm, t_end=periods * T, dt=T / steps, q0=np.ones(1), v0=np.zeros(1),
                    save=Save(every=steps, velocities=True))
    # State norm at the period ends grows like radius^k once the dominant multiplier wins.
    norm = np.hypot(out.q[:, 0], out.v[:, 0] / (2 * np.pi))
    k = np.arange(norm.shape[0])
    slope = np.polyfit(k[20:], np.log(norm[20:]), 1)[0]
    assert slope == pytest.approx(np.log(radius), rel=1e-4)
    # Outside the tongue the same oscillator is stable, and decays.
    calm = mathieu(0.3, 0.01, 3.3)
    assert float(stability.radius(calm, 1.0 / 3.3 / 400)) < 1.0


def rigid_chain(*, alpha=0.0, beta_r=2e-5, level=1.5):
    """0-1 meshed (nonsymmetric rank one), 1-2 a shaft; the chain turns freely."""
    r1, r2, a1, a2, k_mesh, k_shaft = 0.05, 0.2, 0.06, 0.2, 1e6, 2e4
    w = np.array([r1, -r2, 0.0])
    u = k_mesh * np.array([a1, -a2, 0.0])
    Kc = k_shaft * np.array([[0, 0, 0], [0, 1, -1], [0, -1, 1.0]])
    M = np.diag([1e-3, 2e-2, 5e-2])
    C = alpha * M + beta_r * (Kc + level * np.outer(u, w))
    f = fluctuation.Harmonic(level, jnp.array([0.2]), jnp.array([0.1]))
    return wormjax._model.system.from_matrices(M, C, Kc, np.outer(u, w), np.array([a1, 0.0, -a2]), f,
                                        mesh_frequency=40.0)


def test_rigid_mode_vectors():
    sysm = rigid_chain()
    r, l = statics.rigid_mode(sysm)
    K = np.asarray(sysm.Kc + 1.5 * sysm.Kt)
    np.testing.assert_allclose(K @ np.asarray(r), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(l) @ K, 0.0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(r) / r[0], [1.0, 0.25, 0.25], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(l) / l[0], [1.0, 0.3, 0.3], rtol=1e-12)
    assert statics.rigid_mode(one_dof(1.0, 0.0, 1.0)) is None


@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_rigid_mode_is_deflated_not_counted():
    sysm = rigid_chain(alpha=0.0)   # alpha = 0: a Jordan block at 1 that round-off splits
    dt = 1.0 / 40.0 / 500
    lam = np.asarray(stability.multipliers(sysm, dt))
    assert lam.shape == (4,)
    radius = float(stability.radius(sysm, dt))
    assert radius < 0.999
    # The undeflated (q, v) monodromy has the same elastic multipliers and the rigid pair at 1.
    full = np.linalg.eigvals(np.asarray(stability.monodromy(sysm, dt).matrix))
    near_one = np.abs(full - 1.0) < 1e-5
    assert np.sum(near_one) == 2
    rest = full[~near_one]
    assert rest.shape == (4,)
    np.testing.assert_allclose(np.sort_complex(rest), np.sort_complex(lam), rtol=1e-7)
    # Rayleigh alpha > 0 moves the second rigid multiplier to exp(-alpha T): still deflated.
    damped = rigid_chain(alpha=2.0)
    assert len(stability.multipliers(damped, dt)) == 4


@pytest.mark.slow
def test_gradient_of_radius_matches_finite_differences():
    def radius(k, eps, c):
        w0 = 2.0 * np.pi
        f = fluctuation.Harmonic(0.0, jnp.array([1.0]), jnp.array([0.0]))
        s = wormjax._model.system.from_matrices(np.eye(1), np.full((1, 1), 0.1), np.full((1, 1), w0**2),
                                         np.full((1, 1), 1.0), np.zeros(1), f, mesh_frequency=2.0)
        s = dataclasses.replace(s, Kc=s.Kc * k, C=s.C * c, kt_force=s.kt_force * w0**2,
                                fluctuation=fluctuation.Harmonic(0.0, jnp.stack([eps]), jnp.zeros(1)))
        return stability.radius(s, 1e-3)

    args = (1.0, 0.3, 1.0)
    grads = jax.grad(radius, argnums=(0, 1, 2))(*args)
    for i, h in enumerate((1e-6, 1e-6, 1e-5)):
        hi = list(args)
        lo = list(args)
        hi[i] += h
        lo[i] -= h
        fd = (float(radius(*hi)) - float(radius(*lo))) / (2 * h)
        assert float(grads[i]) == pytest.approx(fd, rel=1e-5), i
        assert abs(fd) > 1e-4


@pytest.mark.slow
def test_gradient_with_rigid_mode_is_finite_and_matches():
    base = rigid_chain(alpha=0.0)
    dt = 1.0 / 40.0 / 200

    def radius(scale):
        s = dataclasses.replace(base, kt_force=base.kt_force * scale)
        return stability.radius(s, dt)

    g = float(jax.grad(radius)(1.0))
    fd = (float(radius(1.0 + 1e-6)) - float(radius(1.0 - 1e-6))) / 2e-6
    assert np.isfinite(g) and g == pytest.approx(fd, rel=1e-4)


def test_vmap_over_systems_equals_loop():
    systems = [mathieu(eps, 0.01, 2.0) for eps in (0.1, 0.2, 0.3)]
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *systems)
    batched = jax.vmap(lambda s: stability.radius(s, 1e-3, steps_per_period=500))(stacked)
    single = [float(stability.radius(s, 1e-3)) for s in systems]
    np.testing.assert_allclose(batched, single, rtol=1e-12)
    assert single[0] < single[1] < single[2]


def test_report_states_growth_over_the_run():
    rep = stability.report(mathieu(0.3, 0.01, 2.0), 1e-3, t_end=5.0)
    assert not rep.stable and rep.steps == 500
    assert rep.growth == pytest.approx(rep.radius ** 10, rel=1e-12)
    assert "unstable" in rep.message and f"{rep.growth:.3g}" in rep.message
    calm = stability.report(one_dof(1.0, 0.5, 40.0, mesh_frequency=2.0), 1e-3, t_end=5.0)
    assert calm.stable and calm.growth < 1.0 and calm.message.startswith("stable")
    marginal = stability.report(one_dof(1.0, 0.0, 40.0, mesh_frequency=2.0), 1e-3)
    assert marginal.stable and marginal.message.startswith("marginally stable")


def test_traced_mesh_frequency_needs_steps_per_period():
    sysm = mathieu(0.3, 0.01, 2.0)
    with pytest.raises(TypeError, match="steps_per_period"):
        jax.jit(lambda s: stability.radius(s, 1e-3))(sysm)
    with pytest.raises(ValueError, match="gamma must be >= 1/2"):
        stability.radius(sysm, 1e-3, gamma=0.3)


def rectangular_system(n=4, seed=1):
    """A random system whose mesh stiffness (nonsymmetric rank one) jumps twice a period."""
    rng = np.random.default_rng(seed)
    M = np.diag(rng.uniform(0.5, 2.0, n))
    B = rng.standard_normal((n, n))
    Kc = B @ B.T * 50.0 + 200.0 * np.eye(n)
    u, w = 30.0 * rng.standard_normal(n), rng.standard_normal(n)
    C = 0.3 * M + 1e-3 * Kc
    return wormjax._model.system.from_matrices(M, C, Kc, np.outer(u, w), rng.standard_normal(n),
                                        fluctuation.Rectangular(1.4123), mesh_frequency=2.0)


@pytest.mark.parametrize("make", [rectangular_system, pytest.param(rigid_chain, marks=pytest.mark.slow)],
                         ids=["two_levels", "harmonic_f"])
def test_the_orbits_radius_is_the_monodromys_and_differentiable(make):
    """The radius from the orbit's own period matrices (two levels: their squarings; else the
    steps) against the monodromy's, and its derivative against central differences."""
    base = make()
    dt = 1.0 / float(base.mesh_frequency) / 200

    def both(scale):
        s = dataclasses.replace(base, kt_force=base.kt_force * scale)
        return orbit.orbit_radius(s, orbit.periodic_orbit(s, steps_per_period=200)), stability.radius(s, dt)

    from_orbit, from_monodromy = jax.jit(both)(1.0)
    assert float(from_orbit) == pytest.approx(float(from_monodromy), rel=1e-12)
    g = float(jax.jit(jax.grad(lambda x: both(x)[0]))(1.0))
    h = 1e-5
    fd = (float(jax.jit(both)(1.0 + h)[1]) - float(jax.jit(both)(1.0 - h)[1])) / (2 * h)
    assert abs(fd) > 1e-6 and g == pytest.approx(fd, rel=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("make", [rectangular_system, rigid_chain], ids=["rectangular", "rigid_chain"])
def test_monodromy_is_the_jacobian_of_one_period_of_integrate(make):
    """d(q, v, a)(T) / d(q0, v0) by reverse-mode autodiff through integrate: its (q, v)
    rows are the monodromy and the numpy monodromy, its a rows the equation of motion at T
    applied to them."""
    sysm = make()
    n, steps = sysm.n, 100
    mono = stability.monodromy(sysm, 1.0 / float(sysm.mesh_frequency) / steps)
    assert mono.steps == steps
    dt = float(mono.dt)

    def final(q0, v0):
        out = integrate(sysm, t_end=steps * dt, dt=dt, q0=q0, v0=v0, save=Save(history=False),
                        check_dt=False)
        assert out.n_steps == steps
        return jnp.concatenate([out.final.q, out.final.v, out.final.a])

    rng = np.random.default_rng(7)
    Jq, Jv = jax.jacrev(final, argnums=(0, 1))(jnp.asarray(rng.standard_normal(n)),
                                                 jnp.asarray(rng.standard_normal(n)))
    J = np.hstack([np.asarray(Jq), np.asarray(Jv)])
    Phi = np.asarray(mono.matrix)
    np.testing.assert_allclose(J[: 2 * n], Phi, rtol=0, atol=1e-10 * np.abs(Phi).max())
    M, C, Kc, Kt, _ = numpy_reference.arrays(sysm)
    K_end = Kc + float(sysm.fluctuation(steps * dt * float(sysm.mesh_frequency))) * Kt
    accel = -np.linalg.solve(M, np.hstack([K_end, C])) @ Phi
    np.testing.assert_allclose(J[2 * n:], accel, rtol=0, atol=1e-9 * np.abs(accel).max())
    qv, _ = numpy_reference.monodromy_qv(sysm, dt)
    np.testing.assert_allclose(J[: 2 * n], qv, rtol=0, atol=1e-10 * np.abs(qv).max())
