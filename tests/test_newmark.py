"""Tests of wormjax._integrate.newmark: closed forms, convergence order, an independent ODE solver,
energy, the dense-solve reference, gradients, vmap, memory, errors and warnings."""

import dataclasses
import math
import pathlib
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wormjax
from wormjax._model import fluctuation
from wormjax._integrate import newmark
from wormjax._integrate import response
from wormjax._model import statics
from wormjax._integrate.newmark import NonFiniteError, Save, integrate, observables
from wormjax._integrate.plan import Cosine, Load

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
from benchmarks import baselines  # noqa: E402
from gradient_checks import assert_ties_split_as_autodiff_does, hand_and_autodiff_gradients  # noqa: E402


def random_system(n=14, seed=0, *, f=None, mesh_frequency=5.0, damping=(0.2, 1e-4),
                  asymmetry=0.1, mesh_scale=1.0, load=True):
    """A well-conditioned random system: modes 1..10 Hz, a rank-one (slightly nonsymmetric)
    mesh stiffness of the order of the others, Rayleigh damping."""
    rng = np.random.default_rng(seed)
    masses = rng.uniform(0.5, 2.0, n)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    omega = 2.0 * np.pi * np.linspace(1.0, 10.0, n)
    root = np.diag(np.sqrt(masses))
    Kc = root @ Q @ np.diag(omega**2) @ Q.T @ root
    Kc = 0.5 * (Kc + Kc.T)
    w = rng.standard_normal(n)
    w /= np.linalg.norm(w)
    u = mesh_scale * 500.0 * (w + asymmetry * rng.standard_normal(n) / np.sqrt(n))
    M = np.diag(masses)
    C = damping[0] * M + damping[1] * Kc
    F = rng.standard_normal(n) * 10.0 if load else np.zeros(n)
    f = fluctuation.Harmonic(1.5, jnp.array([0.3, 0.1]), jnp.array([0.05, 0.0])) if f is None else f
    return wormjax._model.system.from_matrices(M, C, Kc, np.outer(u, w), F, f, mesh_frequency=mesh_frequency)


def sdof(m=1.0, c=0.0, k=(2.0 * np.pi) ** 2, F=0.0):
    return wormjax._model.system.from_matrices(np.full((1, 1), m), np.full((1, 1), c), np.full((1, 1), k),
                                        np.zeros((1, 1)), np.full(1, F))


def dense_reference(system, *, t_end, dt, q0, v0, gamma=0.5, beta=0.25, **kw):
    n_steps = int(np.ceil(t_end / dt - 1e-9))
    return baselines.newmark_dense(
        **baselines.system_arrays(system), f_values=baselines.fluctuation_values(system, n_steps, dt),
        dt=dt, q0=np.asarray(q0), v0=np.asarray(v0), gamma=gamma, beta=beta, **kw)


# ----------------------------------------------------------------------------- closed forms


def test_undamped_free_sdof_is_exact_discrete_cosine_and_close_to_cos():
    omega, dt = 2.0 * np.pi, 1e-3
    out = integrate(sdof(), t_end=2.0, dt=dt, q0=np.ones(1), v0=np.zeros(1))
    n = np.arange(out.t.shape[0])
    # Average acceleration maps the phase by exactly 2 atan(omega dt / 2) per step.
    discrete = np.cos(2.0 * np.arctan(omega * dt / 2.0) * n)
    # (round-off of the displacement form grows like N eps / (omega dt)^2, as with a dense solve)
    np.testing.assert_allclose(out.q[:, 0], discrete, atol=1e-9)
    np.testing.assert_allclose(out.q[:, 0], np.cos(omega * out.t), atol=1e-4)
    assert out.t[-1] == pytest.approx(2.0)


def test_damped_free_sdof_matches_closed_form():
    omega, zeta, dt = 2.0 * np.pi, 0.05, 1e-4
    out = integrate(sdof(c=2.0 * zeta * omega), t_end=3.0, dt=dt, q0=np.ones(1), v0=np.zeros(1),
                    save=Save(every=10))
    wd = omega * np.sqrt(1.0 - zeta**2)
    t = np.asarray(out.t)
    exact = np.exp(-zeta * omega * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * t))
    np.testing.assert_allclose(out.q[:, 0], exact, atol=2e-6)
    assert np.max(np.abs(out.q[:, 0] - exact)) > 1e-10   # the scheme is not exact: a real check


