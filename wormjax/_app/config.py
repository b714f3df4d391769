"""Run configuration files (TOML) -> validated objects, strictly.

A configuration file describes one run. Every section and key is optional except where
marked *required*; the defaults are the module constants below (``DEFAULT_*``)::

    preset = "paper"            # "paper" | "consistent"                 (DEFAULT_PRESET)
    wheel = "bronze"            # preset option: "bronze" | "cast_iron"  (DEFAULT_WHEEL)
    formulation = "consistent"  # "consistent" | "paper"                 (DEFAULT_FORMULATION)
    contact = "linear"          # "linear" | "one_sided" | "backlash" (wormjax._model.contact); a
                                # [params] backlash other than the preset's needs "backlash"

    [params]                    # overrides of Params scalar fields, by name, in SI
    mu = 0.06
    lead_angle_deg = 3.9667     # a field in rad may instead be given in degrees: <name>_deg
    worm_speed_rpm = 1500       # a field in rad/s may instead be given in rpm: <name>_rpm
    motor_power = 370.0         # W; sets motor_torque = motor_power / worm_speed

    [fluctuation]               # replaces the preset's shape f(t); kind is required
    kind = "smoothed"           # rectangular | smoothed | harmonic | table | constant
    contact_ratio = 1.7         # the fields of that shape (wormjax.fluctuation)
    width = 0.02

    [simulation]
    t_end = 2.0                 # s, > 0
    dt = 5e-6                   # s, > 0 and <= t_end
    settle_time = 0.5           # s, >= 0 and < t_end; reductions (peaks, RMS) after it;
                                # left out: min(0.5 s, t_end / 4) (wormjax.defaults)
    dofs = ["theta_gx", "x1"]   # histories kept, names of DOF_NAMES; default all 14
    every = 1                   # keep every k-th step, integer >= 1
    gamma = 0.5                 # Newmark gamma, 0.5 <= gamma <= 1
    beta = 0.25                 # Newmark beta, 0 <= beta <= 0.5

    [sweep]
    mode = "grid"               # "grid" (outer product) | "zip" (equal lengths)
    response = "steady"         # "steady" (operating state) | "transient" (t_end from rest)
    metrics = ["peak:theta_gx", "efficiency"]  # left out: the peaks of theta_gy, theta_wy,
                                # theta_gx, efficiency, floquet_radius
    [sweep.values]              # required, at least one; Params scalar fields (or _deg/_rpm)
    mu = [0.05, 0.06]

    [tune]
    channel = "theta_gy"        # required: DOF whose (smooth) peak is minimised
    parameters = ["k_w", "k_g"] # required: Params scalar fields, in SI
    iterations = 10             # optimiser iterations, integer >= 1
    learning_rate = 0.2         # > 0
    response = "steady"         # "steady" | "transient": the peak minimised
    statistic = "mean"          # with [tune.uncertain]: "mean" | "mean_std" | "quantile" of the
    k = 2.0                     #   peak over the samples (mean + k std; the quantile-th quantile)
    quantile = 0.9
    samples = 16                # samples of the uncertain parameters (Latin hypercube), >= 2
    seed = 0
    [tune.bounds]               # optional, [low, high] per tuned parameter (or _deg/_rpm)
    k_w = [5e7, 2e8]
    [tune.uncertain]            # optional: robust tuning, [low, high] (uniform) per parameter
    mu = [0.05, 0.08]

Rules beyond the types:

- ``[params]`` overrides are applied to the preset as they are: nothing is re-derived
  (changing ``module`` does not change the masses; changing ``worm_speed`` keeps the
  preset's ``motor_torque`` unless ``motor_power`` or ``motor_torque`` is given, and
  ``motor_power`` is converted with the final worm speed). ``x`` and ``x_deg`` (or
  ``x_rpm``), or ``motor_torque`` and ``motor_power``, together are an error.
- ``[fluctuation]``: ``contact_ratio``, ``mean_level`` and ``level`` default to the
  preset's contact ratio; ``width`` to the shape's default; of ``cos`` and ``sin`` one
  may be left out (zeros of the other's length); ``values`` of a table is required.
  f(t) must not go below 0 (it counts pairs in contact).
- ``[simulation]``: the values the integrator accepts and no others (its own checks,
  :mod:`wormjax.checks`): gamma >= 1/2, 0 < beta <= 1/2.
- ``[sweep]``: ``metrics`` are names of :data:`wormjax._design.metrics.SCALAR_METRICS` or
  ``"<m>:<dof>"`` with ``m`` in :data:`wormjax._design.metrics.DOF_METRICS` (see
  :func:`wormjax._design.metrics.parse`); default :data:`DEFAULT_SWEEP_METRICS`.
- ``[tune.bounds]`` keys must be tuned parameters, and the starting value (the resolved
  parameter) must lie within its bounds.

Every problem raises :class:`ConfigError` before anything is computed, with one message
naming the file, the key path and the value, e.g.
``config error in run.toml: [params] k_g = -1.0: must be > 0 (N/m)``. The checks of the
parameters and of the shapes are those of :func:`wormjax._model.params.validate` and
:mod:`wormjax.fluctuation`, re-raised with the key path.

:func:`resolve` gives the complete configuration (every parameter in SI, the shape,
every default) as a plain dict; :func:`dumps_toml` writes it as TOML, and loading that
back reproduces the same :class:`Config`. :func:`dumps_config` writes the file a user edits
(``--print-config``, a results folder's config.toml): [params] holds only the values that
differ from the preset and wheel, every other value a comment with its unit. A value set in
[params] replaces the preset's and the wheel's (the wheel sets only ``k_g``); :func:`changes`
lists them, and the command line states them.

Example:
    >>> from wormjax._app import config
    >>> from wormjax._app import config_reader
    >>> c = config_reader.from_dict({"params": {"mu": 0.06}, "simulation": {"t_end": 1.0}})
    >>> float(c.params.mu), c.simulation.t_end, c.simulation.dt
    (0.06, 1.0, 5e-06)
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping

import numpy as np
import tomli_w

from wormjax._model import fluctuation as _fluctuation
from wormjax._model import presets as _presets
from wormjax import _defaults
from wormjax._model.mesh import DOF_NAMES
from wormjax._model.params import SCALAR_FIELDS, Params

# --- defaults (read when a configuration is built, so they may be changed) -------------
DEFAULT_PRESET = "paper"
DEFAULT_WHEEL = "bronze"
DEFAULT_FORMULATION = "consistent"

DEFAULT_T_END = _defaults.T_END  # s
DEFAULT_DT = _defaults.DT  # s
DEFAULT_EVERY = 1
DEFAULT_DOFS = DOF_NAMES
DEFAULT_GAMMA = _defaults.GAMMA
DEFAULT_BETA = _defaults.BETA

DEFAULT_RESPONSE = "steady"  # design metrics: the operating state (wormjax.metrics)
DEFAULT_SWEEP_MODE = "grid"
DEFAULT_SWEEP_METRICS = _defaults.SWEEP_METRICS

DEFAULT_TUNE_ITERATIONS = _defaults.TUNE_ITERATIONS
DEFAULT_LEARNING_RATE = _defaults.TUNE_LEARNING_RATE

# --- vocabularies -----------------------------------------------------------------------
PRESETS = tuple(sorted(_presets.PRESETS))
WHEELS = ("bronze", "cast_iron")
SWEEP_MODES = ("grid", "zip")
GAMMA_MAX = 1.0  # above it the scheme's numerical damping swamps the drive's

DEG_SUFFIX = "_deg"
RPM_SUFFIX = "_rpm"
MOTOR_POWER = "motor_power"  # W, the [params] alternative to motor_torque

TOP_LEVEL_KEYS = ("preset", "wheel", "formulation", "contact")
SECTIONS = ("params", "fluctuation", "simulation", "sweep", "tune")
SIMULATION_KEYS = ("t_end", "dt", "settle_time", "dofs", "every", "gamma", "beta")
SWEEP_KEYS = ("mode", "metrics", "values", "response")
TUNE_KEYS = ("channel", "parameters", "iterations", "learning_rate", "bounds", "response", "uncertain", "statistic",
             "k", "quantile", "samples", "seed")

# Fields of the shapes whose default is the preset's contact ratio.


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names the file, key and value.

    ``source`` is the file name (or ``"<dict>"``), ``key`` the key path such as
    ``"params.k_g"`` (``None`` for a problem of the whole file).
    """

    def __init__(self, message: str, *, source: str | None = None, key: str | None = None):
        super().__init__(message)
        self.source = source
        self.key = key


