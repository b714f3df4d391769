"""End-to-end tests of the ``wormjax`` command, run as a user runs it (short horizons)."""

import csv
import json
import os
import subprocess
import sys
import tomllib

import numpy as np
import pytest

import wormjax
from wormjax._app import cli
from wormjax._app import common
from wormjax._app import config_reader

# End-to-end and sweep cases: each compiles its own programs; run with -m slow.
pytestmark = pytest.mark.slow

SHORT = ["--t-end", "0.05", "--dt", "1e-5", "--quiet"]
STEADY = ["--dt", "2e-5", "--quiet"]   # the operating state: one mesh period of 2000 steps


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
    # (the estimate, the three stages, the bar's lines and the last line with the whole time)
    assert "\r" not in err and len(err.splitlines()) <= common.PROGRESS_MARKS + 6, err
    assert "[1/3] compiling and integrating" in err and "[3/3] figures and files" in err
    rc, _, err = run(["simulate", *SHORT, "--out", str(tmp_path / "b")], capsys)
    assert rc == 0 and "%" not in err


def test_print_config_round_trips(tmp_path, capsys):
    rc, out, _ = run(["simulate", "--print-config", "--wheel", "cast_iron"], capsys)
    assert rc == 0
    path = tmp_path / "c.toml"
    path.write_text(out)
    assert config_reader.load(path) == common.build_config(cli.build_parser().parse_args(["simulate", "--wheel", "cast_iron"]))
    # the wheel's k_g is a comment: the file follows a later change of wheel
    assert "k_g" not in tomllib.loads(out)["params"] and "# k_g = 35000000.0  # N/m" in out
    assert not (tmp_path / "results").exists()


def test_config_file_and_param_override(tmp_path, capsys):
    path = tmp_path / "run.toml"
    path.write_text('wheel = "cast_iron"\n[params]\nmu = 0.06\n[simulation]\nt_end = 0.05\ndt = 1e-5\n'
                    'settle_time = 0.01\n')
    rc, _, err = run(["simulate", "--config", str(path), "--quiet", "--out", str(tmp_path / "r")], capsys)
    assert rc == 0, err
    written = config_reader.load(tmp_path / "r" / "config.toml")
    assert float(written.params.mu) == 0.06 and float(written.params.k_g) == 0.35e8
    assert written == config_reader.load(path)


def test_an_edited_print_config_runs_the_drive_of_the_flags(tmp_path, capsys):
    # the printed file with its wheel and one parameter changed: the Floquet radius of the
    # run is the one of the same drive given by flags, not the bronze drive's
    rc, text, _ = run(["simulate", "--print-config"], capsys)
    assert rc == 0
    path = tmp_path / "run.toml"
    path.write_text(text.replace('wheel = "bronze"', 'wheel = "cast_iron"').replace("# mu = 0.05  # -", "mu = 0.07"))
    short = ["--t-end", "0.01", "--dt", "1e-5", "--quiet", "--history", "off"]
    radius = {}
    for name, options in (("file", ["--config", str(path)]), ("flags", ["--wheel", "cast_iron", "--param", "mu=0.07"]),
                          ("bronze", ["--param", "mu=0.07"])):
        rc, out, err = run(["simulate", *options, *short, "--out", str(tmp_path / name)], capsys)
        assert rc == 0, err
        radius[name] = json.loads((tmp_path / name / "summary.json").read_text())["floquet"]["radius"]
        assert ("cast_iron wheel" in out) == (name != "bronze")
    assert radius["file"] == radius["flags"]
    assert abs(radius["file"] - radius["bronze"]) > 1e-3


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


