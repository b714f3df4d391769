"""Newmark-beta time integration of ``M q'' + C q' + (Kc + f(t) Kt) q = F (+ g(t) F_dir)``.

A run is a ``lax.scan`` of the one step of :mod:`wormjax._integrate.step` (the only definition of a
step): an outer scan over chunks and an inner scan over the steps of a chunk; each chunk
is checkpointed, so reverse-mode gradients through two million steps need memory for about
``n_chunks + chunk_steps`` states. Only what :class:`~wormjax._integrate.response.Save` asks for is
kept: histories (decimated, windowed) and running reductions.

How a run is differentiated is chosen by ``adjoint=``
(:mod:`wormjax._integrate.adjoints`); the plan of a run, its static shape checked before
anything is traced, is :mod:`wormjax._integrate.plan`.

Units: SI throughout (s, m, rad, kg, N, N m); f is dimensionless.

Example:
    >>> import numpy as np, wormjax
    >>> from wormjax._integrate import newmark
    >>> sys = wormjax._model.system.from_matrices(np.eye(1), np.zeros((1, 1)), 4.0 * np.eye(1),
    ...                                    np.zeros((1, 1)), np.zeros(1))
    >>> out = newmark.integrate(sys, t_end=1.0, dt=1e-3, q0=np.ones(1), v0=np.zeros(1))
    >>> round(float(out.q[-1, 0]), 3)   # cos(2 t) at t = 1
    -0.416
"""

from __future__ import annotations

import functools
import warnings
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.ad_checkpoint import checkpoint_name

from wormjax._integrate import blocks as _blocks
from wormjax._integrate import adjoints as _adjoints
from wormjax._integrate import plan as _plan
from wormjax._integrate.adjoints import CheckpointAdjoint, DirectAdjoint
from wormjax import _checks
from wormjax._integrate import response as _response
from wormjax._model import statics as _statics
from wormjax._integrate import step as _step
from wormjax._integrate.response import Observables, Response, Save, State, Stats, combine_stats, observables

__all__ = [
    "CheckpointAdjoint",
    "DirectAdjoint",
    "NonFiniteError",
    "Observables",
    "Response",
    "Save",
    "State",
    "Stats",
    "check_time_step",
    "combine_stats",
    "integrate",
    "observables",
    "steps",
]


class NonFiniteError(FloatingPointError):
    """The integration produced a non-finite value (unstable system or too large a step)."""


# ----------------------------------------------------------------------------- time step check


def check_time_step(system, dt, *, min_steps_per_period: float = 10.0, participation: float = 0.01):
    """Warnings (list of str) about whether dt resolves the modes that carry the response.

    The elastic natural frequencies are those of ``M, Kc + mean(f) Kt``; a mode carries
    the response when its share of the mesh force vector (kt_force) is above
    ``participation`` (1 %) of the total (share: squared modal component of M^-1 kt_force,
    mode shapes of unit mass norm). A warning is returned when none of those modes has at
    least ``min_steps_per_period`` steps per period; it names them. Needs concrete arrays
    (returns [] under tracing).

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax._model.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1),
        ...                                    np.eye(1), np.zeros(1))
        >>> check_time_step(sys, 1e-3)
        []
    """
    if _checks.is_traced(system):
        return []
    try:  # inside a jit trace even the mean of a concrete shape is abstract
        level = float(system.fluctuation.mean())
    except jax.errors.ConcretizationTypeError:
        return []
    M = np.asarray(system.M)
    K = np.asarray(system.Kc) + level * np.outer(
        np.asarray(system.kt_force), np.asarray(system.kt_deflection))
    u = np.asarray(system.kt_force)
    lam, modes = np.linalg.eig(np.linalg.solve(M, K))
    lam = lam.real
    # Unit mass norm of each mode shape.
    norms = np.sqrt(np.abs(np.einsum("ij,ik,kj->j", modes.conj(), M, modes)))
    modes = modes / norms
    coeff = np.linalg.solve(modes, np.linalg.solve(M, u))
    share = np.abs(coeff) ** 2
    scale = max(np.max(np.abs(lam)), 1e-300)
    elastic = lam > 1e-9 * scale
    if not np.any(elastic) or np.sum(share[elastic]) == 0.0:
        return []
    share = np.where(elastic, share, 0.0) / np.sum(share[elastic])
    freq = np.sqrt(np.maximum(lam, 0.0)) / (2.0 * np.pi)
    carrying = np.flatnonzero(elastic & (share > participation))
    steps = 1.0 / (freq[carrying] * dt)
    if np.any(steps >= min_steps_per_period):
        return []
    order = carrying[np.argsort(freq[carrying])]
    listed = ", ".join(
        f"{freq[i]:.4g} Hz ({1.0 / (freq[i] * dt):.2g} steps/period, {100 * share[i]:.0f} % of the mesh force)"
        for i in order
    )
    return [
        f"dt = {dt:g} s resolves none of the modes that carry the mesh response with "
        f">= {min_steps_per_period:g} steps per period: {listed}; use dt <= "
        f"{1.0 / (min_steps_per_period * np.min(freq[carrying])):.3g} s"
    ]


