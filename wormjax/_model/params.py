"""The parameter pytree of the 14-DOF worm gear drive, its validation and unit helpers.

Every field is SI (m, kg, N, s, rad) and every leaf a float, so ``jax.vmap`` and
``jax.grad`` reach each of them. Degrees and rpm are accepted only at the edges
(presets, configuration files), through :data:`DEGREE`, :data:`ARCMINUTE`, :data:`RPM`.

Axes (as in the paper): the worm turns about Y, the wheel about X, Z is the line of
centres. Block 1 is the worm with its shaft and bearing 1, driven by the motor; block 2
the wheel with its shaft and bearing 2, driving the receiver.

Example:
    >>> import wormjax
    >>> p = wormjax.paper_preset().replace(mu=0.06)
    >>> float(p.mu)
    0.06
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from wormjax._model import fluctuation as _fluctuation

DEGREE = math.pi / 180.0
ARCMINUTE = DEGREE / 60.0
RPM = 2.0 * math.pi / 60.0

# Kinds of check applied to a field's value by validate().
_POSITIVE = "positive"
_NONNEGATIVE = "nonnegative"
_ANGLE = "angle"  # strictly between 0 and 90 degrees
_FINITE = "finite"


def _field(unit: str, doc: str, check: str = _POSITIVE, length_power: int = 0):
    """A parameter field: ``unit`` for the docs, ``check`` what validate() demands, and
    ``length_power`` the exponent of length in the unit written in base units (kg, m, s):
    N/m = kg/s^2 has 0, N m/rad = kg m^2/s^2 has 2. The unit-scaling tests use it."""
    return dataclasses.field(
        metadata=dict(unit=unit, doc=doc, check=check, length_power=length_power)
    )


@dataclasses.dataclass(frozen=True)
class Params:
    """All parameters of the drive. Build one with a preset and change it with ``replace``."""

    # --- geometry -------------------------------------------------------------------
    module: float = _field("m", "axial module of the worm (transverse module of the wheel)", length_power=1)
    worm_starts: float = _field("-", "number of worm threads z1")
    wheel_teeth: float = _field("-", "number of wheel teeth z2")
    worm_pitch_radius: float = _field("m", "R_w, worm pitch radius; moment arm of the worm in (7)-(9)", length_power=1)
    wheel_pitch_radius: float = _field("m", "R_g, wheel pitch radius; moment arm of the wheel in (14)-(16)", length_power=1)
    lead_angle: float = _field("rad", "lambda, worm lead angle at the pitch radius", _ANGLE)
    pressure_angle: float = _field("rad", "phi, the pressure angle of the force projections (1)-(3)", _ANGLE)
    normal_pressure_angle: float = _field("rad", "normal pressure angle; only checked against phi and lambda", _ANGLE)
    lead: float = _field("m", "worm lead (axial advance per turn)", length_power=1)
    # --- contact point of the literal mesh route (22)-(31); unused by the consistent mesh
    contact_offset_worm: float = _field("m", "l_w of (22)-(31): the worm's arm in (22)", _NONNEGATIVE, 1)
    contact_offset_wheel: float = _field("m", "l_g of (27)-(31)", _NONNEGATIVE, 1)
    profile_shift_worm: float = _field("m", "p_w of (26)-(31)", _FINITE, 1)
    profile_shift_wheel: float = _field("m", "p_g of (27)-(31)", _FINITE, 1)
    contact_angle: float = _field("rad", "gamma of (26)-(31)", _FINITE)
    worm_base_radius: float = _field("m", "R_bw of (28)-(31)", length_power=1)
    wheel_base_radius: float = _field("m", "R_bg of (28)-(31)", length_power=1)
    # --- bearing and shaft stiffnesses -------------------------------------------------
    k_x1: float = _field("N/m", "worm bearing, radial (X)")
    k_y1: float = _field("N/m", "worm shaft, axial (Y)")
    k_z1: float = _field("N/m", "worm bearing, radial (Z)")
    k_x2: float = _field("N/m", "wheel shaft, axial (X)")
    k_y2: float = _field("N/m", "wheel bearing, radial (Y)")
    k_z2: float = _field("N/m", "wheel bearing, radial (Z)")
    k_wx: float = _field("N m/rad", "worm bearing tilting about X", length_power=2)
    k_wz: float = _field("N m/rad", "worm bearing tilting about Z", length_power=2)
    k_gy: float = _field("N m/rad", "wheel bearing tilting about Y", length_power=2)
    k_gz: float = _field("N m/rad", "wheel bearing tilting about Z", length_power=2)
    k_wy: float = _field("N m/rad", "worm-motor shaft torsion", length_power=2)
    k_gx: float = _field("N m/rad", "wheel-receiver shaft torsion", length_power=2)
    # --- teeth ----------------------------------------------------------------------------
    k_w: float = _field("N/m", "worm tooth stiffness of one pair, (18)")
    k_g: float = _field("N/m", "wheel tooth stiffness of one pair, (19)")
    # --- masses and inertias -------------------------------------------------------------
    m1: float = _field("kg", "mass of block 1 (worm)")
    m2: float = _field("kg", "mass of block 2 (wheel)")
    I_wx: float = _field("kg m^2", "worm inertia about X (tilting)", length_power=2)
    I_wy: float = _field("kg m^2", "worm inertia about its axis Y", length_power=2)
    I_wz: float = _field("kg m^2", "worm inertia about Z (tilting)", length_power=2)
    I_gx: float = _field("kg m^2", "wheel inertia about its axis X", length_power=2)
    I_gy: float = _field("kg m^2", "wheel inertia about Y (tilting)", length_power=2)
    I_gz: float = _field("kg m^2", "wheel inertia about Z (tilting)", length_power=2)
    I_M: float = _field("kg m^2", "motor rotor inertia", length_power=2)
    I_R: float = _field("kg m^2", "receiver inertia", length_power=2)
    # --- friction, speed, load -------------------------------------------------------------
    mu: float = _field("-", "friction coefficient of the mesh, F_f = mu F_n", _NONNEGATIVE)
    worm_speed: float = _field("rad/s", "worm (motor) speed; sets the mesh frequency")
    motor_torque: float = _field(
        "N m", "motor torque magnitude; applied in the sense that presses the flank (F_n > 0)",
        _NONNEGATIVE, 2,
    )
    # --- damping --------------------------------------------------------------------------
    rayleigh_alpha: float = _field("1/s", "mass-proportional damping, C += alpha M", _NONNEGATIVE)
    rayleigh_beta: float = _field("s", "stiffness-proportional damping, C += beta K(mean f)", _NONNEGATIVE)
    mesh_damping_ratio: float = _field("-", "damping ratio of the mesh along its line of action", _NONNEGATIVE)
    modal_damping_ratio: float = _field(
        "-", "damping ratio added to every elastic mode of the mean-stiffness drive (rigid rotation free)",
        _NONNEGATIVE)
    # --- contact ---------------------------------------------------------------------------
    backlash: float = _field(
        "m", "normal backlash j_bn: the clearance along the normal before the back flanks touch "
        "(used by contact=\"backlash\")", _NONNEGATIVE, 1)
    # --- mesh stiffness fluctuation f(t) -------------------------------------------------
    fluctuation: object = dataclasses.field(
        default=None, metadata=dict(unit="-", doc="shape of f(t), see wormjax.fluctuation", check="shape", length_power=0)
    )

    def replace(self, **changes) -> "Params":
        """A new parameter set with ``changes`` (SI values), validated.

        Example:
            >>> import wormjax
            >>> p = wormjax.paper_preset().replace(k_g=0.35e8)
        """
        names = {f.name for f in dataclasses.fields(self)}
        for key in changes:
            if key not in names:
                raise ValueError(f"Params has no field {key!r}; fields: {', '.join(sorted(names))}")
        new = dataclasses.replace(self, **{k: _widened(v) for k, v in changes.items()})
        validate(new)
        return new

    def to_dict(self) -> dict:
        """Plain floats (and the fluctuation as a dict), e.g. for a configuration file."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = _fluctuation.to_config(value) if f.name == "fluctuation" else float(value)
        return out


