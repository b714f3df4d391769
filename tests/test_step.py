"""The one Newmark step (wormjax._integrate.step) and the two ways to differentiate a run.

References: the textbook (q, v, a) Newmark step with a dense solve of (A + f Kt) q' = rhs
in numpy, the composition of single steps, finite differences.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wormjax
from wormjax._model import fluctuation
from wormjax._integrate import step
from wormjax._integrate.newmark import CheckpointAdjoint, DirectAdjoint, Save, integrate
from wormjax._integrate import plan


def small_system(n=5, seed=3, *, load=True):
    rng = np.random.default_rng(seed)
    M = np.diag(rng.uniform(0.5, 2.0, n))
    A = rng.standard_normal((n, n))
    Kc = A @ A.T + n * np.eye(n)
    w = rng.standard_normal(n)
    u = 3.0 * (w + 0.2 * rng.standard_normal(n))
    C = 0.05 * M + 1e-3 * Kc
    F = rng.standard_normal(n) if load else np.zeros(n)
    f = fluctuation.Harmonic(1.4, jnp.array([0.3]), jnp.array([0.1]))
    return wormjax._model.system.from_matrices(M, C, Kc, np.outer(u, w), F, f, mesh_frequency=2.0)


def textbook_step(system, dt, gamma, beta, q, v, a, f_next, F_next):
    """One (q, v, a) Newmark step, dense solve (numpy)."""
    M, C, Kc = (np.asarray(x) for x in (system.M, system.C, system.Kc))
    Kt = np.asarray(system.Kt)
    a0, a1 = 1.0 / (beta * dt**2), gamma / (beta * dt)
    rhs = (F_next + M @ (a0 * q + v / (beta * dt) + (0.5 / beta - 1.0) * a)
           + C @ (a1 * q + (gamma / beta - 1.0) * v + dt * (0.5 * gamma / beta - 1.0) * a))
    q1 = np.linalg.solve(a0 * M + a1 * C + Kc + f_next * Kt, rhs)
    a_new = a0 * (q1 - q) - v / (beta * dt) - (0.5 / beta - 1.0) * a
    v1 = v + dt * ((1.0 - gamma) * a + gamma * a_new)
    return q1, v1


@pytest.mark.parametrize("gamma,beta", [(0.5, 0.25), (0.6, 0.3025)])
def test_apply_is_the_textbook_step(gamma, beta):
    sysm = small_system()
    dt, k = 1e-2, 7
    op = step.build(sysm, dt, gamma, beta)
    x = jax.tree_util.tree_map(lambda leaf: leaf[0], step.inputs(sysm, op, dt, k, 1))
    rng = np.random.default_rng(0)
    q, v = rng.standard_normal(5), rng.standard_normal(5)
    f_now, f_next = (float(sysm.f(i * dt)) for i in (k, k + 1))
    F = np.asarray(sysm.F)
    a = np.linalg.solve(np.asarray(sysm.M), F - np.asarray(sysm.C) @ v
                        - (np.asarray(sysm.Kc) + f_now * np.asarray(sysm.Kt)) @ q)
    q1, v1 = textbook_step(sysm, dt, gamma, beta, q, v, a, f_next, F)
    z1 = np.asarray(step.apply(op, jnp.concatenate([q, v]), x))
    np.testing.assert_allclose(z1, np.concatenate([q1, v1]), rtol=1e-10, atol=1e-12)
    # the acceleration the step rebuilds is the one of the equation of motion
    np.testing.assert_allclose(np.asarray(step.acceleration(op, q, v, f_now)), a, rtol=1e-10)


@pytest.mark.slow
def test_linearise_and_transpose_describe_the_step():
    sysm = small_system()
    dt = 1e-2
    direction = np.linspace(-1.0, 1.0, 5)
    load = plan.Load(direction=jnp.asarray(direction), shape=plan.Cosine(3.0))
    op = step.build(sysm, dt, 0.5, 0.25, load.direction)
    xs = step.inputs(sysm, op, dt, 3, 4, load)
    rng = np.random.default_rng(1)
    for i in range(4):
        x = jax.tree_util.tree_map(lambda leaf: leaf[i], xs)
        S_k, b_k = step.linearise(op, x)
        z = jnp.asarray(rng.standard_normal(10))
        np.testing.assert_allclose(S_k @ z + b_k, step.apply(op, z, x), rtol=1e-12, atol=1e-12)
        g = jnp.asarray(rng.standard_normal(10))
        np.testing.assert_allclose(step.transpose(op, g, x), S_k.T @ g, rtol=1e-11, atol=1e-12)
    # compose is the steps one after the other
    Phi, c = step.compose(op, xs)
    z = jnp.asarray(rng.standard_normal(10))
    z_seq = z
    for i in range(4):
        z_seq = step.apply(op, z_seq, jax.tree_util.tree_map(lambda leaf: leaf[i], xs))
    np.testing.assert_allclose(Phi @ z + c, z_seq, rtol=1e-11, atol=1e-12)


def test_steps_per_period_adjusts_dt_and_refuses_bad_counts():
    sysm = small_system()   # mesh frequency 2 Hz
    assert step.steps_per_period(sysm.mesh_frequency, 0.005) == (100, pytest.approx(0.005))
    with pytest.warns(UserWarning, match="dt adjusted"):
        steps, dt = step.steps_per_period(sysm.mesh_frequency, 0.0049)
    assert steps == 102 and float(dt) == pytest.approx(0.5 / 102)
    with pytest.raises(ValueError, match="steps_per_period must be an integer >= 1, got 0"):
        step.steps_per_period(sysm.mesh_frequency, 0.005, 0)


def _final_state(sysm, adjoint, q0, v0, scale):
    s = sysm.__class__(**{**sysm.__dict__, "kt_force": sysm.kt_force * scale})
    out = integrate(s, t_end=0.6, dt=1e-2, q0=q0, v0=v0, save=Save(history=False), adjoint=adjoint,
                    chunk_steps=16, check_dt=False)
    return jnp.concatenate([out.final.q, out.final.v])


@pytest.mark.slow
def test_checkpoint_reverse_pass_equals_autodiff_of_the_plain_scan():
    sysm = small_system(load=False)
    rng = np.random.default_rng(2)
    q0, v0 = jnp.asarray(rng.standard_normal(5)), jnp.asarray(rng.standard_normal(5))
    args = (q0, v0, 1.0)
    custom = jax.jacrev(lambda *a: _final_state(sysm, CheckpointAdjoint(), *a), argnums=(0, 1, 2))(*args)
    direct = jax.jacrev(lambda *a: _final_state(sysm, DirectAdjoint(), *a), argnums=(0, 1, 2))(*args)
    forward = jax.jacfwd(lambda *a: _final_state(sysm, DirectAdjoint(), *a), argnums=(0, 1, 2))(*args)
    for c, d, f in zip(custom, direct, forward):
        np.testing.assert_allclose(c, d, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(f, d, rtol=1e-9, atol=1e-12)
    # and both against central differences in the mesh-stiffness scale
    h = 1e-6
    fd = (_final_state(sysm, DirectAdjoint(), q0, v0, 1.0 + h)
          - _final_state(sysm, DirectAdjoint(), q0, v0, 1.0 - h)) / (2 * h)
    np.testing.assert_allclose(custom[2], fd, rtol=1e-6, atol=1e-9)


@pytest.mark.slow
def test_forward_mode_needs_the_direct_adjoint():
    sysm = small_system(load=False)
    q0, v0 = jnp.ones(5), jnp.zeros(5)

    def peak(scale, adjoint):
        return _final_state(sysm, adjoint, q0, v0, scale)[0]

    with pytest.raises(TypeError, match="custom_vjp"):
        jax.jvp(lambda s: peak(s, CheckpointAdjoint()), (1.0,), (1.0,))
    _, tangent = jax.jvp(lambda s: peak(s, DirectAdjoint()), (1.0,), (1.0,))
    grad = jax.grad(lambda s: peak(s, CheckpointAdjoint()))(1.0)
    assert float(tangent) == pytest.approx(float(grad), rel=1e-10)
    # second derivatives: the hessian against differences of the gradient
    hess = jax.hessian(lambda s: peak(s, DirectAdjoint()))(1.0)
    h = 1e-5
    g = jax.grad(lambda s: peak(s, DirectAdjoint()))
    assert float(hess) == pytest.approx(float((g(1.0 + h) - g(1.0 - h)) / (2 * h)), rel=1e-5)


def test_unknown_adjoint_is_refused_before_any_work():
    with pytest.raises(TypeError, match="adjoint must be"):
        integrate(small_system(), t_end=0.1, dt=1e-2, adjoint="direct")