# ----------------------------------------------------------------------------- plan of a run


# ----------------------------------------------------------------------------- integrate


def integrate(
    system,
    *,
    t_end,
    dt,
    gamma=0.5,
    beta=0.25,
    q0=None,
    v0=None,
    save: Save | None = None,
    load: _plan.Load | None = None,
    progress: Callable | None = None,
    chunk_steps: int | None = None,
    unroll: int | None = None,
    check_dt: bool = True,
    adjoint=CheckpointAdjoint(),
    start_step: int = 0,
    stop_step: int | None = None,
    block_steps: int | None = None,
) -> Response:
    """Integrate the system from t = 0 to t_end with the Newmark (gamma, beta) scheme.

    Args:
        system: a :class:`wormjax._model.system.LinearSystem`.
        t_end, dt: end time and step (s), concrete numbers; the run takes
            ``ceil(t_end / dt)`` steps (so it ends at ``n_steps * dt >= t_end``).
        gamma, beta: Newmark parameters; (1/2, 1/4) average acceleration (default,
            unconditionally stable, second order), (1/2, 1/6) linear acceleration.
            gamma >= 1/2 and 0 < beta <= 1/2; beta < (gamma + 1/2)^2 / 4 is only
            conditionally stable (a warning is issued).
        q0, v0: initial displacements and velocities (n,). Default q0: the static
            equilibrium under F(0) at f(0) (:func:`wormjax._model.statics.static_solution`);
            default v0: zero. The initial acceleration satisfies the equation of motion.
        save: :class:`Save` (default: history of every DOF at every step).
        load: optional :class:`Load`, a time-dependent load added to system.F.
        progress: optional ``callable(fraction_done, steps_done, total_steps)`` called
            between chunks (host callback; nothing is added to the computation when None).
            Reported for calls outside jit/vmap/grad; ignored inside them.
        chunk_steps: steps per checkpointed chunk (default :func:`default_chunk`); memory
            of reverse mode is about ``n_steps / chunk_steps + chunk_steps`` states.
        unroll: unrolling of the inner step loop (a speed knob; results are identical);
            None: 2 for a linear mesh, 1 with a contact law.
        block_steps: where f is piecewise constant (:class:`~wormjax._model.fluctuation.Rectangular`,
            :class:`~wormjax._model.fluctuation.Constant`) and the mesh is linear without a
            time-dependent load, the stretches of the run that keep no history go in blocks
            of this many steps (:mod:`wormjax._integrate.blocks`: one state per block, the samples from
            row tables; the same reductions up to round-off, at a fraction of the cost).
            None: :func:`wormjax._integrate.blocks.block_length`; 0: every step stepped; else a power
            of 2 (ignored where the run is shorter than two blocks).
        check_dt: issue the :func:`check_time_step` warnings.
        adjoint: :class:`CheckpointAdjoint` (default, reverse mode) or
            :class:`DirectAdjoint` (forward mode and hessians too).
        start_step, stop_step: take only the steps start_step + 1 .. stop_step (default
            the last, ceil(t_end / dt)) of the run to t_end, a segment of it. With
            start_step > 0, (q0, v0) is the run's state at step start_step (the previous
            segment's ``final``), which that segment kept and reduced: it is neither a
            history sample nor in the reductions again. Times stay those of the whole run
            (t_end, the history window, settle_time, the fluctuation and the load, the
            history's t); a segment before settle_time reduces no sample (``count`` 0).
            With a history, start_step must be a multiple of ``save.every``. The segments
            give the one-shot run's states and histories, and (joined by
            :func:`combine_stats`) its reductions.

    Returns:
        A :class:`Response` (``n_steps``: the steps of this call). A non-finite state raises :class:`NonFiniteError` naming the
        first bad step when the result is concrete; under jit/vmap/grad the index is in
        ``Response.first_nonfinite`` (-1 when all is finite).

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax._model.system.from_matrices(np.eye(2), 0.1 * np.eye(2), np.diag([1.0, 4.0]),
        ...                                    np.zeros((2, 2)), np.zeros(2))
        >>> out = integrate(sys, t_end=10.0, dt=1e-2, q0=np.ones(2), v0=np.zeros(2),
        ...                 save=Save(history=False))
        >>> out.stats.peak.shape, out.q is None
        ((2,), True)
    """
    save = Save() if save is None else save
    # Under jit/vmap/grad the run happens later, when no progress function is current.
    tracing = isinstance(jnp.asarray(0.0) * 1.0, jax.core.Tracer) or _checks.is_traced(system, q0, v0)
    plan = _plan.make_plan(system, t_end=t_end, dt=dt, gamma=gamma, beta=beta, save=save, load=load,
                      progress=progress, chunk_steps=chunk_steps, unroll=unroll, adjoint=adjoint,
                      tracing=tracing, start_step=start_step, stop_step=stop_step, block_steps=block_steps)
    n = system.M.shape[0]
    if load is not None:
        load = _plan.Load(direction=_checks.vector("load.direction", load.direction, n), shape=load.shape)
    if q0 is None and start_step:
        raise ValueError("start_step needs the state it continues from: give q0 and v0")
    if q0 is None:
        F0 = system.F if load is None else system.F + load.shape(jnp.asarray(0.0)) * load.direction
        q0 = _statics.static_solution(system, system.fluctuation(jnp.asarray(0.0)), F0)
    else:
        q0 = _checks.vector("q0", q0, n)
    v0 = jnp.zeros(n) if v0 is None else _checks.vector("v0", v0, n)
    if check_dt:
        for message in check_time_step(system, plan.dt):
            warnings.warn(message, stacklevel=2)

    op = _step.build(system, plan.dt, plan.gamma, plan.beta, None if load is None else load.direction)
    k0 = jnp.asarray(start_step)   # traced: the segments of a run share one compiled program
    if not plan.progress:
        out = _run(system, op, q0, v0, save.observables, load, k0, plan)
    else:
        # The compiled callback calls whatever sink is current, so a new progress
        # function does not cost a new compilation.
        _progress_sink.append(progress)
        try:
            out = _run(system, op, q0, v0, save.observables, load, k0, plan)
            jax.block_until_ready(out)
            jax.effects_barrier()
        finally:
            _progress_sink.pop()
    if not _checks.is_traced(out.first_nonfinite):
        bad = int(out.first_nonfinite)
        if bad >= 0:
            bad += start_step
            raise NonFiniteError(
                f"non-finite state at step {bad} (t = {bad * plan.dt:.6g} s) of {start_step + plan.n_steps}; the "
                f"system is unstable or the inputs are not finite (check q0, v0 and the system arrays)")
    return out


