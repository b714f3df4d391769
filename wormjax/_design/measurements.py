"""What a test rig measures, checked, and what the model predicts for it.

Three kinds of measurement, each a frozen dataclass checked when it is made:

- :class:`MeasuredHistory`: sampled channels against time t (s). A channel means what
  :meth:`wormjax.DriveResponse.channel` means: a DOF name is the vibration about the static
  equilibrium (rigid rotation removed), ``"F_n"`` the normal mesh load (N), and so on
  (:func:`wormjax.channel_names`). ``response="transient"``: the run from rest, t = 0 the
  start; ``response="steady"``: one or more mesh periods of the operating state, the time
  origin unknown (its phase is fitted).
- :class:`MeasuredFrequencies`: natural frequencies (Hz) of elastic modes from a modal
  test, numbered as ``wormjax modes`` numbers them (1 the lowest elastic mode; 0 is the
  rigid rotation), the model's at the mean mesh stiffness.
- :class:`MeasuredSpeedPeaks`: peaks of channels in the operating state against worm speed
  (rpm), as :func:`wormjax.speed_response` gives them.

Bad data raises :class:`DataError`, one line naming the source (a file), the column and the
row (rows are counted from 1, the first row of values).
"""

from __future__ import annotations

import dataclasses
import difflib
import math

import jax
import jax.numpy as jnp
import numpy as np

from wormjax._design import metrics as _metrics
from wormjax._model import assembly as _assembly
from wormjax._model import mesh as _mesh
from wormjax._model.params import RPM
from wormjax._periodic import orbit as _orbit
from wormjax._response import drive as _drive
from wormjax._response import simulation as _simulation
from wormjax._response import steady_state as _steady_state
from wormjax._integrate import adjoints as _adjoints

HISTORY_RESPONSES = ("transient", "steady")
FREQUENCY = "frequency_Hz"   # the value column of natural frequencies
ELASTIC_MODES = _mesh.N_DOF - 1   # mode 0 is the rigid rotation


class DataError(ValueError):
    """Measurements that cannot be fitted: the message names the source, column and row."""


def _fail(source, column, row, problem):
    where = f"column {column!r}" + (f", row {row}" if row is not None else "")
    raise DataError(f"{source}: {where}: {problem}")


def check_channel(source, name: str, contact_channels: bool = True) -> str:
    """A channel column's name, known to :func:`wormjax.channel_names` (DataError otherwise)."""
    try:
        _metrics.channel_key(name)
    except KeyError:
        known = list(_mesh.DOF_NAMES) + [c for c in _drive.channel_names("backlash")[_mesh.N_DOF:]]
        near = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
        hint = f"; did you mean {near[0]!r}?" if near else f" (known: {' '.join(known)})"
        _fail(source, name, None, f"no such channel{hint}")
    return name


def _finite(source, column, values, *, positive=False):
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 1:
        _fail(source, column, None, f"must be one value per row, got an array of shape {values.shape}")
    for i, v in enumerate(values):
        if not math.isfinite(v):
            _fail(source, column, i + 1, f"{float(v)!r} (every value must be a finite number)")
        if positive and not v > 0.0:
            _fail(source, column, i + 1, f"{float(v)!r} (must be > 0)")
    return values


def _increasing(source, column, values):
    for i in range(1, len(values)):
        if not values[i] > values[i - 1]:
            what = "repeats" if values[i] == values[i - 1] else "is before"
            _fail(source, column, i + 1, f"{float(values[i])!r} {what} row {i}'s {float(values[i - 1])!r} "
                                          f"(the values must increase)")


def _channels(source, channels, rows, *, nonnegative=False) -> tuple:
    if not channels:
        raise DataError(f"{source}: no channel column (give at least one column named by a channel, "
                        f"e.g. theta_gy or F_n)")
    out = {}
    for name, values in channels.items():
        check_channel(source, name)
        values = _finite(source, name, values)
        if len(values) != rows:
            _fail(source, name, None, f"{len(values)} values for {rows} rows")
        if nonnegative:
            for i, v in enumerate(values):
                if v < 0.0:
                    _fail(source, name, i + 1, f"{float(v)!r}: a peak is >= 0")
        out[name] = values
    return tuple(out), np.stack([out[n] for n in out])


