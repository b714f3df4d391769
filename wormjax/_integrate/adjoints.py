"""How a run of the integrator is differentiated: the ``adjoint=`` choice (as in diffrax).

- :class:`CheckpointAdjoint` (default): reverse mode only. Each chunk without a
  time-dependent load is its own differentiable primitive whose reverse pass is one
  ``step.transpose`` per step, with the operator cotangents taken afterwards as matrix
  products (``step.cotangents``); about three times as cheap as autodiff of the scan. A
  chunk of a stepped run that keeps no history (linear mesh, no power mean) also takes its
  channels and reductions back by hand (``_adjoints.fold``): the sums from the states' moments, the
  extremes only where one is, skipped for all designs of a ``jax.vmap`` where none needs
  them (``_anywhere``). benchmarks/bench_rules.py measures what each rule buys.
- :class:`DirectAdjoint`: the plain scan, differentiated by JAX itself: forward mode
  (``jax.jvp``, ``jax.jacfwd``), reverse mode and higher derivatives (hessians).

Where f is piecewise constant and a stretch of a run keeps no history, a linear mesh with
few channels goes in blocks (:mod:`wormjax._integrate.blocks`): one state per block of b steps, the
samples from row tables; under :class:`CheckpointAdjoint` the chain of blocks has its own
reverse pass (``_block_chain``: one transposed product a block), and JAX differentiates the
samples.

"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name

from wormjax._integrate import blocks as _blocks
from wormjax._integrate import response as _response
from wormjax._integrate import step as _step

# Names of what a chunk of blocks keeps for its reverse pass (jax.checkpoint's policy).
BLOCK_STARTS, BLOCK_SAMPLES = "wormjax_block_starts", "wormjax_block_samples"


@dataclasses.dataclass(frozen=True)
class CheckpointAdjoint:
    """Reverse mode through checkpointed chunks with hand-written reverse passes (default).

    Memory about ``n_steps / chunk_steps + chunk_steps`` states (and 3 floats a channel a
    chunk); no forward mode (a ``jax.jvp`` raises). Runs with a time-dependent
    :class:`Load` or a contact law are differentiated by autodiff of the same checkpointed
    scan.
    """

    folds = True   # a chunk that keeps no history may take its channels back by hand (fold)

    def steps(self, unroll, op, z0, xs):
        """(z_k, Z) of a sequence of steps (:func:`steps`), reverse pass by hand where written."""
        # The hand-written reverse pass is that of the linear step without a load.
        if xs.g_now is None and isinstance(op, _step.StepOperator):
            return _steps(unroll, op, z0, xs)
        return steps_forward(unroll, op, z0, xs)

    def block_chain(self, *args):
        """The chain of blocks of a chunk (:func:`chain_forward`), reverse pass by hand."""
        return _block_chain(*args)


@dataclasses.dataclass(frozen=True)
class DirectAdjoint:
    """The plain checkpointed scan, differentiated by JAX (no hand-written rule on any path:
    stepped, in blocks, with a contact law): supports ``jax.jvp``, ``jax.jacfwd``,
    ``jax.hessian`` and reverse mode (which costs about three times
    :class:`CheckpointAdjoint`'s)."""

    folds = False

    def steps(self, unroll, op, z0, xs):
        """(z_k, Z) of a sequence of steps (:func:`steps`), as JAX differentiates the scan."""
        return steps_forward(unroll, op, z0, xs)

    def block_chain(self, *args):
        """The chain of blocks of a chunk, as JAX differentiates it."""
        return chain_forward(*args)


ADJOINTS = (CheckpointAdjoint, DirectAdjoint)


# The reverse pass's unrolling (see _steps_bwd; 4 ran slower than 2).
BACKWARD_UNROLL = 2


# Name of what a folded chunk (fold) keeps for the reverse pass: the samples' extremes.
CHUNK_REDUCTIONS = "wormjax_chunk_reductions"


def steps_forward(unroll, op, z0, xs):
    def one(z, x):
        z_next = _step.apply(op, z, x)
        return z_next, z_next

    return jax.lax.scan(one, z0, xs, unroll=unroll)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _steps(unroll, op, z0, xs):
    """States z_1..z_k of k steps from z0 (the final state and the stacked states)."""
    return steps_forward(unroll, op, z0, xs)


def _steps_fwd(unroll, op, z0, xs):
    z_end, Z = steps_forward(unroll, op, z0, xs)
    return (z_end, Z), (op, z0, xs, Z)


def _steps_bwd(unroll, residuals, cotangents):
    op, z0, xs, Z = residuals
    ct_end, ct_Z = cotangents

    rows = _step.transposed(op)                  # once for the whole chunk

    # The carry is g_k, the cotangent of step k's result: step k passes S_k^T g_k plus the
    # direct cotangent of z_k-1 (zero for z_0) to step k - 1. So the addition joins the
    # transposed step's own output, one operation of XLA's loop fewer a step, and the loop
    # pays for unrolling (carrying S^T g instead, unrolled by 2, it ran at half speed).
    # The loop emits g alone (fewer writes per step); the rest follows vectorised.
    ct_before = jnp.concatenate([jnp.zeros_like(ct_Z[:1]), ct_Z[:-1]])

    def back(g, x):
        ct_prev, x_k = x
        return _step.transpose(op, g, x_k, rows) + ct_prev, g

    g_last = ct_end + ct_Z[-1]
    z0_bar, G = jax.lax.scan(back, g_last, (ct_before, xs), reverse=True, unroll=BACKWARD_UNROLL)
    before = jnp.concatenate([z0[None], Z[:-1]])   # state entering each step
    op_bar, xs_bar = _step.cotangents(op, before, G, xs)
    return op_bar, z0_bar, xs_bar


_steps.defvjp(_steps_fwd, _steps_bwd)


@jax.custom_batching.custom_vmap
def _anywhere(flag):
    """``flag`` (a bool), and under ``jax.vmap`` whether it holds for any design, unbatched:
    the condition of a reverse pass's ``lax.cond`` that skips work whose cotangents are zero.
    A batched condition would turn the cond into a select that runs both branches for every
    design; with this one the branch runs for all designs where any needs it (its
    cotangents are zero for the others) and is skipped where none does."""
    return flag


@_anywhere.def_vmap
def _anywhere_vmap(axis_size, in_batched, flag):
    return (jnp.any(flag) if in_batched[0] else flag), False


def _any_nonzero(*cotangents):
    """Whether an entry of the cotangents is not zero (:func:`_anywhere` under vmap)."""
    return _anywhere(jnp.any(jnp.stack([jnp.any(c != 0.0) for c in cotangents])))


def _fold_forward(unroll, dofs, op, obs, z0, red, xs, f_next, mask):
    z_end, Z = steps_forward(unroll, op, z0, xs)
    q = Z[:, :op.size // 2]
    y = _response.channels_of(dofs, obs, q, f_next)
    # one evaluation of the extremes for both (the checkpoint keeps these very values)
    extremes = _response.sample_extremes(y, mask)
    red_out = _response.reduction_update(red, y, mask, extremes=extremes)
    first_bad = _response.first_nonfinite(jnp.asarray(-1), q, -1)   # the chunk's own index, or -1
    return (z_end, red_out, first_bad), extremes


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def fold(unroll, dofs, op, obs, z0, red, xs, f_next, mask):
    """A chunk's steps from z0 and its channels folded into the reductions red (no power
    mean): (the last state, the reductions, the first non-finite step of the chunk or -1)."""
    return _fold_forward(unroll, dofs, op, obs, z0, red, xs, f_next, mask)[0]


def _fold_fwd(unroll, dofs, op, obs, z0, red, xs, f_next, mask):
    out, extremes = _fold_forward(unroll, dofs, op, obs, z0, red, xs, f_next, mask)
    # Named: the chunk's checkpoint keeps them (3 floats a channel), so the reverse pass
    # runs the steps alone.
    return out, (op, obs, z0, red, checkpoint_name(extremes, CHUNK_REDUCTIONS), xs, f_next, mask)


def _fold_bwd(unroll, dofs, residuals, cotangents):
    """The reverse pass of :func:`fold`: the steps once more, the sums' cotangents as
    matrix products of the states (:func:`wormjax._integrate.response.sums_cotangents`), the extremes'
    only in a chunk that holds one of them, then :func:`_steps_bwd`."""
    op, obs, z0, red, extremes, xs, f_next, mask = residuals
    ct_end, ct_red, _ = cotangents
    _, Z = steps_forward(unroll, op, z0, xs)
    n = op.size // 2
    q = Z[:, :n]
    matrix, ref, scaled = _response.channel_rows(dofs, obs, n)

    def sums():
        return _response.sums_cotangents(matrix, ref, scaled, q, f_next, mask, ct_red.sum_sq, ct_red.sum)

    def no_sums():
        return jnp.zeros_like(q), jnp.zeros_like(matrix), jnp.zeros_like(ref), jnp.zeros_like(f_next)

    # The sums' cotangents are the run's own, the same in every chunk (often zero: a peak).
    q_bar, matrix_bar, ref_bar, f_bar = jax.lax.cond(_any_nonzero(ct_red.sum_sq, ct_red.sum), sums, no_sums)
    red_bar, extremes_bar = _response.extremes_cotangents(red, extremes, ct_red)

    def extremes_pullback():
        _, pull = jax.vjp(lambda o, qq, ff: _response.sample_extremes(_response.channels_of(dofs, o, qq, ff), mask),
                          obs, q, f_next)
        return pull(extremes_bar)

    def no_extremes():
        return jax.tree_util.tree_map(jnp.zeros_like, (obs, q, f_next))

    obs_bar, q_bar_ext, f_bar_ext = jax.lax.cond(_any_nonzero(*extremes_bar), extremes_pullback, no_extremes)
    if obs is not None:
        k = len(dofs)
        obs_bar = dataclasses.replace(obs_bar, matrix=obs_bar.matrix + matrix_bar[k:], ref=obs_bar.ref + ref_bar[k:])
    Z_bar = jnp.concatenate([q_bar + q_bar_ext, jnp.zeros_like(q)], axis=1)
    op_bar, z0_bar, xs_bar = _steps_bwd(unroll, (op, z0, xs, Z), (ct_end, Z_bar))
    return op_bar, obs_bar, z0_bar, red_bar, xs_bar, f_bar + f_bar_ext, None


fold.defvjp(_fold_fwd, _fold_bwd)


def chain_forward(unroll, op, powers, level_rows, high, z0, branch, windows):
    """The blocks of a chunk one after another: (the state after the last, the first state
    of each block (J, 2n), the samples of the stepped blocks (J, b, c), zero elsewhere)."""
    b, c = windows.shape[-1] - 1, level_rows.shape[-2]

    def stepped(z, f):
        z_end, Z = steps_forward(unroll, op, z, _step.inputs_at(op, f))
        return z_end, _blocks.stepped_samples(level_rows, high, Z, f[1:])

    def at_level(branch):
        return lambda z, f: (_blocks.advance(powers, branch, z), jnp.zeros((b, c)))

    def one(z, x):
        branch, f = x
        z_next, Y = jax.lax.switch(branch, [stepped, at_level(1), at_level(2)], z, f)
        return z_next, (z, Y)

    z_end, (starts, Y) = jax.lax.scan(one, z0, (branch, windows))
    return z_end, starts, Y


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _block_chain(unroll, op, powers, level_rows, high, z0, branch, windows):
    """:func:`chain_forward` with a hand-written reverse pass (below)."""
    return chain_forward(unroll, op, powers, level_rows, high, z0, branch, windows)


def _block_chain_fwd(unroll, op, powers, level_rows, high, z0, branch, windows):
    z_end, starts, stepped = chain_forward(unroll, op, powers, level_rows, high, z0, branch, windows)
    # Named, in the output too (the reverse pass of the samples reads them): the chunk's checkpoint
    # keeps the block starts instead of running the blocks again.
    starts = checkpoint_name(starts, BLOCK_STARTS)
    return (z_end, starts, stepped), (op, powers, level_rows, high, starts, branch, windows)


def _block_chain_bwd(unroll, residuals, cotangents):
    """Backwards through the blocks: a block at a level is one product with the transposed
    G^b, a stepped block is stepped again and transposed as a chunk of steps is
    (:func:`_steps_bwd`). The cotangents of the two G^b follow as matrix products of the
    block starts and the cotangents after each block; those of op and the level rows from
    the stepped blocks alone, in a second loop over just those blocks (carried through
    every block's switch, they would be copied at every block)."""
    op, powers, level_rows, high, starts, branch, windows = residuals
    end_bar, starts_bar, Y_bar = cotangents
    m = op.size

    def stepped_block(lam, f, z, Yb):
        """The block's (op, level rows, first state) cotangents from the one after it."""
        xs = _step.inputs_at(op, f)
        _, Z = steps_forward(unroll, op, z, xs)
        _, samples_vjp = jax.vjp(lambda Z, R: _blocks.stepped_samples(R, high, Z, f[1:]), Z, level_rows)
        Z_bar, R_bar = samples_vjp(Yb)
        op_steps, z_bar, xs_bar = _steps_bwd(unroll, (op, z, xs, Z), (lam, Z_bar))
        # the steps' Sherman-Morrison weights read op.flexibility
        (op_inputs,) = jax.vjp(lambda o: _step.inputs_at(o, f), op)[1](xs_bar)
        return jax.tree_util.tree_map(jnp.add, op_steps, op_inputs), R_bar, z_bar

    def at_level(branch):
        return lambda lam, f, z, Yb: powers[branch - 1][:m, :m].T @ lam

    def stepped_start(lam, f, z, Yb):
        return stepped_block(lam, f, z, Yb)[2]   # the other cotangents: in the second loop

    def one(lam, x):
        branch, f, z, z_bar, Yb = x
        lam_before = jax.lax.switch(branch, [stepped_start, at_level(1), at_level(2)], lam, f, z, Yb)
        return lam_before + z_bar, lam

    z0_bar, after = jax.lax.scan(one, end_bar, (branch, windows, starts, starts_bar, Y_bar), reverse=True)
    x = _blocks.augment(starts)
    pad = jnp.zeros((1, m + 1))
    powers_bar = jnp.stack([jnp.concatenate([(after * (branch == k)[:, None]).T @ x, pad]) for k in (1, 2)])
    # The stepped blocks again, from the cotangents after them: op's and the rows' parts.
    count = jnp.sum(branch == _blocks.STEPPED)
    (which,) = jnp.nonzero(branch == _blocks.STEPPED, size=branch.shape[0], fill_value=0)

    def again(i, acc):
        j = which[i]
        op_j, rows_j, _ = stepped_block(after[j], windows[j], starts[j], Y_bar[j])
        return jax.tree_util.tree_map(jnp.add, acc, (op_j, rows_j))

    zero = (jax.tree_util.tree_map(jnp.zeros_like, op), jnp.zeros_like(level_rows))
    op_bar, rows_bar = jax.lax.fori_loop(0, count, again, zero)
    return op_bar, powers_bar, rows_bar, jnp.zeros_like(high), z0_bar, None, jnp.zeros_like(windows)


_block_chain.defvjp(_block_chain_fwd, _block_chain_bwd)