# ----------------------------------------------------------------------------- the compiled run


class _Run(NamedTuple):
    """What every chunk of a run reads (closed over inside the compiled run)."""

    system: object
    op: _step.StepOperator
    obs: Observables | None
    load: _plan.Load | None
    plan: _plan.Plan
    k0: jax.Array = 0   # step index of the initial state in the whole run (the clock of f and g)
    tables: _blocks.Tables | None = None   # where plan.block > 0


_progress_sink: list = []   # progress callables of the runs in flight (innermost last)




def _has_contact(run: _Run) -> bool:
    return isinstance(run.op, _step.ContactOperator)


def _channels(run: _Run, Z, f):
    """The reduced channels (kept DOFs, then observables) of states Z (k, n or 2n) at levels
    f (k,); a mesh with a contact law needs the velocities too (its dampers)."""
    n = run.system.M.shape[0]
    loads = _step.mesh_loads(run.op, Z, f) if _has_contact(run) and run.obs is not None else None
    return _response.channels_of(run.plan.dofs, run.obs, Z[..., :n], f, loads)




def _sample(run: _Run, q, v, f, g):
    """History record of a block of states (k, n)."""
    dofs = _response.kept_index(run.plan.dofs, q.shape[-1])
    rec = {"q": q[..., dofs]}
    if run.plan.velocities:
        rec["v"] = v[..., dofs]
    if run.plan.accelerations:
        rec["a"] = _step.acceleration(run.op, q, v, f, g if run.plan.has_load else None,
                                      run.system.kt_deflection)[..., dofs]
    if run.obs is not None:
        Z = q if v is None else jnp.concatenate([q, v], axis=-1)
        rec["y"] = _channels(run, Z, f)[..., len(run.plan.dofs):]
    return rec