def test_forced_undamped_sdof_from_rest():
    omega, Omega, F0, dt = 2.0 * np.pi, 2.0 * np.pi * 0.37, 3.0, 1e-4
    load = Load(direction=np.array([F0]), shape=Cosine(frequency=0.37))
    out = integrate(sdof(), t_end=4.0, dt=dt, q0=np.zeros(1), v0=np.zeros(1), load=load,
                    save=Save(every=20, velocities=True, accelerations=True))
    t = np.asarray(out.t)
    amp = F0 / (omega**2 - Omega**2)
    np.testing.assert_allclose(out.q[:, 0], amp * (np.cos(Omega * t) - np.cos(omega * t)), atol=2e-6 * amp)
    np.testing.assert_allclose(out.v[:, 0], amp * (-Omega * np.sin(Omega * t) + omega * np.sin(omega * t)),
                               atol=2e-5 * amp * omega)
    # The acceleration satisfies the equation of motion at every kept sample.
    np.testing.assert_allclose(out.a[:, 0] + omega**2 * out.q[:, 0], F0 * np.cos(Omega * t), atol=1e-9)


def test_forced_damped_sdof_steady_state():
    m, omega, zeta, Omega, F0, dt = 2.0, 2.0 * np.pi, 0.1, 2.0 * np.pi * 1.3, 5.0, 1e-4
    k, c = m * omega**2, 2.0 * zeta * m * omega
    X = F0 / np.hypot(k - m * Omega**2, c * Omega)
    lag = np.arctan2(c * Omega, k - m * Omega**2)
    load = Load(direction=np.array([F0]), shape=Cosine(frequency=1.3))
    out = integrate(sdof(m=m, c=c, k=k), t_end=3.0, dt=dt, load=load,
                    q0=np.array([X * np.cos(-lag)]), v0=np.array([-X * Omega * np.sin(-lag)]),
                    save=Save(every=10))
    t = np.asarray(out.t)
    np.testing.assert_allclose(out.q[:, 0], X * np.cos(Omega * t - lag), atol=1e-6 * X)
    # Stats of the steady state: peak = amplitude, rms = amplitude / sqrt(2) (3.9 periods, so
    # only approximately).
    assert float(out.stats.peak[0]) == pytest.approx(X, rel=1e-5)


# ----------------------------------------------------------------------------- accuracy


@pytest.mark.slow
def test_second_order_convergence_14_dof():
    sysm = random_system(mesh_frequency=3.0)   # Harmonic f: smooth
    v0 = np.random.default_rng(3).standard_normal(14) * 0.05
    kw = dict(t_end=1.0, v0=v0, save=Save(history=False))
    dts = np.array([4e-3, 2e-3, 1e-3, 5e-4, 2.5e-4])
    finals = [integrate(sysm, dt=d, **kw).final.q for d in dts]
    # Differences of successive halvings: e(dt) - e(dt/2) = (3/4) C dt^2 for a second-order scheme.
    errors = np.array([np.linalg.norm(a - b) for a, b in zip(finals[:-1], finals[1:])])
    dts = dts[:-1]
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    ratios = errors[:-1] / errors[1:]
    assert 1.9 < slope < 2.1, (slope, errors)
    np.testing.assert_allclose(ratios, 4.0, rtol=0.15)


@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_14_dof_matches_dop853():
    from scipy.integrate import solve_ivp

    cos, sin = np.array([0.3, 0.1]), np.array([0.05, 0.0])
    sysm = random_system(f=fluctuation.Harmonic(1.5, jnp.asarray(cos), jnp.asarray(sin)), mesh_frequency=5.0)
    a = baselines.system_arrays(sysm)
    rng = np.random.default_rng(7)
    q0 = np.asarray(statics.static_solution(sysm, 1.5 + cos.sum()))
    v0 = rng.standard_normal(14) * 0.2
    t_end, dt, every = 0.5, 2.5e-6, 2000
    out = integrate(sysm, t_end=t_end, dt=dt, q0=q0, v0=v0, save=Save(every=every))
    Kt = np.outer(a["u"], a["w"])
    Minv = np.linalg.inv(a["M"])
    k = np.arange(1, 3)

    def rhs(t, y):
        f = 1.5 + cos @ np.cos(2 * np.pi * k * 5.0 * t) + sin @ np.sin(2 * np.pi * k * 5.0 * t)
        q, v = y[:14], y[14:]
        return np.concatenate([v, Minv @ (a["F"] - a["C"] @ v - (a["Kc"] + f * Kt) @ q)])

    t = np.asarray(out.t)
    sol = solve_ivp(rhs, (0.0, t_end), np.concatenate([q0, v0]), method="DOP853", t_eval=t,
                    rtol=1e-12, atol=1e-14)
    assert sol.success
    err = np.max(np.abs(np.asarray(out.q) - sol.y[:14].T)) / np.max(np.abs(sol.y[:14]))
    assert err < 1e-6, err
    assert np.max(np.abs(sol.y[:14].T - q0)) > 1e-2 * np.max(np.abs(q0))   # it does vibrate


