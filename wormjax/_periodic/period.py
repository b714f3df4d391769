"""The period map of the discretised system: ``z_N = Phi z_0 + c`` over one mesh period of
N Newmark steps, for the Floquet analysis and the periodic steady state.

It is the product of the N steps of :mod:`wormjax._integrate.step` in order. Where f(t) is piecewise
constant with one switch per period (:class:`~wormjax._model.fluctuation.Rectangular`,
:class:`~wormjax._model.fluctuation.Constant`), most steps are the same affine map, so the
product is a few matrix powers taken by repeated squaring: about ``4 log2 N`` matrix
products instead of N. The exponents are read from the sampled f (the same samples the
time stepping uses), so they may be traced (contact ratio vmapped) and the map is still
the exact product of the steps the time stepping takes, up to round-off.

Example:
    >>> import numpy as np, wormjax
    >>> from wormjax._model import fluctuation
    >>> from wormjax._periodic import period
    >>> from wormjax._integrate import step
    >>> sys = wormjax._model.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1), np.eye(1),
    ...                                    np.zeros(1), fluctuation.Rectangular(1.5))
    >>> op = step.build(sys, 0.01)
    >>> Phi, c = period.period_map(sys, op, 0.01, 100)
    >>> Phi_seq, _ = step.compose(op, step.inputs(sys, op, 0.01, 0, 100))
    >>> bool(np.allclose(Phi, Phi_seq, rtol=1e-10, atol=1e-12))
    True
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from wormjax._integrate import blocks as _blocks
from wormjax._model import fluctuation as _fluctuation
from wormjax._integrate import step as _step

__all__ = ["TwoLevel", "block_size", "has_two_levels", "level_samples", "period_map", "power",
           "squarings", "two_level", "two_level_map"]


def has_two_levels(system) -> bool:
    """Whether the system's f is piecewise constant with at most one switch per period
    (static; :func:`wormjax._model.fluctuation.has_two_levels`)."""
    return _fluctuation.has_two_levels(system.fluctuation)


def squarings(G, bits: int):
    """``G^(2^u)`` for u = 0 .. bits - 1 stacked (bits, d, d): repeated squaring."""
    def body(B, _):
        return B @ B, B

    _, powers = jax.lax.scan(body, G, None, length=bits)
    return powers


def power(powers, e):
    """``G^e`` from :func:`squarings` of G, for a traced integer 0 <= e < 2^bits: the
    product of the squarings of e's set bits."""
    def body(i, R):
        return jnp.where((e >> i) & 1, powers[i] @ R, R)

    return jax.lax.fori_loop(0, powers.shape[0], body, jnp.eye(powers.shape[-1]))


@dataclasses.dataclass(frozen=True)
class TwoLevel:
    """The N steps of one period where f is f_hi on steps 0 .. n_hi - 1 and f_lo on the
    rest (one switch), as augmented (2n + 1, 2n + 1) step matrices [[S, b], [0, 1]] (a
    pytree).

    high_powers, low_powers: :func:`squarings` of the steps 0 .. n_hi - 2 (f_hi to f_hi)
    and n_hi .. N - 2 (f_lo to f_lo), (bits, 2n + 1, 2n + 1) with 2^bits > N; index 0 is
    the step itself. switch: step n_hi - 1 (f_hi to f_lo). last: step N - 1 (f_{N-1} to
    f_N). high, low: the stretches' products ``high_step^(n_hi - 1)`` and
    ``low_step^(N - 1 - n_hi)`` (the latter I without a switch). n_hi: steps at f_hi
    (traced int32, 1 <= n_hi <= N; N: no switch inside the period). f_hi, f_lo, f_end: f
    at t_0, after the switch, at t_N. contiguous: whether the sampled f really has this
    form (False: the period map is NaN).
    """

    high_powers: jax.Array
    low_powers: jax.Array
    switch: jax.Array
    last: jax.Array
    high: jax.Array
    low: jax.Array
    n_hi: jax.Array
    f_hi: jax.Array
    f_lo: jax.Array
    f_end: jax.Array
    contiguous: jax.Array


jax.tree_util.register_dataclass(
    TwoLevel, data_fields=[f.name for f in dataclasses.fields(TwoLevel)], meta_fields=[])


