"""Newmark-beta time integration of ``M q'' + C q' + (Kc + f(t) Kt) q = F (+ g(t) F_dir)``.

A run is a ``lax.scan`` of the one step of :mod:`wormjax.step` (the only definition of a
step): an outer scan over chunks and an inner scan over the steps of a chunk; each chunk
is checkpointed, so reverse-mode gradients through two million steps need memory for about
``n_chunks + chunk_steps`` states. Only what :class:`~wormjax._integrate.response.Save` asks for is
kept: histories (decimated, windowed) and running reductions.

How a run is differentiated is chosen by ``adjoint=`` (as in diffrax):

- :class:`CheckpointAdjoint` (default): reverse mode only. Each chunk without a
  time-dependent load is its own differentiable primitive whose reverse pass is one
  ``step.transpose`` per step, with the operator cotangents taken afterwards as matrix
  products (``step.cotangents``); about three times as cheap as autodiff of the scan. A
  chunk of a stepped run that keeps no history (linear mesh, no power mean) also takes its
  channels and reductions back by hand (``_fold``): the sums from the states' moments, the
  extremes only where one is, skipped for all designs of a ``jax.vmap`` where none needs
  them (``_anywhere``). benchmarks/bench_rules.py measures what each rule buys.
- :class:`DirectAdjoint`: the plain scan, differentiated by JAX itself: forward mode
  (``jax.jvp``, ``jax.jacfwd``), reverse mode and higher derivatives (hessians).

Where f is piecewise constant and a stretch of a run keeps no history, a linear mesh with
few channels goes in blocks (:mod:`wormjax.blocks`): one state per block of b steps, the
samples from row tables; under :class:`CheckpointAdjoint` the chain of blocks has its own
reverse pass (``_block_chain``: one transposed product a block), and JAX differentiates the
samples.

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

import dataclasses
import functools
import math
import warnings
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.ad_checkpoint import checkpoint_name

from wormjax._integrate import blocks as _blocks
from wormjax import _checks
from wormjax._integrate import response as _response
from wormjax._model import statics as _statics
from wormjax._integrate import step as _step
from wormjax._model import fluctuation as _fluctuation
from wormjax._integrate.response import Observables, Response, Save, State, Stats, combine_stats, observables

__all__ = [
    "CheckpointAdjoint",
    "Cosine",
    "DirectAdjoint",
    "Load",
    "NonFiniteError",
    "Observables",
    "Response",
    "Save",
    "State",
    "Stats",
    "check_time_step",
    "combine_stats",
    "default_chunk",
    "default_unroll",
    "integrate",
    "observables",
    "step_count",
    "steps",
]


# ----------------------------------------------------------------------------- inputs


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
class Load:
    """Time-dependent load added to the constant F: ``g(t) * direction``.

    direction: (n,) load vector (N, N m); shape: a callable pytree of time (s) returning
    the scalar g(t), e.g. :class:`Cosine`.
    """

    direction: jax.Array
    shape: Callable


_response.register(Load, ["direction", "shape"])





class NonFiniteError(FloatingPointError):
    """The integration produced a non-finite value (unstable system or too large a step)."""


@dataclasses.dataclass(frozen=True)
class CheckpointAdjoint:
    """Reverse mode through checkpointed chunks with hand-written reverse passes (default).

    Memory about ``n_steps / chunk_steps + chunk_steps`` states (and 3 floats a channel a
    chunk); no forward mode (a ``jax.jvp`` raises). Runs with a time-dependent
    :class:`Load` or a contact law are differentiated by autodiff of the same checkpointed
    scan.
    """

    folds = True   # a chunk that keeps no history may take its channels back by hand (_fold)

    def steps(self, unroll, op, z0, xs):
        """(z_k, Z) of a sequence of steps (:func:`steps`), reverse pass by hand where written."""
        # The hand-written reverse pass is that of the linear step without a load.
        if xs.g_now is None and isinstance(op, _step.StepOperator):
            return _steps(unroll, op, z0, xs)
        return _steps_forward(unroll, op, z0, xs)

    def block_chain(self, *args):
        """The chain of blocks of a chunk (:func:`_chain_forward`), reverse pass by hand."""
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
        return _steps_forward(unroll, op, z0, xs)

    def block_chain(self, *args):
        """The chain of blocks of a chunk, as JAX differentiates it."""
        return _chain_forward(*args)


ADJOINTS = (CheckpointAdjoint, DirectAdjoint)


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


@dataclasses.dataclass(frozen=True)
class _Plan:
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


def _make_plan(system, *, t_end, dt, gamma, beta, save, load, progress, chunk_steps, unroll,
               adjoint, tracing, start_step=0, stop_step=None, block_steps=None) -> _Plan:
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
        raise TypeError(f"load must be a wormjax._integrate.newmark.Load, got {type(load).__name__}")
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
        raise TypeError(f"adjoint must be wormjax._integrate.newmark.CheckpointAdjoint() or DirectAdjoint(), got {adjoint!r}")
    channels = len(dofs) + (0 if save.observables is None else save.observables.size)
    block = _block_steps(system, dt, n_steps, load, block_steps, channels, 2 * n)
    return _Plan(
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
    load: Load | None = None,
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
            of this many steps (:mod:`wormjax.blocks`: one state per block, the samples from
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
    plan = _make_plan(system, t_end=t_end, dt=dt, gamma=gamma, beta=beta, save=save, load=load,
                      progress=progress, chunk_steps=chunk_steps, unroll=unroll, adjoint=adjoint,
                      tracing=tracing, start_step=start_step, stop_step=stop_step, block_steps=block_steps)
    n = system.M.shape[0]
    if load is not None:
        load = Load(direction=_checks.vector("load.direction", load.direction, n), shape=load.shape)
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
    load: Load | None
    plan: _Plan
    k0: jax.Array = 0   # step index of the initial state in the whole run (the clock of f and g)
    tables: _blocks.Tables | None = None   # where plan.block > 0


_progress_sink: list = []   # progress callables of the runs in flight (innermost last)


def _kept_index(dofs: tuple, n: int):
    # All DOFs kept: plain slicing, no gather.
    return slice(None) if dofs == tuple(range(n)) else np.asarray(dofs, dtype=int)


def _has_contact(run: _Run) -> bool:
    return isinstance(run.op, _step.ContactOperator)


def _channels(run: _Run, Z, f):
    """The reduced channels (kept DOFs, then observables) of states Z (k, n or 2n) at levels
    f (k,); a mesh with a contact law needs the velocities too (its dampers)."""
    n = run.system.M.shape[0]
    loads = _step.mesh_loads(run.op, Z, f) if _has_contact(run) and run.obs is not None else None
    return _channels_of(run.plan.dofs, run.obs, Z[..., :n], f, loads)


def _channels_of(dofs: tuple, obs: Observables | None, q, f, loads=None):
    """The reduced channels of displacements q (k, n) at levels f (k,): those of a linear
    mesh, or with a contact law's mesh loads (:meth:`Observables.values`)."""
    parts = [q[..., _kept_index(dofs, q.shape[-1])]]
    if obs is not None:
        parts.append(obs.values(q, f, loads))
    return jnp.concatenate(parts, axis=-1)