@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_energy_conserved_by_average_acceleration():
    rng = np.random.default_rng(1)
    n = 6
    Kc = rng.standard_normal((n, n))
    Kc = Kc @ Kc.T + n * np.eye(n)
    w = rng.standard_normal(n)
    M = np.diag(rng.uniform(0.5, 2.0, n))
    sysm = wormjax._model.system.from_matrices(M, np.zeros((n, n)), Kc, 3.0 * np.outer(w, w), np.zeros(n),
                                        fluctuation.Constant(1.4))
    K = Kc + 1.4 * 3.0 * np.outer(w, w)
    kw = dict(t_end=20.0, dt=0.05, q0=rng.standard_normal(n), v0=rng.standard_normal(n))
    out = integrate(sysm, save=Save(velocities=True), **kw)
    q, v = np.asarray(out.q), np.asarray(out.v)
    energy = 0.5 * np.einsum("ki,ij,kj->k", v, M, v) + 0.5 * np.einsum("ki,ij,kj->k", q, K, q)
    assert np.max(np.abs(energy - energy[0])) / energy[0] < 1e-12
    # gamma > 1/2 damps numerically: the check can fail.
    out = integrate(sysm, gamma=0.6, beta=0.3025, save=Save(velocities=True), **kw)
    q, v = np.asarray(out.q), np.asarray(out.v)
    damped = 0.5 * np.einsum("ki,ij,kj->k", v, M, v) + 0.5 * np.einsum("ki,ij,kj->k", q, K, q)
    assert damped[-1] < 0.9 * damped[0]