# --- the configuration objects ----------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SimulationConfig:
    """[simulation]: time span, step, reductions window, kept histories, Newmark constants.

    Build it through :func:`wormjax._app.config_reader.from_dict` to have it checked; the defaults are the module's
    ``DEFAULT_*`` constants at the time of construction. ``settle_time`` None (left out)
    is :func:`wormjax._defaults.settle_time` of t_end (read it as :attr:`settle`).
    """

    t_end: float = dataclasses.field(default_factory=lambda: DEFAULT_T_END)
    dt: float = dataclasses.field(default_factory=lambda: DEFAULT_DT)
    settle_time: float | None = None
    dofs: tuple[str, ...] = dataclasses.field(default_factory=lambda: tuple(DEFAULT_DOFS))
    every: int = dataclasses.field(default_factory=lambda: DEFAULT_EVERY)
    gamma: float = dataclasses.field(default_factory=lambda: DEFAULT_GAMMA)
    beta: float = dataclasses.field(default_factory=lambda: DEFAULT_BETA)

    @property
    def n_steps(self) -> int:
        """Number of time steps to reach ``t_end`` (rounded to the nearest integer)."""
        return int(round(self.t_end / self.dt))

    @property
    def settle(self) -> float:
        """The settling time in force (s): the one given, else the rule of t_end."""
        return _defaults.settle_time(self.t_end, self.settle_time)

    def to_dict(self) -> dict:
        """The table as written back to TOML; a settling time left out stays out, so the
        file follows a later t_end."""
        out = dict(t_end=self.t_end, dt=self.dt, settle_time=self.settle_time, dofs=list(self.dofs),
                   every=self.every, gamma=self.gamma, beta=self.beta)
        if self.settle_time is None:
            del out["settle_time"]
        return out


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """[sweep]: ``values`` is a tuple of (Params field, tuple of SI values) in file order."""

    values: tuple[tuple[str, tuple[float, ...]], ...]
    mode: str = DEFAULT_SWEEP_MODE
    metrics: tuple[str, ...] = DEFAULT_SWEEP_METRICS
    response: str = DEFAULT_RESPONSE

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.values)

    def points(self) -> list[dict[str, float]]:
        """The parameter overrides of every run: the outer product ("grid", the first key
        varying slowest) or the i-th value of every list ("zip")."""
        names = self.names
        columns = [vals for _, vals in self.values]
        combos = itertools.product(*columns) if self.mode == "grid" else zip(*columns)
        return [dict(zip(names, combo)) for combo in combos]

    @property
    def size(self) -> int:
        lengths = [len(vals) for _, vals in self.values]
        return math.prod(lengths) if self.mode == "grid" else (lengths[0] if lengths else 0)

    def to_dict(self) -> dict:
        return dict(mode=self.mode, metrics=list(self.metrics), response=self.response,
                    values={name: list(vals) for name, vals in self.values})


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """[tune]: ``bounds`` is a tuple of (Params field, (low, high)) in SI, in file order."""

    channel: str
    parameters: tuple[str, ...]
    iterations: int = DEFAULT_TUNE_ITERATIONS
    learning_rate: float = DEFAULT_LEARNING_RATE
    bounds: tuple[tuple[str, tuple[float, float]], ...] = ()
    response: str = DEFAULT_RESPONSE
    uncertain: tuple[tuple[str, tuple[float, float]], ...] = ()   # robust tuning where not empty
    statistic: str = "mean"
    k: float = 2.0
    quantile: float = 0.9
    samples: int = 16
    seed: int = 0

    def bounds_dict(self) -> dict[str, tuple[float, float]]:
        return dict(self.bounds)

    def to_dict(self) -> dict:
        out = dict(channel=self.channel, parameters=list(self.parameters), iterations=self.iterations,
                   learning_rate=self.learning_rate, response=self.response,
                   bounds={name: [lo, hi] for name, (lo, hi) in self.bounds})
        if self.uncertain:   # the statistic's keys belong to robust tuning only
            out.update(uncertain={name: [lo, hi] for name, (lo, hi) in self.uncertain}, statistic=self.statistic,
                       k=self.k, quantile=self.quantile, samples=self.samples, seed=self.seed)
        return out


