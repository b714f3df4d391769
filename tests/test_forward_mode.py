"""Forward mode through the integrator: under DirectAdjoint no path of a run (stepped, in
blocks, with a contact law; with and without history, observables, power mean, load) holds
a custom_vjp, and ``jax.jvp`` equals the reverse-mode gradient of the default adjoint.

References: the reverse-mode gradient (CheckpointAdjoint, hand-written reverse passes where
they are written, else autodiff), contracted with the same tangent.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wormjax._model import fluctuation
from wormjax._integrate import newmark
from wormjax._integrate import step
from wormjax._integrate.newmark import DirectAdjoint, Save, integrate
from wormjax._integrate.plan import Cosine, Load
from wormjax._integrate import plan as run_plan

from random_systems import random_system


def _system(*, rectangular=False, law=None):
    """The random test system under a harmonic f, or a rectangular one, or with a contact law."""
    shape = (fluctuation.Rectangular(1.6) if rectangular
             else fluctuation.Harmonic(1.0, jnp.array([0.3]), jnp.array([0.1])))
    return random_system(shape, law=law)


def _observables(n=4):
    rng = np.random.default_rng(5)
    return (newmark.observables(["Fn"], 300.0 * rng.standard_normal((1, n)), ref=np.array([0.02]), scaled=True)
            + newmark.observables(["a", "b"], rng.standard_normal((2, n)), ref=np.array([0.01, -0.03])))


def _scaled(system, theta):
    """The system with its mesh stiffness, load and damping scaled by theta (3,)."""
    return system.__class__(**{**system.__dict__, "kt_force": system.kt_force * theta[0],
                               "F": system.F * theta[1], "C": system.C * theta[2]})


def _loss(system, save, adjoint, **run):
    """A scalar of every reduction (and of the history and final state, where kept) of a run
    from the system scaled by theta."""
    def loss(theta):
        out = integrate(_scaled(system, theta), adjoint=adjoint, check_dt=False, q0=jnp.zeros(system.M.shape[0]),
                        v0=0.1 * jnp.ones(system.M.shape[0]), save=save, **run)
        s = out.stats
        value = sum(jnp.sum(jnp.arange(1.0, 1.0 + p.shape[0]) * p) * w
                    for w, p in zip((1.0, 0.5, -0.7, 2.0, 0.3), (s.peak, s.max, s.min, s.rms, s.mean)))
        if s.smooth_peak is not None:
            value = value + jnp.sum(s.smooth_peak)
        if out.q is not None:
            value = value + jnp.sum(out.q[::7] ** 2)
        return value + jnp.sum(out.final.q * out.final.v)
    return loss


def _assert_jvp_is_the_gradient(system, save, **run):
    theta, tangent = jnp.ones(3), jnp.array([0.7, -0.4, 1.3])
    value, forward = jax.jit(lambda t: jax.jvp(_loss(system, save, DirectAdjoint(), **run), (t,), (tangent,)))(theta)
    reverse = jax.jit(jax.grad(_loss(system, save, newmark.CheckpointAdjoint(), **run)))(theta)
    assert abs(float(reverse @ tangent)) > 1e-6   # the check is not trivially zero
    assert float(forward) == pytest.approx(float(reverse @ tangent), rel=1e-10)
    assert float(value) == pytest.approx(float(_loss(system, save, DirectAdjoint(), **run)(theta)), rel=1e-12)


@pytest.mark.slow
def test_jvp_of_a_stepped_run_is_the_reverse_mode_gradient():
    # 300 steps in chunks of 40, no history: the default adjoint's folded chunks
    save = Save(history=False, observables=_observables(), dofs=(0, 2), settle_time=0.1)
    _assert_jvp_is_the_gradient(_system(), save, t_end=0.6, dt=2e-3, chunk_steps=40)


@pytest.mark.slow
def test_jvp_of_a_run_in_blocks_is_the_reverse_mode_gradient():
    # 2000 steps in blocks of 8 (the stepped blocks hold the switches of f)
    save = Save(history=False, observables=_observables(), dofs=(0, 2), settle_time=0.5)
    system = _system(rectangular=True)
    plan = run_plan.make_plan(system, t_end=4.0, dt=2e-3, gamma=0.5, beta=0.25, save=save, load=None,
                                  progress=None, chunk_steps=None, unroll=None, adjoint=DirectAdjoint(),
                                  tracing=False, block_steps=8)
    assert plan.block == 8
    _assert_jvp_is_the_gradient(system, save, t_end=4.0, dt=2e-3, block_steps=8)


@pytest.mark.slow
def test_jvp_of_a_contact_run_is_the_reverse_mode_gradient():
    save = Save(history=False, observables=_observables(), dofs=(0, 2), settle_time=0.1)
    _assert_jvp_is_the_gradient(_system(law="backlash"), save, t_end=0.6, dt=2e-3, chunk_steps=40)


_LOAD = Load(direction=jnp.array([1.0, 0.0, -0.5, 0.0]), shape=Cosine(3.0))

_RUNS = {
    "stepped": (dict(), Save(history=False, dofs=(0, 2))),
    "stepped, observables, power mean": (dict(), Save(history=False, observables=_observables(), power=6.0)),
    "stepped, history": (dict(), Save(every=3, velocities=True, accelerations=True, envelope=True,
                                       observables=_observables())),
    "stepped, load": (dict(load=_LOAD), Save(history=False, observables=_observables())),
    "blocks": (dict(rectangular=True, block_steps=8), Save(history=False, observables=_observables())),
    "blocks, power mean": (dict(rectangular=True, block_steps=8), Save(history=False, dofs=(1,), power=4.0)),
    "blocks, history window": (dict(rectangular=True, block_steps=8), Save(t_start=0.3, t_stop=0.4, dofs=(1,))),
    "one-sided": (dict(law="one_sided"), Save(history=False, observables=_observables())),
    "backlash, history": (dict(law="backlash"), Save(velocities=True, observables=_observables(), power=4.0)),
}


@pytest.mark.parametrize("case", list(_RUNS))
def test_a_direct_adjoint_run_holds_no_custom_vjp(case):
    kw, save = _RUNS[case]
    kw = dict(kw)
    system = _system(rectangular=kw.pop("rectangular", False), law=kw.pop("law", None))
    run = dict(t_end=1.0, dt=2e-3, chunk_steps=40, **kw)
    plan = run_plan.make_plan(system, gamma=0.5, beta=0.25, save=save, progress=None, unroll=None,
                                  adjoint=DirectAdjoint(), tracing=False,
                                  **{k: run.get(k) for k in ("t_end", "dt", "load", "chunk_steps", "block_steps")})
    assert (plan.block > 0) == ("blocks" in case)
    for adjoint in (DirectAdjoint(), newmark.CheckpointAdjoint()):
        program = str(jax.make_jaxpr(_loss(system, save, adjoint, **run))(jnp.ones(3)))
        # the default adjoint's hand-written reverse passes (the check can see them), none
        # with a contact law or a time-dependent load
        hand_written = isinstance(adjoint, newmark.CheckpointAdjoint) and not ("law" in _RUNS[case][0]
                                                                               or "load" in kw)
        assert ("custom_vjp" in program) == hand_written, adjoint
    # and forward mode traces through it
    jax.make_jaxpr(lambda t: jax.jvp(_loss(system, save, DirectAdjoint(), **run), (t,), (jnp.ones(3),)))(jnp.ones(3))


def test_steps_under_the_direct_adjoint_hold_no_custom_vjp():
    system = _system()
    op = step.build(system, 2e-3)
    z0 = jnp.concatenate([jnp.zeros(4), 0.1 * jnp.ones(4)])
    xs = step.inputs(system, op, 2e-3, 0, 20)
    for adjoint, expected in ((DirectAdjoint(), False), (newmark.CheckpointAdjoint(), True)):
        program = str(jax.make_jaxpr(lambda z: newmark.steps(op, z, xs, adjoint=adjoint))(z0))
        assert ("custom_vjp" in program) == expected
    tangent = jnp.arange(8.0)
    _, forward = jax.jvp(lambda z: newmark.steps(op, z, xs, adjoint=DirectAdjoint())[0], (z0,), (tangent,))
    jac = jax.jacrev(lambda z: newmark.steps(op, z, xs)[0])(z0)
    np.testing.assert_allclose(forward, jac @ tangent, rtol=1e-10, atol=1e-12 * float(jnp.max(jnp.abs(forward))))