# Progress reports per segment of a run, at most about (between chunks).
PROGRESS_REPORTS = 100






def steps(op: _step.StepOperator, z0, xs: _step.StepInputs, *, adjoint=CheckpointAdjoint(),
          unroll: int | None = None):
    """The states after each of a sequence of steps, differentiated as ``adjoint`` says.

    Args:
        op: the step operator. z0: (2n,) the state (q, v) before the first step.
        xs: the steps' :class:`wormjax._integrate.step.StepInputs` (leaves (k,)); dt may be traced.
        adjoint: :class:`CheckpointAdjoint` (hand-written reverse pass; a time-dependent
            load falls back to autodiff) or :class:`DirectAdjoint`.
        unroll: unrolling of the loop (speed only; None: :func:`default_unroll`).

    Returns:
        (z_k, Z): the last state and the (k, 2n) states z_1 .. z_k.
    """
    if not isinstance(adjoint, _adjoints.ADJOINTS):
        raise TypeError(f"adjoint must be wormjax.CheckpointAdjoint() or wormjax.DirectAdjoint(), got {adjoint!r}")
    unroll = _plan.default_unroll(isinstance(op, _step.ContactOperator)) if unroll is None else unroll
    return adjoint.steps(unroll, op, z0, xs)


def _chunk(run: _Run, length: int, keep: bool):
    """The checkpointed body that advances ``length`` steps from step ``start``."""
    plan, op, n = run.plan, run.op, run.system.M.shape[0]
    # a needs all of q and v, and so do a contact law's loads (its dampers).
    keep_full = (plan.history and plan.accelerations) or _has_contact(run)

    # The reverse pass of steps, channels and reductions in one (_adjoints.fold), where it is written;
    # not in a run in blocks, whose stepped stretches are short: folded, they slowed its
    # whole program (bench_sweep's one-channel gradient, 12 -> 16 ms).
    fold = (not plan.block and not keep and plan.adjoint.folds and plan.power is None
            and run.load is None and not _has_contact(run))

    def folded(carry, start):
        z, red, bad = carry
        f = _step.levels(run.system, plan.dt, run.k0 + start + jnp.arange(length + 1))
        mask = start + 1 + jnp.arange(length) >= plan.k_settle
        z, red, first = _adjoints.fold(plan.unroll, plan.dofs, op, run.obs, z, red, _step.inputs_at(op, f), f[1:], mask)
        return (z, red, jnp.where((bad < 0) & (first >= 0), start + 1 + first, bad)), None

    if fold:
        keep_reductions = jax.checkpoint_policies.save_only_these_names(_adjoints.CHUNK_REDUCTIONS)
        return jax.checkpoint(folded, prevent_cse=False, policy=keep_reductions)

    def chunk(carry, start):
        z, red, bad = carry
        ks = run.k0 + start + jnp.arange(length + 1)
        f = _step.levels(run.system, plan.dt, ks)
        g = None if run.load is None else jax.vmap(run.load.shape)(ks * plan.dt)
        xs = _step.inputs_at(op, f, g)
        f_next = f[1:]
        z, Z = plan.adjoint.steps(plan.unroll, op, z, xs)
        Z = Z if (keep_full or plan.keep_v) else Z[:, :n]
        q = Z[:, :n]
        mask = start + 1 + jnp.arange(length) >= plan.k_settle
        channels = _channels(run, Z, f_next)
        red = _response.reduction_update(red, channels, mask, plan.power)
        bad = _response.first_nonfinite(bad, Z, start)
        rec = None
        if keep:
            pick = slice(plan.every - 1, None, plan.every)
            v = Z[pick, n: 2 * n] if (plan.keep_v or _has_contact(run)) else None
            rec = _sample(run, q[pick], v, f_next[pick], None if g is None else g[1:][pick])
            if plan.envelope:
                bins = channels.reshape(-1, plan.every, channels.shape[-1])
                rec["low"], rec["high"] = jnp.min(bins, axis=1), jnp.max(bins, axis=1)
        return (z, red, bad), rec

    return jax.checkpoint(chunk, prevent_cse=False)


