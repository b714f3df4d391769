"""Parameter sweeps: many drive runs at once, vmapped over a batch and sharded over devices.

:func:`sweep` evaluates metrics (names of :func:`wormjax._design.metrics.parse`) at every point of a
grid (outer product, first name varying slowest) or a zip of value lists. Any scalar leaf
of :class:`wormjax.Params` can be swept; every point is validated with ``Params.replace``
before anything is computed. Points are run in batches of ``batch_size`` with ``jax.vmap``;
with ``shard=True`` each batch is padded to a multiple of ``len(jax.devices())`` and split
over a device ``Mesh`` with ``jax.shard_map``: every device runs the vmapped program on its
own slice, with no communication inside the time loop. On a CPU, JAX makes one device
unless told otherwise: :func:`wormjax._design.devices.use_cpu_devices` (which the ``wormjax``
command calls) makes one per core, so that a sweep puts every core to work. With several
CPU devices in one process the Floquet radius is evaluated one point at a time on each
device (the other metrics stay vmapped): jaxlib 0.10's batched LAPACK eigenvalue kernel can
deadlock otherwise (benchmarks/lapack_deadlock.py).
:func:`sweep_gradients` does the same for ``jax.value_and_grad`` of one metric.

Several processes (one per machine, or per accelerator) started with
``jax.distributed.initialize`` run one sweep together: every process calls :func:`sweep`
with the same arguments, the mesh spans the devices of all of them, each process computes
the slices of its own devices only, and the results are gathered so that every process
returns the whole :class:`SweepResult`; :meth:`SweepResult.save` writes on process 0 only.
See docs/distributed.md.

Example:
    >>> import wormjax
    >>> r = wormjax.sweep(wormjax.paper_preset(), {"mu": [0.03, 0.06]}, metrics=("efficiency",))
    >>> r.metrics["efficiency"].shape
    (2,)
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import itertools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from wormjax import _checks
from wormjax._model import contact as _contact
from wormjax import _defaults
from wormjax._design import metrics as _metrics
from wormjax._model import assembly as _assembly
from wormjax._integrate import newmark as _newmark
from wormjax import _files
from wormjax._model import params as _params
from wormjax._periodic import orbit as _orbit
from wormjax._integrate import plan as _plan

MODES = ("grid", "zip")
DEFAULT_METRICS = _defaults.SWEEP_METRICS
# Designs each device runs at once by default, few enough for their arrays to stay in a
# core's cache: the operating state's gradient takes 1.01 ms a design against 1.62 ms with
# 32 (benchmarks/bench_sensitivity.py, side by side on 2 cores).
DESIGNS_PER_DEVICE = 16
# Batches dispatched before the oldest one's results are read back.
RUN_AHEAD = 2


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """A labelled sweep.

    names: swept Params fields; points: (P, len(names)) values (SI) of every point;
    metrics: name -> (P,) array; mode: "grid" or "zip"; shape: the grid shape (one axis per
    name) in grid mode, (P,) in zip mode; gradients: metric -> {field: (P,)} where computed;
    settings: the run settings (t_end, dt, ...).
    """

    names: tuple
    points: np.ndarray
    metrics: dict
    mode: str = "grid"
    shape: tuple = ()
    gradients: dict = dataclasses.field(default_factory=dict)
    settings: dict = dataclasses.field(default_factory=dict)

    @property
    def size(self) -> int:
        return int(self.points.shape[0])

    @property
    def header(self) -> list[str]:
        cols = list(self.names) + list(self.metrics)
        for m, grads in self.gradients.items():
            cols += [f"d({m})/d({f})" for f in grads]
        return cols

    def to_rows(self) -> list[list[float]]:
        """One row per point: swept values, metrics, then gradients (the order of ``header``)."""
        cols = [self.points[:, i] for i in range(len(self.names))]
        cols += [np.asarray(v) for v in self.metrics.values()]
        for grads in self.gradients.values():
            cols += [np.asarray(g) for g in grads.values()]
        return [[float(c[i]) for c in cols] for i in range(self.size)]

    def as_grid(self, metric: str) -> np.ndarray:
        """A metric reshaped to the grid (axis i is ``names[i]``); zip mode gives (P,)."""
        if metric not in self.metrics:
            raise KeyError(f"no metric {metric!r}; swept metrics: {list(self.metrics)}")
        return np.asarray(self.metrics[metric]).reshape(self.shape)

    def axis(self, name: str) -> np.ndarray:
        """The distinct values of one swept name along its grid axis (grid mode)."""
        i = self.names.index(name)
        if self.mode != "grid":
            return self.points[:, i]
        step = math.prod(self.shape[i + 1:])
        return self.points[::step, i][: self.shape[i]]

    def to_dict(self) -> dict:
        return dict(
            mode=self.mode, names=list(self.names), shape=list(self.shape),
            points=self.points.tolist(),
            metrics={k: np.asarray(v).tolist() for k, v in self.metrics.items()},
            gradients={m: {f: np.asarray(g).tolist() for f, g in gs.items()} for m, gs in self.gradients.items()},
            settings=dict(self.settings),
        )

    def save(self, folder) -> dict:
        """Write ``sweep.csv``, ``sweep.npz`` and ``sweep.json`` into ``folder`` (atomic
        writes); returns the paths by kind. In a run of several processes
        (``jax.distributed``) only process 0 writes; the others return the same paths."""
        folder = os.fspath(folder)
        paths = {k: os.path.join(folder, f"sweep.{k}") for k in ("csv", "npz", "json")}
        if jax.process_index() != 0:
            return paths
        os.makedirs(folder, exist_ok=True)
        _files.write_csv(paths["csv"], self.header, self.to_rows())
        arrays = {"points": self.points}
        arrays.update({f"metric:{k}": np.asarray(v) for k, v in self.metrics.items()})
        for m, gs in self.gradients.items():
            arrays.update({f"grad:{m}:{f}": np.asarray(g) for f, g in gs.items()})
        _files.write_npz(paths["npz"], **arrays)
        _files.write_json(paths["json"], self.to_dict())
        return paths


# ------------------------------------------------------------------------- validation


def _as_values(name, values) -> list[float]:
    if isinstance(values, (str, bytes)) or not hasattr(values, "__len__"):
        raise ValueError(f"sweep values of {name!r} must be a list of numbers, got {values!r}")
    arr = np.asarray(values)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"sweep values of {name!r} must be a non-empty 1-D list, got {values!r}")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
            raise ValueError(f"sweep value {v!r} of {name!r} is not a real number")
        out.append(float(v))
    return out


def points_of(values: dict, mode: str = "grid") -> tuple[tuple, np.ndarray, tuple]:
    """(names, (P, n) points, shape) of a sweep specification; checks its form only."""
    if mode not in MODES:
        raise ValueError(f"sweep mode must be one of {MODES}, got {mode!r}")
    if not isinstance(values, dict) or not values:
        raise ValueError(f"sweep values must be a non-empty dict of field -> list, got {values!r}")
    names = tuple(values)
    for name in names:
        if name not in _params.SCALAR_FIELDS:
            hint = " (the fluctuation shape cannot be swept)" if name == "fluctuation" else ""
            raise ValueError(f"cannot sweep {name!r}: not a scalar field of Params{hint}; "
                             f"fields: {', '.join(_params.SCALAR_FIELDS)}")
    columns = [_as_values(n, values[n]) for n in names]
    if mode == "grid":
        pts = np.array(list(itertools.product(*columns)), dtype=np.float64).reshape(-1, len(names))
        shape = tuple(len(c) for c in columns)
    else:
        lengths = {n: len(c) for n, c in zip(names, columns)}
        if len(set(lengths.values())) != 1:
            raise ValueError("zip sweep needs lists of equal length, got "
                             + ", ".join(f"{n}: {k}" for n, k in lengths.items()))
        pts = np.array(list(zip(*columns)), dtype=np.float64).reshape(-1, len(names))
        shape = (pts.shape[0],)
    return names, pts, shape


def validate_points(params, names, points) -> None:
    """The base set and every point's swept values as Params.replace checks them (field by
    field, :func:`wormjax._model.params.check_value`): raises ValueError naming the point, field
    and value."""
    if not isinstance(params, _params.Params):
        raise TypeError(f"expected wormjax.Params, got {type(params).__name__}")
    _params.validate(params)
    for i, row in enumerate(points):
        try:
            for name, x in zip(names, row):
                _params.check_value(name, float(x))
        except ValueError as err:
            desc = ", ".join(f"{n}={x!r}" for n, x in zip(names, row.tolist()))
            raise ValueError(f"sweep point {i} ({desc}): {err}") from None


def _check_metrics(names, swept, metric_names) -> tuple:
    if isinstance(metric_names, str):
        metric_names = (metric_names,)
    metric_names = tuple(metric_names)
    if not metric_names:
        raise ValueError("a sweep needs at least one metric")
    for m in metric_names:
        _metrics.parse(m)
    if len(set(metric_names)) != len(metric_names):
        raise ValueError(f"a metric is listed twice: {metric_names}")
    return metric_names


def _steps_per_period(params, response, dt, steps_per_period):
    """Steps per mesh period of the steady state and the Floquet radius, fixed before the
    sweep is traced: every point takes this many, so a point with another worm speed has
    its own step T / steps. From dt, the base parameters' round(T / dt)."""
    if response == "transient" and steps_per_period is None and dt is None:
        return None
    if steps_per_period is None and dt is not None:
        return _orbit.resolve_steps(_assembly.mesh_frequency(params), _checks.number("dt", dt))[0]
    return _orbit.resolve_steps(_assembly.mesh_frequency(params), None, steps_per_period)[0]