def _widened(value):
    """A float16/float32 value as float64 (wormjax computes in float64, never casts down)."""
    dtype = getattr(value, "dtype", None)
    if dtype is not None and jnp.issubdtype(dtype, jnp.floating) and jnp.finfo(dtype).bits < 64:
        return jnp.asarray(value, dtype=jnp.float64)
    return value


FIELD_NAMES = tuple(f.name for f in dataclasses.fields(Params))
SCALAR_FIELDS = tuple(n for n in FIELD_NAMES if n != "fluctuation")

jax.tree_util.register_dataclass(Params, data_fields=list(FIELD_NAMES), meta_fields=[])


def field_info() -> list[dict]:
    """Name, unit, documentation and check of every field (the docs table is made from it)."""
    return [
        dict(name=f.name, unit=f.metadata["unit"], doc=f.metadata["doc"], check=f.metadata["check"],
             length_power=f.metadata["length_power"])
        for f in dataclasses.fields(Params)
    ]


def _is_tracer(value) -> bool:
    return isinstance(value, jax.core.Tracer)


def validate(params: Params) -> Params:
    """Raise ``ValueError`` naming the field and the value of the first bad entry.

    Traced values (inside jit/vmap/grad) are not checked: they were checked where the
    concrete set was built.
    """
    if not isinstance(params, Params):
        raise TypeError(f"expected wormjax.Params, got {type(params).__name__}")
    for f in dataclasses.fields(Params):
        value = getattr(params, f.name)
        check = f.metadata["check"]
        if check == "shape":
            if value is None or not isinstance(value, _fluctuation._Shape):
                raise ValueError(f"fluctuation must be a shape of wormjax.fluctuation, got {value!r}")
            value.validate()
            continue
        if not _is_tracer(value):
            _check_scalar(f, value)
    return params


