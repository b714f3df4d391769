"""Worm-pair geometry relations and the consistency check."""

import math

import pytest

import wormjax
from wormjax._model import geometry
from wormjax._model.params import DEGREE


def test_consistent_preset_satisfies_every_relation():
    p = wormjax.consistent_preset()
    m, z1, z2 = p.module, p.worm_starts, p.wheel_teeth
    assert p.lead == pytest.approx(math.pi * m * z1, rel=1e-14)
    assert math.tan(p.lead_angle) == pytest.approx(p.lead / (2 * math.pi * p.worm_pitch_radius), rel=1e-14)
    assert p.wheel_pitch_radius == pytest.approx(m * z2 / 2, rel=1e-14)
    assert math.tan(p.normal_pressure_angle) == pytest.approx(math.tan(p.pressure_angle) * math.cos(p.lead_angle))
    assert wormjax.check_geometry(p) == []


@pytest.mark.parametrize("starts, teeth, lead_deg", [(1, 30, 5.0), (2, 40, 11.3), (4, 41, 20.0)])
def test_consistent_preset_for_other_pairs(starts, teeth, lead_deg):
    p = wormjax.consistent_preset(worm_starts=starts, wheel_teeth=teeth, lead_angle=lead_deg * DEGREE)
    assert wormjax.check_geometry(p) == []
    ratio = wormjax.load_report(p)["speed_ratio"]
    assert ratio == pytest.approx(teeth / starts, rel=1e-10)


def test_table_2_is_reported_inconsistent():
    report = wormjax.check_geometry(wormjax.paper_preset())
    text = "\n".join(report)
    for name in ("wheel_pitch_radius", "lead_angle", "worm_pitch_radius", "normal_pressure_angle", "speed ratio"):
        assert name in text, name
    assert "75 mm" in text  # 3 mm x 50 teeth / 2
    assert "21.63" in text  # the worm radius the lead angle implies
    # the lead itself, 9.4 mm, agrees with pi x 3 mm to the table's rounding
    assert not any(line.startswith("lead =") for line in report)


def test_mid_plane_contact_ratio_is_that_of_a_rack():
    eps = geometry.mid_plane_contact_ratio(module=3e-3, wheel_pitch_radius=75e-3, pressure_angle=20 * DEGREE)
    assert 1.7 < eps < 2.0
    # a rack against a very large wheel tends to 2 m / (sin(phi) pi m cos(phi)) ... bounded above
    big = geometry.mid_plane_contact_ratio(module=3e-3, wheel_pitch_radius=30.0, pressure_angle=20 * DEGREE)
    assert big == pytest.approx(2 / (math.sin(20 * DEGREE) * math.pi * math.cos(20 * DEGREE)), rel=1e-3)


def test_bad_geometry_inputs_are_refused():
    with pytest.raises(ValueError, match="wheel_teeth must be > 0, got -3"):
        geometry.consistent_pair(module=3e-3, worm_starts=1, wheel_teeth=-3, lead_angle=0.1, pressure_angle=0.3)
    with pytest.raises(ValueError, match="lead_angle"):
        geometry.consistent_pair(module=3e-3, worm_starts=1, wheel_teeth=30, lead_angle=2.0, pressure_angle=0.3)