def two_level(system, op, dt, steps: int) -> TwoLevel:
    """The step matrices of one period of a piecewise-constant f (:func:`has_two_levels`),
    with the squarings of the two repeated steps.

    Args:
        system: the system. op: its step operator for dt. dt: the step (s), may be traced.
        steps: steps per period N (static).

    Returns:
        A :class:`TwoLevel`, read from the sampled f (the samples the time stepping uses).
    """
    f = _step.levels(system, dt, jnp.arange(steps + 1))
    k = jnp.arange(steps)
    n_hi = jnp.sum(f[:steps] == f[0]).astype(jnp.int32)
    f_lo = f[jnp.minimum(n_hi, steps - 1)]
    # f is f[0] on steps 0 .. n_hi - 1 and f_lo on the rest: one switch, as the shape says.
    contiguous = jnp.all(f[:steps] == jnp.where(k < n_hi, f[0], f_lo))
    bits = max(1, steps.bit_length())
    high_powers = squarings(_step.augmented(op, f[0], f[0]), bits)
    low_powers = squarings(_step.augmented(op, f_lo, f_lo), bits)
    return TwoLevel(high_powers=high_powers, low_powers=low_powers,
                    switch=_step.augmented(op, f[0], f_lo), last=_step.augmented(op, f[steps - 1], f[steps]),
                    high=power(high_powers, n_hi - 1),
                    low=power(low_powers, jnp.maximum(steps - 1 - n_hi, 0)),
                    n_hi=n_hi, f_hi=f[0], f_lo=f_lo, f_end=f[steps], contiguous=contiguous)


def two_level_map(s: TwoLevel, steps: int):
    """(Phi, c) of the period of a :class:`TwoLevel`: ``last low^(N-1-n_hi) switch
    high^(n_hi-1)``, the powers from the squarings; NaN where f is not contiguous."""
    # n_hi == steps: f never switches inside the period; the last step is the only other one.
    middle = jnp.where(s.n_hi < steps, s.low @ s.switch, jnp.eye(s.switch.shape[0]))
    G = s.last @ middle @ s.high
    G = jnp.where(s.contiguous, G, jnp.nan)
    m = G.shape[0] - 1
    return G[:m, :m], G[:m, m]


def block_size(steps: int) -> int:
    """The block length b of :func:`level_samples` for a period of ``steps`` steps: the
    power of 2 nearest above sqrt(steps), so that the table (b) and the block starts
    (steps / b) are both about sqrt(steps) long."""
    return 1 << max(0, math.ceil(math.log2(max(1.0, math.sqrt(steps)))))


def level_samples(powers, x0, rows, count: int, block: int):
    """``rows @ G^k x0`` for k = 0 .. >= count - 1 from the :func:`squarings` of G.

    The samples of a run in blocks (:func:`wormjax._integrate.blocks.row_powers`): with
    k = j b + i, ``rows G^k x0 = (rows G^i) ((G^b)^j x0)``, the row table ``rows G^i``
    (b, c, d) by doubling and the block starts ``(G^b)^j x0`` (J, d) by a short scan,
    then one (b c, d) x (d, J) product gives every sample: about ``(b c + J) d^2`` flops
    in ``log b + J`` serial products instead of the ``count d^2`` flops and ``count``
    serial steps of a scan of the steps (c, the number of channels, is small).

    Args:
        powers: (bits, d, d) the squarings of G (2^bits >= count).
        x0: (d,) the start state. rows: (c, d) the channel rows on the state.
        count: samples needed. block: b, a power of 2 below 2^bits.

    Returns:
        Y (J b + 1, c): the channel values of ``G^k x0`` in order of k, J = ceil(count / b).
    """
    blocks = -(-count // block)
    G, G_block = powers[0], powers[block.bit_length() - 1]
    table, _ = _blocks.row_powers(G, rows, block)                   # rows G^i, i = 1 .. b

    def next_start(x, _):
        return G_block @ x, x

    _, starts = jax.lax.scan(next_start, x0, None, length=blocks)   # (G^b)^j x0
    Y = jnp.einsum("icd,jd->jic", table, starts).reshape(blocks * block, rows.shape[0])
    return jnp.concatenate([(rows @ x0)[None], Y])


def period_map(system, op, dt, steps: int):
    """(Phi, c) of ``steps`` Newmark steps from t = 0 (one mesh period when dt = T / steps).

    Args:
        system: the :class:`wormjax._model.system.LinearSystem`.
        op: its :class:`wormjax._integrate.step.StepOperator` for dt.
        dt: the step (s), may be traced. steps: number of steps (static).

    Returns:
        Phi (2n, 2n) and c (2n,) with ``z_steps = Phi z_0 + c``. NaN where a
        piecewise-constant f does not have the single switch its shape promises.
    """
    if has_two_levels(system):
        return two_level_map(two_level(system, op, dt, steps), steps)
    return _step.compose(op, _step.inputs(system, op, dt, 0, steps))
