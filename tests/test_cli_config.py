"""The configuration a user edits: ``--print-config`` and the drive that runs from the file
against the same drive given by flags (no computation: the checked configurations)."""

import tomllib

import pytest

from wormjax._app import cli
from wormjax._app import common
from wormjax._app import config as C
from wormjax._app import config_reader as R


def from_flags(*argv):
    """The configuration ``wormjax simulate ARGV`` runs."""
    return common.build_config(cli.build_parser().parse_args(["simulate", *argv]))


def printed(capsys, *argv) -> str:
    assert cli.main(["simulate", "--print-config", *argv]) == 0
    return capsys.readouterr().out


def edited(tmp_path, text, *replacements):
    """The file ``text`` with each (old, new) replaced once, as a user edits it; its configuration."""
    for old, new in replacements:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    path = tmp_path / "run.toml"
    path.write_text(text)
    return from_flags("--config", str(path))


WHEEL = ('wheel = "bronze"', 'wheel = "cast_iron"')
PRESET = ('preset = "paper"', 'preset = "consistent"')
MU = ("# mu = 0.05  # -", "mu = 0.07")


@pytest.mark.parametrize("edits, flags", [
    ((WHEEL,), ["--wheel", "cast_iron"]),
    ((PRESET,), ["--preset", "consistent"]),
    ((MU,), ["--param", "mu=0.07"]),
    ((WHEEL, MU), ["--wheel", "cast_iron", "--param", "mu=0.07"]),
    ((PRESET, WHEEL, MU), ["--preset", "consistent", "--wheel", "cast_iron", "--param", "mu=0.07"]),
])
def test_an_edited_print_config_runs_the_drive_the_flags_give(tmp_path, capsys, edits, flags):
    cfg = edited(tmp_path, printed(capsys), *edits)
    expected = from_flags(*flags)
    assert cfg == expected
    assert float(cfg.params.k_g) == float(expected.params.k_g)
    assert cfg.params.to_dict() == expected.params.to_dict()


def test_the_wheel_changes_k_g_in_a_printed_file(tmp_path, capsys):
    cfg = edited(tmp_path, printed(capsys), WHEEL)
    assert float(cfg.params.k_g) == 0.35e8 and cfg.wheel == "cast_iron"
    # a file printed with changes keeps them and follows the new wheel for the rest
    text = printed(capsys, "--param", "mu=0.07", "--param", "worm_speed_rpm=1200")
    assert tomllib.loads(text)["params"].keys() == {"mu", "worm_speed"}
    cfg = edited(tmp_path, text, WHEEL)
    assert cfg == from_flags("--wheel", "cast_iron", "--param", "mu=0.07", "--param", "worm_speed_rpm=1200")


@pytest.mark.parametrize("flags", [[], ["--wheel", "cast_iron"], ["--preset", "consistent", "--param", "k_g=4e7"],
                                   ["--contact", "backlash", "--param", "backlash=2e-4", "--t-end", "0.5"]])
def test_print_config_reads_back_the_same_configuration(tmp_path, capsys, flags):
    text = printed(capsys, *flags)
    path = tmp_path / "c.toml"
    path.write_text(text)
    assert R.load(path) == from_flags(*flags)


def test_print_config_names_every_resolved_value_with_its_unit(capsys):
    text = printed(capsys, "--param", "mu=0.07")
    assert "mu = 0.07  # -; the preset's: 0.05" in text
    assert "# k_g = 50000000.0  # N/m" in text
    assert "# worm_speed = 157.07963267948966  # rad/s (1500 rpm)" in text
    assert "t_end = 2.0  # s" in text
    assert "drive: paper preset, bronze wheel" in text


def test_a_value_set_beside_a_wheel_is_stated_where_it_replaces_the_wheels(tmp_path):
    # a file that sets every value (as wormjax wrote them before): the wheel changed, k_g kept
    full = C.resolve(R.from_dict({}))
    full["wheel"] = "cast_iron"
    cfg = R.from_dict(full)
    assert float(cfg.params.k_g) == 0.5e8     # the rule: a [params] value replaces the wheel's
    line = common.describe(cfg)
    assert "k_g = 5e+07 N/m (replaces the cast_iron wheel's 3.5e+07)" in line
    assert "k_g set" in common.drive_label(cfg)
    assert "set in [params]" not in common.describe(R.from_dict({"wheel": "cast_iron"}))


@pytest.mark.parametrize("argv, suggestion", [
    (["simulate", "--t_end", "1"], "--t_end: unknown option; did you mean --t-end?"),
    (["simulate", "--print_config"], "did you mean --print-config?"),
    (["sweep", "--sett", "mu=0.05,0.06"], "did you mean --set?"),
    (["response", "--speeds", "300:3000:5"], "did you mean --speed?"),
    (["simulat"], "did you mean simulate?"),
    (["simulate", "--wheel", "castiron"], "did you mean cast_iron?"),
])
def test_a_near_miss_is_one_line_naming_the_nearest_name(tmp_path, capsys, monkeypatch, argv, suggestion):
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == common.EXIT_USAGE
    out, err = capsys.readouterr()
    assert suggestion in err and len(err.splitlines()) == 1 and out == ""
    assert list(tmp_path.iterdir()) == []


def test_an_unknown_option_far_from_every_name_gets_no_guess(capsys):
    assert cli.main(["simulate", "--colour", "red"]) == common.EXIT_USAGE
    err = capsys.readouterr().err
    assert "--colour: unknown option" in err and "did you mean" not in err


def test_a_speed_is_said_in_rpm(capsys):
    cfg = from_flags("--param", "worm_speed_rpm=1200")
    assert "worm_speed = 125.664 rad/s (1200 rpm) (replaces the preset's 157.08)" in common.describe(cfg)
    # the command line's help names the rpm form of a speed
    help_text = cli.build_parser().commands["simulate"].format_help()
    assert "worm_speed_rpm=1200" in help_text.replace("\n", " ").replace("  ", "")


def test_check_gives_speeds_in_rpm_and_angles_in_degrees(capsys):
    assert cli.main(["check", "--param", "worm_speed_rpm=1200"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("drive: paper preset, bronze wheel")
    assert "rad/s (1200 rpm)" in out and "rad (3.9666667 deg)" in out


@pytest.mark.parametrize("data", [
    {"preset": "consistent", "params": {"k_g": 3.3e7, "m2": 1.1, "lead_angle_deg": 4.0},
     "fluctuation": {"kind": "table", "values": [1.0, 2.0, 2.0, 1.5]},
     "tune": {"channel": "theta_gy", "parameters": ["k_w", "mu"], "iterations": 3, "bounds": {"k_w": [5e7, 2e8]}},
     "sweep": {"values": {"k_g": [3e7, 5e7]}, "metrics": ["rms:x1", "efficiency"]}},
    {"wheel": "cast_iron", "fluctuation": {"kind": "smoothed", "width": 0.05},
     "simulation": {"t_end": 0.5, "settle_time": 0.1, "dofs": ["x1", "theta_gx"], "every": 3}},
    {"params": {"motor_power": 500.0, "worm_speed_rpm": 1000.0}},
])
def test_the_file_of_any_configuration_reads_back_the_same(data):
    cfg = R.from_dict(data)
    text = C.dumps_config(cfg)
    assert R.from_dict(tomllib.loads(text)) == cfg