@pytest.mark.parametrize("gamma,beta", [(0.5, 0.25), (0.5, 1.0 / 6.0), (0.6, 0.3025)])
@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_rank_one_solve_matches_dense_solve(gamma, beta):
    sysm = random_system(f=fluctuation.Rectangular(1.6), mesh_scale=3.0, seed=2)
    rng = np.random.default_rng(5)
    q0, v0 = np.asarray(statics.static_solution(sysm, 2.0)), rng.standard_normal(14)
    obs = observables(["Fn", "defl"], np.stack([500.0 * np.asarray(sysm.kt_deflection),
                                                 np.asarray(sysm.kt_deflection)]),
                      ref=np.array([0.1, -0.2]), scaled=[True, False])
    dofs, every, settle = (0, 3, 13), 7, 0.3
    dt = 2e-3 if beta != 1.0 / 6.0 else 1e-3   # linear acceleration is conditionally stable
    kw = dict(t_end=3.0, dt=dt, q0=q0, v0=v0, gamma=gamma, beta=beta)
    save = Save(dofs=dofs, observables=obs, every=every, settle_time=settle,
                velocities=True, accelerations=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = integrate(sysm, save=save, chunk_steps=50, **kw)
    ref = dense_reference(sysm, dofs=dofs, every=every, settle_step=int(round(settle / dt)),
                          observables=(np.asarray(obs.matrix), np.asarray(obs.ref), np.array(obs.scaled)),
                          velocities=True, accelerations=True, **kw)
    def close(a, b, what):
        scale = np.max(np.abs(b))
        assert np.max(np.abs(np.asarray(a) - b)) <= 1e-10 * scale, what
    np.testing.assert_allclose(out.t, ref["t"], rtol=1e-13)
    for key in ("q", "v", "a", "y"):
        close(getattr(out, key), ref[key], key)
    for key in ("peak", "max", "min", "rms", "mean"):
        close(getattr(out.stats, key), ref[key], key)
    close(out.final.q, ref["q_end"], "q_end")
    close(out.final.v, ref["v_end"], "v_end")
    close(out.final.a, ref["a_end"], "a_end")
    assert out.stats.names == ("q0", "q3", "q13", "Fn", "defl")
    close(out.channel("Fn"), ref["y"][:, 0], "channel Fn")


@pytest.mark.slow
def test_history_window_and_decimation():
    sysm = random_system(seed=4)
    kw = dict(t_end=1.0, dt=1e-3, v0=np.ones(14) * 0.1)
    full = integrate(sysm, **kw)
    part = integrate(sysm, save=Save(every=5, t_start=0.2013, t_stop=0.7), chunk_steps=33, **kw)
    k = np.arange(205, 701, 5)
    np.testing.assert_allclose(part.t, k * 1e-3, rtol=1e-12)
    np.testing.assert_allclose(part.q, full.q[k], rtol=0, atol=1e-12 * np.max(np.abs(full.q)))
    # Reductions see every step after settle_time, whatever the history keeps.
    np.testing.assert_allclose(part.stats.peak, np.max(np.abs(full.q), axis=0), rtol=1e-12)
    np.testing.assert_allclose(part.final.q, full.final.q, rtol=1e-12)


@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_static_equilibrium_rigid_mode_and_conservation():
    # Free chain 0-1-2: mesh (nonsymmetric rank one) between 0 and 1, a shaft between 1 and 2.
    r1, r2, a1, a2, k_mesh, k_shaft = 0.05, 0.2, 0.06, 0.2, 1e6, 2e4
    w = np.array([r1, -r2, 0.0])
    u = k_mesh * np.array([a1, -a2, 0.0])
    Kc = k_shaft * np.array([[0, 0, 0], [0, 1, -1], [0, -1, 1.0]])
    M = np.diag([1e-3, 2e-2, 5e-2])
    beta_r = 1e-5
    C = 3.0 * M + beta_r * (Kc + 1.5 * np.outer(u, w))
    l = np.array([a2, a1, a1])
    F_bad = np.array([1.0, 0.0, 1.0])
    F = np.array([a1, 0.0, -a2])   # l . F = 0
    shape = fluctuation.Harmonic(1.5, jnp.array([0.2]), jnp.array([0.1]))
    bad = wormjax._model.system.from_matrices(M, C, Kc, np.outer(u, w), F_bad, shape)
    with pytest.raises(ValueError, match="not balanced"):
        statics.static_solution(bad)
    with pytest.raises(ValueError, match="not balanced"):
        integrate(bad, t_end=0.01, dt=1e-4)
    sysm = wormjax._model.system.from_matrices(M, C, Kc, np.outer(u, w), F, shape, mesh_frequency=50.0)
    assert sysm.rigid_pivot is not None
    qs = np.asarray(statics.static_solution(sysm, 1.7))
    K = Kc + 1.7 * np.outer(u, w)
    np.testing.assert_allclose(K @ qs, F, atol=1e-12 * np.abs(K).max() * np.abs(qs).max())
    assert abs(l @ M @ qs) < 1e-13 * np.linalg.norm(l) * np.linalg.norm(M @ qs)
    # From the equilibrium at f(0) the time-varying mesh sets it vibrating, yet l^T M q stays 0.
    out = integrate(sysm, t_end=0.2, dt=1e-5, save=Save(every=100, velocities=True))
    q = np.asarray(out.q)
    assert np.max(np.abs(q - q[0])) > 1e-3 * np.max(np.abs(q))
    drift = np.abs(q @ (M @ l)) / (np.linalg.norm(l) * np.max(np.abs(q @ M)))
    assert np.max(drift) < 1e-8   # round-off (the dense textbook recursion drifts 7e-9 here)
    # With a constant mesh level the equilibrium stays at rest.
    steady = wormjax._model.system.from_matrices(M, C, Kc, np.outer(u, w), F, fluctuation.Constant(1.7))
    out = integrate(steady, t_end=0.05, dt=1e-5, save=Save(every=50))
    np.testing.assert_allclose(out.q, np.broadcast_to(qs, out.q.shape), atol=1e-12 * np.max(np.abs(qs)))


# ----------------------------------------------------------------------------- gradients, vmap


def _small_system(params, base):
    """A 4-DOF system perturbed by a dict of parameters (for finite differences)."""
    return dataclasses.replace(
        base,
        M=base.M.at[0, 0].add(params["m0"]),
        Kc=base.Kc.at[1, 2].add(params["k12"]).at[2, 1].add(params["k12"]),
        kt_force=base.kt_force.at[0].add(params["u0"]),
        kt_deflection=base.kt_deflection.at[1].add(params["w1"]),
        fluctuation=fluctuation.Smoothed(params["eps"], params["width"]),
    )


@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_gradient_of_reductions_matches_finite_differences():
    params = {k: jnp.asarray(v) for k, v in
              dict(m0=0.0, k12=0.0, u0=0.0, w1=0.0, eps=1.6, width=0.1).items()}
    obs = observables(["Fn"], 500.0 * np.ones((1, 4)) / 2.0, scaled=True)

    base = random_system(n=4, seed=11, f=fluctuation.Smoothed(1.6, 0.1), mesh_frequency=4.0)

    def loss(p):
        s = _small_system(p, base)
        out = integrate(s, t_end=0.6, dt=2e-3, v0=jnp.ones(4) * 0.1, chunk_steps=60,
                        save=Save(history=False, observables=obs, settle_time=0.1))
        return out.stats.rms[-1] + 3.0 * out.stats.peak[1]

    grad = jax.jit(jax.grad(loss))(params)
    value = jax.jit(loss)
    for key, size in dict(m0=1e-4, k12=1e-2, u0=1e-3, w1=1e-6, eps=1e-6, width=1e-6).items():
        hi = dict(params, **{key: params[key] + size})
        lo = dict(params, **{key: params[key] - size})
        fd = (value(hi) - value(lo)) / (2.0 * size)
        assert float(grad[key]) == pytest.approx(float(fd), rel=2e-5, abs=1e-9), key
        assert abs(float(fd)) > 1e-8, key   # the check is not trivially zero


def _reduction_loss(weights, dofs=(0, 2)):
    """A run of a random 4-DOF system reduced over scaled and unscaled channels after a
    settling time, and a loss of every reduction of every channel (weights: (5,) of peak,
    max, min, RMS, mean)."""
    rng = np.random.default_rng(5)
    obs = (observables(["Fn"], 300.0 * rng.standard_normal((1, 4)), ref=np.array([0.02]), scaled=True)
           + observables(["a", "b"], rng.standard_normal((2, 4)), ref=np.array([0.01, -0.03])))

    def loss(system, q0, obs, adjoint):
        out = integrate(system, t_end=0.3, dt=2e-3, q0=q0, v0=jnp.ones(4) * 0.1, chunk_steps=40,
                        adjoint=adjoint, save=Save(history=False, observables=obs, dofs=dofs, settle_time=0.05))
        s = out.stats
        parts = [s.peak, s.max, s.min, s.rms, s.mean]
        return sum(w * jnp.sum(jnp.arange(1.0, 1.0 + p.shape[0]) * p) for w, p in zip(weights, parts))

    return loss, random_system(n=4, seed=3), jnp.asarray(rng.standard_normal(4) * 0.01), obs


@pytest.mark.parametrize("weights", [pytest.param((1.0, 0.5, -0.7, 2.0, 0.3), marks=pytest.mark.slow),
                                     pytest.param((1.0, 0, 0, 0, 0), marks=pytest.mark.slow),
                                     pytest.param((0, 0, 0, 1.0, -2.0), marks=pytest.mark.slow)],
                         ids=["all", "peaks", "sums"])
def test_folded_reverse_pass_equals_autodiff_of_the_plain_chunks(weights):
    # CheckpointAdjoint takes the chunks' channels and reductions back by hand (the sums as
    # matrix products of the states' moments, the extremes only in the chunks holding one);
    # DirectAdjoint is JAX's autodiff of the plain chunks: the same gradient of the system
    # (matrices, f's parameters and mesh frequency), the initial state and the channels.
    loss, system, q0, obs = _reduction_loss(weights)
    folded = hand_and_autodiff_gradients(loss, (system, q0, obs), "_fold")
    assert float(jnp.max(jnp.abs(folded[1]))) > 0.0   # q0 moves the loss


@pytest.mark.slow
def test_folded_reverse_pass_splits_ties_as_autodiff_does():
    assert_ties_split_as_autodiff_does(random_system(n=4, seed=3), t_end=0.1, dt=2e-3, chunk_steps=16)


@pytest.mark.slow
def test_folded_gradient_under_vmap_equals_each_run_alone():
    loss, system, q0, obs = _reduction_loss((1.0, 0.5, -0.7, 2.0, 0.3))
    q0s = jnp.stack([q0, 2.0 * q0, -q0])
    grad = jax.grad(lambda q: loss(system, q, obs, newmark.CheckpointAdjoint()))
    batched = jax.jit(jax.vmap(grad))(q0s)
    for i in range(3):
        np.testing.assert_allclose(batched[i], jax.jit(grad)(q0s[i]), rtol=1e-11, atol=1e-14)


def test_sums_cotangents_equal_autodiff_of_the_sums():
    rng = np.random.default_rng(8)
    k, n, c = 37, 5, 6
    matrix, ref = jnp.asarray(rng.standard_normal((c, n))), jnp.asarray(rng.standard_normal(c))
    scaled = np.array([True, False, False, True, False, True])
    q, f = jnp.asarray(rng.standard_normal((k, n))), jnp.asarray(rng.uniform(1.0, 2.0, k))
    mask = jnp.asarray(rng.uniform(size=k) > 0.3)
    ct_sq, ct_sum = jnp.asarray(rng.standard_normal(c)), jnp.asarray(rng.standard_normal(c))

    def sums(matrix, ref, q, f):
        y = q @ matrix.T - ref
        y = jnp.where(scaled, y * f[:, None], y)
        m = mask[:, None]
        return jnp.sum(jnp.where(m, y * y, 0.0), axis=0), jnp.sum(jnp.where(m, y, 0.0), axis=0)

    expected = jax.jit(lambda *a: jax.vjp(sums, *a)[1]((ct_sq, ct_sum)))(matrix, ref, q, f)
    got = jax.jit(lambda *a: response.sums_cotangents(matrix, ref, scaled, *a, mask, ct_sq, ct_sum))(q, f)
    for name, a, b in zip(["q", "matrix", "ref", "f"], got, (expected[2], expected[0], expected[1], expected[3])):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-12, err_msg=name)


