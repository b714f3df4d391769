"""Built-in parameter sets and the rules that derive what the paper does not give.

``paper``       Table 2 of the paper verbatim (its geometry is inconsistent, see
                :func:`wormjax.check_geometry`); every missing value derived by a rule below.
``consistent``  the same drive with geometry derived from module, starts, teeth, lead
                angle and pressure angle (so the wheel is 75 mm, the worm 21.6 mm in radius).

Rules for the values the paper leaves out (docs/model.md lists them with their numbers):
- worm: solid steel cylinder of radius R_w and length (11 + 0.06 z2) m (the usual face
  length of a single-start worm); m1 is its mass, I_wy = m1 R_w^2 / 2,
  I_wx = I_wz = m1 (3 R_w^2 + L^2) / 12;
- wheel: solid disc of radius R_g and face width 0.75 (2 R_w + 2 m) (three quarters of
  the worm's tip diameter); m2 its mass, I_gx = m2 R_g^2 / 2, I_gy = I_gz = m2 (3 R_g^2 + b^2) / 12;
- motor: 0.37 kW, four-pole, at the worm speed; rotor inertia 1.0e-3 kg m^2;
- receiver: inertia I_M (z2/z1)^2, i.e. matched to the motor through the speed ratio;
- contact ratio: the mid-plane rack formula of :func:`wormjax._model.geometry.mid_plane_contact_ratio`;
  f(t) rectangular (pairs in contact);
- literal-route contact point: l_w = R_w (the worm's arm in (22)), l_g = 0 (middle of the
  line of action), p_w = p_g = 0, gamma = 0, base radii R cos(phi);
- friction mu = 0.05 (the low end of the paper's range, below self-locking);
- backlash: the minimum normal backlash of ISO/TR 10064-2 for the module and the centre
  distance R_w + R_g (:func:`wormjax._model.geometry.minimum_backlash`; 0.111 mm for Table 2);
  it matters only with ``contact="backlash"``;
- damping: mesh damping ratio 0.05 along the line of action, Rayleigh beta = 1e-6 s
  (1 % of critical at the first bearing mode, 3.2 kHz; it damps the modes the mesh does
  not reach, so the default drive is strictly Floquet-stable), no alpha (it would brake
  the free rotation).
"""

from __future__ import annotations

import dataclasses
import math

from wormjax._model import fluctuation as _fluctuation
from wormjax._model import geometry as _geometry
from wormjax._model.params import ARCMINUTE, DEGREE, RPM, Params, make


@dataclasses.dataclass(frozen=True)
class Material:
    name: str
    density: float  # kg/m^3
    tooth_stiffness: float  # N/m, one tooth of one pair, as the paper uses it


MATERIALS = {
    "steel": Material("steel S45C", 7850.0, 1.0e8),
    "bronze": Material("bronze CAC702", 7600.0, 0.5e8),
    "cast_iron": Material("cast iron FC200", 7200.0, 0.35e8),
}

MOTOR_POWER = 370.0  # W
MOTOR_INERTIA = 1.0e-3  # kg m^2
DEFAULT_MU = 0.05
DEFAULT_MESH_DAMPING_RATIO = 0.05
DEFAULT_RAYLEIGH_BETA = 1.0e-6  # s
# The paper names friction as the only damping; the presets add none per mode (docs/model.md
# section 3 shows the operating state with modal damping).
DEFAULT_MODAL_DAMPING_RATIO = 0.0

# Table 2 of the paper, with the repeated labels read as in MODEL_NOTES note 3.
TABLE_2 = dict(
    module=3e-3,
    worm_starts=1.0,
    wheel_teeth=50.0,
    worm_pitch_radius=8e-3,
    wheel_pitch_radius=25e-3,
    worm_speed=1500 * RPM,
    k_x1=1e8, k_z1=1e8, k_y1=2.5e8,
    k_y2=1e8, k_z2=1e8, k_x2=2.5e8,
    k_wx=4e7, k_wz=4e7, k_gy=4e7, k_gz=4e7,
    k_wy=8.4e5, k_gx=8.4e5,
    k_w=1e8, k_g=0.5e8,
    pressure_angle=20 * DEGREE,
    lead_angle=3 * DEGREE + 58 * ARCMINUTE,
    normal_pressure_angle=14 * DEGREE + 33 * ARCMINUTE,
    lead=9.4e-3,
)


def _material(name: str) -> Material:
    if name not in MATERIALS:
        raise ValueError(f"unknown material {name!r}; known: {', '.join(sorted(MATERIALS))}")
    return MATERIALS[name]


