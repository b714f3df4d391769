"""Reading a run configuration (TOML or a dict) into a checked :class:`wormjax._app.config.Config`.

Every key and value is checked before anything is built; the first problem raises a
:class:`wormjax._app.config.ConfigError` naming the section, the key and the value, with a
suggestion for a near-miss key. The format is :mod:`wormjax._app.config`'s docstring.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
import os
import re
import tomllib
from collections.abc import Mapping

import numpy as np
import tomli_w

from wormjax._model import contact as _contact
from wormjax._model import fluctuation as _fluctuation
from wormjax._model import params as _params
from wormjax._model import presets as _presets
from wormjax import _checks
from wormjax import _defaults
from wormjax._design import metrics as _metrics
from wormjax._design import tune as _tune
from wormjax._model.mesh import DOF_NAMES, FORMULATIONS
from wormjax._model.params import DEGREE, RPM, SCALAR_FIELDS, Params

from wormjax._app import config as _config

_SHAPE_FIELD_NAMES = sorted({f.name for cls in _fluctuation.SHAPES.values() for f in dataclasses.fields(cls)})
_LEVEL_FIELDS = ("contact_ratio", "mean_level", "level")
_FIELD_INFO = {info["name"]: info for info in _params.field_info()}

_MISSING = object()


def _type_name(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, numbers.Integral):
        return "an integer"
    if isinstance(value, numbers.Real):
        return "a float"
    if isinstance(value, (list, tuple)):
        return "an array"
    if isinstance(value, Mapping):
        return "a table"
    return f"a {type(value).__name__}"


def _toml_value(value) -> str:
    """A value as TOML writes it (arrays on one line)."""
    if isinstance(value, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(v) for v in _config.plain_values(value)) + "]"
    return tomli_w.dumps({"v": _config.plain_values(value)}).split("=", 1)[1].strip()


def _show(value) -> str:
    """A value as it would be written in the file (long arrays shortened)."""
    try:
        if isinstance(value, (list, tuple)) and len(value) > 8:
            head = ", ".join(_toml_value(v) for v in value[:6])
            return f"[{head}, ... ({len(value)} items)]"
        if isinstance(value, Mapping):
            return "{" + ", ".join(f"{k} = {_show(v)}" for k, v in value.items()) + "}"
        return _toml_value(value)
    except TypeError:
        return repr(value)


def _reword(message: str, name: str) -> str:
    """``"k_g must be > 0 (N/m), got -1.0"`` -> ``"must be > 0 (N/m)"`` (the value is shown
    separately); other messages unchanged."""
    match = re.match(rf"^(?:fluctuation\.)?{re.escape(name)} (must .*?)(?:, got .*)?$", message, re.S)
    return match.group(1) if match else message


def _suggest(key: str, known) -> str:
    match = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    return f"; did you mean {match[0]!r}?" if match else ""


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _is_integer(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


class _Reader:
    def __init__(self, source: str):
        self.source = source

    def fail(self, section: str, key: str | None, value, problem: str):
        if key is None:
            where = f"[{section}]" if section else "configuration"
            path = section or None
        else:
            where = (f"[{section}] " if section else "") + key
            path = f"{section}.{key}" if section else key
        if value is not _MISSING:
            where += f" = {_show(value)}"
        raise _config.ConfigError(f"config error in {self.source}: {where}: {problem}", source=self.source, key=path)

    def table(self, section: str, value) -> Mapping:
        if not isinstance(value, Mapping):
            where = section.rsplit(".", 1)
            parent, key = (where[0], where[1]) if len(where) == 2 else ("", section)
            self.fail(parent, key, value, f"must be a table ([{section}]), got {_type_name(value)}")
        return value

    def keys(self, section: str, table: Mapping, allowed, hints: dict | None = None) -> None:
        allowed = list(allowed)
        for key, value in table.items():
            if key in allowed:
                continue
            problem = "unknown key"
            if hints and key in hints:
                problem += "; " + hints[key]
            else:
                problem += _suggest(key, allowed)
                if len(allowed) <= 12:
                    problem += f" (known keys: {', '.join(allowed)})"
            self.fail(section, key, value, problem)

    def number(self, section, key, value, unit: str | None = None) -> float:
        if not _is_number(value):
            unit_text = f" ({unit})" if unit and unit != "-" else ""
            self.fail(section, key, value, f"must be a number{unit_text}, got {_type_name(value)}")
        return float(value)

    def finite(self, section, key, value, unit: str | None = None) -> float:
        x = self.number(section, key, value, unit)
        if not math.isfinite(x):
            self.fail(section, key, value, "must be finite")
        return x

    def integer(self, section, key, value) -> int:
        if not _is_integer(value):
            self.fail(section, key, value, f"must be an integer, got {_type_name(value)}")
        return int(value)

    def string(self, section, key, value, choices=None, what: str = "value") -> str:
        if not isinstance(value, str):
            self.fail(section, key, value, f"must be a string, got {_type_name(value)}")
        if choices is not None and value not in choices:
            self.fail(section, key, value,
                      f"unknown {what}{_suggest(value, choices)} (known: {', '.join(choices)})")
        return value

    def array(self, section, key, value) -> list:
        if not isinstance(value, (list, tuple)):
            self.fail(section, key, value, f"must be an array, got {_type_name(value)}")
        if len(value) == 0:
            self.fail(section, key, value, "must not be empty")
        return list(value)

    def strings(self, section, key, value, choices=None, what: str = "name") -> tuple[str, ...]:
        items = self.array(section, key, value)
        for i, item in enumerate(items):
            if not isinstance(item, str):
                self.fail(section, key, value, f"item {i} = {_show(item)} must be a string, got {_type_name(item)}")
            if choices is not None and item not in choices:
                self.fail(section, key, value,
                          f"unknown {what} {item!r}{_suggest(item, choices)} (known: {', '.join(choices)})")
        duplicates = sorted({item for item in items if items.count(item) > 1})
        if duplicates:
            self.fail(section, key, value, f"{duplicates[0]!r} is given twice")
        return tuple(items)

    def numbers(self, section, key, value, unit: str | None = None) -> list[float]:
        items = self.array(section, key, value)
        out = []
        for i, item in enumerate(items):
            if not _is_number(item):
                unit_text = f" ({unit})" if unit and unit != "-" else ""
                self.fail(section, key, value, f"item {i} = {_show(item)} must be a number{unit_text}, "
                                               f"got {_type_name(item)}")
            out.append(float(item))
        return out


def _param_key(key: str):
    """(field, scale, unit as written) of a [params]-style key, or None."""
    if key in SCALAR_FIELDS:
        return key, None, _FIELD_INFO[key]["unit"]
    for suffix, unit, scale in ((_config.DEG_SUFFIX, "rad", DEGREE), (_config.RPM_SUFFIX, "rad/s", RPM)):
        base = key[: -len(suffix)]
        if key.endswith(suffix) and base in SCALAR_FIELDS and _FIELD_INFO[base]["unit"] == unit:
            return base, scale, suffix[1:]
    return None


def _param_keys() -> list[str]:
    keys = list(SCALAR_FIELDS)
    for name in SCALAR_FIELDS:
        unit = _FIELD_INFO[name]["unit"]
        if unit == "rad":
            keys.append(name + _config.DEG_SUFFIX)
        elif unit == "rad/s":
            keys.append(name + _config.RPM_SUFFIX)
    return keys


def _param_hint(key: str) -> str | None:
    """Why a key is not a parameter, for keys that are close to being one."""
    if key == "fluctuation" or key in _SHAPE_FIELD_NAMES:
        return "the mesh fluctuation is set in the [fluctuation] section"
    for suffix, unit in ((_config.DEG_SUFFIX, "rad"), (_config.RPM_SUFFIX, "rad/s")):
        base = key[: -len(suffix)]
        if key.endswith(suffix) and base in SCALAR_FIELDS:
            return (f"{base} is in {_FIELD_INFO[base]['unit']}; the suffix {suffix} is only for "
                    f"fields in {unit}")
    return None


def _check_param(reader, section, key, raw, base: Params, field: str, x: float, scale, *,
                 prefix: str = "") -> None:
    """Run params.validate on ``base`` with ``field = x`` and re-raise with the key path."""
    try:
        _params.validate(dataclasses.replace(base, **{field: x}))
    except ValueError as err:
        problem = _reword(str(err), field)
        if scale is not None:
            problem += f" (that is {field} = {x!r} {_FIELD_INFO[field]['unit']})"
        reader.fail(section, key, raw, prefix + problem)


def _read_param_values(reader, section: str, table: Mapping, base: Params, *, arrays: bool,
                       allow_power: bool):
    """Parse a table of parameter keys -> {field: (key, raw, converted)} with duplicate and
    unknown-key checks; ``arrays``: values are lists of numbers."""
    allowed = _param_keys() + ([_config.MOTOR_POWER] if allow_power else [])
    hints = {k: h for k in table if (h := _param_hint(k)) is not None}
    if not allow_power and _config.MOTOR_POWER in table:
        hints[_config.MOTOR_POWER] = "give motor_torque (N m) here"
    reader.keys(section, table, allowed, hints)
    out: dict = {}
    for key, raw in table.items():
        if key == _config.MOTOR_POWER:
            continue
        field, scale, unit = _param_key(key)
        if field in out:
            other_key, other_raw, _, _ = out[field]
            reader.fail(section, key, raw, f"{other_key} = {_show(other_raw)} is also given; "
                                           f"give only one of {other_key} and {key}")
        if arrays:
            values = reader.numbers(section, key, raw, unit)
            converted = [v if scale is None else v * scale for v in values]
        else:
            x = reader.number(section, key, raw, unit)
            converted = x if scale is None else x * scale
        out[field] = (key, raw, converted, scale)
    return out


def _read_params(reader: _Reader, table, base: Params) -> Params:
    table = reader.table("params", table)
    entries = _read_param_values(reader, "params", table, base, arrays=False, allow_power=True)
    for field, (key, raw, x, scale) in entries.items():
        _check_param(reader, "params", key, raw, base, field, x, scale)
    overrides = {field: x for field, (_, _, x, _) in entries.items()}
    if _config.MOTOR_POWER in table:
        raw = table[_config.MOTOR_POWER]
        if "motor_torque" in entries:
            reader.fail("params", _config.MOTOR_POWER, raw, f"motor_torque = {_show(entries['motor_torque'][1])} is "
                                                    "also given; give only one of motor_torque and motor_power")
        power = reader.finite("params", _config.MOTOR_POWER, raw, "W")
        if power < 0.0:
            reader.fail("params", _config.MOTOR_POWER, raw, "must be >= 0 (W)")
        speed = overrides.get("worm_speed", float(base.worm_speed))
        overrides["motor_torque"] = power / speed
        _check_param(reader, "params", _config.MOTOR_POWER, raw, base, "motor_torque", overrides["motor_torque"], 1.0)
    new = dataclasses.replace(base, **overrides)
    try:
        return _params.validate(new)
    except ValueError as err:  # per-field checks passed; kept for checks across fields
        reader.fail("params", None, _MISSING, str(err))


def _read_fluctuation(reader: _Reader, table, base: Params):
    table = reader.table("fluctuation", table)
    kinds = sorted(_fluctuation.SHAPES)
    if "kind" not in table:
        reader.fail("fluctuation", "kind", _MISSING, f"missing (required): one of {', '.join(kinds)}")
    kind = reader.string("fluctuation", "kind", table["kind"], kinds, what="fluctuation kind")
    fields = dataclasses.fields(_fluctuation.SHAPES[kind])
    reader.keys("fluctuation", table, ["kind"] + [f.name for f in fields])
    scalar = {f.name: f for f in fields if f.default is not dataclasses.MISSING}
    arrays = [f.name for f in fields if f.name not in scalar]
    preset_level = float(base.fluctuation.mean())
    values = {}
    for name, f in scalar.items():
        if name in table:
            values[name] = reader.number("fluctuation", name, table[name])
        else:
            values[name] = preset_level if name in _LEVEL_FIELDS else float(f.default)
    given = [name for name in arrays if name in table]
    for name in given:
        values[name] = reader.numbers("fluctuation", name, table[name])
    for name in arrays:
        if name in given:
            continue
        if not given:
            reader.fail("fluctuation", name, _MISSING, f"missing (required for kind {kind!r})")
        values[name] = [0.0] * len(values[given[0]])
    try:
        shape = _fluctuation.from_config(kind, **values)
    except ValueError as err:
        message = str(err)
        match = re.match(r"^fluctuation\.(\w+) must ", message)
        if match and match.group(1) in table:
            name = match.group(1)
            reader.fail("fluctuation", name, table[name], _reword(message, name))
        reader.fail("fluctuation", "kind", kind, message)
    low, _ = shape.extremes()
    if float(low) < 0.0:
        reader.fail("fluctuation", "kind", kind,
                    f"f(t) counts the pairs in contact and must stay >= 0; its minimum is {float(low)!r}")
    return shape


def _read_simulation(reader: _Reader, table) -> _config.SimulationConfig:
    s = "simulation"
    table = reader.table(s, {} if table is _MISSING else table)
    reader.keys(s, table, _config.SIMULATION_KEYS)
    defaults = _config.SimulationConfig()

    def get(key, read):
        return read(s, key, table[key]) if key in table else getattr(defaults, key)

    def check(key, value, fn):
        # the integrator's own check, so that what passes here runs
        try:
            return fn()
        except (TypeError, ValueError) as err:
            reader.fail(s, key, table.get(key, value), _reword(str(err), key))

    t_end = get("t_end", lambda *a: reader.finite(*a, "s"))
    if not t_end > 0.0:
        reader.fail(s, "t_end", table["t_end"], "must be > 0 (s)")
    dt = get("dt", lambda *a: reader.finite(*a, "s"))
    if not dt > 0.0:
        reader.fail(s, "dt", table["dt"], "must be > 0 (s)")
    if not dt <= t_end:
        reader.fail(s, "dt", table.get("dt", dt), f"must be <= t_end = {t_end!r} (s)")
    settle = None
    if "settle_time" in table:
        settle = reader.finite(s, "settle_time", table["settle_time"])
        if not settle >= 0.0:
            reader.fail(s, "settle_time", table["settle_time"], "must be >= 0 (s)")
        if not settle < t_end:
            reader.fail(s, "settle_time", table["settle_time"],
                        f"must be < t_end = {t_end!r} (s) so that something is left to reduce "
                        f"(leave it out for min({_defaults.SETTLE_TIME:g} s, t_end / "
                        f"{1 / _defaults.SETTLE_FRACTION:g}))")
    dofs = get("dofs", lambda sec, key, v: reader.strings(sec, key, v, DOF_NAMES, what="DOF"))
    every = get("every", reader.integer)
    if not every >= 1:
        reader.fail(s, "every", table["every"], "must be >= 1")
    gamma = get("gamma", reader.finite)
    beta = get("beta", reader.finite)
    check("gamma", gamma, lambda: _checks.scheme(gamma, _defaults.BETA))
    check("beta", beta, lambda: _checks.scheme(_defaults.GAMMA, beta))
    if not gamma <= _config.GAMMA_MAX:
        reader.fail(s, "gamma", table.get("gamma", gamma), f"must be in [0.5, {_config.GAMMA_MAX}]")
    return _config.SimulationConfig(t_end=t_end, dt=dt, settle_time=settle, dofs=tuple(dofs), every=every,
                            gamma=gamma, beta=beta)


def _read_sweep(reader: _Reader, table, base: Params) -> _config.SweepConfig:
    s = "sweep"
    table = reader.table(s, table)
    reader.keys(s, table, _config.SWEEP_KEYS)
    mode = reader.string(s, "mode", table["mode"], _config.SWEEP_MODES, what="mode") if "mode" in table \
        else _config.DEFAULT_SWEEP_MODE
    response = reader.string(s, "response", table["response"], _metrics.RESPONSES, what="response") \
        if "response" in table else _config.DEFAULT_RESPONSE
    metrics = tuple(_config.DEFAULT_SWEEP_METRICS)
    if "metrics" in table:
        metrics = reader.strings(s, "metrics", table["metrics"])
        for name in metrics:
            try:
                _metrics.parse(name)
            except (TypeError, ValueError) as err:
                reader.fail(s, "metrics", table["metrics"], str(err))
    if "values" not in table:
        reader.fail(s, "values", _MISSING, "missing (required): give [sweep.values] with at least one "
                                           "parameter, e.g. mu = [0.05, 0.06]")
    values_table = reader.table("sweep.values", table["values"])
    if not values_table:
        reader.fail(s, "values", values_table, "must name at least one parameter, e.g. mu = [0.05, 0.06]")
    entries = _read_param_values(reader, "sweep.values", values_table, base, arrays=True, allow_power=False)
    for field, (key, raw, converted, scale) in entries.items():
        for i, x in enumerate(converted):
            _check_param(reader, "sweep.values", key, raw, base, field, x, scale,
                         prefix=f"item {i} = {_show(raw[i])}: ")
    if mode == "zip":
        lengths = {entries[f][0]: len(entries[f][2]) for f in entries}
        if len(set(lengths.values())) > 1:
            text = ", ".join(f"{k}: {n}" for k, n in lengths.items())
            reader.fail(s, "mode", "zip", f"needs arrays of equal length in [sweep.values], got {text}")
    values = tuple((field, tuple(converted)) for field, (_, _, converted, _) in entries.items())
    return _config.SweepConfig(values=values, mode=mode, metrics=metrics, response=response)


def _read_tune(reader: _Reader, table, params: Params) -> _config.TuneConfig:
    s = "tune"
    table = reader.table(s, table)
    reader.keys(s, table, _config.TUNE_KEYS)
    if "channel" not in table:
        reader.fail(s, "channel", _MISSING, "missing (required): the DOF whose peak is minimised, "
                                            f"one of {', '.join(DOF_NAMES)}")
    channel = reader.string(s, "channel", table["channel"], DOF_NAMES, what="DOF")
    if "parameters" not in table:
        reader.fail(s, "parameters", _MISSING, 'missing (required): the Params fields to tune, e.g. ["k_w"]')
    parameters = reader.strings(s, "parameters", table["parameters"], SCALAR_FIELDS, what="parameter")
    iterations = (reader.integer(s, "iterations", table["iterations"]) if "iterations" in table
                  else _config.DEFAULT_TUNE_ITERATIONS)
    if not iterations >= 1:
        reader.fail(s, "iterations", table["iterations"], "must be >= 1")
    lr = reader.finite(s, "learning_rate", table["learning_rate"]) if "learning_rate" in table \
        else _config.DEFAULT_LEARNING_RATE
    if not lr > 0.0:
        reader.fail(s, "learning_rate", table["learning_rate"], "must be > 0")
    bounds = []
    if "bounds" in table:
        bounds_table = reader.table("tune.bounds", table["bounds"])
        entries = _read_param_values(reader, "tune.bounds", bounds_table, params, arrays=True, allow_power=False)
        for field, (key, raw, converted, scale) in entries.items():
            if field not in parameters:
                reader.fail("tune.bounds", key, raw, f"{field} is not in [tune] parameters "
                                                     f"({', '.join(parameters)})")
            if len(converted) != 2:
                reader.fail("tune.bounds", key, raw, f"must be [low, high], got {len(converted)} items")
            for i, x in enumerate(converted):
                try:
                    _params.validate(dataclasses.replace(params, **{field: x}))
                except ValueError as err:
                    reader.fail("tune.bounds", key, raw, f"item {i} = {_show(raw[i])}: {_reword(str(err), field)}")
            low, high = converted
            if not low < high:
                reader.fail("tune.bounds", key, raw, "must be [low, high] with low < high")
            start = float(getattr(params, field))
            if not low <= start <= high:
                reader.fail("tune.bounds", key, raw,
                            f"the starting value {field} = {start!r} {_FIELD_INFO[field]['unit']} "
                            "is outside the bounds")
            bounds.append((field, (low, high)))
    response = reader.string(s, "response", table["response"], _metrics.RESPONSES, what="response") \
        if "response" in table else _config.DEFAULT_RESPONSE
    robust = _read_robust(reader, table, params, parameters)
    return _config.TuneConfig(channel=channel, parameters=parameters, iterations=iterations, learning_rate=lr,
                      bounds=tuple(bounds), response=response, **robust)


def _read_robust(reader: _Reader, table, params: Params, parameters) -> dict:
    """[tune.uncertain] and the statistic's keys of [tune] (robust tuning)."""
    s = "tune"
    out = {}
    uncertain = []
    if "uncertain" in table:
        entries = _read_param_values(reader, "tune.uncertain", reader.table("tune.uncertain", table["uncertain"]),
                                     params, arrays=True, allow_power=False)
        for field, (key, raw, converted, _) in entries.items():
            if field in parameters:
                reader.fail("tune.uncertain", key, raw, f"{field} is tuned ([tune] parameters): it cannot be uncertain")
            if len(converted) != 2 or not converted[0] < converted[1]:
                reader.fail("tune.uncertain", key, raw, "must be [low, high] with low < high")
            for i, x in enumerate(converted):
                try:
                    _params.validate(dataclasses.replace(params, **{field: x}))
                except ValueError as err:
                    reader.fail("tune.uncertain", key, raw, f"item {i} = {_show(raw[i])}: {_reword(str(err), field)}")
            uncertain.append((field, (converted[0], converted[1])))
        out["uncertain"] = tuple(uncertain)
    if "statistic" in table:
        out["statistic"] = reader.string(s, "statistic", table["statistic"], _tune.STATISTICS, what="statistic")
    if "k" in table:
        out["k"] = reader.finite(s, "k", table["k"])
    if "quantile" in table:
        out["quantile"] = reader.finite(s, "quantile", table["quantile"])
    for key in ("samples", "seed"):
        if key in table:
            out[key] = reader.integer(s, key, table[key])
    given = [k for k in ("statistic", "k", "quantile", "samples", "seed") if k in table]
    if not uncertain:
        if given:
            reader.fail(s, given[0], table[given[0]], "applies to robust tuning: give [tune.uncertain] too")
        return out
    try:   # the objective's own checks, so that what passes here runs
        _tune.RobustObjective(dict(uncertain), **{k: v for k, v in out.items() if k != "uncertain"}).check()
    except ValueError as err:
        key = str(err).split(" ", 1)[0]
        reader.fail(s, key, table.get(key), str(err))
    return out