def _channel_rows(dofs: tuple, obs: Observables | None, n: int):
    """(matrix, ref, scaled) with the channels ``s (q @ matrix.T - ref)`` of
    :func:`_channels_of`: rows of the identity for the kept DOFs, then the observables."""
    eye = jnp.eye(n)[np.asarray(dofs, dtype=int)]
    kept = np.zeros(len(dofs), dtype=bool)
    if obs is None:
        return eye, jnp.zeros(len(dofs)), kept
    scaled = np.broadcast_to(np.asarray(obs.scaled, dtype=bool), (obs.size,))
    return (jnp.concatenate([eye, obs.matrix]), jnp.concatenate([jnp.zeros(len(dofs)), obs.ref]),
            np.concatenate([kept, scaled]))


def _sample(run: _Run, q, v, f, g):
    """History record of a block of states (k, n)."""
    dofs = _kept_index(run.plan.dofs, q.shape[-1])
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
# Progress reports per segment of a run, at most about (between chunks).
PROGRESS_REPORTS = 100
# The reverse pass's unrolling (see _steps_bwd; 4 ran slower than 2).
BACKWARD_UNROLL = 2
# Names of what a chunk of blocks keeps for its reverse pass (jax.checkpoint's policy).
BLOCK_STARTS, BLOCK_SAMPLES = "wormjax_block_starts", "wormjax_block_samples"
# Name of what a folded chunk (_fold) keeps for the reverse pass: the samples' extremes.
CHUNK_REDUCTIONS = "wormjax_chunk_reductions"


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


