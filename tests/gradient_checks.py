"""Checks shared by the tests of hand-written reverse passes (tests/test_newmark.py's
folded chunks, tests/test_blocks.py's chain of blocks)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from wormjax._integrate import newmark


def assert_leaves_close(actual, expected, rtol=1e-9):
    """Every leaf of ``actual`` within rtol of the same leaf of ``expected`` (and within rtol
    of that leaf's largest entry, at least 1, in absolute terms)."""
    leaves_a, leaves_e = jax.tree_util.tree_leaves(actual), jax.tree_util.tree_leaves(expected)
    assert len(leaves_a) == len(leaves_e)
    for a, e in zip(leaves_a, leaves_e):
        np.testing.assert_allclose(a, e, rtol=rtol, atol=rtol * max(1.0, float(np.max(np.abs(e)))))


def hand_and_autodiff_gradients(loss, args, primitive: str):
    """The gradients of ``loss(*args, adjoint)`` w.r.t. every argument under CheckpointAdjoint
    (whose program must hold the hand-written ``primitive``) and under DirectAdjoint (JAX's
    autodiff of the plain run), asserted equal to 1e-9; returns the first."""
    assert primitive in str(jax.make_jaxpr(lambda *a: loss(*a, newmark.CheckpointAdjoint()))(*args))
    argnums = tuple(range(len(args)))
    by_hand = jax.jit(jax.grad(lambda *a: loss(*a, newmark.CheckpointAdjoint()), argnums=argnums))(*args)
    direct = jax.jit(jax.grad(lambda *a: loss(*a, newmark.DirectAdjoint()), argnums=argnums))(*args)
    assert_leaves_close(by_hand, direct, rtol=1e-9)
    return by_hand


def assert_ties_split_as_autodiff_does(system, **run):
    """A channel 0 and one 1 at every step of ``newmark.integrate(system, **run)`` (4 DOFs):
    every sample ties for its peak, max and min, and autodiff shares the cotangent among
    them; the hand-written reverse pass (CheckpointAdjoint) must share it the same way."""
    obs = newmark.observables(["zero", "one"], np.zeros((2, 4)), ref=np.array([0.0, -1.0]))

    def loss(obs, adjoint):
        out = newmark.integrate(system, adjoint=adjoint,
                                save=newmark.Save(history=False, observables=obs, dofs=(1,), settle_time=0.02),
                                **run)
        return jnp.sum((out.stats.peak + 2.0 * out.stats.max - 5.0 * out.stats.min)[1:])

    by_hand = jax.grad(lambda o: loss(o, newmark.CheckpointAdjoint()))(obs)
    direct = jax.grad(lambda o: loss(o, newmark.DirectAdjoint()))(obs)
    np.testing.assert_allclose(by_hand.matrix, direct.matrix, rtol=1e-12, atol=1e-15)
    assert float(jnp.max(jnp.abs(by_hand.matrix))) > 0.0
    np.testing.assert_allclose(by_hand.ref, direct.ref, rtol=1e-12)
    # the constant channel's shares reach its ref whole: -1 (peak) - 2 (max) + 5 (min); the
    # zero channel's peak also ties with the empty reductions' 0 and the masked samples
    assert float(by_hand.ref[1]) == pytest.approx(2.0, rel=1e-12)
    assert float(by_hand.ref[0]) != pytest.approx(2.0, rel=1e-3)