def _scan_chunks(run: _Run, body, carry, starts, c: int):
    """``body`` (a chunk of c steps) from each start in turn, with the progress reports."""
    plan = run.plan
    n_full = starts.shape[0]
    report = functools.partial(_report_steps, total=plan.n_steps)
    # About PROGRESS_REPORTS reports a segment: a host callback costs as much as a chunk.
    stride = max(1, n_full // PROGRESS_REPORTS)

    def outer(carry, indexed):
        index, start = indexed
        carry, rec = body(carry, start)
        if plan.progress:
            due = ((index + 1) % stride == 0) | (index == n_full - 1)
            jax.lax.cond(due, lambda: jax.debug.callback(report, start + c), lambda: None)
        return carry, rec

    return jax.lax.scan(outer, carry, (jnp.arange(n_full), starts))


def _segment(run: _Run, carry, k0: int, k1: int, keep: bool):
    """Steps k0 -> k1; with keep, records the samples at k0 + every, ..., k1 (stepped);
    without, in blocks where the plan has them."""
    if not keep and run.plan.block and k1 - k0 >= run.plan.block:
        return _block_segment(run, carry, k0, k1), []
    return _stepped_segment(run, carry, k0, k1, keep)


def _stepped_segment(run: _Run, carry, k0: int, k1: int, keep: bool):
    """Steps k0 -> k1 one by one, in checkpointed chunks."""
    plan = run.plan
    length = k1 - k0
    c = _segment_chunk(length, plan.chunk, plan.every if keep else 1, plan.fit_chunk)
    n_full, rest = divmod(length, c)
    records = []
    if n_full:
        carry, rec = _scan_chunks(run, _chunk(run, c, keep), carry, k0 + c * jnp.arange(n_full), c)
        if keep:
            records.append(jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), rec))
    if rest:
        carry, rec = _chunk(run, rest, keep)(carry, jnp.asarray(k0 + n_full * c))
        if plan.progress:
            _report_after_loop(plan, k1, carry)
        if keep:
            records.append(rec)
    return carry, records


def _block_chunk(run: _Run, count: int):
    """The checkpointed body that advances ``count`` blocks (:mod:`wormjax._integrate.blocks`) from
    step ``start``; it also carries the first block whose samples or last state are not
    finite (its first step and state, or -1), for :func:`_first_nonfinite_in_block`."""
    plan, op, t = run.plan, run.op, run.tables
    b = plan.block
    chain = plan.adjoint.block_chain
    offsets = b * jnp.arange(count)

    def chunk(carry, start):
        z, red, bad, (bad_start, bad_state) = carry
        f = _step.levels(run.system, plan.dt, run.k0 + start + jnp.arange(count * b + 1))
        branch = _blocks.branches(f, t)
        windows = f[offsets[:, None] + jnp.arange(b + 1)]
        z, starts, stepped = chain(plan.unroll, op, t.powers, t.level_rows, t.high, z, branch, windows)
        mask = (start + 1 + jnp.arange(count * b) >= plan.k_settle).reshape(count, b)
        Y = checkpoint_name(_blocks.samples(t, branch, starts, stepped), _adjoints.BLOCK_SAMPLES)
        # Summed block by block, as a run's chunks of steps are: one reduction over the whole
        # chunk summed in another order for another number of designs vmapped together (the
        # RMS of a sweep moved by 1 ulp between 4 designs on one device and 2 on each of two).
        red = _response.reduction_update_blocks(red, Y.reshape(count, b, -1), mask, plan.power)
        ends = jnp.concatenate([starts[1:], z[None]])
        block_bad = ~jnp.all(jnp.isfinite(Y).reshape(count, -1), axis=1) | ~jnp.all(jnp.isfinite(ends), axis=1)
        first = jnp.argmax(block_bad)
        new = (bad_start < 0) & jnp.any(block_bad)
        bad_start = jnp.where(new, start + first * b, bad_start)
        bad_state = jnp.where(new, starts[first], bad_state)
        return (z, red, bad, (bad_start, bad_state)), None

    # The block starts and samples are kept (about (2n / b + c) floats a step): the reverse
    # pass then recomputes only what is cheap, not the blocks themselves.
    keep = jax.checkpoint_policies.save_only_these_names(_adjoints.BLOCK_STARTS, _adjoints.BLOCK_SAMPLES)
    return jax.checkpoint(chunk, prevent_cse=False, policy=keep)


