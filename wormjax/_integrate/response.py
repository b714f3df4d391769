"""What a run returns: output channels, what to keep, running reductions, the response.

- :class:`Observables`: linear output channels ``y = (matrix @ q - ref) (* f(t))``.
- :class:`Save`: which DOFs and channels a run keeps, how histories are sampled, the
  settling time of the reductions.
- The running reductions (:func:`reduction_init`, :func:`reduction_update`,
  :func:`reduction_finalise`): peak |y|, max, min, RMS, mean and an optional power mean
  (a smooth peak) of each channel, in O(1) memory, over the samples after settling;
  :func:`combine_stats` joins those of the segments of one run.
- :class:`Stats`, :class:`State`, :class:`Response`: the results (pytrees).

Nothing here steps a system: :mod:`wormjax._integrate.newmark` and :mod:`wormjax._periodic.orbit` fill these.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "Observables",
    "Reduction",
    "Response",
    "Save",
    "State",
    "Stats",
    "combine_stats",
    "observables",
    "reduction_finalise",
    "reduction_init",
    "reduction_update",
    "sample_extremes",
    "sums_cotangents",
    "extremes_cotangents",
]


def register(cls, data: Sequence[str]):
    """Register a frozen dataclass as a pytree with ``data`` as its leaves (the rest static)."""
    fields = [f.name for f in dataclasses.fields(cls)]
    return jax.tree_util.register_dataclass(
        cls, data_fields=list(data), meta_fields=[f for f in fields if f not in data]
    )


@dataclasses.dataclass(frozen=True)
class Observables:
    """Linear output channels ``y = (matrix @ q - ref) * (f(t) if scaled else 1)``.

    matrix: (m, n) array; ref: (m,) array (same unit as ``matrix @ q``); both are pytree
    leaves, so they can be traced, vmapped and differentiated.
    names: m channel names; scaled: m booleans (static). Build with :func:`observables`.
    loads, apart: for a mesh with a contact law (:mod:`wormjax._model.contact`), (m, 2) and (m,):
    a scaled channel is then ``loads @ (s, s_b) + apart * [both flanks unloaded]`` of the
    law's mesh loads instead of ``f (matrix @ q)``; None for a linear mesh.

    The model uses these for the normal mesh force ``F_n = f(t) k (d . q)`` (scaled, a
    row ``k d``), its components, the mesh deflection, the transmission error, bearing
    reactions, and vibration about the static equilibrium (rows of the identity with
    ``ref = q_static``).
    """

    matrix: jax.Array
    ref: jax.Array
    names: tuple = ()
    scaled: tuple = ()
    loads: jax.Array | None = None
    apart: jax.Array | None = None

    @property
    def size(self) -> int:
        return len(self.names)

    def __add__(self, other: "Observables") -> "Observables":
        """Concatenate two channel sets (both with or both without contact loads)."""
        if (self.loads is None) != (other.loads is None):
            raise ValueError("cannot join channels with and without contact loads")
        join = (lambda a, b: None) if self.loads is None else jnp.concatenate
        return Observables(
            matrix=jnp.concatenate([self.matrix, other.matrix]),
            ref=jnp.concatenate([self.ref, other.ref]),
            names=self.names + other.names,
            scaled=self.scaled + other.scaled,
            loads=join(self.loads, other.loads),
            apart=join(self.apart, other.apart),
        )

    def select(self, names) -> "Observables":
        """The channels ``names`` (a sequence of this set's names), in that order."""
        idx = [self.names.index(k) for k in names]
        pick = jnp.asarray(idx)
        return Observables(
            matrix=self.matrix[pick], ref=self.ref[pick], names=tuple(names),
            scaled=tuple(self.scaled[i] for i in idx),
            loads=None if self.loads is None else self.loads[pick],
            apart=None if self.apart is None else self.apart[pick])

    def values(self, q, f, loads=None):
        """The channels of states q (..., n) at levels f (...).

        Args:
            q: displacements. f: the mesh stiffness levels.
            loads: the contact law's (s, s_b), each (...), where the mesh has one.

        Returns:
            (..., m) channel values.
        """
        y = q @ self.matrix.T - self.ref
        scaled = jnp.asarray(self.scaled, dtype=bool)
        if loads is None or self.loads is None:
            return jnp.where(scaled, y * f[..., None], y)
        s, s_b = loads
        apart = ((s == 0.0) & (s_b == 0.0)).astype(y.dtype)
        mesh = s[..., None] * self.loads[:, 0] + s_b[..., None] * self.loads[:, 1] + apart[..., None] * self.apart
        return jnp.where(scaled, mesh, y)


register(Observables, ["matrix", "ref", "loads", "apart"])


def observables(names, matrix, ref=None, *, scaled=False, loads=None, apart=None) -> Observables:
    """Build :class:`Observables` from names, an (m, n) matrix and optional references.

    names: sequence of m distinct channel names.
    matrix: (m, n), or (n,) for one channel.
    ref: (m,) subtracted from ``matrix @ q`` (default 0).
    scaled: one bool for all channels or m bools: multiply the channel by f(t).
    loads, apart: (m, 2) and (m,) contact-law coefficients of the scaled channels
    (:class:`Observables`), or None.

    Example:
        >>> import numpy as np
        >>> obs = observables(["F_n"], np.array([[2.0e8, -2.0e8]]), scaled=True)
        >>> obs.names, obs.matrix.shape
        (('F_n',), (1, 2))
    """
    names = (names,) if isinstance(names, str) else tuple(str(n) for n in names)
    matrix = jnp.asarray(matrix, dtype=jnp.float64)
    if matrix.ndim == 1:
        matrix = matrix[None, :]
    m = len(names)
    if matrix.ndim != 2 or matrix.shape[0] != m:
        raise ValueError(f"observables matrix must have shape ({m}, n) for {m} names, got {matrix.shape}")
    if len(set(names)) != m:
        raise ValueError(f"observables names must be distinct, got {names}")
    ref = jnp.zeros(m) if ref is None else jnp.asarray(ref, dtype=jnp.float64).reshape(-1)
    if ref.shape != (m,):
        raise ValueError(f"observables ref must have shape ({m},), got {ref.shape}")
    if isinstance(scaled, (bool, np.bool_)):
        scaled = (bool(scaled),) * m
    scaled = tuple(bool(s) for s in scaled)
    if len(scaled) != m:
        raise ValueError(f"observables scaled must be one bool or {m} bools, got {len(scaled)}")
    if (loads is None) != (apart is None):
        raise ValueError("observables needs both loads and apart, or neither")
    if loads is not None:
        loads = jnp.asarray(loads, dtype=jnp.float64).reshape(m, 2)
        apart = jnp.asarray(apart, dtype=jnp.float64).reshape(m)
    return Observables(matrix=matrix, ref=ref, names=names, scaled=scaled, loads=loads, apart=apart)


@dataclasses.dataclass(frozen=True)
class Save:
    """What :func:`integrate` keeps. Everything but ``observables`` is static configuration.

    dofs: DOF names or indices that are channels (history and reductions); None = all.
    observables: extra linear channels (:class:`Observables`), or None.
    history: keep time histories (False: reductions and final state only, O(n) memory).
    every: keep every k-th step of the history (steps that are multiples of ``every``).
    t_start, t_stop: time window of the history (s); t_stop None = to the end.
    velocities, accelerations: also keep v and a histories of the kept DOFs.
    settle_time: reductions use the samples with t >= settle_time (s), to skip transients.
    power: None, or an order p > 0 of the power mean also reduced (``Stats.smooth_peak``).
    envelope: with ``every > 1``, also keep the min and max of every channel over the
        ``every`` steps each history sample stands for (``Response.envelope``), so that a
        decimated history still reaches the peaks the reductions report.

    Reductions (always computed, per channel): peak |y|, max y, min y, RMS and mean; with
    ``power`` also the power mean ``(mean |y|^p)^(1/p)`` over the same samples, a smooth
    peak (p = 2 is the RMS; it rises to the peak as p -> infinity). It is kept as a running
    log-sum-exp of ``p log|y|`` shifted by its running maximum (O(1) memory, no overflow).

    Example:
        >>> Save(dofs=("x1", "theta_R"), every=10, settle_time=0.5).every
        10
    """

    dofs: tuple | None = None
    observables: Observables | None = None
    history: bool = True
    every: int = 1
    t_start: float = 0.0
    t_stop: float | None = None
    velocities: bool = False
    accelerations: bool = False
    settle_time: float = 0.0
    power: float | None = None
    envelope: bool = False


register(Save, ["observables"])


@dataclasses.dataclass(frozen=True)
class State:
    """Newmark state at one time: displacements q, velocities v, accelerations a, each (n,)."""

    q: jax.Array
    v: jax.Array
    a: jax.Array


register(State, ["q", "v", "a"])


@dataclasses.dataclass(frozen=True)
class Stats:
    """Running reductions per channel over the samples with t >= settle_time.

    peak: max |y|; max, min: extremes; rms: sqrt(mean y^2); mean: mean y. Arrays (n_channels,)
    in the order of ``names`` (the kept DOFs, then the observables).
    smooth_peak: power mean ``(mean |y|^p)^(1/p)`` of order ``Save.power`` (None without).
    count: the number of samples reduced (static; 0 where unknown). power: the order of
    ``smooth_peak`` (static). Both let :func:`combine_stats` join the reductions of the
    segments of a run.
    """

    peak: jax.Array
    max: jax.Array
    min: jax.Array
    rms: jax.Array
    mean: jax.Array
    names: tuple = ()
    smooth_peak: jax.Array | None = None
    count: int = 0
    power: float | None = None

    def of(self, name: str) -> dict:
        """The reductions of one channel as a dict."""
        i = _index_of(self.names, name, "channel")
        out = {k: getattr(self, k)[..., i] for k in ("peak", "max", "min", "rms", "mean")}
        if self.smooth_peak is not None:
            out["smooth_peak"] = self.smooth_peak[..., i]
        return out


register(Stats, ["peak", "max", "min", "rms", "mean", "smooth_peak"])


@dataclasses.dataclass(frozen=True)
class Response:
    """What :func:`integrate` returns (a pytree; histories are None where not kept).

    t: (k,) sample times (s). q, v, a: (k, n_kept) histories of the kept DOFs.
    y: (k, m) histories of the observables. stats: :class:`Stats` per channel.
    final: :class:`State` at the last step (all DOFs). first_nonfinite: index of the first
    step with a non-finite displacement (or velocity where kept), -1 if none.
    envelope: (min, max), each (k, n_kept + m): per history sample, the extremes of every
    channel (kept DOFs, then observables) over the steps since the previous sample
    (``Save(envelope=True)``), else None.
    dof_names, observable_names: column names (static). dt (s), n_steps (static).
    """

    t: jax.Array | None
    q: jax.Array | None
    v: jax.Array | None
    a: jax.Array | None
    y: jax.Array | None
    stats: Stats
    final: State
    first_nonfinite: jax.Array
    envelope: tuple | None = None
    dof_names: tuple = ()
    observable_names: tuple = ()
    dt: float = 0.0
    n_steps: int = 0

    @property
    def t_end(self) -> float:
        return self.n_steps * self.dt

    def channel(self, name: str):
        """History of one kept DOF or observable, by name."""
        if name in self.dof_names:
            if self.q is None:
                raise ValueError("no history was kept (Save(history=False))")
            return self.q[..., self.dof_names.index(name)]
        if name in self.observable_names:
            if self.y is None:
                raise ValueError("no history was kept (Save(history=False))")
            return self.y[..., self.observable_names.index(name)]
        raise KeyError(f"no channel {name!r}; kept: {self.dof_names + self.observable_names}")

    def peak(self, name: str):
        """Peak |y| of one channel after the settle time."""
        return self.stats.of(name)["peak"]


register(Response, ["t", "q", "v", "a", "y", "stats", "final", "first_nonfinite", "envelope"])


def _index_of(names, name, what):
    if name not in names:
        raise KeyError(f"no {what} {name!r}; known: {tuple(names)}")
    return names.index(name)


# ----------------------------------------------------------------------------- running reductions


class Reduction(NamedTuple):
    """Running reductions per channel (a pytree of (n_channels,) arrays).

    peak, max, min: extremes so far; sum_sq, sum: of y^2 and y. shift, acc: the power
    mean's running log-sum-exp of ``p log|y|`` (shift its running maximum, acc the sum of
    ``exp(p log|y| - shift)``), None without a power mean.
    """

    peak: jax.Array
    max: jax.Array
    min: jax.Array
    sum_sq: jax.Array
    sum: jax.Array
    shift: jax.Array | None = None
    acc: jax.Array | None = None


def reduction_init(n_channels: int, power: float | None = None) -> Reduction:
    """Empty reductions of n_channels channels (with a power mean of order ``power``)."""
    empty = jnp.zeros(n_channels)
    if power is None:
        return Reduction(empty, empty - jnp.inf, empty + jnp.inf, empty, empty)
    return Reduction(empty, empty - jnp.inf, empty + jnp.inf, empty, empty, empty - jnp.inf, empty)


def sample_extremes(y, mask):
    """(peak, max, min) of the samples y (k, n_channels) whose mask (k,) is True, each
    (n_channels,): 0, -inf and inf where none is."""
    m = mask[:, None]
    return (jnp.max(jnp.where(m, jnp.abs(y), 0.0), axis=0), jnp.max(jnp.where(m, y, -jnp.inf), axis=0),
            jnp.min(jnp.where(m, y, jnp.inf), axis=0))


def reduction_update(red: Reduction, y, mask, power: float | None = None, extremes=None) -> Reduction:
    """Fold the samples y (k, n_channels) whose mask (k,) is True into the reductions
    (``extremes``: their :func:`sample_extremes`, where already taken)."""
    m = mask[:, None]
    peak, high, low = sample_extremes(y, mask) if extremes is None else extremes
    out = Reduction(
        peak=jnp.maximum(red.peak, peak),
        max=jnp.maximum(red.max, high),
        min=jnp.minimum(red.min, low),
        sum_sq=red.sum_sq + jnp.sum(jnp.where(m, y * y, 0.0), axis=0),
        sum=red.sum + jnp.sum(jnp.where(m, y, 0.0), axis=0),
    )
    if power is None:
        return out
    # The shift is a constant of the gradient (the value does not depend on it).
    y2 = y * y
    live = m & (y2 > 0.0)
    z = jnp.where(live, (0.5 * power) * jnp.log(jnp.where(live, y2, 1.0)), -jnp.inf)
    shift = jax.lax.stop_gradient(jnp.maximum(red.shift, jnp.max(z, axis=0)))
    base = jnp.where(jnp.isfinite(shift), shift, 0.0)
    acc = red.acc * jnp.exp(jnp.where(jnp.isfinite(red.shift), red.shift - base, -jnp.inf)) \
        + jnp.sum(jnp.exp(z - base), axis=0)
    return out._replace(shift=shift, acc=acc)


def _share(a, b, result):
    # d max(a, b) / da as jnp.maximum (and minimum) take it: 1 where a is the result, a
    # half where b is too
    return jnp.where(a == result, 1.0, 0.0) / jnp.where(b == result, 2.0, 1.0)


def extremes_cotangents(red: Reduction, extremes, ct: Reduction):
    """How :func:`reduction_update` passes the cotangents of its extremes back.

    Args:
        red: the reductions before the update. extremes: :func:`sample_extremes` of the
        update's samples. ct: the cotangents of the reductions after it.

    Returns:
        (red_bar, extremes_bar): the cotangents of ``red`` (its sums' are those after the
        update) and of the three extremes, split between the two on a tie as JAX's
        derivative of ``jnp.maximum`` splits them.
    """
    peak, high, low = extremes
    out = (jnp.maximum(red.peak, peak), jnp.maximum(red.max, high), jnp.minimum(red.min, low))
    red_bar = red._replace(
        peak=ct.peak * _share(red.peak, peak, out[0]), max=ct.max * _share(red.max, high, out[1]),
        min=ct.min * _share(red.min, low, out[2]), sum_sq=ct.sum_sq, sum=ct.sum)
    extremes_bar = (ct.peak * _share(peak, red.peak, out[0]), ct.max * _share(high, red.max, out[1]),
                    ct.min * _share(low, red.min, out[2]))
    return red_bar, extremes_bar


def sums_cotangents(matrix, ref, scaled, q, f, mask, ct_sum_sq, ct_sum):
    """Cotangents of the sums of y^2 and y over the samples whose mask is True, for linear
    channels ``y = s (q @ matrix.T - ref)`` (s = f for a scaled channel, 1 otherwise).

    Each sum of squares is a quadratic form in q, so the cotangents are matrix products
    with the samples' moments (``sum q q^T``, ``sum f^2 q q^T``, ...) instead of a pass over
    every channel of every sample: the reverse pass needs no channel but the scaled ones
    (for f's cotangent).

    Args:
        matrix: (c, n). ref: (c,). scaled: (c,) bools (concrete).
        q: (k, n) the samples' displacements. f: (k,) their levels of f. mask: (k,) bools.
        ct_sum_sq, ct_sum: (c,) the cotangents of the two sums.

    Returns:
        (q_bar (k, n), matrix_bar (c, n), ref_bar (c,), f_bar (k,)).
    """
    scaled = np.asarray(scaled, dtype=bool)
    on = mask.astype(q.dtype)
    f2 = f * f
    w2, w1 = 2.0 * ct_sum_sq, ct_sum
    w2_u, w2_s = jnp.where(scaled, 0.0, w2), jnp.where(scaled, w2, 0.0)
    w1_u, w1_s = jnp.where(scaled, 0.0, w1), jnp.where(scaled, w1, 0.0)
    n = q.shape[-1]
    forms = matrix.T @ jnp.concatenate([w2_u[:, None] * matrix, w2_s[:, None] * matrix], axis=1)
    qQ = q @ forms                                          # (k, 2n): q Q_u and q Q_s
    const_u = matrix.T @ (w1_u - w2_u * ref)
    const_s2, const_s1 = -(matrix.T @ (w2_s * ref)), matrix.T @ w1_s
    q_bar = on[:, None] * (qQ[:, :n] + f2[:, None] * (qQ[:, n:] + const_s2) + const_u
                           + f[:, None] * const_s1)
    q_on = q * on[:, None]
    moments = jnp.concatenate([q_on, f2[:, None] * q_on], axis=1).T @ q   # (2n, n)
    m_u, m_s2, m_s1 = jnp.sum(q_on, axis=0), f2 @ q_on, f @ q_on
    n_u, n_s2, n_s1 = jnp.sum(on), f2 @ on, f @ on
    col = scaled[:, None]
    matrix_bar = (w2[:, None] * (jnp.where(col, matrix @ moments[n:], matrix @ moments[:n])
                                 - ref[:, None] * jnp.where(col, m_s2, m_u))
                  + w1[:, None] * jnp.where(col, m_s1, m_u))
    ref_bar = -(w2 * (jnp.where(scaled, matrix @ m_s2, matrix @ m_u) - ref * jnp.where(scaled, n_s2, n_u))
                + w1 * jnp.where(scaled, n_s1, n_u))
    f_bar = jnp.zeros_like(f)
    if scaled.any():
        pick = np.flatnonzero(scaled)
        u = q @ matrix[pick].T - ref[pick]
        f_bar = on * (f * ((u * u) @ w2[pick]) + u @ w1[pick])
    return q_bar, matrix_bar, ref_bar, f_bar


def reduction_update_blocks(red: Reduction, y, mask, power: float | None = None) -> Reduction:
    """:func:`reduction_update` of the samples of J blocks, y (J, b, n_channels) with mask
    (J, b), summed as J updates of one block each would sum them (each block's sums, then
    the blocks in order), so that the result does not depend on how XLA splits one
    reduction over all of them (which changes with the number of runs vmapped together)."""
    if power is not None:
        def fold(red, block):
            return reduction_update(red, *block, power), None

        return jax.lax.scan(fold, red, (y, mask))[0]

    def add(sums, block):
        # one block's sums inside the loop: a reduction over the blocks of all at once is
        # split differently by XLA for different batches
        yb, mb = block[0], block[1][:, None]
        return sums + jnp.stack([jnp.sum(jnp.where(mb, yb * yb, 0.0), axis=0),
                                 jnp.sum(jnp.where(mb, yb, 0.0), axis=0)]), None

    (sum_sq, total), _ = jax.lax.scan(add, jnp.stack([red.sum_sq, red.sum]), (y, mask))
    peak, high, low = sample_extremes(y.reshape((-1, y.shape[-1])), mask.reshape(-1))
    return Reduction(peak=jnp.maximum(red.peak, peak), max=jnp.maximum(red.max, high),
                     min=jnp.minimum(red.min, low), sum_sq=sum_sq, sum=total)


def reduction_finalise(red: Reduction, count, names: tuple, power: float | None = None) -> Stats:
    """The :class:`Stats` of ``count`` samples folded into ``red``."""
    smooth = None
    if power is not None:
        base = jnp.where(jnp.isfinite(red.shift), red.shift, 0.0)
        smooth = jnp.exp((base + jnp.log(red.acc / count)) / power)
    known = int(count) if isinstance(count, (int, np.integer)) else 0
    return Stats(peak=red.peak, max=red.max, min=red.min, rms=jnp.sqrt(red.sum_sq / count),
                 mean=red.sum / count, names=names, smooth_peak=smooth, count=known, power=power)


def combine_stats(parts) -> Stats:
    """The :class:`Stats` of the samples of several reductions together, e.g. the
    segments of one run (:func:`wormjax._integrate.newmark.integrate` with ``start_step``).

    Peaks and extremes are the largest and smallest of the parts; RMS, mean and the power
    mean come back from their sums (rms^2 count, mean count, smooth_peak^p count), so they
    equal a single reduction's to round-off. Parts with no samples (count 0, e.g. before
    the settling time) are left out.

    Args:
        parts: Stats with the same channel names, each with its ``count``.

    Returns:
        Stats over all samples (``count`` their total).

    Example:
        >>> import numpy as np
        >>> a = reduction_finalise(reduction_update(reduction_init(1), np.array([[1.0], [-3.0]]),
        ...                        np.ones(2, bool)), 2, ("y",))
        >>> b = reduction_finalise(reduction_update(reduction_init(1), np.array([[2.0]]),
        ...                        np.ones(1, bool)), 1, ("y",))
        >>> s = combine_stats([a, b])
        >>> float(s.peak[0]), round(float(s.rms[0] ** 2), 12), s.count   # (1 + 9 + 4) / 3
        (3.0, 4.666666666667, 3)
    """
    parts = [p for p in parts if p.count > 0]
    if not parts:
        raise ValueError("combine_stats needs at least one part with samples (count > 0)")
    names, power = parts[0].names, parts[0].power
    if any(p.names != names or p.power != power for p in parts):
        raise ValueError("combine_stats: the parts reduce different channels or power means")
    total = sum(p.count for p in parts)
    weight = [p.count / total for p in parts]
    smooth = None
    if power is not None:
        smooth = sum(w * p.smooth_peak ** power for w, p in zip(weight, parts)) ** (1.0 / power)
    return Stats(peak=functools.reduce(jnp.maximum, [p.peak for p in parts]),
                 max=functools.reduce(jnp.maximum, [p.max for p in parts]),
                 min=functools.reduce(jnp.minimum, [p.min for p in parts]),
                 rms=jnp.sqrt(sum(w * p.rms ** 2 for w, p in zip(weight, parts))),
                 mean=sum(w * p.mean for w, p in zip(weight, parts)),
                 names=names, smooth_peak=smooth, count=total, power=power)


def kept_index(dofs: tuple, n: int):
    # All DOFs kept: plain slicing, no gather.
    return slice(None) if dofs == tuple(range(n)) else np.asarray(dofs, dtype=int)


def channel_rows(dofs: tuple, obs: Observables | None, n: int):
    """(matrix, ref, scaled) with the channels ``s (q @ matrix.T - ref)`` of
    :func:`channels_of`: rows of the identity for the kept DOFs, then the observables."""
    eye = jnp.eye(n)[np.asarray(dofs, dtype=int)]
    kept = np.zeros(len(dofs), dtype=bool)
    if obs is None:
        return eye, jnp.zeros(len(dofs)), kept
    scaled = np.broadcast_to(np.asarray(obs.scaled, dtype=bool), (obs.size,))
    return (jnp.concatenate([eye, obs.matrix]), jnp.concatenate([jnp.zeros(len(dofs)), obs.ref]),
            np.concatenate([kept, scaled]))


def channels_of(dofs: tuple, obs: Observables | None, q, f, loads=None):
    """The reduced channels of displacements q (k, n) at levels f (k,): those of a linear
    mesh, or with a contact law's mesh loads (:meth:`Observables.values`)."""
    parts = [q[..., kept_index(dofs, q.shape[-1])]]
    if obs is not None:
        parts.append(obs.values(q, f, loads))
    return jnp.concatenate(parts, axis=-1)


def first_nonfinite(bad, Z, start):
    row_bad = ~jnp.all(jnp.isfinite(Z), axis=1)
    return jnp.where((bad < 0) & jnp.any(row_bad), start + 1 + jnp.argmax(row_bad), bad)