def _stack(systems):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *systems)


@pytest.mark.slow
def test_vmap_over_systems_equals_loop():
    systems = [random_system(n=5, seed=s, f=fluctuation.Harmonic(1.3 + 0.2 * s, jnp.array([0.2 + 0.1 * s]),
                                                                 jnp.array([0.1])))
               for s in range(3)]

    def run(s):
        out = integrate(s, t_end=0.3, dt=1e-3, save=Save(every=10, dofs=(0, 2)), chunk_steps=40)
        return out.stats.rms, out.q, out.final.q

    batched = jax.vmap(run)(_stack(systems))
    for i, s in enumerate(systems):
        single = jax.jit(run)(s)
        for b, x in zip(batched, single):
            np.testing.assert_allclose(b[i], x, rtol=1e-12, atol=1e-15)


def test_nonfinite_state_is_a_code_under_jit_and_an_error_otherwise():
    sysm = sdof(k=-1e6)   # exponential growth e^(1000 t) to overflow near t = 0.7 s

    @jax.jit
    def run(q0):
        return integrate(sysm, t_end=1.0, dt=1e-3, q0=q0, v0=jnp.zeros(1), chunk_steps=64)

    out = run(jnp.ones(1))
    bad = int(out.first_nonfinite)
    q = np.asarray(out.q[:, 0])
    assert 600 < bad < 750
    assert np.all(np.isfinite(q[:bad])) and not np.isfinite(q[bad])
    with pytest.raises(NonFiniteError, match=rf"step {bad} \(t = 0.{bad} s\) of 1000"):
        integrate(sysm, t_end=1.0, dt=1e-3, q0=np.ones(1), v0=np.zeros(1), chunk_steps=64,
                  save=Save(history=False))
    stable = integrate(sdof(), t_end=1.0, dt=1e-3, q0=np.ones(1), v0=np.zeros(1))
    assert int(stable.first_nonfinite) == -1


