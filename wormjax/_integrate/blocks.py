"""A run's channel samples in blocks of b steps where f(t) is piecewise constant.

Where f is :class:`~wormjax._model.fluctuation.Rectangular` or
:class:`~wormjax._model.fluctuation.Constant`, almost every step has f_n = f_n+1 = one of two
levels, and such a step is one affine map ``z -> S z + s`` of that level: on the
augmented state ``x = (z, 1)`` the matrix ``G = [[S, s], [0, 1]]``
(:func:`wormjax._integrate.step.augmented`). A block of b steps at one level then holds the states
``G^i x_0`` (i = 1 .. b) of its first state x_0, so its channel samples are the level's
row table ``R_i = rows G^i`` times x_0 and its last state is ``G^b x_0``: the run's loop
forms one state per block (one product with G^b), and the samples of all the blocks of a
chunk are one matrix product with the tables afterwards. A block that holds a switch of
f is stepped as usual. In exact arithmetic the samples are those of the stepping; in
floating point they differ by round-off (the products are grouped differently).

Per step that is ``c (2n + 1) + (2n + 1)^2 / b`` multiply-adds (c channels) instead of the
step's ``(2n + 2) 2n``: for the drive's 2 channels and b = 64, 71 instead of 840.

This module holds the tables and the samples; :mod:`wormjax._integrate.newmark` runs the blocks.

Example:
    >>> import numpy as np, wormjax
    >>> from wormjax._integrate import blocks
    >>> from wormjax._model import fluctuation
    >>> from wormjax._integrate import step
    >>> sys = wormjax._model.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1), np.eye(1),
    ...                                    np.zeros(1), fluctuation.Constant(1.0))
    >>> op = step.build(sys, 0.01)
    >>> t = blocks.tables(op, lambda f: np.array([[1.0, 0.0, 0.0]]), 1.0, 1.0, 4)
    >>> x = np.array([1.0, 0.0, 1.0])
    >>> z = x[:2]
    >>> for i in range(4):
    ...     z = step.apply(op, z, step.inputs_at(op, np.ones(2)))
    >>> bool(np.allclose(t.rows[3, :, 3:] @ x, z[0]))   # the high level's rows of G^4
    True
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from wormjax import _checks
from wormjax._model import fluctuation as _fluctuation
from wormjax._integrate import step as _step

__all__ = ["DEFAULT_BLOCK", "MAX_BLOCK", "MIN_BLOCK", "SAMPLE_BYTES", "STEPPED", "TABLE_BYTES", "Tables",
           "advance", "augment", "block_length", "branches", "chunk_blocks", "row_powers", "samples", "stepped_samples",
           "tables"]

# The block where the steps per mesh period are not known when the run is traced (the
# mesh frequency is then traced too): a switch block costs b ordinary steps and a block
# its product with G^b; 64 balances them for the paper drive's 4000 steps per period.
DEFAULT_BLOCK = 64
# Blocks shorter than this gain nothing over the steps (a block's own work is a step's).
MIN_BLOCK = 8
# Longer blocks gain nothing more: the block's product is already under 1/8 of its samples'.
MAX_BLOCK = 256
# A run's two row tables are kept to about this many bytes (they grow with b and the channels).
TABLE_BYTES = 256 * 1024
# A chunk of blocks keeps its samples (and the few arrays of their size) to about this.
SAMPLE_BYTES = 256 * 1024
# The branch of a block stepped as usual (f switches inside it); 1 and 2 are the levels.
STEPPED = 0


@dataclasses.dataclass(frozen=True)
class Tables:
    """The row tables and block powers of the two levels of f (a pytree).

    rows: (b, c, 2 (2n + 1)) the rows ``rows_f G_f^i`` for i = 1 .. b on the augmented
    state (z, 1) of the low level, then of the high level. powers: (2, 2n + 1, 2n + 1)
    ``G_f^b`` of the low and the high level. level_rows: (2, c, 2n + 1) the channels
    ``rows_f`` of each level (the samples of a stepped block). low, high: the levels (equal
    for a constant f).
    """

    rows: jax.Array
    powers: jax.Array
    level_rows: jax.Array
    low: jax.Array
    high: jax.Array

    @property
    def block(self) -> int:
        """b, the steps of a block."""
        return self.rows.shape[-3]

    @property
    def channels(self) -> int:
        """c, the channels of the rows."""
        return self.rows.shape[-2]


jax.tree_util.register_dataclass(
    Tables, data_fields=[f.name for f in dataclasses.fields(Tables)], meta_fields=[])


def block_length(system, dt: float, n_steps: int, channels: int, state_size: int) -> int:
    """The steps b of a block for a run of ``n_steps`` of ``dt`` (s), or 0 for no blocks.

    Args:
        system: the system (its fluctuation and mesh frequency).
        dt: the step (s), concrete. n_steps: the run's steps.
        channels: the channels reduced. state_size: 2n.

    Returns:
        0 where f is not piecewise constant (:func:`wormjax._model.fluctuation.has_two_levels`), the
        run is shorter than two blocks or its channels' rows cost more than a quarter of a
        step (``c (2n + 1) > (2n + 2) 2n / 4``: the samples alone would cost nearly what
        the steps and their channels do); otherwise a power of 2: the one nearest above
        sqrt(steps per period), halved until it is at most half the shorter of f's two
        stretches, where the mesh frequency (and the contact ratio) are concrete, and
        :data:`DEFAULT_BLOCK` where they are traced; at most :data:`MAX_BLOCK` and what
        keeps the tables within :data:`TABLE_BYTES`; 0 where that is below
        :data:`MIN_BLOCK`.
    """
    if not _fluctuation.has_two_levels(system.fluctuation) or 4 * channels * (state_size + 1) > state_size * (state_size + 2):
        return 0
    freq = _checks.concrete_float(system.mesh_frequency)
    if freq is None or not freq > 0.0:
        b = DEFAULT_BLOCK
    else:
        per_period = 1.0 / (freq * dt)
        b = 1 << max(0, math.ceil(math.log2(max(1.0, math.sqrt(per_period)))))
        stretch = per_period
        if isinstance(system.fluctuation, _fluctuation.Rectangular):
            ratio = _checks.concrete_float(system.fluctuation.contact_ratio)
            duty = None if ratio is None else ratio - math.floor(ratio)
            if duty is None:
                stretch = None
            elif duty > 0.0:
                stretch = min(duty, 1.0 - duty) * per_period
        if stretch is not None:
            while b >= MIN_BLOCK and b > stretch / 2.0:
                b //= 2
    b = min(b, MAX_BLOCK)
    while b >= MIN_BLOCK and 2 * b * channels * (state_size + 1) * 8 > TABLE_BYTES:
        b //= 2
    return b if MIN_BLOCK <= b and 2 * b <= n_steps else 0


def chunk_blocks(blocks: int, block: int, channels: int) -> int:
    """Blocks per checkpointed chunk of a run of ``blocks`` blocks of ``block`` steps: what
    keeps a chunk's samples (four arrays of them) within :data:`SAMPLE_BYTES`, at least 1."""
    return max(1, min(blocks, SAMPLE_BYTES // (4 * 8 * block * max(1, channels))))


def row_powers(G, rows, count: int):
    """``rows G^i`` for i = 1 .. count and ``G^count``, by doubling.

    Args:
        G: (d, d). rows: (c, d). count: a power of 2 (static).

    Returns:
        ((count, c, d), (d, d)).
    """
    if count < 1 or count & (count - 1):
        raise ValueError(f"count must be a power of 2, got {count!r}")
    table, power = (rows @ G)[None], G
    while table.shape[0] < count:
        # Products, not a scan: under vmap their batch axis comes first, the layout the
        # block products read fastest (a scan's stacked output puts it second: several
        # times slower).
        table = jnp.concatenate([table, jnp.einsum("icd,de->ice", table, power)])
        power = power @ power
    return table, power


def tables(op, channel_rows, low, high, block: int) -> Tables:
    """The :class:`Tables` of a linear step operator for blocks of ``block`` steps.

    Args:
        op: a :class:`wormjax._integrate.step.StepOperator`.
        channel_rows: f -> (c, 2n + 1), the channels at level f as rows on (z, 1).
        low, high: the two levels of f. block: b, a power of 2.

    Returns:
        The :class:`Tables`.
    """
    level_rows = (channel_rows(low), channel_rows(high))
    (low_rows, low_power), (high_rows, high_power) = (
        row_powers(_step.augmented(op, f, f), rows, block) for f, rows in zip((low, high), level_rows))
    return Tables(rows=jnp.concatenate([low_rows, high_rows], axis=-1), powers=jnp.stack([low_power, high_power]),
                  level_rows=jnp.stack(level_rows), low=jnp.asarray(low, dtype=jnp.float64),
                  high=jnp.asarray(high, dtype=jnp.float64))


def branches(f, t: Tables):
    """The branch of each block: :data:`STEPPED`, 1 (low level) or 2 (high level).

    Args:
        f: (J b + 1,) f at the steps from a block's start to the last block's end.
        t: the tables (their levels and b).

    Returns:
        (J,) int32: a block is at a level where f_n and f_n+1 of all its steps are it.
    """
    b = t.block
    blocks = (f.shape[0] - 1) // b
    now = f[:-1].reshape(blocks, b)
    first = now[:, :1]
    level = jnp.all(now == first, axis=1) & (f[b::b] == first[:, 0])
    return jnp.where(level & (first[:, 0] == t.high), 2,
                     jnp.where(level & (first[:, 0] == t.low), 1, STEPPED)).astype(jnp.int32)


def advance(powers, branch: int, z):
    """The state after a block at a level (branch 1 or 2) from its first state z (2n,);
    powers: :attr:`Tables.powers`."""
    power = powers[branch - 1]
    return power[:-1, :-1] @ z + power[:-1, -1]


def augment(Z):
    """The augmented states (z, 1) of states Z (..., 2n)."""
    return jnp.concatenate([Z, jnp.ones(Z.shape[:-1] + (1,))], axis=-1)


def stepped_samples(level_rows, high, Z, f):
    """The samples of the states Z (k, 2n) of stepped steps at their levels f (k,):
    ``rows_f (z, 1)``, the channels the tables are made of; level_rows, high: of
    :class:`Tables`."""
    x = augment(Z)
    return jnp.where((f == high)[:, None], x @ level_rows[1].T, x @ level_rows[0].T)


def samples(t: Tables, branch, starts, stepped):
    """The channel samples of J blocks in order of the steps.

    Args:
        t: the tables. branch: (J,) from :func:`branches`. starts: (J, 2n) the first state
            of each block. stepped: (J, b, c) the samples of the stepped blocks (zero in the
            others).

    Returns:
        (J b, c): the samples after each step of the blocks.
    """
    x = augment(starts)
    # One product for both levels: each block's start sits in its level's half of the
    # columns (zero in the other, and in both for a stepped block).
    halves = jnp.concatenate([x * (branch == 1)[:, None], x * (branch == 2)[:, None]], axis=-1)
    Y = jnp.einsum("icd,jd->jic", t.rows, halves) + stepped
    return Y.reshape((-1, Y.shape[-1]))