_FIELDS = {f.name: f for f in dataclasses.fields(Params)}


def check_value(name: str, value) -> float:
    """One scalar field's value checked as :func:`validate` checks it (the checks are per
    field: a set whose every field passes is valid).

    Args:
        name: a scalar field of :class:`Params`. value: its concrete value.

    Returns:
        The value as a float; ValueError naming the field and the value otherwise.
    """
    if name not in _FIELDS or _FIELDS[name].metadata["check"] == "shape":
        raise ValueError(f"{name!r} is not a scalar field of Params")
    return _check_scalar(_FIELDS[name], value)


def _check_scalar(f, value) -> float:
    check = f.metadata["check"]
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiu" or arr.ndim != 0:
        raise ValueError(f"{f.name} must be a real number, got {value!r}")
    x = float(arr)
    if not math.isfinite(x):
        raise ValueError(f"{f.name} must be finite, got {x!r}")
    if check == _POSITIVE and not x > 0.0:
        raise ValueError(f"{f.name} must be > 0 ({f.metadata['unit']}), got {x!r}")
    if check == _NONNEGATIVE and not x >= 0.0:
        raise ValueError(f"{f.name} must be >= 0 ({f.metadata['unit']}), got {x!r}")
    if check == _ANGLE and not 0.0 < x < math.pi / 2:
        raise ValueError(
            f"{f.name} must be an angle strictly between 0 and pi/2 rad, got {x!r} rad "
            f"({x / DEGREE:.4g} deg)"
        )
    return x


def make(**values) -> Params:
    """Build a validated :class:`Params` from every field by name (floats in SI)."""
    missing = [n for n in FIELD_NAMES if n not in values]
    if missing:
        raise ValueError(f"missing parameter {missing[0]!r} (and {len(missing) - 1} more)" if len(missing) > 1
                         else f"missing parameter {missing[0]!r}")
    unknown = sorted(set(values) - set(FIELD_NAMES))
    if unknown:
        raise ValueError(f"Params has no field {unknown[0]!r}")
    converted = {k: (v if k == "fluctuation" else float(v)) for k, v in values.items()}
    return validate(Params(**converted))