def test_history_envelope_reaches_the_reported_peaks(tmp_path, capsys):
    # item 5: a history sampled every 1e-4 s stayed 8-11 % below the table's peaks
    out = tmp_path / "e"
    rc, _, err = run(["simulate", "--t-end", "0.1", "--quiet", "--out", str(out)], capsys)
    assert rc == 0, err
    summary = json.loads((out / "summary.json").read_text())
    z = np.load(out / "history.npz")
    after = z["t"] >= summary["settle_time"]
    names = list(z["dof_names"])
    for dof in ("theta_gy", "y1", "x1"):
        i = names.index(dof)
        reached = max(np.abs(z["vibration_min"][after, i]).max(), np.abs(z["vibration_max"][after, i]).max())
        assert reached >= summary["peak_amplitude"][dof] * (1 - 1e-12), dof
        assert reached <= summary["peak_amplitude"][dof] * 1.01, dof
    assert "every 20 steps" in (out / "table.txt").read_text()


def test_sweep_set(tmp_path, capsys):
    rc, out, err = run(["sweep", *STEADY, "--set", "mu=0.05,0.06", "--set", "k_g=3.5e7,5e7",
                        "--metrics", "peak:theta_gx,efficiency", "--out", str(tmp_path / "s")], capsys)
    assert rc == 0, err
    rows = list(csv.DictReader(open(tmp_path / "s" / "sweep.csv")))
    assert len(rows) == 4
    assert set(rows[0]) == {"mu", "k_g", "peak:theta_gx", "efficiency", "floquet_radius"}
    assert float(rows[0]["efficiency"]) > float(rows[2]["efficiency"])  # more friction, less efficient
    # the default response is the operating state: each peak is that point's steady state
    point = wormjax.paper_preset().replace(mu=float(rows[1]["mu"]), k_g=float(rows[1]["k_g"]))
    expected = float(wormjax.steady_state(point, dt=2e-5).peak("theta_gx"))
    assert float(rows[1]["peak:theta_gx"]) == pytest.approx(expected, rel=1e-9)
    assert (tmp_path / "s" / "sweep.png").exists()


def test_steady_sweep_refuses_a_run_length(tmp_path, capsys):
    rc, _, err = run(["sweep", *SHORT, "--set", "mu=0.05", "--out", str(tmp_path / "s")], capsys)
    assert rc == 2 and "--t-end 0.05: applies to --response transient" in err
    assert not (tmp_path / "s").exists()