# ------------------------------------------------------------------------- evaluation


def batched_params(params, names, points):
    """A Params pytree whose swept leaves are (B,) arrays and the others scalars (broadcast)."""
    changes = {n: jnp.asarray(points[:, i], dtype=jnp.float64) for i, n in enumerate(names)}
    return dataclasses.replace(params, **changes)


def _pad(points, multiple):
    b = points.shape[0]
    extra = (-b) % multiple
    if extra:
        points = np.concatenate([points, np.repeat(points[-1:], extra, axis=0)])
    return points, b


def _batches(n_points, batch_size, shard=True):
    if batch_size is None:
        batch_size = min(n_points, DESIGNS_PER_DEVICE * len(_devices(shard)))
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise ValueError(f"batch_size must be an integer >= 1, got {batch_size!r}")
    return [(s, min(s + int(batch_size), n_points)) for s in range(0, n_points, int(batch_size))]


def _is_floquet(name) -> bool:
    return _metrics.parse(name)[0] == "floquet_radius"


@functools.lru_cache(maxsize=64)
def _compiled(kind, metric_names, kw_items, wrt, serial_floquet=False):
    """The jitted, vmapped function of a sweep; cached so that repeated sweeps with the same
    settings compile once (jit also caches per input structure, e.g. the swept names).

    serial_floquet: evaluate the Floquet radius one point at a time (``lax.map``) and
    everything else vmapped. For several CPU devices in one process: the radius ends in a
    LAPACK eigenvalue call, and jaxlib 0.10 splits a batched one into chunks on XLA's
    intra-op thread pool, blocking its own pool thread until they are done; two devices
    doing so at once on two cores wait for ever (benchmarks/lapack_deadlock.py). A batch
    of one is never split."""
    kw = dict(kw_items)
    if kind == "metrics":
        def fn(p, names=metric_names):
            return tuple(_metrics.metrics(p, names, **kw))
    else:
        (metric,) = metric_names

        def fn(p, names=None):
            v, g = jax.value_and_grad(lambda q: _metrics.metric(q, metric, **kw))(p)
            return v, tuple(getattr(g, f) for f in wrt)

    def over_points(f, batch, names, serial):
        if serial:
            columns = tuple(getattr(batch, n) for n in names)
            return jax.lax.map(lambda c: f(dataclasses.replace(batch, **dict(zip(names, c)))), columns)
        in_axes = dataclasses.replace(jax.tree_util.tree_map(lambda _: None, batch), **{n: 0 for n in names})
        return jax.vmap(f, in_axes=(in_axes,))(batch)

    def vmapped(batch, names):
        if not serial_floquet or not any(_is_floquet(m) for m in metric_names):
            return over_points(fn, batch, names, False)
        if kind != "metrics":
            return over_points(fn, batch, names, True)
        slow = tuple(m for m in metric_names if _is_floquet(m))
        rest = tuple(m for m in metric_names if not _is_floquet(m))
        got = dict(zip(slow, over_points(functools.partial(fn, names=slow), batch, names, True)))
        if rest:
            got.update(zip(rest, over_points(functools.partial(fn, names=rest), batch, names, False)))
        return tuple(got[m] for m in metric_names)

    @functools.partial(jax.jit, static_argnames=("names", "mesh"))
    def run(batch, names, mesh=None):
        if mesh is None:
            return vmapped(batch, names)
        # Each device runs the vmapped program on its own slice of the batch: no
        # communication inside the time loop (a partitioned loop would synchronise the
        # devices at every step).
        specs = dataclasses.replace(jax.tree_util.tree_map(lambda _: _REPLICATED, batch),
                                    **{n: _BATCH for n in names})
        local = functools.partial(vmapped, names=names)
        return jax.shard_map(local, mesh=mesh, in_specs=(specs,), out_specs=_BATCH, check_vma=False)(batch)

    return run