def _noise(source, noise, names) -> dict:
    """Channel -> standard deviation of its noise, for the channels given (others estimated)."""
    out = {}
    for name, sigma in (noise or {}).items():
        if name not in names:
            raise DataError(f"{source}: noise of {name!r}: no such column (columns: {' '.join(names)})")
        sigma = float(sigma)
        if not (math.isfinite(sigma) and sigma > 0.0):
            raise DataError(f"{source}: noise of {name!r} = {sigma!r}: must be a finite number > 0")
        out[name] = sigma
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class MeasuredHistory:
    """Channels sampled at times t (checked when made).

    Args:
        t: (k,) times (s), increasing; from rest (``response="transient"``) t >= 0.
        channels: channel name -> (k,) values (the channel's unit, :data:`wormjax.CHANNEL_UNITS`).
        response: ``"transient"`` (the run from rest over the record's span, sampled at t) or
            ``"steady"`` (the operating state, periodic, its phase fitted).
        noise: channel -> standard deviation of its measurement noise; a channel left out has
            its noise estimated from the residuals.
        source: how messages name the data (a file's path).

    Example:
        >>> import numpy as np, wormjax
        >>> m = wormjax.MeasuredHistory(np.linspace(0, 0.01, 11), {"F_n": np.ones(11)})
        >>> m.labels
        ('F_n',)
    """

    t: np.ndarray
    channels: dict
    response: str = "transient"
    noise: dict | None = None
    source: str = "<data>"

    def __post_init__(self):
        src = self.source
        if self.response not in HISTORY_RESPONSES:
            raise DataError(f"{src}: response must be one of {HISTORY_RESPONSES}, got {self.response!r}")
        t = _finite(src, "t", self.t)
        if len(t) < 2:
            _fail(src, "t", None, f"{len(t)} rows: a history needs at least 2 samples")
        _increasing(src, "t", t)
        if self.response == "transient" and t[0] < 0.0:
            _fail(src, "t", 1, f"{float(t[0])!r} s is before the run from rest starts (t = 0)")
        names, values = _channels(src, dict(self.channels), len(t))
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "channels", dict(zip(names, values)))
        object.__setattr__(self, "noise", _noise(src, self.noise, names))

    @property
    def labels(self) -> tuple:
        """The names of the fitted blocks (the channels)."""
        return tuple(self.channels)

    @property
    def x(self) -> np.ndarray:
        return self.t

    @property
    def values(self) -> np.ndarray:
        """(blocks, k) the measured values."""
        return np.stack(list(self.channels.values()))


@dataclasses.dataclass(frozen=True, eq=False)
class MeasuredFrequencies:
    """Natural frequencies of elastic modes from a modal test (checked when made).

    Args:
        mode: (m,) mode numbers, distinct, 1 to 13 (1 the lowest elastic mode, as
            ``wormjax modes`` numbers them).
        frequency: (m,) natural frequencies (Hz), > 0.
        noise: standard deviation of a measured frequency (Hz), or None (estimated).
        source: how messages name the data.

    Example:
        >>> import wormjax
        >>> wormjax.MeasuredFrequencies([1, 2], [23.3, 3207.0]).labels
        ('frequency_Hz',)
    """

    mode: np.ndarray
    frequency: np.ndarray
    noise: float | None = None
    source: str = "<data>"

    def __post_init__(self):
        src = self.source
        mode = _finite(src, "mode", self.mode)
        if len(mode) < 1:
            _fail(src, "mode", None, "no rows")
        seen = set()
        for i, m in enumerate(mode):
            if m != int(m) or not 1 <= m <= ELASTIC_MODES:
                _fail(src, "mode", i + 1, f"{float(m)!r}: a mode number is an integer from 1 to {ELASTIC_MODES} "
                                          f"(0 is the rigid rotation)")
            if m in seen:
                _fail(src, "mode", i + 1, f"{int(m)} repeats an earlier row")
            seen.add(m)
        frequency = _finite(src, FREQUENCY, self.frequency, positive=True)
        if len(frequency) != len(mode):
            _fail(src, FREQUENCY, None, f"{len(frequency)} values for {len(mode)} modes")
        noise = None if self.noise is None else _noise(src, {FREQUENCY: self.noise}, (FREQUENCY,))[FREQUENCY]
        object.__setattr__(self, "mode", mode.astype(int))
        object.__setattr__(self, "frequency", frequency)
        object.__setattr__(self, "noise", {} if noise is None else {FREQUENCY: noise})

    @property
    def labels(self) -> tuple:
        return (FREQUENCY,)

    @property
    def x(self) -> np.ndarray:
        return self.mode

    @property
    def values(self) -> np.ndarray:
        return self.frequency[None, :]