def _steps_forward(unroll, op, z0, xs):
    def one(z, x):
        z_next = _step.apply(op, z, x)
        return z_next, z_next

    return jax.lax.scan(one, z0, xs, unroll=unroll)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _steps(unroll, op, z0, xs):
    """States z_1..z_k of k steps from z0 (the final state and the stacked states)."""
    return _steps_forward(unroll, op, z0, xs)


def _steps_fwd(unroll, op, z0, xs):
    z_end, Z = _steps_forward(unroll, op, z0, xs)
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
    z_end, Z = _steps_forward(unroll, op, z0, xs)
    q = Z[:, :op.size // 2]
    y = _channels_of(dofs, obs, q, f_next)
    # one evaluation of the extremes for both (the checkpoint keeps these very values)
    extremes = _response.sample_extremes(y, mask)
    red_out = _response.reduction_update(red, y, mask, extremes=extremes)
    first_bad = _nonfinite(jnp.asarray(-1), q, -1)   # the chunk's own index, or -1
    return (z_end, red_out, first_bad), extremes


@functools.partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _fold(unroll, dofs, op, obs, z0, red, xs, f_next, mask):
    """A chunk's steps from z0 and its channels folded into the reductions red (no power
    mean): (the last state, the reductions, the first non-finite step of the chunk or -1)."""
    return _fold_forward(unroll, dofs, op, obs, z0, red, xs, f_next, mask)[0]


def _fold_fwd(unroll, dofs, op, obs, z0, red, xs, f_next, mask):
    out, extremes = _fold_forward(unroll, dofs, op, obs, z0, red, xs, f_next, mask)
    # Named: the chunk's checkpoint keeps them (3 floats a channel), so the reverse pass
    # runs the steps alone.
    return out, (op, obs, z0, red, checkpoint_name(extremes, CHUNK_REDUCTIONS), xs, f_next, mask)


def _fold_bwd(unroll, dofs, residuals, cotangents):
    """The reverse pass of :func:`_fold`: the steps once more, the sums' cotangents as
    matrix products of the states (:func:`wormjax._integrate.response.sums_cotangents`), the extremes'
    only in a chunk that holds one of them, then :func:`_steps_bwd`."""
    op, obs, z0, red, extremes, xs, f_next, mask = residuals
    ct_end, ct_red, _ = cotangents
    _, Z = _steps_forward(unroll, op, z0, xs)
    n = op.size // 2
    q = Z[:, :n]
    matrix, ref, scaled = _channel_rows(dofs, obs, n)

    def sums():
        return _response.sums_cotangents(matrix, ref, scaled, q, f_next, mask, ct_red.sum_sq, ct_red.sum)

    def no_sums():
        return jnp.zeros_like(q), jnp.zeros_like(matrix), jnp.zeros_like(ref), jnp.zeros_like(f_next)

    # The sums' cotangents are the run's own, the same in every chunk (often zero: a peak).
    q_bar, matrix_bar, ref_bar, f_bar = jax.lax.cond(_any_nonzero(ct_red.sum_sq, ct_red.sum), sums, no_sums)
    red_bar, extremes_bar = _response.extremes_cotangents(red, extremes, ct_red)

    def extremes_pullback():
        _, pull = jax.vjp(lambda o, qq, ff: _response.sample_extremes(_channels_of(dofs, o, qq, ff), mask),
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


_fold.defvjp(_fold_fwd, _fold_bwd)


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
    if not isinstance(adjoint, ADJOINTS):
        raise TypeError(f"adjoint must be wormjax._integrate.newmark.CheckpointAdjoint() or DirectAdjoint(), got {adjoint!r}")
    unroll = default_unroll(isinstance(op, _step.ContactOperator)) if unroll is None else unroll
    return adjoint.steps(unroll, op, z0, xs)


def _nonfinite(bad, Z, start):
    row_bad = ~jnp.all(jnp.isfinite(Z), axis=1)
    return jnp.where((bad < 0) & jnp.any(row_bad), start + 1 + jnp.argmax(row_bad), bad)


def _chunk(run: _Run, length: int, keep: bool):
    """The checkpointed body that advances ``length`` steps from step ``start``."""
    plan, op, n = run.plan, run.op, run.system.M.shape[0]
    # a needs all of q and v, and so do a contact law's loads (its dampers).
    keep_full = (plan.history and plan.accelerations) or _has_contact(run)

    # The reverse pass of steps, channels and reductions in one (_fold), where it is written;
    # not in a run in blocks, whose stepped stretches are short: folded, they slowed its
    # whole program (bench_sweep's one-channel gradient, 12 -> 16 ms).
    fold = (not plan.block and not keep and plan.adjoint.folds and plan.power is None
            and run.load is None and not _has_contact(run))

    def folded(carry, start):
        z, red, bad = carry
        f = _step.levels(run.system, plan.dt, run.k0 + start + jnp.arange(length + 1))
        mask = start + 1 + jnp.arange(length) >= plan.k_settle
        z, red, first = _fold(plan.unroll, plan.dofs, op, run.obs, z, red, _step.inputs_at(op, f), f[1:], mask)
        return (z, red, jnp.where((bad < 0) & (first >= 0), start + 1 + first, bad)), None

    if fold:
        keep_reductions = jax.checkpoint_policies.save_only_these_names(CHUNK_REDUCTIONS)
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
        bad = _nonfinite(bad, Z, start)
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
            jax.lax.cond(due, lambda: jax.debug.callback(report, start + c, ordered=True), lambda: None)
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
            jax.debug.callback(functools.partial(_report_steps, total=plan.n_steps), jnp.asarray(k1),
                               ordered=True)
        if keep:
            records.append(rec)
    return carry, records


def _chain_forward(unroll, op, powers, level_rows, high, z0, branch, windows):
    """The blocks of a chunk one after another: (the state after the last, the first state
    of each block (J, 2n), the samples of the stepped blocks (J, b, c), zero elsewhere)."""
    b, c = windows.shape[-1] - 1, level_rows.shape[-2]

    def stepped(z, f):
        z_end, Z = _steps_forward(unroll, op, z, _step.inputs_at(op, f))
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
    """:func:`_chain_forward` with a hand-written reverse pass (below)."""
    return _chain_forward(unroll, op, powers, level_rows, high, z0, branch, windows)


def _block_chain_fwd(unroll, op, powers, level_rows, high, z0, branch, windows):
    z_end, starts, stepped = _chain_forward(unroll, op, powers, level_rows, high, z0, branch, windows)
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
        _, Z = _steps_forward(unroll, op, z, xs)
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


def _block_chunk(run: _Run, count: int):
    """The checkpointed body that advances ``count`` blocks (:mod:`wormjax.blocks`) from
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
        Y = checkpoint_name(_blocks.samples(t, branch, starts, stepped), BLOCK_SAMPLES)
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
    keep = jax.checkpoint_policies.save_only_these_names(BLOCK_STARTS, BLOCK_SAMPLES)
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
    _, Z = _steps_forward(plan.unroll, run.op, jax.lax.stop_gradient(state), _step.inputs_at(run.op, f))
    # The displacements, as the steps' check of a run that keeps no velocities.
    found = _nonfinite(jnp.asarray(-1), Z[:, : run.op.size // 2], start)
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
        jax.debug.callback(functools.partial(_report_steps, total=run.plan.n_steps), jnp.asarray(k1), ordered=True)
    return carry


def _report_steps(done, *, total):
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


def _run_impl(system, op, q0, v0, obs, load, k0, plan: _Plan) -> Response:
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