def _serial_floquet(shard) -> bool:
    """True where this process runs several CPU devices at once (see :func:`_compiled`)."""
    local = jax.local_devices()
    return bool(shard) and len(local) > 1 and local[0].platform == "cpu"


_BATCH = jax.sharding.PartitionSpec("batch")
_REPLICATED = jax.sharding.PartitionSpec()


def _global_batch(params, names, block, mesh):
    """The batch as arrays over a mesh of several processes' devices: the swept leaves split
    along the batch, the others replicated; each process supplies only its own devices'
    parts (every process holds the same points)."""
    rows = jax.sharding.NamedSharding(mesh, _BATCH)
    whole = jax.sharding.NamedSharding(mesh, _REPLICATED)

    def replicated(leaf):
        value = np.asarray(leaf)
        return jax.make_array_from_callback(value.shape, whole, lambda index: value[index])

    def split(column):
        return jax.make_array_from_callback(column.shape, rows, lambda index: column[index])

    base = jax.tree_util.tree_map(replicated, params)
    return dataclasses.replace(base, **{n: split(np.ascontiguousarray(block[:, j], dtype=np.float64))
                                        for j, n in enumerate(names)})


def _gather(tree):
    """Whole numpy arrays of results sharded over several processes' devices."""
    from jax.experimental import multihost_utils

    return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def _evaluate(vfn, params, names, points, *, batch_size, shard, progress):
    """Run the cached vmapped function over points; numpy leaves (P,)."""
    devices = _devices(shard)
    multiple = len(devices)
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",)) if multiple > 1 else None
    processes = mesh is not None and jax.process_count() > 1
    spans = _batches(points.shape[0], batch_size, shard)
    # Every batch padded to the first one's size: one compiled program for the whole sweep
    # (a shorter last batch would compile a second one).
    width = -(-(spans[0][1] - spans[0][0]) // multiple) * multiple
    outs, pending = [], collections.deque()

    def collect():
        i, e, b, res = pending.popleft()
        res = _gather(res) if processes else jax.tree_util.tree_map(np.asarray, res)
        outs.append(jax.tree_util.tree_map(lambda x: x[:b], res))
        if progress is not None:
            progress((i + 1) / len(spans), e, points.shape[0])

    for i, (s, e) in enumerate(spans):
        block, b = _pad(points[s:e], width)
        if processes:
            batch = _global_batch(params, names, block, mesh)
        else:
            batch = dataclasses.replace(params, **{n: jnp.asarray(block[:, j], dtype=jnp.float64)
                                                   for j, n in enumerate(names)})
        # Dispatched ahead of the results read back: the devices run the next batch
        # while this process prepares one and copies another's results.
        pending.append((i, e, b, vfn(batch, names=names, mesh=mesh)))
        if len(pending) > RUN_AHEAD:
            collect()
    while pending:
        collect()
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)