def _first_nonfinite_in_block(run: _Run, bad, start, state):
    """``bad``, or where it is -1 the first step after ``start`` (the first block whose
    samples or last state are not finite; -1: none) with non-finite displacements, as the
    steps of a run without blocks find it: two blocks from ``state`` stepped again (a
    block's product G^b x can overflow a few steps before the steps do); start + 2b where
    those steps stay finite."""
    plan = run.plan
    b = 2 * plan.block
    f = _step.levels(run.system, plan.dt, run.k0 + jnp.maximum(start, 0) + jnp.arange(b + 1))
    _, Z = _adjoints.steps_forward(plan.unroll, run.op, jax.lax.stop_gradient(state), _step.inputs_at(run.op, f))
    # The displacements, as the steps' check of a run that keeps no velocities.
    found = _response.first_nonfinite(jnp.asarray(-1), Z[:, : run.op.size // 2], start)
    return jnp.where((bad < 0) & (start >= 0), jnp.where(found >= 0, found, start + b), bad)


def _block_segment(run: _Run, carry, k0: int, k1: int):
    """Steps k0 -> k1 in blocks (no history), the last k1 - k0 mod b steps stepped; the
    carry after them."""
    b = run.plan.block
    blocks = (k1 - k0) // b
    count = _blocks.chunk_blocks(blocks, b, run.tables.channels)
    n_full, rest = divmod(blocks, count)
    z, red, bad = carry
    carry = (z, red, bad, (jnp.asarray(-1), jnp.zeros_like(z)))
    carry, _ = _scan_chunks(run, _block_chunk(run, count), carry, k0 + count * b * jnp.arange(n_full),
                            count * b)
    if rest:
        carry, _ = _block_chunk(run, rest)(carry, jnp.asarray(k0 + n_full * count * b))
    z, red, bad, (bad_start, bad_state) = carry
    carry = (z, red, _first_nonfinite_in_block(run, bad, bad_start, bad_state))
    tail = k0 + blocks * b
    if tail < k1:
        return _stepped_segment(run, carry, tail, k1, False)[0]
    if run.plan.progress and rest:
        _report_after_loop(run.plan, k1, carry)
    return carry


def _report_after_loop(plan, k1: int, carry):
    """The report of step k1 once a segment's last steps, outside its loop, are done: it takes
    a value of their state, so that it comes after the loop's own reports."""
    jax.debug.callback(functools.partial(_report_steps, total=plan.n_steps), jnp.asarray(k1), carry[0][0])


# The reports are not ordered callbacks: JAX chains ordered ones from run to run, and a run
# interrupted inside its report would pass the interrupt on to the next run's reports.
def _report_steps(done, after=None, *, total):
    d = int(done)
    if _progress_sink:
        _progress_sink[-1](d / total, d, total)


def _segment_chunk(length: int, target: int, unit: int, fit: bool) -> int:
    """Chunk length for a segment: a multiple of ``unit`` near ``target``; with ``fit``, one
    that divides the segment if there is one within a factor 2 (no remainder chunk to
    compile separately)."""
    base = max(1, round(target / unit))
    if fit and length % unit == 0:
        units = length // unit
        for m in sorted(range(max(1, base // 2), 2 * base + 1), key=lambda m: abs(m - base)):
            if units % m == 0:
                return m * unit
    return base * unit


def _block_tables(run: _Run) -> _blocks.Tables:
    """The run's block tables: its channels (:func:`_channels`) at each level of f as rows
    on the augmented state (z, 1), read off the channels of the unit states."""
    m = run.op.size
    basis = jnp.concatenate([jnp.eye(m), jnp.zeros((1, m))])

    def rows(f):
        y = _channels(run, basis, jnp.full(m + 1, f))
        return jnp.concatenate([(y[:m] - y[m]).T, y[m][:, None]], axis=1)

    low, high = run.system.fluctuation.extremes()
    return _blocks.tables(run.op, rows, low, high, run.plan.block)


def _run_impl(system, op, q0, v0, obs, load, k0, plan: _plan.Plan) -> Response:
    run = _Run(system=system, op=op, obs=obs, load=load, plan=plan, k0=k0)
    if plan.block:
        run = run._replace(tables=_block_tables(run))
    n, dt, n_steps = q0.shape[0], plan.dt, plan.n_steps
    # f and g at t = 0, at the first kept sample and at the end, in one evaluation (each
    # evaluation of a shape is compiled code of its own).
    special = k0 + jnp.asarray([0, plan.k_first, n_steps])
    f_special = _step.levels(system, dt, special)
    g_special = None if load is None else jax.vmap(load.shape)(special * dt)
    g_at = (lambda i: None) if load is None else (lambda i: g_special[i: i + 1])
    n_channels = len(plan.dofs) + (0 if obs is None else obs.size)
    red = _response.reduction_init(n_channels, plan.power)
    if plan.k_settle == 0:
        red = _response.reduction_update(red, _channels(run, jnp.concatenate([q0, v0])[None], f_special[:1]),
                                         jnp.ones(1, dtype=bool), plan.power)
    z = jnp.concatenate([q0, v0])
    carry = (z, red, jnp.where(jnp.all(jnp.isfinite(z)), -1, 0))

    records = []
    if plan.history and plan.first_alone:
        carry, _ = _segment(run, carry, 0, plan.k_first, False)
        zk = carry[0]
        first = _sample(run, zk[None, :n], zk[None, n:], f_special[1:2], g_at(1))
        if plan.envelope:   # the first sample stands for itself
            first["low"] = first["high"] = _channels(run, zk[None], f_special[1:2])
        records.append(first)
        carry, recs = _segment(run, carry, plan.k_first, plan.k_last, True)
        records += recs
        carry, _ = _segment(run, carry, plan.k_last, n_steps, False)
    elif plan.history:   # a continuation: its first sample has the steps of its bin before it
        carry, _ = _segment(run, carry, 0, plan.k_first - plan.every, False)
        carry, recs = _segment(run, carry, plan.k_first - plan.every, plan.k_last, True)
        records += recs
        carry, _ = _segment(run, carry, plan.k_last, n_steps, False)
    else:
        carry, _ = _segment(run, carry, 0, n_steps, False)

    z, red, bad = carry
    names = tuple(system.dof_names) or tuple(f"q{i}" for i in range(n))
    kept_names = tuple(names[i] for i in plan.dofs)
    obs_names = () if obs is None else obs.names
    stats = _response.reduction_finalise(red, n_steps + 1 - plan.k_settle, kept_names + obs_names, plan.power)
    q_end, v_end = z[:n], z[n:]
    g_end = None if load is None else g_at(2)
    a_end = _step.acceleration(op, q_end[None], v_end[None], f_special[2:], g_end, system.kt_deflection)[0]
    hist, t = {}, None
    if plan.history:
        hist = {k: jnp.concatenate([r[k] for r in records], axis=0) for k in records[0]}
        t = (k0 + jnp.arange(plan.k_first, plan.k_last + 1, plan.every)) * dt
    envelope = (hist["low"], hist["high"]) if plan.envelope else None
    return Response(
        t=t, q=hist.get("q"), v=hist.get("v"), a=hist.get("a"), y=hist.get("y"),
        stats=stats, final=State(q=q_end, v=v_end, a=a_end), first_nonfinite=bad, envelope=envelope,
        dof_names=kept_names, observable_names=obs_names, dt=dt, n_steps=n_steps,
    )


_run = jax.jit(_run_impl, static_argnames=("plan",))