def from_dict(data: Mapping, source: str = "<dict>") -> _config.Config:
    """Check a configuration given as a dict (as read from TOML) and build the :class:`_config.Config`.

    Raises :class:`_config.ConfigError` at the first problem.
    """
    reader = _Reader(source)
    if not isinstance(data, Mapping):
        reader.fail("", None, data, f"must be a table, got {_type_name(data)}")
    known = list(_config.TOP_LEVEL_KEYS) + list(_config.SECTIONS)
    for key, value in data.items():
        if key in known:
            continue
        if isinstance(value, Mapping):
            match = difflib.get_close_matches(key, _config.SECTIONS, n=1, cutoff=0.6)
            hint = f"; did you mean [{match[0]}]?" if match else ""
            reader.fail(key, None, _MISSING, f"unknown section{hint} (known sections: "
                                             f"{', '.join(_config.SECTIONS)})")
        reader.fail("", key, value, f"unknown key{_suggest(key, known)} (known: {', '.join(known)})")
    for key in _config.SECTIONS:
        if key in data and not isinstance(data[key], Mapping):
            reader.fail("", key, data[key], f"must be a table ([{key}]), got {_type_name(data[key])}")

    preset = reader.string("", "preset", data["preset"], _config.PRESETS, what="preset") if "preset" in data \
        else _config.DEFAULT_PRESET
    wheel = reader.string("", "wheel", data["wheel"], _config.WHEELS, what="wheel material") if "wheel" in data \
        else _config.DEFAULT_WHEEL
    formulation = (reader.string("", "formulation", data["formulation"], FORMULATIONS, what="formulation")
                   if "formulation" in data else _config.DEFAULT_FORMULATION)
    try:
        base = _presets.preset(preset, wheel=wheel)
    except ValueError as err:
        reader.fail("", "preset", preset, str(err))

    contact = (reader.string("", "contact", data["contact"], _contact.LAWS, what="contact law")
               if "contact" in data else "linear")
    params = _read_params(reader, data["params"], base) if "params" in data else base
    if contact != "backlash" and float(params.backlash) != float(base.backlash):
        reader.fail("params", "backlash", float(params.backlash),
                    f"is used only with contact = \"backlash\" (here contact = \"{contact}\"); set "
                    f"contact = \"backlash\" or leave backlash out")
    if "fluctuation" in data:
        params = dataclasses.replace(params, fluctuation=_read_fluctuation(reader, data["fluctuation"], base))
    simulation = _read_simulation(reader, data.get("simulation", _MISSING))
    sweep = _read_sweep(reader, data["sweep"], params) if "sweep" in data else None
    tune = _read_tune(reader, data["tune"], params) if "tune" in data else None
    return _config.Config(params=params, formulation=formulation, contact=contact, preset=preset, wheel=wheel,
                  simulation=simulation, sweep=sweep, tune=tune, source=source)


def read_toml(path) -> dict:
    """The raw table of a TOML file; an unreadable file or bad syntax is a :class:`_config.ConfigError`."""
    source = os.fspath(path)
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except OSError as err:
        raise _config.ConfigError(f"config error in {source}: cannot read the file: {err.strerror or err}",
                          source=source) from None
    except tomllib.TOMLDecodeError as err:
        raise _config.ConfigError(f"config error in {source}: TOML syntax error: {err}", source=source) from None
    except UnicodeDecodeError as err:
        raise _config.ConfigError(f"config error in {source}: the file is not UTF-8 text ({err.reason} at byte "
                          f"{err.start})", source=source) from None


def load(path) -> _config.Config:
    """Read and check a TOML configuration file; every problem is a :class:`_config.ConfigError`."""
    return from_dict(read_toml(path), source=os.fspath(path))
