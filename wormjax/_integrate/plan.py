"""The plan of a run: its inputs (a time-dependent load) and its static shape (steps,
chunks, what is kept, blocks, the adjoint), checked before anything is traced. The plan is
hashable: the key of the compiled run.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from wormjax import _checks
from wormjax._integrate import blocks as _blocks
from wormjax._model import fluctuation as _fluctuation
from wormjax._integrate import response as _response
from wormjax._integrate.adjoints import ADJOINTS, CheckpointAdjoint, DirectAdjoint
from wormjax._integrate.response import Observables, Save


@dataclasses.dataclass(frozen=True)
class Load:
    """Time-dependent load added to the constant F: ``g(t) * direction``.

    direction: (n,) load vector (N, N m); shape: a callable pytree of time (s) returning
    the scalar g(t), e.g. :class:`Cosine`.
    """

    direction: jax.Array
    shape: Callable


_response.register(Load, ["direction", "shape"])


@dataclasses.dataclass(frozen=True)
class Cosine:
    """Time shape ``amplitude * cos(2 pi frequency t + phase)`` (frequency in Hz)."""

    frequency: float
    amplitude: float = 1.0
    phase: float = 0.0

    def __call__(self, t):
        return self.amplitude * jnp.cos(2.0 * jnp.pi * self.frequency * t + self.phase)


_response.register(Cosine, ["frequency", "amplitude", "phase"])


@dataclasses.dataclass(frozen=True)
class Plan:
    """Static shape of one run (hashable: the key of the compiled computation)."""

    dt: float
    gamma: float
    beta: float
    n_steps: int
    chunk: int
    dofs: tuple
    history: bool
    every: int
    k_first: int      # first kept sample (step index)
    k_last: int       # last kept sample
    k_settle: int     # first step in the reductions
    velocities: bool
    accelerations: bool
    has_load: bool
    unroll: int
    progress: bool
    first_alone: bool = True  # the first kept sample is the window's first (no steps before it in its bin)
    fit_chunk: bool = False   # the chunk length may move to divide a segment exactly
    power: float | None = None
    adjoint: CheckpointAdjoint | DirectAdjoint = CheckpointAdjoint()
    envelope: bool = False
    block: int = 0            # steps of a block where f is piecewise constant (0: steps only)

    @property
    def keep_v(self) -> bool:
        return self.history and (self.velocities or self.accelerations)


def _resolve_dofs(dofs, names, n):
    if dofs is None:
        return tuple(range(n))
    if isinstance(dofs, (str, int, np.integer)):
        dofs = (dofs,)
    out = []
    for d in dofs:
        if isinstance(d, str):
            if d not in names:
                raise ValueError(f"save.dofs: unknown DOF {d!r}; known: {names}")
            out.append(names.index(d))
        elif isinstance(d, (int, np.integer)) and 0 <= int(d) < n:
            out.append(int(d))
        else:
            raise ValueError(f"save.dofs: {d!r} is neither a DOF name nor an index in [0, {n})")
    if len(set(out)) != len(out):
        raise ValueError(f"save.dofs lists a DOF twice: {dofs}")
    return tuple(out)


def _step_index(t, dt, mode):
    # Times given as multiples of dt land on that step despite round-off.
    x = t / dt
    return int(math.ceil(x - 1e-9)) if mode == "ceil" else int(math.floor(x + 1e-9))


def step_count(t_end, dt) -> int:
    """The steps of a run of ``t_end`` at ``dt`` (s): ceil(t_end / dt), at least 1."""
    return max(1, _step_index(float(t_end), float(dt), "ceil"))


def _check_save(save, n, n_steps, dt, start=0, n_total=None):
    """The static indices of what the steps start + 1 .. start + n_steps of a run of
    n_total steps keep, relative to ``start`` (times are those of the whole run, t = k dt)."""
    if not isinstance(save, Save):
        raise TypeError(f"save must be a wormjax._integrate.newmark.Save, got {type(save).__name__}")
    if not _checks.is_integer(save.every) or save.every < 1:
        raise ValueError(f"save.every must be an integer >= 1, got {save.every!r}")
    n_total = start + n_steps if n_total is None else n_total
    stop = start + n_steps
    settle = _checks.number("save.settle_time", save.settle_time, positive=False)
    if settle < 0.0 or settle > n_total * dt:
        raise ValueError(f"save.settle_time must be in [0, t_end], got {settle!r} (t_end = {n_total * dt!r})")
    t_start = _checks.number("save.t_start", save.t_start, positive=False)
    t_stop = n_total * dt if save.t_stop is None else _checks.number("save.t_stop", save.t_stop, positive=False)
    if not 0.0 <= t_start <= t_stop:
        raise ValueError(f"save needs 0 <= t_start <= t_stop, got t_start = {t_start!r}, t_stop = {t_stop!r}")
    every = int(save.every)
    k_window = every * -(-max(0, _step_index(t_start, dt, "ceil")) // every)   # the whole run's first sample
    # A continuation's initial state is the previous segment's last sample: not kept again.
    k_first = k_window if start == 0 else max(k_window, every * (start // every + 1))
    k_last = every * (min(stop, _step_index(t_stop, dt, "floor")) // every)
    if save.history and k_first > k_last:
        raise ValueError(
            f"the history window [{t_start!r}, {t_stop!r}] s holds no sample every {every} steps of dt = {dt!r}"
            + (f" from step {start}" if start else ""))
    first_alone = k_first == k_window
    if save.history and not first_alone and start % every:
        raise ValueError(f"start_step must be a multiple of save.every = {every} to continue a history, "
                         f"got {start}")
    # Clamped so that every segment before (or after) the settling time has the same plan;
    # a continuation's initial state is never reduced again (hence at least 1).
    k_settle = min(max(_step_index(settle, dt, "ceil") - start, 1 if start else 0), n_steps + 1)
    if save.observables is not None:
        obs = save.observables
        if not isinstance(obs, Observables):
            raise TypeError(f"save.observables must be Observables, got {type(obs).__name__}")
        if jnp.shape(obs.matrix) != (obs.size, n) or jnp.shape(obs.ref) != (obs.size,):
            raise ValueError(
                f"save.observables: matrix must be ({obs.size}, {n}) and ref ({obs.size},), got "
                f"{jnp.shape(obs.matrix)} and {jnp.shape(obs.ref)}")
    power = None if save.power is None else _checks.number("save.power", save.power)
    return dict(every=every, k_first=k_first - start, k_last=k_last - start, k_settle=k_settle,
                first_alone=first_alone, power=power, envelope=bool(save.envelope) and bool(save.history))


def make_plan(system, *, t_end, dt, gamma, beta, save, load, progress, chunk_steps, unroll,
               adjoint, tracing, start_step=0, stop_step=None, block_steps=None) -> Plan:
    """Every argument check of :func:`integrate`, in Python, before any work."""
    n = _checks.system(system)
    t_end = _checks.number("t_end", t_end)
    dt = _checks.number("dt", dt)
    gamma, beta = _checks.scheme(gamma, beta)
    if dt > t_end:
        raise ValueError(f"dt must not exceed t_end, got dt = {dt!r} > t_end = {t_end!r}")
    if beta < (gamma + 0.5) ** 2 / 4.0 - 1e-12:
        warnings.warn(
            f"Newmark (gamma={gamma:g}, beta={beta:g}) is only conditionally stable "
            f"(beta < (gamma + 1/2)^2 / 4); keep dt well below the shortest period / pi",
            stacklevel=3)
    if load is not None and not isinstance(load, Load):
        raise TypeError(f"load must be a wormjax._integrate.plan.Load, got {type(load).__name__}")
    n_total = step_count(t_end, dt)
    stop_step = n_total if stop_step is None else stop_step
    for name, value in (("start_step", start_step), ("stop_step", stop_step)):
        if not _checks.is_integer(value) or value < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    start_step, stop_step = int(start_step), int(stop_step)
    if not start_step < stop_step <= n_total:
        raise ValueError(f"need start_step < stop_step <= the run's {n_total} steps (t_end = {t_end!r}, "
                         f"dt = {dt!r}), got start_step = {start_step}, stop_step = {stop_step}")
    n_steps = stop_step - start_step
    kept = _check_save(save, n, n_steps, dt, start_step, n_total)
    dofs = _resolve_dofs(save.dofs, tuple(system.dof_names) or tuple(f"q{i}" for i in range(n)), n)
    if chunk_steps is None:
        chunk = default_chunk(n_steps)
    else:
        if not _checks.is_integer(chunk_steps) or chunk_steps < 1:
            raise ValueError(f"chunk_steps must be an integer >= 1, got {chunk_steps!r}")
        chunk = int(chunk_steps)
    if progress is not None and not callable(progress):
        raise TypeError(f"progress must be callable(fraction, steps_done, total_steps), got {progress!r}")
    unroll = default_unroll(getattr(system, "contact", None) is not None) if unroll is None else unroll
    if not _checks.is_integer(unroll) or unroll < 1:
        raise ValueError(f"unroll must be an integer >= 1, got {unroll!r}")
    if not isinstance(adjoint, ADJOINTS):
        raise TypeError(f"adjoint must be wormjax.CheckpointAdjoint() or wormjax.DirectAdjoint(), got {adjoint!r}")
    channels = len(dofs) + (0 if save.observables is None else save.observables.size)
    block = _block_steps(system, dt, n_steps, load, block_steps, channels, 2 * n)
    return Plan(
        dt=dt, gamma=gamma, beta=beta, n_steps=n_steps, chunk=min(chunk, n_steps), dofs=dofs,
        history=bool(save.history), velocities=bool(save.velocities),
        accelerations=bool(save.accelerations), has_load=load is not None, unroll=int(unroll),
        progress=progress is not None and not tracing, fit_chunk=chunk_steps is None,
        adjoint=adjoint, block=block, **kept,
    )


def _block_steps(system, dt, n_steps, load, block_steps, channels, state_size) -> int:
    """The plan's block: 0 (steps only) with a contact law or a time-dependent load, else
    ``block_steps`` or :func:`wormjax._integrate.blocks.block_length`."""
    if block_steps is not None and not (
            _checks.is_integer(block_steps) and (block_steps == 0 or (block_steps >= 2 and not block_steps & (block_steps - 1)))):
        raise ValueError(f"block_steps must be 0 (no blocks) or a power of 2 >= 2, got {block_steps!r}")
    if load is not None or getattr(system, "contact", None) is not None or block_steps == 0:
        return 0
    if block_steps is None:
        return _blocks.block_length(system, dt, n_steps, channels, state_size)
    return int(block_steps) if _fluctuation.has_two_levels(system.fluctuation) and 2 * block_steps <= n_steps else 0



# A chunk's states and channels stay in the cache up to about this many steps: longer chunks
# cost a long run's forward pass 1.6x and its gradient 1.7x (2e6 steps, bench_scaling's case).
CACHED_CHUNK = 256


# The most checkpoints (one chunk's starting carry each) before chunks grow past CACHED_CHUNK.
MAX_CHECKPOINTS = 16384


# Runs vmapped together on one device: their states of a chunk are kept to about this many
# bytes (64 designs in chunks of 250 steps, 3.6 MB, ran at 0.6-0.75x the speed of chunks of 16).
BATCH_CHUNK_BYTES = 256 * 1024


# The shortest chunk of a batch (shorter chunks pay a chunk's fixed work too often).
MIN_BATCH_CHUNK = 16


def default_chunk(n_steps: int, designs: int = 1, state_size: int = 28) -> int:
    """Steps per checkpointed chunk of a run of n_steps.

    Args:
        n_steps: the run's steps.
        designs: runs vmapped together on one device (a sweep's batch per device).
        state_size: the length 2n of one run's state (q, v).

    Returns:
        ~sqrt(n_steps) (at least 64) up to :data:`CACHED_CHUNK`; for several designs at
        most what keeps their chunk of states within :data:`BATCH_CHUNK_BYTES` (not below
        :data:`MIN_BATCH_CHUNK`); longer only to keep at most :data:`MAX_CHECKPOINTS`
        checkpoints.
    """
    chunk = min(max(64, math.ceil(math.sqrt(n_steps))), CACHED_CHUNK)
    if designs > 1:
        chunk = min(chunk, max(MIN_BATCH_CHUNK, BATCH_CHUNK_BYTES // (8 * state_size * designs)))
    return max(chunk, math.ceil(n_steps / MAX_CHECKPOINTS))


def default_unroll(contact_law: bool) -> int:
    """The inner loop's unrolling: 2 for a linear mesh, 1 with a contact law (unrolled, XLA
    recomputes the law's chain of the first state to store it: 2.5x the step's cost)."""
    return 1 if contact_law else 2