def _kw_items(response, t_end, dt, settle_time, formulation, sharpness, chunk_steps, spp, contact,
              gamma, beta, adjoint, designs=1, schedule_varies=False):
    """The metric settings of a sweep as a hashable tuple (the compiled function's key).
    A transient run's chunk defaults to one that keeps the states of a chunk of the
    ``designs`` a device runs at once in the cache (:func:`wormjax._integrate.plan.default_chunk`);
    where the swept values change f's schedule (``schedule_varies``) it is stepped without
    blocks (each design's blocks would switch apart, and a vmapped switch runs every branch)."""
    _metrics.check_response(response, t_end=t_end, settle_time=settle_time, chunk_steps=chunk_steps)
    gamma, beta = _checks.scheme(gamma, beta)
    items = (("response", response), ("formulation", str(formulation)),
             ("contact", _contact.check_law(contact)), ("gamma", gamma), ("beta", beta),
             ("sharpness", float(sharpness)), ("steps_per_period", spp), ("adjoint", adjoint))
    if response == "transient":
        dt = _defaults.DT if dt is None else _checks.number("dt", dt)
        items += (("dt", float(dt)),)
        t_end = _defaults.T_END if t_end is None else float(t_end)
        if chunk_steps is None and designs > 1:
            chunk_steps = _plan.default_chunk(_plan.step_count(t_end, dt), designs=designs)
        items += (("t_end", t_end), ("settle_time", _defaults.settle_time(t_end, settle_time)),
                  ("chunk_steps", None if chunk_steps is None else int(chunk_steps)))
        if schedule_varies:
            items += (("block_steps", 0),)
    return items