# ----------------------------------------------------------------------------- memory, progress


def _temp_bytes(fn, *args):
    stats = jax.jit(fn).lower(*args).compile().memory_analysis()
    if stats is None:
        pytest.skip("no memory analysis on this backend")
    return stats.temp_size_in_bytes + stats.output_size_in_bytes


def _two_million_step_peak():
    """A 14-DOF system and the peak of its mesh deflection over 2 s at dt = 1e-6 (2e6 steps)."""
    sysm = random_system(n=14, f=fluctuation.Rectangular(1.6))
    save = Save(history=False, observables=observables(["d"], np.asarray(sysm.kt_deflection)))

    def peak(s):
        return integrate(s, t_end=2.0, dt=1e-6, save=save).stats.peak[-1]

    return sysm, peak


def test_two_million_steps_need_memory_only_for_what_is_kept():
    sysm, peak = _two_million_step_peak()
    state_bytes = 14 * 2 * 8
    one_float_per_step = 2_000_000 * 8
    # Forward: one chunk of displacements (256 steps by default, sqrt(2e6) ~ 1415 at most), far
    # below one float per step.
    assert _temp_bytes(peak, sysm) < 4 * 1415 * state_bytes < one_float_per_step / 10


@pytest.mark.slow
def test_reverse_mode_over_two_million_steps_needs_about_n_chunks_plus_chunk_states():
    sysm, peak = _two_million_step_peak()
    state_bytes = 14 * 2 * 8
    assert _temp_bytes(jax.grad(peak), sysm) < 20 * 2 * 1415 * state_bytes