@dataclasses.dataclass(frozen=True, eq=False)
class Config:
    """A checked run configuration. Equality compares every value (``source`` excluded).

    ``params`` is the preset with the [params] overrides and the [fluctuation] shape.
    """

    params: Params
    formulation: str = DEFAULT_FORMULATION
    contact: str = "linear"
    preset: str = DEFAULT_PRESET
    wheel: str = DEFAULT_WHEEL
    simulation: SimulationConfig = dataclasses.field(default_factory=SimulationConfig)
    sweep: SweepConfig | None = None
    tune: TuneConfig | None = None
    source: str = "<dict>"

    @property
    def preset_options(self) -> dict:
        """Keyword options of :func:`wormjax.preset` for this configuration."""
        return dict(wheel=self.wheel)

    def _key(self):
        return (self.params.to_dict(), self.formulation, self.contact, self.preset, self.wheel,
                self.simulation, self.sweep, self.tune)

    def __eq__(self, other):
        if not isinstance(other, Config):
            return NotImplemented
        return self._key() == other._key()

    __hash__ = None


def resolve(config: Config) -> dict:
    """The complete configuration as a plain dict: every Params field in SI, the shape,
    every section with its defaults filled in. ``config_reader.from_dict(resolve(c)) == c``."""
    p = config.params
    out = dict(
        preset=config.preset,
        wheel=config.wheel,
        formulation=config.formulation,
        contact=config.contact,
        params={name: float(getattr(p, name)) for name in SCALAR_FIELDS},
        fluctuation=_fluctuation.to_config(p.fluctuation),
        simulation=config.simulation.to_dict(),
    )
    if config.sweep is not None:
        out["sweep"] = config.sweep.to_dict()
    if config.tune is not None:
        out["tune"] = config.tune.to_dict()
    return out