def _settings(kw_items) -> dict:
    """The run settings as plain values (the adjoint by its class name)."""
    return {k: type(v).__name__ if k == "adjoint" else v for k, v in kw_items}


def _schedule_varies(params, names, points) -> bool:
    """Whether the swept values change f(t)'s schedule (:func:`wormjax._model.assembly.mesh_schedule`):
    each name's smallest and largest value against the base set's."""
    base = _assembly.mesh_schedule(params)
    for j, name in enumerate(names):
        for x in (points[:, j].min(), points[:, j].max()):
            if _assembly.mesh_schedule(params.replace(**{name: float(x)})) != base:
                return True
    return False


def _devices(shard):
    """The devices a sweep's batches are spread over."""
    return jax.devices() if shard else jax.local_devices()[:1]


def _designs_per_device(batch_size, n_points, shard) -> int:
    """The designs each device runs at once: the first batch (:func:`_batches`, which names
    a bad batch_size) split over the devices, as :func:`_evaluate` pads and splits it."""
    start, end = _batches(n_points, batch_size, shard)[0]
    return -(-(end - start) // len(_devices(shard)))


def _prepare(params, values, mode, metric_names, response, dt, steps_per_period):
    names, points, shape = points_of(values, mode)
    metric_names = _check_metrics(names, points, metric_names)
    validate_points(params, names, points)
    return names, points, shape, metric_names, _steps_per_period(params, response, dt, steps_per_period)


def sweep(params, values: dict, *, metrics=DEFAULT_METRICS, mode: str = "grid",
          response: str = "steady", dt: float | None = None, steps_per_period: int | None = None,
          t_end: float | None = None, settle_time: float | None = None,
          formulation: str = "consistent", contact: str = "linear",
          gamma: float = _defaults.GAMMA, beta: float = _defaults.BETA,
          sharpness: float = _metrics.DEFAULT_SHARPNESS, chunk_steps: int | None = None,
          adjoint=_newmark.CheckpointAdjoint(), batch_size: int | None = None, shard: bool = True,
          progress=None) -> SweepResult:
    """Evaluate ``metrics`` at every point of the sweep ``values``, vmapped (and sharded).

    Args:
        params: the base :class:`wormjax.Params`.
        values: field -> list of SI values.
        metrics: metric names (:func:`wormjax.metrics`; default the operating peaks of the
            main channels, the efficiency and the Floquet radius).
        mode: "grid" (outer product, first field slowest) or "zip" (i-th of every list).
        response: ``"steady"`` (default: the operating state, NaN where a point is
            Floquet-unstable) or ``"transient"`` (a run of t_end from rest).
        dt: as :func:`wormjax.metrics`. Every point takes the base parameters' number of
            steps per mesh period, so worm speed and starts sweep too.
        steps_per_period: as :func:`wormjax.metrics` (and as dt).
        t_end: as :func:`wormjax.metrics`.
        settle_time: as :func:`wormjax.metrics`.
        formulation: as :func:`wormjax.metrics`.
        contact: as :func:`wormjax.metrics`.
        gamma: as :func:`wormjax.metrics`.
        beta: as :func:`wormjax.metrics`.
        sharpness: as :func:`wormjax.metrics`.
        chunk_steps: as :func:`wormjax.metrics`.
        adjoint: as :func:`wormjax.metrics`.
        batch_size: points per vmapped call (default min(P, 16 per device)).
        shard: spread each batch over ``jax.devices()`` (all processes' devices under ``jax.distributed``;
            shard=False runs every point on this process's first device).
        progress: callable(fraction, points_done, total) after each batch.

    Returns:
        A :class:`SweepResult`. Raises ValueError before computing for an unknown field, a
        bad value at any point, unequal zip lists, or an unknown metric.
    """
    names, points, shape, metric_names, spp = _prepare(params, values, mode, metrics, response, dt,
                                                       steps_per_period)
    designs = _designs_per_device(batch_size, points.shape[0], shard)
    kw = _kw_items(response, t_end, dt, settle_time, formulation, sharpness, chunk_steps, spp, contact,
                   gamma, beta, adjoint, designs,
                   response == "transient" and _schedule_varies(params, names, points))
    vfn = _compiled("metrics", metric_names, kw, (), _serial_floquet(shard))
    out = _evaluate(vfn, params, names, points, batch_size=batch_size, shard=shard, progress=progress)
    return SweepResult(names=names, points=points, metrics=dict(zip(metric_names, out)), mode=mode,
                       shape=shape, settings=_settings(kw))


def sweep_gradients(params, values: dict, metric: str, *, wrt=("mu", "k_w", "k_g"), mode: str = "grid",
                    response: str = "steady", dt: float | None = None, steps_per_period: int | None = None,
                    t_end: float | None = None, settle_time: float | None = None,
                    formulation: str = "consistent", contact: str = "linear",
                    gamma: float = _defaults.GAMMA, beta: float = _defaults.BETA,
                    sharpness: float = _metrics.DEFAULT_SHARPNESS, chunk_steps: int | None = None,
                    adjoint=_newmark.CheckpointAdjoint(), batch_size: int | None = None,
                    shard: bool = True, progress=None) -> SweepResult:
    """``jax.value_and_grad`` of one metric at every sweep point, vmapped (and sharded).

    Args:
        params: as :func:`sweep`.
        values: as :func:`sweep`.
        metric: one metric name.
        wrt: Params fields whose gradients are kept
            (``result.gradients[metric][field]``, (P,)); NaN where the metric is NaN.
        mode: as :func:`sweep`.
        response: as :func:`sweep`.
        dt: as :func:`sweep`.
        steps_per_period: as :func:`sweep`.
        t_end: as :func:`sweep`.
        settle_time: as :func:`sweep`.
        formulation: as :func:`sweep`.
        contact: as :func:`sweep`.
        gamma: as :func:`sweep`.
        beta: as :func:`sweep`.
        sharpness: as :func:`sweep`.
        chunk_steps: as :func:`sweep`.
        adjoint: as :func:`sweep`.
        batch_size: as :func:`sweep`.
        shard: as :func:`sweep`.
        progress: as :func:`sweep`.

    Returns:
        A :class:`SweepResult` with ``gradients``.
    """
    names, points, shape, (metric,), spp = _prepare(params, values, mode, (metric,), response, dt,
                                                    steps_per_period)
    designs = _designs_per_device(batch_size, points.shape[0], shard)
    wrt = (wrt,) if isinstance(wrt, str) else tuple(wrt)
    for f in wrt:
        if f not in _params.SCALAR_FIELDS:
            raise ValueError(f"wrt: {f!r} is not a scalar field of Params")
    kw = _kw_items(response, t_end, dt, settle_time, formulation, sharpness, chunk_steps, spp, contact,
                   gamma, beta, adjoint, designs,
                   response == "transient" and _schedule_varies(params, names, points))
    vfn = _compiled("grad", (metric,), kw, wrt, _serial_floquet(shard))
    value, grads = _evaluate(vfn, params, names, points, batch_size=batch_size, shard=shard,
                             progress=progress)
    return SweepResult(names=names, points=points, metrics={metric: value}, mode=mode, shape=shape,
                       gradients={metric: dict(zip(wrt, grads))}, settings=_settings(kw))