def test_sweep_from_config_zip(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text('[sweep]\nmode = "zip"\nmetrics = ["efficiency"]\n[sweep.values]\nmu = [0.05, 0.07]\n'
                    'k_g = [3.5e7, 5e7]\n')
    rc, _, err = run(["sweep", "--config", str(path), "--quiet", "--out", str(tmp_path / "z")], capsys)
    assert rc == 0, err
    assert len(list(csv.DictReader(open(tmp_path / "z" / "sweep.csv")))) == 2


def test_tune_few_steps(tmp_path, capsys, figures):
    rc, out, err = run(["tune", *STEADY, "--iterations", "2", "--out", str(tmp_path / "t")], capsys)
    assert rc == 0, err
    summary = json.loads((tmp_path / "t" / "summary.json").read_text())
    assert len(summary["path"]) == 3
    for rec in summary["path"]:
        for name in ("k_w", "k_g"):
            lo, hi = summary["bounds"][name]
            assert lo < rec[name] < hi
    assert summary["best"]["loss"] <= summary["path"][0]["loss"]
    assert (tmp_path / "t" / "path.png").exists()
    # issue 13, item 10: tune's "peak" is the smooth peak, and every output says so
    assert "smooth peak" in out
    assert next(csv.reader(open(tmp_path / "t" / "path.csv")))[2] == "smooth_peak"
    labels = [ax.get_ylabel() for ax in figures["path.png"].axes]
    assert "smooth peak of theta_gy [rad]" in labels and "Floquet radius [-]" in labels


def test_check_subprocess(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "wormjax", "check"], capture_output=True, text=True,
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

    monkeypatch.setattr(common.TextProgress, "__call__", interrupt)
    rc, _, err = run(["simulate", "--t-end", "0.05", "--dt", "1e-5", "--out", str(tmp_path / "r")], capsys)
    assert rc == common.EXIT_INTERRUPTED and "interrupted" in err
    assert not (tmp_path / "r").exists()


def test_interrupted_write_leaves_nothing(tmp_path, capsys, monkeypatch):
    import wormjax._app.output as output

    def broken_savez(f, **arrays):
        f.write(b"PK\x03\x04 partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(output.np, "savez", broken_savez)
    folder = tmp_path / "r"
    rc, _, err = run(["simulate", *SHORT, "--out", str(folder)], capsys)
    assert rc == common.EXIT_INTERRUPTED
    assert len(err.strip().splitlines()) == 1 and "interrupted" in err and "Traceback" not in err
    assert os.listdir(tmp_path) == []  # neither the folder nor its temporary sibling


def test_core_modules_do_not_import_matplotlib():
    code = ("import sys, wormjax, wormjax._design.sweep, wormjax._app.config, wormjax._app.output; "
            "print('matplotlib' in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "False"


# --- issue 13: what a new user met -----------------------------------------------------------

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def figures(monkeypatch):
    """The figures a command makes, by file name (captured as they are written)."""
    from wormjax._app import output

    made, original = {}, output.write_figure

    def write(path, fig, **kwargs):
        made[os.path.basename(path)] = fig
        return original(path, fig, **kwargs)

    monkeypatch.setattr(output, "write_figure", write)
    return made


@pytest.mark.parametrize("command", ["simulate", "modes", "check", "sweep"])
def test_unwritable_out_is_refused_before_the_run(tmp_path, capsys, monkeypatch, command):
    # item 1: found only after the whole run, with a traceback and exit status 1
    from wormjax._design import sweep
    from wormjax._model import modal
    from wormjax._response import simulation

    def reached(*a, **k):
        raise AssertionError("computed before checking the results folder")

    for module, name in ((simulation, "simulate"), (modal, "modes"), (sweep, "sweep")):
        monkeypatch.setattr(module, name, reached)
    (tmp_path / "file").write_text("x")
    for out in ("/proc/x", str(tmp_path / "file" / "x")):
        extra = ["--set", "mu=0.05", "--response", "transient"] if command == "sweep" else []
        rc, _, err = run([command, *SHORT, *extra, "--out", out], capsys)
        assert rc == 2 and f"--out {out}" in err and len(err.strip().splitlines()) == 1, err


def test_huge_horizon_refused_and_estimate_matches_the_file(tmp_path, capsys):
    # item 2: --t-end 1e6 ran into an out-of-memory traceback; --t-end 300 silently wrote 744 MB
    rc, _, err = run(["simulate", "--t-end", "1e6", "--out", str(tmp_path / "a")], capsys)
    assert rc == 2 and "--t-end 1e+06" in err and "--every" in err and "--history off" in err
    rc, _, err = run(["simulate", "--t-end", "1e6", "--history", "off", "--out", str(tmp_path / "a")], capsys)
    assert rc == 2 and "--force" in err      # no history to store: the expected time is what stops it
    assert not (tmp_path / "a").exists()
    # --t-end 300 is no longer refused: its histories are streamed to disk (tests/test_streaming.py)
    est = common.estimate(common.build_config(cli.build_parser().parse_args(["simulate", "--t-end", "300"])), "simulate",
                       every=20)
    # the issue measured 744 MB for the 31 columns of then; the envelope adds 30 (min and max)
    assert est["history_file_bytes"] == pytest.approx(744e6 * 61 / 31, rel=0.01)
    assert est["steps"] == 60_000_000
    # the estimate of a run that does go ahead is said first and matches what it writes
    rc, _, err = run(["simulate", "--t-end", "0.05", "--dt", "1e-5", "--out", str(tmp_path / "b")], capsys)
    assert rc == 0 and "5000 steps" in err and "expected about" in err
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    size = (tmp_path / "b" / "history.npz").stat().st_size
    assert manifest["estimate"]["history_file_bytes"] == pytest.approx(size, rel=0.05)


def test_streamed_history_equals_the_one_shot_run(tmp_path, capsys):
    # a history above --memory-limit is streamed to disk in segments of the run: the same
    # file, the same peaks, RMS to round-off, the same figures and outputs
    rc, _, err = run(["simulate", "--t-end", "0.03", "--dt", "1e-5", "--out", str(tmp_path / "whole"), "--quiet"],
                     capsys)
    assert rc == 0, err
    rc, _, err = run(["simulate", "--t-end", "0.03", "--dt", "1e-5", "--out", str(tmp_path / "streamed"),
                      "--memory-limit", "300kB"], capsys)
    assert rc == 0, err
    assert "streamed to history.npz in 3 segments of 1400 steps" in err
    whole, streamed = tmp_path / "whole", tmp_path / "streamed"
    assert sorted(os.listdir(whole)) == sorted(os.listdir(streamed))
    with np.load(whole / "history.npz") as a, np.load(streamed / "history.npz") as b:
        assert a.files == b.files
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    a = json.loads((whole / "summary.json").read_text())
    b = json.loads((streamed / "summary.json").read_text())
    assert a["peak_amplitude"] == b["peak_amplitude"] and a["settle_time"] == b["settle_time"]
    for name, channel in a["channels"].items():
        for key in ("peak", "min", "max"):
            assert b["channels"][name][key] == channel[key], (name, key)
        assert b["channels"][name]["rms"] == pytest.approx(channel["rms"], rel=1e-12)
    assert b["history_streamed"]["segments"] == 3 and "history_streamed" not in a
    assert a["n_steps"] == b["n_steps"] == 3000 and a["floquet"] == b["floquet"]
    assert "streamed to disk in 3 segments" in (streamed / "table.txt").read_text()
    manifest = json.loads((streamed / "manifest.json").read_text())
    assert manifest["estimate"]["streamed"] and "--memory-limit" in manifest["command"]


def test_history_off_keeps_the_peaks_and_writes_no_history(tmp_path, capsys):
    rc, out, err = run(["simulate", *SHORT, "--history", "off", "--out", str(tmp_path / "r")], capsys)
    assert rc == 0, err
    assert sorted(os.listdir(tmp_path / "r")) == ["config.toml", "manifest.json", "summary.json", "table.txt"]
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["peak_amplitude"]["theta_gx"] > 0


def _study_module(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, "studies", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_paper_reproduction_regenerates_its_committed_folder(tmp_path, monkeypatch):
    # item 3: `--out docs/figures` (the README's command) failed on a fresh clone
    import shutil

    figures = tmp_path / "docs" / "figures"
    shutil.copytree(os.path.join(ROOT, "docs", "figures"), figures)
    assert os.listdir(figures)
    study = _study_module("paper_reproduction")

    def quick(args, folder):  # the study's work, reduced to writing its outputs
        for name in study.OWN_OUTPUTS[:-1]:
            folder.write_text(name, "new " + name)
        return 0

    monkeypatch.setattr(study, "_study", quick)
    assert study.main(["--out", str(figures)]) == 0
    assert (figures / "report.md").read_text() == "new report.md"
    assert sorted(os.listdir(figures)) == sorted(study.OWN_OUTPUTS)
    (figures / "notes.txt").write_text("a user's file")
    from wormjax._app.output import ResultsFolderError

    with pytest.raises(ResultsFolderError, match="--overwrite"):
        study.main(["--out", str(figures)])
    assert (figures / "notes.txt").exists()


def test_paper_reproduction_help_points_inside_the_repository():
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "studies", "paper_reproduction.py"), "--help"],
                          capture_output=True, text=True, timeout=120, env=dict(os.environ, PYTHONPATH=ROOT))
    assert proc.returncode == 0, proc.stderr
    assert "../" not in proc.stdout
    for word in proc.stdout.split():
        word = word.strip("().,;")
        if word.endswith(".md"):
            assert os.path.exists(os.path.join(ROOT, word)), word


def test_overwrite_replaces_another_commands_files(tmp_path, capsys):
    # item 4: `simulate --out D` then `modes --out D --overwrite` kept history.npz, spectra.png, ...
    folder = tmp_path / "D"
    assert run(["simulate", *SHORT, "--out", str(folder)], capsys)[0] == 0
    assert "history.npz" in os.listdir(folder)
    rc, _, err = run(["modes", "--quiet", "--out", str(folder), "--overwrite"], capsys)
    assert rc == 0, err
    manifest = json.loads((folder / "manifest.json").read_text())
    assert set(os.listdir(folder)) == {f["name"] for f in manifest["files"]} | {"manifest.json"}
    assert "history.npz" not in os.listdir(folder) and "campbell.csv" in os.listdir(folder)
    assert manifest["command"] == ["wormjax", "modes", "--quiet", "--out", str(folder), "--overwrite"]
    assert manifest["configuration"]["params"]["mu"] == 0.05
    import wormjax

    assert manifest["wormjax_version"] == wormjax.__version__
    assert sorted(os.listdir(tmp_path)) == ["D"]


def test_one_mode_numbering_in_every_modes_output(tmp_path, capsys):
    # item 8: the 23.27 Hz mode was "mode 2" in the table and frequencies.csv, "mode 1" elsewhere
    rc, out, err = run(["modes", "--quiet", "--out", str(tmp_path / "m")], capsys)
    assert rc == 0, err
    freq = [r for r in csv.DictReader(open(tmp_path / "m" / "frequencies.csv")) if r["level"] == "mean"]
    first = min((r for r in freq if r["rigid"] == "False"), key=lambda r: float(r["frequency_Hz"]))
    assert float(first["frequency_Hz"]) == pytest.approx(23.27, abs=0.01)
    number = first["mode"]
    camp = [r for r in csv.DictReader(open(tmp_path / "m" / "campbell.csv"))
            if abs(float(r["frequency_Hz"]) - float(first["frequency_Hz"])) < 1e-9]
    assert camp and {r["mode"] for r in camp} == {number}
    summary = json.loads((tmp_path / "m" / "summary.json").read_text())
    near = [r for r in summary["nearest_resonances"] if abs(r["frequency"] - float(first["frequency_Hz"])) < 1e-9]
    assert near and {str(r["mode"]) for r in near} == {number}
    row = next(line for line in out.splitlines() if line.split()[:1] == [number])
    assert "23.27" in row


def test_dt_values_and_empty_file(tmp_path, capsys):
    # item 9
    rc, _, err = run(["simulate", "--dt", "-1e-6", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "dt" in err and "-1e-06" in err and "expected one argument" not in err
    rc, _, err = run(["simulate", "--dt", "1e-3", "--quiet", "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "--dt 0.001" in err and "resolves none" in err and "--force" in err
    (tmp_path / "empty.toml").write_text("")
    rc, _, err = run(["simulate", "--config", str(tmp_path / "empty.toml"), "--out", str(tmp_path / "o")], capsys)
    assert rc == 2 and "empty.toml" in err and len(err.strip().splitlines()) == 1
    assert sorted(os.listdir(tmp_path)) == ["empty.toml"]


def test_simulate_figures_explain_their_lines(tmp_path, capsys, figures):
    # item 10: the dotted lines of time_histories.png and spectra.png were unexplained
    assert run(["simulate", *SHORT, "--out", str(tmp_path / "r")], capsys)[0] == 0
    legend = figures["time_histories.png"].axes[0].get_legend()
    assert legend is not None and any("settle_time" in t.get_text() for t in legend.get_texts())
    texts = [t.get_text() for t in figures["spectra.png"].axes[0].get_legend().get_texts()]
    assert any("natural" in t for t in texts) and any("f_mesh" in t for t in texts)


def _radius_panel(fig):
    return next(ax for ax in fig.axes if ax.get_ylabel().startswith("Floquet radius"))


def test_sweep_figure_units_stability_line_and_warning(tmp_path, capsys, figures):
    # item 10: no units, no line at radius 1, no wheel or t_end; a warning about peaks it never computed
    rc, out, err = run(["sweep", *STEADY, "--set", "mu=0.05,0.08", "--wheel", "cast_iron", "--formulation", "paper",
                        "--metrics", "efficiency", "--out", str(tmp_path / "s")], capsys)
    assert rc == 0, err
    fig = figures["sweep.png"]
    assert all("[" in ax.get_ylabel() for ax in fig.axes) and fig.axes[-1].get_xlabel() == "mu [-]"
    radius = _radius_panel(fig)
    assert radius.get_yscale() == "linear"
    assert any(list(line.get_ydata()) == [1.0, 1.0] for line in radius.get_lines())
    title = " ".join(fig.texts[0].get_text().split())   # wrapped to the figure's width
    assert "cast_iron" in title and "operating state" in title and "dt = 2e-05 s" in title
    assert "peak amplitudes are not meaningful" not in out


def test_study_friction_figure_radius_panel():
    # item 10: the Floquet panel of fig8_9_friction.png (log axis: ticks like 1.2x10^0, no line at 1)
    from wormjax._app import plots

    fig = plots.sweep_curves([0.05, 0.06, 0.07], {"peak theta_gx [rad]": {"bronze": [1e-6, 2e-6, 5e-6]},
                                                  "Floquet radius [-]": {"bronze": [0.99, 0.999, 1.1]}},
                             xlabel="mu [-]", stability={"bronze": [0.99, 0.999, 1.1]}, logy=True)
    assert fig.axes[0].get_yscale() == "log"
    radius = _radius_panel(fig)
    assert radius.get_yscale() == "linear"
    assert any(list(line.get_ydata()) == [1.0, 1.0] for line in radius.get_lines())
    plots.close(fig)


def test_version_and_check_units(tmp_path, capsys):
    # item 11
    import wormjax

    proc = subprocess.run([sys.executable, "-m", "wormjax", "--version"], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)
    assert proc.returncode == 0 and proc.stdout.strip() == f"wormjax {wormjax.__version__}"
    assert wormjax.__version__ == tomllib.load(open(os.path.join(ROOT, "pyproject.toml"), "rb"))["project"]["version"]
    rc, out, _ = run(["check", "--out", str(tmp_path / "c")], capsys)
    assert rc == 0
    load = out[out.index("Load report"):]
    assert "unit" in load.splitlines()[1]
    assert next(line for line in load.splitlines() if line.startswith("motor_torque")).rstrip().endswith("N m")
    assert sorted(os.listdir(tmp_path / "c")) == ["manifest.json", "summary.json", "table.txt"]


def test_the_estimate_of_the_default_simulate_holds_within_a_factor_of_2(tmp_path):
    # the default run as a user starts it, compiled afresh into an empty cache, then with
    # the cache holding its programs: the wall time of each against its estimate
    import re
    import time

    env = dict(os.environ, PYTHONPATH=str(ROOT), WORMJAX_CACHE_DIR=str(tmp_path / "cache"))
    seen = []
    for call in ("cold", "warm"):
        start = time.monotonic()
        done = subprocess.run([sys.executable, "-m", "wormjax", "simulate", "--out", str(tmp_path / "r"),
                               "--overwrite"], env=env, capture_output=True, text=True, timeout=300)
        wall = time.monotonic() - start
        assert done.returncode == 0, done.stderr
        expected = float(re.search(r"expected about ([0-9.]+) s", done.stderr).group(1))
        seen.append((call, expected, round(wall, 1)))
    print(seen)
    for call, expected, wall in seen:
        assert expected / 2 <= wall <= 2 * expected, seen
