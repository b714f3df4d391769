"""Configuration files: round trips, unit conversions, and one test per kind of bad input."""

import math
import tomllib

import numpy as np
import pytest

import wormjax
from wormjax._app import config as C
from wormjax._app import config_reader as R
from wormjax._model.params import ARCMINUTE, DEGREE, RPM, SCALAR_FIELDS

EXAMPLE = """
preset = "paper"
wheel = "bronze"
formulation = "consistent"

[params]
mu = 0.06
k_g = 3.5e7
lead_angle_deg = 3.9667
worm_speed_rpm = 1500
motor_power = 370.0

[fluctuation]
kind = "smoothed"
contact_ratio = 1.7
width = 0.02

[simulation]
t_end = 2.0
dt = 1e-5
settle_time = 0.5
dofs = ["theta_gx", "x1"]
every = 10
gamma = 0.5
beta = 0.25

[sweep]
mode = "grid"
metrics = ["peak:theta_gx", "efficiency", "floquet_radius"]
[sweep.values]
mu = [0.05, 0.06, 0.07, 0.08]
k_g = [3.5e7, 5e7]

[tune]
channel = "theta_gy"
parameters = ["k_w", "k_g"]
iterations = 50
learning_rate = 0.05
[tune.bounds]
k_w = [5e7, 2e8]
k_g = [3e7, 8e7]
"""


def _error(data, source="run.toml") -> str:
    with pytest.raises(C.ConfigError) as info:
        R.from_dict(data, source=source)
    message = str(info.value)
    assert message.startswith(f"config error in {source}: "), message
    assert "\n" not in message
    return message


def _toml_error(text: str) -> str:
    return _error(tomllib.loads(text))


# --- loading and round trips ------------------------------------------------------------------


