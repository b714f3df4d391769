"""Worm-pair geometry: the relations between module, starts, teeth, radii and angles,
and a check that lists every relation a parameter set breaks.

Relations (cylindrical worm, axial module m, z1 starts, z2 teeth):
    lead              L = pi m z1
    lead angle        tan(lambda) = L / (2 pi R_w) = m z1 / (2 R_w)
    wheel radius      R_g = m z2 / 2
    pressure angles   tan(phi_n) = tan(phi) cos(lambda)     (phi axial, phi_n normal)
    speed ratio       the rigid rotation of the model turns the wheel by
                      R_w tan(lambda) / R_g per radian of worm, which must equal z1 / z2
    base radii        R_b = R cos(phi)
The contact ratio in the mid-plane, where the worm's axial section is a rack of
addendum ``m``, is that of a rack with a wheel of tip radius R_g + m (see
:func:`mid_plane_contact_ratio`).
"""

from __future__ import annotations

import dataclasses
import math

from wormjax._model.params import DEGREE, Params

# Relative tolerance of the check: Table 2 gives values rounded to two or three digits.
CHECK_RTOL = 0.01


@dataclasses.dataclass(frozen=True)
class WormPair:
    """Derived geometry of a consistent worm pair (SI)."""

    module: float
    worm_starts: float
    wheel_teeth: float
    lead_angle: float
    pressure_angle: float
    lead: float
    worm_pitch_radius: float
    wheel_pitch_radius: float
    normal_pressure_angle: float
    center_distance: float


def consistent_pair(*, module: float, worm_starts: float, wheel_teeth: float,
                    lead_angle: float, pressure_angle: float) -> WormPair:
    """Derive a geometrically consistent pair from module (m), starts, teeth, lead angle
    and axial pressure angle (rad).

    Example:
        >>> from wormjax._model.geometry import consistent_pair
        >>> from wormjax._model.params import DEGREE, ARCMINUTE
        >>> g = consistent_pair(module=3e-3, worm_starts=1, wheel_teeth=50,
        ...                     lead_angle=3 * DEGREE + 58 * ARCMINUTE, pressure_angle=20 * DEGREE)
        >>> round(g.worm_pitch_radius * 1e3, 2), round(g.wheel_pitch_radius * 1e3, 1)
        (21.63, 75.0)
    """
    for name, value in (("module", module), ("worm_starts", worm_starts), ("wheel_teeth", wheel_teeth)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be > 0, got {value!r}")
    for name, value in (("lead_angle", lead_angle), ("pressure_angle", pressure_angle)):
        if not 0 < value < math.pi / 2:
            raise ValueError(f"{name} must be strictly between 0 and pi/2 rad, got {value!r}")
    lead = math.pi * module * worm_starts
    worm_radius = module * worm_starts / (2.0 * math.tan(lead_angle))
    wheel_radius = module * wheel_teeth / 2.0
    return WormPair(
        module=module,
        worm_starts=worm_starts,
        wheel_teeth=wheel_teeth,
        lead_angle=lead_angle,
        pressure_angle=pressure_angle,
        lead=lead,
        worm_pitch_radius=worm_radius,
        wheel_pitch_radius=wheel_radius,
        normal_pressure_angle=math.atan(math.tan(pressure_angle) * math.cos(lead_angle)),
        center_distance=worm_radius + wheel_radius,
    )


def mid_plane_contact_ratio(*, module: float, wheel_pitch_radius: float, pressure_angle: float) -> float:
    """Contact ratio of the worm's axial rack (addendum = module) with the wheel in the
    mid-plane: (sqrt(R_a^2 - R_b^2) - R_g sin(phi) + m / sin(phi)) / (pi m cos(phi)),
    with R_a = R_g + m, R_b = R_g cos(phi)."""
    tip = wheel_pitch_radius + module
    base = wheel_pitch_radius * math.cos(pressure_angle)
    path = (math.sqrt(tip**2 - base**2) - wheel_pitch_radius * math.sin(pressure_angle)
            + module / math.sin(pressure_angle))
    return path / (math.pi * module * math.cos(pressure_angle))


def minimum_backlash(*, module: float, lead_angle: float, center_distance: float) -> float:
    """The minimum normal backlash (m) that ISO/TR 10064-2 recommends for industrial drives:
    ``j_bn,min = (2/3) (0.06 + 0.0005 a + 0.03 m_n)`` mm, with the centre distance a and
    the normal module ``m_n = m cos(lambda)`` in mm.

    Example:
        >>> from wormjax._model.params import DEGREE, ARCMINUTE
        >>> j = minimum_backlash(module=3e-3, lead_angle=3 * DEGREE + 58 * ARCMINUTE, center_distance=33e-3)
        >>> round(j * 1e6, 1)   # micrometres
        110.9
    """
    normal_module_mm = module * math.cos(lead_angle) * 1e3
    return (2.0 / 3.0) * (0.06 + 0.0005 * center_distance * 1e3 + 0.03 * normal_module_mm) * 1e-3


def _mismatch(name: str, given: float, expected: float, unit: str, scale: float, rule: str) -> str | None:
    if math.isclose(given, expected, rel_tol=CHECK_RTOL):
        return None
    return (f"{name} = {given / scale:.6g} {unit}, but {rule} gives {expected / scale:.6g} {unit} "
            f"({(given - expected) / expected:+.1%})")


def check(params: Params) -> list[str]:
    """Every geometric relation ``params`` breaks, as readable lines (empty when consistent).

    Example:
        >>> import wormjax
        >>> len(wormjax.check_geometry(wormjax.consistent_preset()))
        0
    """
    p = params
    m, z1, z2 = float(p.module), float(p.worm_starts), float(p.wheel_teeth)
    lam, phi, phi_n = float(p.lead_angle), float(p.pressure_angle), float(p.normal_pressure_angle)
    r_w, r_g, lead = float(p.worm_pitch_radius), float(p.wheel_pitch_radius), float(p.lead)
    found = [
        _mismatch("wheel_pitch_radius", r_g, m * z2 / 2, "mm", 1e-3, "module * wheel_teeth / 2"),
        _mismatch("lead", lead, math.pi * m * z1, "mm", 1e-3, "pi * module * worm_starts"),
        _mismatch("lead_angle", lam, math.atan(lead / (2 * math.pi * r_w)), "deg", DEGREE,
                  "atan(lead / (2 pi worm_pitch_radius))"),
        _mismatch("worm_pitch_radius", r_w, m * z1 / (2 * math.tan(lam)), "mm", 1e-3,
                  "module * worm_starts / (2 tan(lead_angle))"),
        _mismatch("normal_pressure_angle", phi_n, math.atan(math.tan(phi) * math.cos(lam)), "deg", DEGREE,
                  "atan(tan(pressure_angle) cos(lead_angle))"),
        _mismatch("speed ratio of the model's rigid rotation", r_g / (r_w * math.tan(lam)), z2 / z1, "", 1.0,
                  "wheel_teeth / worm_starts"),
        _mismatch("worm_base_radius", float(p.worm_base_radius), r_w * math.cos(phi), "mm", 1e-3,
                  "worm_pitch_radius cos(pressure_angle)"),
        _mismatch("wheel_base_radius", float(p.wheel_base_radius), r_g * math.cos(phi), "mm", 1e-3,
                  "wheel_pitch_radius cos(pressure_angle)"),
    ]
    return [line for line in found if line is not None]