def _progress_calls(chunk_steps):
    """The (fraction, done, total) reports of a 1 s run of the oscillator at dt = 1 ms."""
    calls = []
    integrate(sdof(), t_end=1.0, dt=1e-3, q0=np.ones(1), v0=np.zeros(1), chunk_steps=chunk_steps,
              progress=lambda frac, done, total: calls.append((frac, done, total)))
    jax.effects_barrier()
    return calls


def test_progress_is_reported_about_a_hundred_times_however_many_chunks():
    calls = _progress_calls(2)
    done = [c[1] for c in calls]
    assert 50 <= len(calls) <= 101 and done == sorted(done) and calls[-1] == (1.0, 1000, 1000)


def test_a_progress_run_after_an_interrupted_one_reports_to_the_end():
    # Ctrl-C inside a progress report (a notebook's) leaves nothing in the process that stops
    # a later run with progress: the reports of two runs are not chained to each other.
    def interrupt(*_):
        raise KeyboardInterrupt

    params = wormjax.paper_preset()
    for _ in range(4):
        try:
            wormjax.simulate(params, t_end=0.01, dt=1e-5, floquet=False, progress=interrupt)
        except BaseException as err:  # noqa: BLE001 - JAX passes the interrupt on wrapped
            assert "KeyboardInterrupt" in f"{type(err).__name__}: {err}"
        else:
            raise AssertionError("the interrupt inside the progress report did not stop the run")
        fractions = []
        wormjax.simulate(params, t_end=0.01, dt=1e-5, floquet=False, progress=lambda f, *_: fractions.append(f))
        assert fractions[-1] == 1.0 and fractions == sorted(fractions)


@pytest.mark.parametrize("n_steps", [1, 100, 10_000, 65_536, 2_000_000, 10**8, 10**9])
def test_default_chunk_stays_cached_and_bounds_the_checkpoints(n_steps):
    from wormjax._integrate.plan import CACHED_CHUNK, MAX_CHECKPOINTS, default_chunk

    chunk = default_chunk(n_steps)
    assert 64 <= chunk and math.ceil(n_steps / chunk) <= max(MAX_CHECKPOINTS, 1)
    if n_steps <= CACHED_CHUNK * MAX_CHECKPOINTS:
        assert chunk <= CACHED_CHUNK


@pytest.mark.parametrize("n_steps", [1_000, 10_000, 2_000_000, 10**9])
@pytest.mark.parametrize("designs", [2, 8, 32, 64, 512])
def test_default_chunk_of_a_batch_keeps_its_states_in_the_budget(n_steps, designs):
    from wormjax._integrate.plan import BATCH_CHUNK_BYTES, MAX_CHECKPOINTS, MIN_BATCH_CHUNK, default_chunk

    single, chunk = default_chunk(n_steps), default_chunk(n_steps, designs=designs)
    assert chunk <= single and math.ceil(n_steps / chunk) <= MAX_CHECKPOINTS
    if chunk > max(MIN_BATCH_CHUNK, math.ceil(n_steps / MAX_CHECKPOINTS)):
        assert chunk * designs * 8 * 28 <= BATCH_CHUNK_BYTES
    else:
        assert chunk >= MIN_BATCH_CHUNK
    # A larger state takes shorter chunks for the same budget.
    assert default_chunk(n_steps, designs=designs, state_size=56) <= chunk


@pytest.mark.slow
def test_progress_reports_between_chunks_and_costs_nothing_when_off():
    sysm = sdof()
    calls = _progress_calls(300)
    assert [c[1] for c in calls] == [300, 600, 900, 1000]
    assert calls[-1] == (1.0, 1000, 1000)

    # Without a progress function no callback is staged into the computation at all.
    staged = []
    real = jax.debug.callback

    def spy(*args, **kwargs):
        staged.append(args)
        return real(*args, **kwargs)

    try:
        jax.debug.callback = spy
        integrate(sysm, t_end=0.777, dt=1e-3, q0=np.ones(1), v0=np.zeros(1), chunk_steps=100)
        assert staged == []
        integrate(sysm, t_end=0.777, dt=1e-3, q0=np.ones(1), v0=np.zeros(1), chunk_steps=100,
                  progress=lambda *a: None)
        assert len(staged) == 2   # full chunks and the remainder
    finally:
        jax.debug.callback = real


# ----------------------------------------------------------------------------- checks