@dataclasses.dataclass(frozen=True, eq=False)
class MeasuredSpeedPeaks:
    """Peaks of channels in the operating state against worm speed (checked when made).

    Args:
        rpm: (m,) worm speeds (rpm), distinct, > 0.
        channels: channel name -> (m,) peaks (>= 0, the channel's unit), as
            :func:`wormjax.peak_amplitude` of the operating state.
        noise: channel -> standard deviation of a measured peak; others estimated.
        source: how messages name the data.

    Example:
        >>> import wormjax
        >>> wormjax.MeasuredSpeedPeaks([900, 1200], {"theta_gy": [6e-7, 5e-7]}).labels
        ('peak:theta_gy',)
    """

    rpm: np.ndarray
    channels: dict
    noise: dict | None = None
    source: str = "<data>"

    def __post_init__(self):
        src = self.source
        rpm = _finite(src, "rpm", self.rpm, positive=True)
        if len(rpm) < 1:
            _fail(src, "rpm", None, "no rows")
        for i in range(len(rpm)):
            if rpm[i] in rpm[:i]:
                _fail(src, "rpm", i + 1, f"{float(rpm[i])!r} repeats an earlier row")
        names, values = _channels(src, dict(self.channels), len(rpm), nonnegative=True)
        object.__setattr__(self, "rpm", rpm)
        object.__setattr__(self, "channels", dict(zip(names, values)))
        object.__setattr__(self, "noise", {f"peak:{k}": v for k, v in _noise(src, self.noise, names).items()})

    @property
    def labels(self) -> tuple:
        return tuple(f"peak:{name}" for name in self.channels)

    @property
    def x(self) -> np.ndarray:
        return self.rpm

    @property
    def values(self) -> np.ndarray:
        return np.stack(list(self.channels.values()))


MEASUREMENTS = (MeasuredHistory, MeasuredFrequencies, MeasuredSpeedPeaks)


# --- the model's side ------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Run:
    """How the model is run for the measurements (static: hashable, fixed before tracing)."""

    dt: float
    formulation: str = "consistent"
    contact: str = "linear"
    gamma: float = 0.5
    beta: float = 0.25


@dataclasses.dataclass(frozen=True)
class Spec:
    """A measurement's static shape of prediction: its kind, channels and step counts."""

    kind: str                 # "transient", "steady", "frequencies" or "speed"
    channels: tuple
    steps: int = 0            # steady: steps per mesh period; speed: the same at the slowest speed
    every: int = 1            # transient: steps per kept sample
    t_end: float = 0.0        # transient: the run's length (s)

    @property
    def phases(self) -> int:
        """Nuisance parameters this measurement adds to the fit (the steady record's phase)."""
        return 1 if self.kind == "steady" else 0


def spec(measurement, params, run: Run) -> Spec:
    """The static :class:`Spec` of a measurement for a run, after the checks that need the
    drive (DataError naming the column and row where the run cannot cover the data)."""
    src = measurement.source
    if isinstance(measurement, MeasuredFrequencies):
        return Spec("frequencies", ())
    contact_only = [c for c in getattr(measurement, "channels", ()) if c in _drive.CONTACT_CHANNELS]
    if contact_only and run.contact == "linear":
        _fail(src, contact_only[0], None, "this channel needs a contact law (contact = one_sided or backlash)")
    period = 1.0 / float(_assembly.mesh_frequency(params))
    if isinstance(measurement, MeasuredSpeedPeaks):
        if run.contact != "linear":
            _fail(src, "rpm", None, f"speed-response peaks are fitted with the linear mesh only, "
                                    f"got contact = {run.contact!r}")
        slowest = period * float(params.worm_speed) / (float(measurement.rpm.min()) * RPM)
        return Spec("speed", measurement.labels, steps=max(1, math.ceil(slowest / run.dt - 1e-9)))
    t = measurement.t
    if measurement.response == "steady":
        if run.contact != "linear":
            _fail(src, "t", None, f"a steady record is fitted with the linear mesh only, got contact = {run.contact!r}")
        span = float(t[-1] - t[0])
        if span < period * (1.0 - 1e-9):
            _fail(src, "t", len(t), f"the record spans {span:g} s, less than one mesh period "
                                    f"T = {period:g} s of the operating state")
        steps, _ = _orbit.resolve_steps(1.0 / period, run.dt, None)
        return Spec("steady", measurement.labels, steps=int(steps))
    gaps = np.diff(t)
    finest = int(np.argmin(gaps))
    if gaps[finest] < run.dt * (1.0 - 1e-9):
        _fail(src, "t", finest + 2, f"the samples are {gaps[finest]:g} s apart, finer than the run's step "
                                    f"dt = {run.dt:g} s (give a smaller dt or fewer samples)")
    every = max(1, int(math.floor(float(gaps.min()) / run.dt + 1e-9)))
    return Spec("transient", measurement.labels, every=every, t_end=float(t[-1]) + every * run.dt)


