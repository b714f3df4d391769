"""The period map of the discretised system: ``z_N = Phi z_0 + c`` over one mesh period of
N Newmark steps, for the Floquet analysis and the periodic steady state.

It is the product of the N steps of :mod:`wormjax.step` in order. Where f(t) is piecewise
constant with one switch per period (:class:`~wormjax.fluctuation.Rectangular`,
:class:`~wormjax.fluctuation.Constant`), most steps are the same affine map, so the
product is a few matrix powers taken by repeated squaring: about ``4 log2 N`` matrix
products instead of N. The exponents are read from the sampled f (the same samples the
time stepping uses), so they may be traced (contact ratio vmapped) and the map is still
the exact product of the steps the time stepping takes, up to round-off.

Example:
    >>> import numpy as np, wormjax
    >>> from wormjax import fluctuation, period, step
    >>> sys = wormjax.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1), np.eye(1),
    ...                                    np.zeros(1), fluctuation.Rectangular(1.5))
    >>> op = step.build(sys, 0.01)
    >>> Phi, c = period.period_map(sys, op, 0.01, 100)
    >>> Phi_seq, _ = step.compose(op, step.inputs(sys, op, 0.01, 0, 100))
    >>> bool(np.allclose(Phi, Phi_seq, rtol=1e-10, atol=1e-12))
    True
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from wormjax import fluctuation as _fluctuation
from wormjax import step as _step

__all__ = ["has_two_levels", "period_map"]


def has_two_levels(system) -> bool:
    """Whether f is piecewise constant with at most one switch per period (static)."""
    return isinstance(system.fluctuation, (_fluctuation.Rectangular, _fluctuation.Constant))


def _augmented(op, f_now, f_next):
    """The step as one (2n + 1, 2n + 1) matrix [[S, b], [0, 1]]."""
    x = _step.StepInputs(f_now=f_now, weight_next=_step.sherman_morrison_weight(f_next, op.flexibility))
    S, b = _step.linearise(op, x)
    m = op.size
    return jnp.block([[S, b[:, None]], [jnp.zeros((1, m)), jnp.ones((1, 1))]])


def _power(G, e, bits: int):
    """G^e for a traced integer 0 <= e < 2^bits, by repeated squaring."""
    def body(i, carry):
        R, B = carry
        R = jnp.where((e >> i) & 1, B @ R, R)
        return R, B @ B

    R, _ = jax.lax.fori_loop(0, bits, body, (jnp.eye(G.shape[0]), G))
    return R


def _two_level_map(system, op, dt, steps: int):
    f = _step.levels(system, dt, jnp.arange(steps + 1))
    k = jnp.arange(steps)
    n_hi = jnp.sum(f[:steps] == f[0]).astype(jnp.int32)
    f_lo = f[jnp.minimum(n_hi, steps - 1)]
    # f is f[0] on steps 0 .. n_hi - 1 and f_lo on the rest: one switch, as the shape says.
    contiguous = jnp.all(f[:steps] == jnp.where(k < n_hi, f[0], f_lo))
    bits = max(1, steps.bit_length())
    high = _power(_augmented(op, f[0], f[0]), n_hi - 1, bits)
    switch = _augmented(op, f[0], f_lo)
    low = _power(_augmented(op, f_lo, f_lo), jnp.maximum(steps - 1 - n_hi, 0), bits)
    last = _augmented(op, f[steps - 1], f[steps])
    # n_hi == steps: f never switches inside the period; the last step is the only other one.
    middle = jnp.where(n_hi < steps, low @ switch, jnp.eye(switch.shape[0]))
    G = last @ middle @ high
    G = jnp.where(contiguous, G, jnp.nan)
    m = op.size
    return G[:m, :m], G[:m, m]


def period_map(system, op, dt, steps: int):
    """(Phi, c) of ``steps`` Newmark steps from t = 0 (one mesh period when dt = T / steps).

    Args:
        system: the :class:`wormjax.system.LinearSystem`.
        op: its :class:`wormjax.step.StepOperator` for dt.
        dt: the step (s), may be traced. steps: number of steps (static).

    Returns:
        Phi (2n, 2n) and c (2n,) with ``z_steps = Phi z_0 + c``. NaN where a
        piecewise-constant f does not have the single switch its shape promises.
    """
    if has_two_levels(system):
        return _two_level_map(system, op, dt, steps)
    return _step.compose(op, _step.inputs(system, op, dt, 0, steps))