def test_load_example_file(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text(EXAMPLE)
    c = R.load(path)
    p = c.params
    assert c.preset == "paper" and c.wheel == "bronze" and c.formulation == "consistent"
    assert p.mu == 0.06 and p.k_g == 3.5e7
    assert p.lead_angle == 3.9667 * DEGREE
    assert p.worm_speed == 1500 * RPM
    assert p.motor_torque == 370.0 / (1500 * RPM)
    assert p.fluctuation.kind == "smoothed" and p.fluctuation.contact_ratio == 1.7
    assert c.simulation == C.SimulationConfig(t_end=2.0, dt=1e-5, settle_time=0.5, dofs=("theta_gx", "x1"),
                                              every=10, gamma=0.5, beta=0.25)
    assert c.sweep.mode == "grid" and c.sweep.size == 8
    assert c.sweep.values == (("mu", (0.05, 0.06, 0.07, 0.08)), ("k_g", (3.5e7, 5e7)))
    assert c.sweep.points()[:3] == [{"mu": 0.05, "k_g": 3.5e7}, {"mu": 0.05, "k_g": 5e7},
                                    {"mu": 0.06, "k_g": 3.5e7}]
    assert c.tune.bounds_dict() == {"k_w": (5e7, 2e8), "k_g": (3e7, 8e7)}
    assert c.source == str(path)


def test_empty_config_is_the_default_preset_and_defaults():
    c = R.from_dict({})
    assert c.params == wormjax.paper_preset()
    assert c.formulation == C.DEFAULT_FORMULATION and c.preset == "paper" and c.wheel == "bronze"
    s = c.simulation
    assert (s.t_end, s.dt, s.settle_time, s.every, s.gamma, s.beta) == (2.0, 5e-6, None, 1, 0.5, 0.25)
    assert s.settle == 0.5
    assert s.dofs == wormjax.DOF_NAMES
    assert c.sweep is None and c.tune is None


def test_simulation_defaults_are_read_from_the_module_constants(monkeypatch):
    monkeypatch.setattr(C, "DEFAULT_T_END", 3.0)
    monkeypatch.setattr(C, "DEFAULT_EVERY", 7)
    s = R.from_dict({}).simulation
    assert s.t_end == 3.0 and s.every == 7


OVERRIDES = [
    ("paper", {"wheel": "cast_iron", "formulation": "paper",
               "params": {"mu": 0.07, "k_w": 1.2e8, "pressure_angle_deg": 21.0, "worm_speed_rpm": 1450,
                          "motor_power": 250.0},
               "fluctuation": {"kind": "harmonic", "mean_level": 1.7, "cos": [0.1, 0.02], "sin": [0.0, 0.01]},
               "simulation": {"t_end": 1.0, "dt": 2e-5, "dofs": ["theta_gx", "x2"], "every": 5},
               "sweep": {"mode": "zip", "values": {"mu": [0.05, 0.1], "lead_angle_deg": [3.5, 4.5]}}}),
    ("consistent", {"params": {"k_g": 3.3e7, "m2": 1.1, "rayleigh_beta": 1e-6},
                    "fluctuation": {"kind": "table", "values": [1.0, 2.0, 2.0, 1.5]},
                    "tune": {"channel": "theta_gy", "parameters": ["k_w", "mu"], "iterations": 3,
                             "bounds": {"k_w": [5e7, 2e8]}},
                    "sweep": {"values": {"k_g": [3e7, 5e7]}, "metrics": ["rms:x1", "efficiency"]}}),
    ("consistent", {"fluctuation": {"kind": "smoothed", "width": 0.05}}),
]


@pytest.mark.parametrize("preset, data", OVERRIDES)
def test_round_trip_through_resolve_and_toml(preset, data):
    c = R.from_dict({"preset": preset, **data})
    resolved = C.resolve(c)
    # resolve is complete: every parameter in SI, the shape, the defaults (a settling time
    # left out follows the rule of t_end, so it stays out)
    assert set(resolved["params"]) == set(SCALAR_FIELDS)
    given = data.get("simulation", {})
    assert set(resolved["simulation"]) == set(C.SIMULATION_KEYS) - ({"settle_time"} - set(given))
    assert resolved["fluctuation"]["kind"] == data["fluctuation"]["kind"]
    assert R.from_dict(resolved) == c
    text = C.dumps_toml(resolved, header="resolved configuration")
    assert text.startswith("# resolved configuration\n")
    parsed = tomllib.loads(text)
    assert parsed == resolved
    again = R.from_dict(parsed)
    assert again == c
    # exact, field by field (== on Config goes through the same floats, check it does)
    for name in SCALAR_FIELDS:
        assert float(getattr(again.params, name)) == float(getattr(c.params, name)), name


def test_config_equality_sees_every_part():
    base = R.from_dict({})
    assert R.from_dict({}) == base
    assert R.from_dict({"params": {"mu": 0.0500001}}) != base
    assert R.from_dict({"formulation": "paper"}) != base
    assert R.from_dict({"simulation": {"every": 2}}) != base
    assert R.from_dict({"fluctuation": {"kind": "table", "values": [1.0, 2.0]}}) != \
        R.from_dict({"fluctuation": {"kind": "table", "values": [1.0, 2.5]}})
    assert R.from_dict({"sweep": {"values": {"mu": [0.05]}}}) != base


def test_fluctuation_defaults_come_from_the_preset():
    p = wormjax.consistent_preset()
    c = R.from_dict({"preset": "consistent", "fluctuation": {"kind": "smoothed"}})
    assert c.params.fluctuation.contact_ratio == p.fluctuation.contact_ratio
    assert c.params.fluctuation.width == wormjax._model.fluctuation.Smoothed().width
    h = R.from_dict({"fluctuation": {"kind": "harmonic", "cos": [0.2, 0.1]}}).params.fluctuation
    np.testing.assert_array_equal(np.asarray(h.sin), [0.0, 0.0])


def test_dumps_toml_general_values():
    data = {
        "title": 'quote " backslash \\ newline \n tab \t bell \x07 del \x7f é',
        "n": -3, "flag": False, "empty": [],
        "floats": [0.1 + 0.2, 1e-300, 5e-324, 1.7976931348623157e308, 1e22, -2.5, 100.0],
        "mixed": ["a", "b c"],
        "nested": {"deep": {"x": 1.0, "odd key": "v"}, "also": {}},
        "dotted.key": 1,
    }
    text = C.dumps_toml(data)
    assert tomllib.loads(text) == data
    special = tomllib.loads(C.dumps_toml({"a": [math.nan, math.inf, -math.inf, -0.0]}))["a"]
    assert math.isnan(special[0]) and special[1:3] == [math.inf, -math.inf]
    assert math.copysign(1.0, special[3]) == -1.0
    with pytest.raises(TypeError):
        C.dumps_toml({"a": object()})


# --- exact unit conversions --------------------------------------------------------------------


def test_degree_and_rpm_conversions_are_exact():
    paper = wormjax.paper_preset()
    c = R.from_dict({"params": {"lead_angle_deg": 3 + 58 / 60, "normal_pressure_angle_deg": 14 + 33 / 60,
                                "pressure_angle_deg": 20, "worm_speed_rpm": 1500, "motor_power": 370}})
    assert c.params.lead_angle == paper.lead_angle == 3 * DEGREE + 58 * ARCMINUTE
    assert c.params.normal_pressure_angle == paper.normal_pressure_angle
    assert c.params.pressure_angle == paper.pressure_angle
    assert c.params.worm_speed == paper.worm_speed
    assert c.params.motor_torque == paper.motor_torque
    assert c.params == paper


def test_motor_power_uses_the_overridden_speed():
    c = R.from_dict({"params": {"worm_speed_rpm": 3000, "motor_power": 500.0}})
    assert c.params.motor_torque == 500.0 / (3000 * RPM)
    # without motor_power the preset's torque is kept
    assert R.from_dict({"params": {"worm_speed_rpm": 3000}}).params.motor_torque == \
        wormjax.paper_preset().motor_torque


def test_sweep_and_bounds_accept_degrees():
    c = R.from_dict({"sweep": {"values": {"lead_angle_deg": [3, 4]}},
                     "tune": {"channel": "x1", "parameters": ["lead_angle"],
                              "bounds": {"lead_angle_deg": [2, 6]}}})
    assert c.sweep.values == (("lead_angle", (3 * DEGREE, 4 * DEGREE)),)
    assert c.tune.bounds == (("lead_angle", (2 * DEGREE, 6 * DEGREE)),)


# --- bad input: one test per kind ----------------------------------------------------------------


def test_error_message_format_example():
    message = _error({"params": {"k_g": -1.0}})
    assert message == "config error in run.toml: [params] k_g = -1.0: must be > 0 (N/m)"
    with pytest.raises(ValueError):  # ConfigError is a ValueError
        R.from_dict({"params": {"k_g": -1.0}})


def test_unknown_top_level_key():
    message = _error({"presett": "paper"})
    assert 'presett = "paper"' in message and "did you mean 'preset'" in message


def test_unknown_section():
    message = _error({"paramz": {"mu": 0.1}})
    assert "[paramz]" in message and "did you mean [params]" in message


def test_unknown_key_in_params():
    message = _error({"params": {"k_gg": 3.5e7}})
    assert "[params] k_gg = 35000000.0" in message and "did you mean 'k_g'" in message


def test_unknown_key_in_simulation():
    message = _error({"simulation": {"t_ned": 1.0}})
    assert "[simulation] t_ned = 1.0" in message and "did you mean 't_end'" in message


@pytest.mark.parametrize("data, where", [
    ({"fluctuation": {"kind": "smoothed", "widht": 0.1}}, "[fluctuation] widht = 0.1"),
    ({"sweep": {"value": {"mu": [0.1]}}}, "[sweep] value = {mu = [0.1]}"),
    ({"sweep": {"values": {"muu": [0.1]}}}, "[sweep.values] muu = [0.1]"),
    ({"tune": {"channel": "x1", "parameters": ["mu"], "step": 3}}, "[tune] step = 3"),
    ({"tune": {"channel": "x1", "parameters": ["mu"], "bounds": {"muu": [0, 1]}}}, "[tune.bounds] muu"),
])
def test_unknown_key_in_other_sections(data, where):
    message = _error(data)
    assert where in message and "unknown key" in message


def test_params_hints_for_near_misses():
    assert "only for fields in rad" in _error({"params": {"k_g_deg": 1.0}})
    assert "[fluctuation] section" in _error({"params": {"contact_ratio": 1.7}})


def test_wrong_type_string_for_float():
    message = _toml_error('[params]\nk_g = "3.5e7"\n')
    assert '[params] k_g = "3.5e7"' in message and "must be a number (N/m), got a string" in message


def test_wrong_type_bool_for_number():
    message = _toml_error("[simulation]\nt_end = true\n")
    assert "[simulation] t_end = true" in message and "got a boolean" in message
    assert "got a boolean" in _error({"params": {"mu": True}})


def test_wrong_type_float_for_integer_count():
    message = _toml_error("[simulation]\nevery = 10.0\n")
    assert "[simulation] every = 10.0" in message and "must be an integer, got a float" in message
    assert "[tune] iterations = 50.0" in _error({"tune": {"channel": "x1", "parameters": ["mu"], "iterations": 50.0}})


def test_wrong_type_table_and_array():
    assert "run.toml: params = 3: must be a table ([params]), got an integer" in _error({"params": 3})
    assert "[sweep.values] mu = 0.05" in _error({"sweep": {"values": {"mu": 0.05}}})
    assert "[simulation] dofs = \"x1\"" in _error({"simulation": {"dofs": "x1"}})


def test_missing_sweep_values():
    message = _toml_error('[sweep]\nmetrics = ["efficiency"]\n')
    assert "[sweep] values" in message and "missing" in message


def test_missing_tune_parameters():
    message = _toml_error('[tune]\nchannel = "theta_gy"\n')
    assert "[tune] parameters" in message and "missing" in message


@pytest.mark.parametrize("data, where", [
    ({"tune": {"parameters": ["mu"]}}, "[tune] channel"),
    ({"fluctuation": {"contact_ratio": 1.7}}, "[fluctuation] kind"),
    ({"fluctuation": {"kind": "table"}}, "[fluctuation] values"),
    ({"sweep": {"values": {}}}, "[sweep] values = {}"),
])
def test_missing_other_required_values(data, where):
    message = _error(data)
    assert where in message


def test_non_positive_stiffness():
    assert "[params] k_x1 = 0.0: must be > 0 (N/m)" in _error({"params": {"k_x1": 0.0}})
    assert "[params] k_gx = -5.0: must be > 0 (N m/rad)" in _error({"params": {"k_gx": -5.0}})


def test_non_positive_mass():
    assert "[params] m1 = 0.0: must be > 0 (kg)" in _error({"params": {"m1": 0.0}})


def test_non_positive_inertia():
    assert "[params] I_gx = -2e-05: must be > 0 (kg m^2)" in _error({"params": {"I_gx": -2e-5}})


def test_nan_values():
    assert "[params] mu = nan: must be finite" in _toml_error("[params]\nmu = nan\n")
    assert "[simulation] dt = nan: must be finite" in _toml_error("[simulation]\ndt = nan\n")
    message = _toml_error('[fluctuation]\nkind = "smoothed"\nwidth = nan\n')
    assert "[fluctuation] width = nan: must be finite" in message
    message = _toml_error("[sweep.values]\nmu = [0.05, nan]\n")
    assert "[sweep.values] mu = [0.05, nan]" in message and "item 1 = nan: must be finite" in message


def test_negative_friction():
    assert "[params] mu = -0.01: must be >= 0" in _error({"params": {"mu": -0.01}})
    assert "item 0 = -0.1" in _error({"sweep": {"values": {"mu": [-0.1, 0.1]}}})


def test_unknown_preset():
    message = _toml_error('preset = "papr"\n')
    assert 'preset = "papr"' in message and "did you mean 'paper'" in message


@pytest.mark.parametrize("data, text", [
    ({"formulation": "literal"}, 'formulation = "literal"'),
    ({"wheel": "brass"}, 'wheel = "brass"'),
    ({"sweep": {"mode": "product", "values": {"mu": [0.1]}}}, '[sweep] mode = "product"'),
    ({"fluctuation": {"kind": "square"}}, '[fluctuation] kind = "square"'),
])
def test_unknown_names(data, text):
    message = _error(data)
    assert text in message and "unknown" in message


def test_unknown_dof():
    message = _error({"simulation": {"dofs": ["x1", "theta_gq"]}})
    assert '[simulation] dofs = ["x1", "theta_gq"]' in message and "unknown DOF 'theta_gq'" in message
    assert '[tune] channel = "theta_q"' in _error({"tune": {"channel": "theta_q", "parameters": ["mu"]}})
    message = _error({"sweep": {"values": {"mu": [0.1]}, "metrics": ["peak:theta_zz"]}})
    assert "theta_zz" in message and "[sweep] metrics" in message
    assert "'mean'" in _error({"sweep": {"values": {"mu": [0.1]}, "metrics": ["mean"]}})


def test_duplicate_dof():
    assert "'x1' is given twice" in _error({"simulation": {"dofs": ["x1", "x1"]}})


def test_contact_ratio_below_one():
    message = _toml_error('[fluctuation]\nkind = "rectangular"\ncontact_ratio = 0.9\n')
    assert "[fluctuation] contact_ratio = 0.9: must be >= 1" in message


def test_negative_mesh_fluctuation():
    message = _error({"fluctuation": {"kind": "table", "values": [1.0, -0.5]}})
    assert '[fluctuation] kind = "table"' in message and "-0.5" in message


def test_both_value_and_degrees():
    message = _error({"params": {"lead_angle": 0.07, "lead_angle_deg": 4.0}})
    assert "lead_angle = 0.07" in message and "lead_angle_deg = 4.0" in message
    message = _error({"params": {"worm_speed_rpm": 1500, "worm_speed": 157.0}})
    assert "worm_speed = 157.0" in message and "worm_speed_rpm = 1500" in message
    message = _error({"params": {"motor_torque": 2.0, "motor_power": 370.0}})
    assert "motor_power = 370.0" in message and "motor_torque = 2.0" in message


def test_angle_out_of_range_in_degrees():
    message = _error({"params": {"lead_angle_deg": 95}})
    assert "[params] lead_angle_deg = 95" in message and "pi/2" in message


@pytest.mark.parametrize("section, text", [
    ({"dt": 3.0, "t_end": 2.0}, "[simulation] dt = 3.0: must be <= t_end"),
    ({"settle_time": 2.0}, "[simulation] settle_time = 2.0: must be < t_end"),
    ({"settle_time": -0.1}, "[simulation] settle_time = -0.1: must be >= 0"),
    ({"t_end": 0}, "[simulation] t_end = 0: must be > 0"),
    ({"every": 0}, "[simulation] every = 0: must be >= 1"),
    ({"gamma": 0.4}, "[simulation] gamma = 0.4: must be >= 1/2"),
    ({"gamma": 1.5}, "[simulation] gamma = 1.5: must be in [0.5, 1.0]"),
    ({"beta": 0.6}, "[simulation] beta = 0.6: must be <= 1/2"),
    ({"beta": 0.0}, "[simulation] beta = 0.0: must be > 0"),
])
def test_simulation_ranges(section, text):
    assert text in _error({"simulation": section})


@pytest.mark.parametrize("tune, text", [
    ({"bounds": {"k_w": [2e8, 5e7]}}, "low < high"),
    ({"bounds": {"k_w": [2e8, 3e8]}}, "starting value k_w = 100000000.0"),
    ({"bounds": {"k_g": [1e7, 1e8]}}, "k_g is not in [tune] parameters"),
    ({"bounds": {"k_w": [1e8]}}, "[low, high]"),
    ({"bounds": {"k_w": [-1.0, 2e8]}}, "item 0 = -1.0: must be > 0"),
    ({"learning_rate": 0.0}, "[tune] learning_rate = 0.0: must be > 0"),
    ({"parameters": ["k_w", "lead_angle_deg"]}, "unknown parameter 'lead_angle_deg'"),
])
def test_tune_checks(tune, text):
    data = {"channel": "theta_gy", "parameters": ["k_w"], **tune}
    assert text in _error({"tune": data})


def test_zip_sweep_needs_equal_lengths():
    message = _error({"sweep": {"mode": "zip", "values": {"mu": [0.1, 0.2], "k_g": [3e7]}}})
    assert "mu: 2" in message and "k_g: 1" in message


def test_toml_syntax_error_names_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[params]\nmu = = 0.1\n")
    with pytest.raises(C.ConfigError) as info:
        R.load(path)
    assert str(path) in str(info.value) and "TOML syntax error" in str(info.value)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(C.ConfigError) as info:
        R.load(tmp_path / "nope.toml")
    assert "nope.toml" in str(info.value)


def test_error_carries_the_key_path():
    with pytest.raises(C.ConfigError) as info:
        R.from_dict({"simulation": {"dt": -1.0}}, source="x.toml")
    assert info.value.key == "simulation.dt" and info.value.source == "x.toml"


def test_metric_names_are_checked_by_the_metrics_grammar():
    assert "unknown DOF or channel 'nope'" in _error({"sweep": {"metrics": ["peak:nope"], "values": {"mu": [0.05]}}})
    assert "did you mean 'efficiency'" in _error({"sweep": {"metrics": ["eficiency"], "values": {"mu": [0.05]}}})


def test_settle_time_left_out_follows_t_end_and_stays_out_of_the_file():
    short = R.from_dict({"simulation": {"t_end": 0.2}}).simulation
    assert short.settle_time is None and short.settle == pytest.approx(0.05)
    written = tomllib.loads(C.dumps_toml(C.resolve(R.from_dict({}))))
    assert "settle_time" not in written["simulation"]
    # a file written without it then accepts a shorter run
    written["simulation"]["t_end"] = 0.2
    assert R.from_dict(written).simulation.settle == pytest.approx(0.05)