def natural_frequencies(params, *, formulation: str = "consistent"):
    """(14,) natural frequencies (Hz) at the mean mesh stiffness, sorted by eigenvalue, index 0
    the rigid rotation: :func:`wormjax.modes`'s ``"mean"`` state, differentiable in both modes."""
    a = _assembly.assemble(params, formulation=formulation)
    scale = 1.0 / jnp.sqrt(jnp.diag(a.M))   # M is diagonal
    lam = jnp.linalg.eigvals(a.K(a.mean_fluctuation) * scale[:, None] * scale[None, :])
    return jnp.sqrt(jnp.abs(jnp.sort(lam.real))) / (2.0 * jnp.pi)


def periodic_sample(t_period, y, times, shift):
    """A periodic history known at ``t_period`` (the samples T/N .. T of one period) read at
    ``times + shift``, linearly interpolated (the sample at T is the one at 0)."""
    period = t_period[-1]
    grid = jnp.concatenate([jnp.zeros(1), t_period])
    values = jnp.concatenate([y[-1:], y])
    return jnp.interp(jnp.mod(times + shift, period), grid, values)


def steady_period(spec_: Spec, params, run: Run):
    """(t, (blocks, N) channels) of one mesh period of the operating state."""
    r = _steady_state.steady_state(params, steps_per_period=spec_.steps, formulation=run.formulation,
                                   gamma=run.gamma, beta=run.beta, adjoint=_adjoints.DirectAdjoint())
    return r.t, jnp.stack([r.channel(c) for c in spec_.channels])


def sample_period(t_period, y, times, phase):
    """(blocks, k) the period's channels y read at the record's times, its t = 0 ``phase``
    mesh periods into the model's period."""
    return jnp.stack([periodic_sample(t_period, row, times, phase * t_period[-1]) for row in y])


def predict(spec_: Spec, x, params, run: Run, phase=None):
    """(blocks, k) the model's values of a measurement (channels in the order of its labels).

    Args:
        spec_: the measurement's :class:`Spec`. x: its abscissae (times, mode numbers, rpm).
        params: a :class:`wormjax.Params` (may be traced). run: the :class:`Run`.
        phase: a steady record's time shift in mesh periods (t = 0 of the record lies
            ``phase`` periods into the model's period).
    """
    if spec_.kind == "frequencies":
        return natural_frequencies(params, formulation=run.formulation)[x][None, :]
    if spec_.kind == "speed":
        def peaks(rpm):
            p = params.replace(worm_speed=rpm * RPM)
            return jnp.stack(_metrics.metrics(p, spec_.channels, steps_per_period=spec_.steps,
                                              formulation=run.formulation, gamma=run.gamma, beta=run.beta))
        return jax.vmap(peaks)(x).T
    if spec_.kind == "steady":
        t_period, y = steady_period(spec_, params, run)
        return sample_period(t_period, y, x, phase)
    r = _simulation.simulate(params, t_end=spec_.t_end, dt=run.dt, formulation=run.formulation,
                             contact=run.contact, settle_time=0.0, dofs=(0,), every=spec_.every,
                             gamma=run.gamma, beta=run.beta, floquet=False,
                             adjoint=_adjoints.DirectAdjoint())   # forward-mode Jacobians
    return jnp.stack([jnp.interp(x, r.t, r.channel(c)) for c in spec_.channels])