def test_check_time_step_names_the_unresolved_modes():
    # Two modes, 1 Hz and 100 Hz; the mesh force drives mostly the 100 Hz one.
    M = np.eye(2)
    Kc = np.diag([(2 * np.pi) ** 2, 0.0])
    k = (2 * np.pi * 100) ** 2
    sysm = wormjax._model.system.from_matrices(M, np.zeros((2, 2)), Kc, np.diag([0.0, k]), np.zeros(2))
    assert newmark.check_time_step(sysm, 1e-4) == []
    messages = newmark.check_time_step(sysm, 5e-3)
    assert len(messages) == 1 and "100 Hz" in messages[0] and "2 steps/period" in messages[0]
    with pytest.warns(UserWarning, match="resolves none"):
        integrate(sysm, t_end=0.1, dt=5e-3, q0=np.ones(2), v0=np.zeros(2))


@pytest.mark.parametrize("kwargs,match", [
    (dict(dt=0.0), "dt must be a finite number > 0, got 0.0"),
    (dict(dt=-1e-3), "dt must be a finite number > 0, got -0.001"),
    (dict(dt=float("nan")), "dt must be"),
    (dict(t_end=0.0), "t_end must be a finite number > 0, got 0.0"),
    (dict(t_end=1e-4, dt=1e-3), "dt must not exceed t_end"),
    (dict(gamma=0.4), "gamma must be >= 1/2.*0.4"),
    (dict(beta=0.0), "beta must be > 0"),
    (dict(q0=np.zeros(3)), r"q0 must have shape \(2,\), got \(3,\)"),
    (dict(v0=np.zeros((2, 1))), r"v0 must have shape \(2,\)"),
    (dict(q0=np.array([np.nan, 0.0])), "q0 must be finite"),
    (dict(save=Save(every=0)), "save.every must be an integer >= 1, got 0"),
    (dict(save=Save(dofs=("nope",))), "unknown DOF 'nope'"),
    (dict(save=Save(settle_time=5.0)), "save.settle_time must be in"),
    (dict(save=Save(t_start=0.5, t_stop=0.2)), "t_start <= t_stop"),
    (dict(save=Save(observables=observables(["a"], np.ones((1, 3))))), r"matrix must be \(1, 2\)"),
    (dict(chunk_steps=0), "chunk_steps must be an integer >= 1, got 0"),
    (dict(save="all"), "save must be a wormjax._integrate.newmark.Save"),
])
def test_bad_inputs_raise_clear_errors(kwargs, match):
    sysm = wormjax._model.system.from_matrices(np.eye(2), np.zeros((2, 2)), np.eye(2), np.zeros((2, 2)), np.zeros(2))
    args = dict(t_end=1.0, dt=1e-3)
    args.update(kwargs)
    with pytest.raises((ValueError, TypeError), match=match):
        integrate(sysm, **args)


@pytest.mark.slow
def test_paper_preset_runs_and_stays_finite():
    a = wormjax.assemble(wormjax.paper_preset())
    out = integrate(a.system, t_end=0.04, dt=1e-5, save=Save(history=False))
    assert int(out.first_nonfinite) == -1
    assert np.all(np.isfinite(np.asarray(out.stats.peak)))


@pytest.mark.slow
def test_envelope_holds_the_extremes_between_samples():
    """Save(envelope=True): each decimated sample carries the min and max of its bin of the
    full history, so the decimated history reaches the reductions' peaks."""
    sysm = random_system(n=4, seed=5)
    kw = dict(t_end=2.0, dt=1e-3, q0=np.zeros(4), v0=np.ones(4), check_dt=False)
    obs = observables(["sum"], np.ones((1, 4)))
    full = integrate(sysm, save=Save(observables=obs), **kw)
    every = 25
    dec = integrate(sysm, save=Save(observables=obs, every=every, envelope=True), **kw)
    channels = np.concatenate([np.asarray(full.q), np.asarray(full.y)], axis=1)
    bins = channels[1:].reshape(-1, every, channels.shape[1])
    low, high = (np.asarray(x) for x in dec.envelope)
    np.testing.assert_array_equal(low[1:], bins.min(axis=1))
    np.testing.assert_array_equal(high[1:], bins.max(axis=1))
    np.testing.assert_array_equal(low[0], channels[0])
    peak = np.maximum(np.abs(low), np.abs(high)).max(axis=0)
    np.testing.assert_allclose(peak, np.asarray(dec.stats.peak), rtol=1e-15)
    assert np.all(np.abs(np.asarray(dec.q)).max(axis=0) <= peak[:4])