def derived_values(*, module, worm_starts, wheel_teeth, worm_pitch_radius, wheel_pitch_radius,
                   pressure_angle, worm_speed, lead_angle, worm_material="steel", wheel_density=None) -> dict:
    """The values the paper does not give, by the rules of this module's docstring."""
    steel = _material(worm_material)
    rho_wheel = MATERIALS["bronze"].density if wheel_density is None else wheel_density
    r_w, r_g, m = worm_pitch_radius, wheel_pitch_radius, module
    worm_length = (11.0 + 0.06 * wheel_teeth) * m
    wheel_width = 0.75 * (2.0 * r_w + 2.0 * m)
    m1 = steel.density * math.pi * r_w**2 * worm_length
    m2 = rho_wheel * math.pi * r_g**2 * wheel_width
    eps = _geometry.mid_plane_contact_ratio(module=m, wheel_pitch_radius=r_g, pressure_angle=pressure_angle)
    return dict(
        m1=m1,
        m2=m2,
        I_wy=m1 * r_w**2 / 2.0,
        I_wx=m1 * (3 * r_w**2 + worm_length**2) / 12.0,
        I_wz=m1 * (3 * r_w**2 + worm_length**2) / 12.0,
        I_gx=m2 * r_g**2 / 2.0,
        I_gy=m2 * (3 * r_g**2 + wheel_width**2) / 12.0,
        I_gz=m2 * (3 * r_g**2 + wheel_width**2) / 12.0,
        I_M=MOTOR_INERTIA,
        I_R=MOTOR_INERTIA * (wheel_teeth / worm_starts) ** 2,
        motor_torque=MOTOR_POWER / worm_speed,
        contact_offset_worm=r_w,
        contact_offset_wheel=0.0,
        profile_shift_worm=0.0,
        profile_shift_wheel=0.0,
        contact_angle=0.0,
        worm_base_radius=r_w * math.cos(pressure_angle),
        wheel_base_radius=r_g * math.cos(pressure_angle),
        mu=DEFAULT_MU,
        rayleigh_alpha=0.0,
        rayleigh_beta=DEFAULT_RAYLEIGH_BETA,
        mesh_damping_ratio=DEFAULT_MESH_DAMPING_RATIO,
        modal_damping_ratio=DEFAULT_MODAL_DAMPING_RATIO,
        backlash=_geometry.minimum_backlash(module=m, lead_angle=lead_angle, center_distance=r_w + r_g),
        fluctuation=_fluctuation.Rectangular(contact_ratio=eps),
        worm_length=worm_length,
        wheel_width=wheel_width,
    )


def _build(table: dict, *, wheel: str) -> Params:
    values = dict(table)
    values["k_g"] = _material(wheel).tooth_stiffness
    derived = derived_values(
        module=values["module"], worm_starts=values["worm_starts"], wheel_teeth=values["wheel_teeth"],
        worm_pitch_radius=values["worm_pitch_radius"], wheel_pitch_radius=values["wheel_pitch_radius"],
        pressure_angle=values["pressure_angle"], worm_speed=values["worm_speed"],
        lead_angle=values["lead_angle"],
    )
    derived.pop("worm_length")
    derived.pop("wheel_width")
    return make(**values, **derived)


def paper_preset(*, wheel: str = "bronze") -> Params:
    """Table 2 of the paper verbatim, missing values derived (see module docstring).

    wheel: "bronze" (Table 2, k_g = 0.5e8 N/m) or "cast_iron" (k_g = 0.35e8 N/m, the
    paper's comparison; as in the paper only the tooth stiffness changes).

    Example:
        >>> import wormjax
        >>> float(wormjax.paper_preset(wheel="cast_iron").k_g)
        35000000.0
    """
    return _build(TABLE_2, wheel=wheel)


def consistent_preset(*, wheel: str = "bronze", module: float = TABLE_2["module"],
                      worm_starts: float = 1.0, wheel_teeth: float = 50.0,
                      lead_angle: float = TABLE_2["lead_angle"],
                      pressure_angle: float = TABLE_2["pressure_angle"]) -> Params:
    """A geometrically consistent drive: radii, lead and normal pressure angle derived from
    module, starts, teeth, lead angle and (axial) pressure angle; stiffnesses and speed of
    Table 2; masses by the same rules as the paper preset.

    Example:
        >>> import wormjax
        >>> round(float(wormjax.consistent_preset().wheel_pitch_radius), 4)
        0.075
    """
    pair = _geometry.consistent_pair(module=module, worm_starts=worm_starts, wheel_teeth=wheel_teeth,
                                     lead_angle=lead_angle, pressure_angle=pressure_angle)
    table = dict(TABLE_2)
    table.update(
        module=module, worm_starts=worm_starts, wheel_teeth=wheel_teeth, lead_angle=lead_angle,
        pressure_angle=pressure_angle, lead=pair.lead, worm_pitch_radius=pair.worm_pitch_radius,
        wheel_pitch_radius=pair.wheel_pitch_radius, normal_pressure_angle=pair.normal_pressure_angle,
    )
    return _build(table, wheel=wheel)


PRESETS = {"paper": paper_preset, "consistent": consistent_preset}


def preset(name: str, **options) -> Params:
    """A preset by name: ``"paper"`` or ``"consistent"``."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; known presets: {', '.join(sorted(PRESETS))}")
    return PRESETS[name](**options)