# --- writing TOML -------------------------------------------------------------------------


def plain_values(value):
    """numpy scalars and arrays as the Python values tomli-w writes."""
    if isinstance(value, Mapping):
        return {k: plain_values(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [plain_values(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
    if isinstance(value, np.generic):
        return value.item()
    return value


def dumps_toml(resolved: Mapping, *, header: str | None = None) -> str:
    """TOML text (tomli-w) of a nested dict of strings, numbers, booleans, arrays of those
    and tables (e.g. :func:`resolve`'s result); floats read back exactly, so
    ``tomllib.loads(dumps_toml(d)) == d`` for such dicts with list arrays.
    ``header``: text written first as ``#`` comment lines."""
    lines = [f"# {text}".rstrip() for text in header.splitlines()] if header else []
    return "\n".join(lines + [tomli_w.dumps(plain_values(resolved))]).rstrip("\n") + "\n"


# --- the file a user edits ----------------------------------------------------------------


def preset_params(config: Config) -> Params:
    """The parameters of the configuration's preset and wheel, before any [params] value."""
    return _presets.preset(config.preset, wheel=config.wheel)


def changes(config: Config) -> dict:
    """The parameters set apart from the preset and wheel.

    Returns:
        ``{field: (value, preset's value)}`` in SI, for every scalar field that differs
        from :func:`preset_params`, in the order of ``SCALAR_FIELDS``.
    """
    base = preset_params(config)
    out = {}
    for name in SCALAR_FIELDS:
        value, default = float(getattr(config.params, name)), float(getattr(base, name))
        if value != default:
            out[name] = (value, default)
    return out


def unit_note(name: str, value: float) -> str:
    """``"rad/s (1500 rpm)"``: a field's unit, with degrees or rpm beside rad and rad/s."""
    from wormjax._model.params import DEGREE, RPM, field_info

    unit = next(info["unit"] for info in field_info() if info["name"] == name)
    if unit == "rad":
        return f"rad ({value / DEGREE:.8g} deg)"
    if unit == "rad/s":
        return f"rad/s ({value / RPM:.8g} rpm)"
    return unit


def _line(key: str, value, comment: str = "") -> str:
    value = plain_values(value)
    if isinstance(value, list):   # on one line, as a user reads and edits it
        text = f"{key} = [" + ", ".join(tomli_w.dumps({"v": v}).split("=", 1)[1].strip() for v in value) + "]"
    else:
        text = tomli_w.dumps({key: value}).strip()
    return f"{text}  # {comment}" if comment else text


def dumps_config(config: Config, *, header: str | None = None) -> str:
    """The configuration as the TOML file a user edits: ``preset``, ``wheel``,
    ``formulation`` and ``contact``, then in [params] only the values that differ from
    that preset and wheel (each with its unit and the preset's value), every other
    resolved value as a comment with its unit, and the remaining sections in full.

    Changing the wheel or the preset in the file changes every value it does not set;
    loading the text back gives the same :class:`Config`.

    Args:
        config: the checked configuration.
        header: text written first as ``#`` comment lines.

    Returns:
        The TOML text.
    """
    lines = [f"# {text}".rstrip() for text in header.splitlines()] if header else []
    lines += ["# [params] sets only what differs from the preset and wheel; the lines commented out are",
              "# their values (SI), which follow a change of preset or wheel. A value set in [params]",
              "# replaces the preset's and the wheel's (the wheel sets only k_g).",
              _line("preset", config.preset, ", ".join(PRESETS)),
              _line("wheel", config.wheel, ", ".join(WHEELS) + "; sets k_g"),
              _line("formulation", config.formulation),
              _line("contact", config.contact), "", "[params]"]
    changed = changes(config)
    base = preset_params(config)
    for name in changed:
        value, default = changed[name]
        lines.append(_line(name, value, f"{unit_note(name, value)}; the preset's: {default!r}"))
    for name in SCALAR_FIELDS:
        if name not in changed:
            value = float(getattr(base, name))
            lines.append("# " + _line(name, value, unit_note(name, value)))
    shape = _fluctuation.to_config(config.params.fluctuation)
    preset_shape = _fluctuation.to_config(base.fluctuation)
    lines.append("")
    if shape != preset_shape:
        lines += [tomli_w.dumps({"fluctuation": plain_values(shape)}).strip()]
    else:
        lines += ["# [fluctuation]  (the preset's shape f(t), pairs in contact)"]
        lines += ["# " + _line(k, v) for k, v in plain_values(preset_shape).items()]
    units = dict(t_end="s", dt="s", settle_time="s", every="steps per kept sample")
    lines += ["", "[simulation]"]
    lines += [_line(k, v, units.get(k, "")) for k, v in config.simulation.to_dict().items()]
    rest = {}
    if config.sweep is not None:
        rest["sweep"] = config.sweep.to_dict()
    if config.tune is not None:
        rest["tune"] = config.tune.to_dict()
    if rest:
        lines += ["", tomli_w.dumps(plain_values(rest)).strip()]
    return "\n".join(lines) + "\n"
