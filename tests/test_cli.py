"""End-to-end tests of the ``wormjax`` command, run as a user runs it (short horizons)."""

import csv
import json
import os
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from wormjax import cli, config

SHORT = ["--t-end", "0.05", "--dt", "1e-5", "--quiet"]


def run(args, capsys):
    rc = cli.main(args)
    out, err = capsys.readouterr()
    return rc, out, err


def test_default_simulate_writes_expected_files(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    rc, out, err = run(["simulate", *SHORT], capsys)
    assert rc == 0, err
    folder = tmp_path / "results" / "simulate"
    names = set(os.listdir(folder))
    assert {"summary.json", "config.toml", "history.npz", "table.txt", "time_histories.png", "spectra.png"} <= names
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["floquet"]["radius"] == pytest.approx(0.99899, abs=1e-4)
    assert summary["peak_amplitude"]["theta_gx"] > 0
    assert 0 < summary["load"]["efficiency"] < 1
    with np.load(folder / "history.npz") as data:
        assert data["vibration"].shape[1] == 14
        assert data["t"].shape[0] == data["q"].shape[0]
        assert data["t"][1] - data["t"][0] == pytest.approx(1e-4)  # decimated
    assert "Floquet radius" in out and "theta_gx" in out and "efficiency" in out
    assert "Natural frequencies" in out


def test_progress_bar_on_stderr_and_quiet(tmp_path, capsys):
    rc, _, err = run(["simulate", "--t-end", "0.02", "--dt", "1e-5", "--out", str(tmp_path / "a")], capsys)
    assert rc == 0 and "100%" in err
    # stderr is not a terminal here: a few plain lines, no carriage-return redraws
    assert "\r" not in err and len(err.splitlines()) <= cli.PROGRESS_MARKS + 2, err
    rc, _, err = run(["simulate", *SHORT, "--out", str(tmp_path / "b")], capsys)
    assert rc == 0 and "%" not in err


def test_print_config_round_trips(tmp_path, capsys):
    rc, out, _ = run(["simulate", "--print-config", "--wheel", "cast_iron"], capsys)
    assert rc == 0
    path = tmp_path / "c.toml"
    path.write_text(out)
    assert config.load(path) == cli.build_config(cli.build_parser().parse_args(["simulate", "--wheel", "cast_iron"]))
    assert tomllib.loads(out)["params"]["k_g"] == 0.35e8
    assert not (tmp_path / "results").exists()


def test_config_file_and_param_override(tmp_path, capsys):
    path = tmp_path / "run.toml"
    path.write_text('wheel = "cast_iron"\n[params]\nmu = 0.06\n[simulation]\nt_end = 0.05\ndt = 1e-5\n'
                    'settle_time = 0.01\n')
    rc, _, err = run(["simulate", "--config", str(path), "--quiet", "--out", str(tmp_path / "r")], capsys)
    assert rc == 0, err
    resolved = tomllib.loads((tmp_path / "r" / "config.toml").read_text())
    assert resolved["params"]["mu"] == 0.06 and resolved["params"]["k_g"] == 0.35e8


def test_modes(tmp_path, capsys):
    rc, out, err = run(["modes", "--quiet", "--out", str(tmp_path / "m")], capsys)
    assert rc == 0, err
    names = set(os.listdir(tmp_path / "m"))
    assert {"frequencies.csv", "campbell.csv", "campbell.png", "shapes.npz", "summary.json"} <= names
    summary = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert summary["frequencies"]["mean"][1] > 0
    assert summary["floquet_radius"] < 1
    rows = list(csv.DictReader(open(tmp_path / "m" / "campbell.csv")))
    first = [r for r in rows if r["mode"] == "1" and r["harmonic"] == "1"][0]
    # resonant speed = natural frequency / mesh frequency per rpm (25 Hz at 1500 rpm)
    assert float(first["resonant_rpm"]) == pytest.approx(float(first["frequency_Hz"]) * 60, rel=1e-9)
    assert "Resonant speeds" in out


def test_sweep_set(tmp_path, capsys):
    rc, out, err = run(["sweep", *SHORT, "--set", "mu=0.05,0.06", "--set", "k_g=3.5e7,5e7",
                        "--metrics", "peak:theta_gx,efficiency", "--out", str(tmp_path / "s")], capsys)
    assert rc == 0, err
    rows = list(csv.DictReader(open(tmp_path / "s" / "sweep.csv")))
    assert len(rows) == 4
    assert set(rows[0]) == {"mu", "k_g", "peak:theta_gx", "efficiency", "floquet_radius"}
    assert float(rows[0]["efficiency"]) > float(rows[2]["efficiency"])  # more friction, less efficient
    assert (tmp_path / "s" / "sweep.png").exists()


def test_sweep_from_config_zip(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text('[sweep]\nmode = "zip"\nmetrics = ["efficiency"]\n[sweep.values]\nmu = [0.05, 0.07]\n'
                    'k_g = [3.5e7, 5e7]\n')
    rc, _, err = run(["sweep", "--config", str(path), "--quiet", "--out", str(tmp_path / "z")], capsys)
    assert rc == 0, err
    assert len(list(csv.DictReader(open(tmp_path / "z" / "sweep.csv")))) == 2


def test_tune_few_steps(tmp_path, capsys):
    rc, out, err = run(["tune", *SHORT, "--steps", "2", "--out", str(tmp_path / "t")], capsys)
    assert rc == 0, err
    summary = json.loads((tmp_path / "t" / "summary.json").read_text())
    assert len(summary["path"]) == 3
    for rec in summary["path"]:
        for name in ("k_w", "k_g"):
            lo, hi = summary["bounds"][name]
            assert lo < rec[name] < hi
    assert summary["best"]["loss"] <= summary["path"][0]["loss"]
    assert (tmp_path / "t" / "path.png").exists()


def test_check_subprocess(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "wormjax.cli", "check"], capture_output=True, text=True,
                          cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "wheel_pitch_radius = 25 mm" in proc.stdout
    assert "N/m" in proc.stdout and "self_locking_friction" in proc.stdout
    assert not any(tmp_path.iterdir())


BAD = [
    ("unknown key", "[params]\nk_gg = 1e8\n", ["k_gg", "unknown key"]),
    ("wrong type", '[params]\nmu = "a"\n', ["mu", '"a"', "must be a number"]),
    ("missing required", '[sweep]\nmode = "grid"\n', ["values", "missing (required)"]),
    ("non-positive stiffness", "[params]\nk_g = 0.0\n", ["k_g", "must be > 0"]),
    ("non-positive mass", "[params]\nm1 = -2.0\n", ["m1", "-2", "must be > 0"]),
    ("non-positive inertia", "[params]\nI_wy = 0.0\n", ["I_wy", "must be > 0"]),
    ("NaN", "[params]\nk_w = nan\n", ["k_w", "nan", "finite"]),
    ("negative mu", "[params]\nmu = -0.01\n", ["mu", "-0.01"]),
    ("bad time step", "[simulation]\ndt = -1e-5\n", ["dt", "must be > 0"]),
]


@pytest.mark.parametrize("command", ["simulate", "sweep"])
@pytest.mark.parametrize("kind,text,expected", BAD, ids=[b[0] for b in BAD])
def test_bad_configuration(tmp_path, capsys, command, kind, text, expected):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out_dir = tmp_path / "out"
    extra = ["--set", "mu=0.05"] if command == "sweep" and kind != "missing required" else []
    rc, out, err = run([command, "--config", str(path), "--out", str(out_dir), "--quiet", *extra], capsys)
    assert rc == 2
    assert len(err.strip().splitlines()) == 1, err
    for piece in expected:
        assert piece in err, (piece, err)
    assert str(path) in err
    assert not out_dir.exists()
    assert sorted(os.listdir(tmp_path)) == ["bad.toml"]


def test_bad_command_line_values(tmp_path, capsys):
    rc, _, err = run(["sweep", "--set", "mu=0.05,abc", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "abc" in err and not (tmp_path / "o").exists()
    rc, _, err = run(["sweep", "--set", "mu=-0.05", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "mu" in err and not (tmp_path / "o").exists()
    rc, _, err = run(["simulate", "--t-end", "-1", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "t_end" in err and not (tmp_path / "o").exists()


def test_existing_results_folder_refused_and_untouched(tmp_path, capsys):
    folder = tmp_path / "r"
    folder.mkdir()
    (folder / "keep.txt").write_text("old")
    stamp = os.stat(folder / "keep.txt").st_mtime_ns
    rc, _, err = run(["simulate", *SHORT, "--out", str(folder)], capsys)
    assert rc == 2 and "not empty" in err and str(folder) in err and "--overwrite" in err
    assert os.listdir(folder) == ["keep.txt"]
    assert (folder / "keep.txt").read_text() == "old" and os.stat(folder / "keep.txt").st_mtime_ns == stamp
    rc, _, err = run(["simulate", *SHORT, "--out", str(folder), "--overwrite"], capsys)
    assert rc == 0, err
    assert not (folder / "keep.txt").exists() and (folder / "summary.json").exists()  # replaced, not merged
    assert sorted(os.listdir(tmp_path)) == ["r"]


def test_interrupt_during_run_writes_nothing(tmp_path, capsys, monkeypatch):
    def interrupt(self, fraction, done=None, total=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli.TextProgress, "__call__", interrupt)
    rc, _, err = run(["simulate", "--t-end", "0.05", "--dt", "1e-5", "--out", str(tmp_path / "r")], capsys)
    assert rc == cli.EXIT_INTERRUPTED and "interrupted" in err
    assert not (tmp_path / "r").exists()


def test_interrupted_write_leaves_nothing(tmp_path, capsys, monkeypatch):
    import wormjax.output as output

    def broken_savez(f, **arrays):
        f.write(b"PK\x03\x04 partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(output.np, "savez", broken_savez)
    folder = tmp_path / "r"
    rc, _, err = run(["simulate", *SHORT, "--out", str(folder)], capsys)
    assert rc == cli.EXIT_INTERRUPTED
    assert len(err.strip().splitlines()) == 1 and "interrupted" in err and "Traceback" not in err
    assert os.listdir(tmp_path) == []  # neither the folder nor its temporary sibling


def test_core_modules_do_not_import_matplotlib():
    code = ("import sys, wormjax, wormjax.sweep, wormjax.metrics, wormjax.tune, wormjax.config, wormjax.output; "
            "print('matplotlib' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"
