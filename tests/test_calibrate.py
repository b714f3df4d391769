"""Calibration to measurements: synthetic data made at hidden parameters plus Gaussian noise
are recovered within their 95 % intervals, the intervals cover the truth as often as they
say (slow), a parameter the data do not see is named, bad data is refused in one line
naming the file, column and row, and ``wormjax calibrate`` runs end to end.

The default tier fits natural frequencies (no time stepping); the data are made by
:func:`wormjax.modes` (numpy's eigensolver), a route apart from the fit's own.
"""

import csv
import json
import os

import numpy as np
import pytest

import wormjax
from wormjax._app import cli
from wormjax._design import calibrate as calibration
from wormjax._design.measurements import DataError

HIDDEN_K_G = 4.2e7
MODES = [2, 3, 4, 5, 6]
FREQUENCY_NOISE = 0.5   # Hz


@pytest.fixture(scope="module")
def paper():
    return wormjax.paper_preset()


@pytest.fixture(scope="module")
def modal(paper):
    """Modal frequencies of the drive at a hidden k_g, with Gaussian noise of known size."""
    f = np.asarray(wormjax.modes(paper.replace(k_g=HIDDEN_K_G)).states["mean"].frequencies)[MODES]
    noisy = f + FREQUENCY_NOISE * np.random.default_rng(7).standard_normal(len(MODES))
    return wormjax.MeasuredFrequencies(MODES, noisy, noise=FREQUENCY_NOISE)


@pytest.fixture(scope="module")
def modal_fit(paper, modal):
    # backlash does nothing to a linear mesh: the data cannot see it
    return wormjax.calibrate(paper, modal, fit=("k_g", "backlash"))


def test_modal_frequencies_recover_the_hidden_stiffness(modal_fit):
    lo, hi = modal_fit.ci95["k_g"]
    assert lo < HIDDEN_K_G < hi
    assert modal_fit.estimate["k_g"] == pytest.approx(HIDDEN_K_G, rel=0.02)
    # the interval is the estimate's: exp(log p +- q std_log), q the normal quantile (noise given)
    assert modal_fit.quantile == pytest.approx(1.959964, rel=1e-6)
    assert np.log(hi / lo) / 2 == pytest.approx(modal_fit.quantile * modal_fit.std_log["k_g"], rel=1e-9)
    # the residuals are the data less the model, and the model at the estimate is numpy's
    block = modal_fit.residuals[0]
    f_fit = np.asarray(wormjax.modes(modal_fit.params).states["mean"].frequencies)[MODES]
    assert np.asarray(block["model"]) == pytest.approx(f_fit, rel=1e-9)
    assert np.asarray(block["residual"]) == pytest.approx(np.asarray(block["data"]) - f_fit, abs=1e-6)


def test_standard_error_matches_finite_differences_of_the_model(paper, modal_fit):
    """Gauss-Newton: var(log k_g) = sigma^2 / sum (d f_i / d log k_g)^2, the derivatives here
    by central differences of numpy's eigenvalues."""
    k = modal_fit.estimate["k_g"]
    h = 1e-4

    def f(k_g):
        return np.asarray(wormjax.modes(paper.replace(k_g=k_g)).states["mean"].frequencies)[MODES]

    slope = (f(k * np.exp(h)) - f(k * np.exp(-h))) / (2 * h)
    std_log = FREQUENCY_NOISE / np.sqrt(np.sum(slope ** 2))
    assert modal_fit.std_log["k_g"] == pytest.approx(std_log, rel=1e-4)


def test_a_parameter_without_effect_is_named_undetermined(modal_fit):
    assert modal_fit.undetermined == ("backlash",)
    assert modal_fit.std["backlash"] == np.inf and np.isfinite(modal_fit.std["k_g"])
    assert modal_fit.singular_values[-1] <= 1e-8 * modal_fit.singular_values[0]
    assert np.isnan(modal_fit.correlation[0, 1]) and modal_fit.correlation[0, 0] == pytest.approx(1.0)


@pytest.mark.slow
def test_a_product_the_data_see_only_together_is_undetermined(paper, modal):
    """The frequencies see the tooth stiffnesses only through their series pair stiffness."""
    r = wormjax.calibrate(paper, modal, fit=("k_g", "k_w"))
    assert set(r.undetermined) == {"k_g", "k_w"}
    pair = lambda p: p["k_g"] * p["k_w"] / (p["k_g"] + p["k_w"])   # noqa: E731
    truth = pair(dict(k_g=HIDDEN_K_G, k_w=float(paper.k_w)))
    assert pair(r.estimate) == pytest.approx(truth, rel=0.02)


# --- bad data ---------------------------------------------------------------------------------


def _csv(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


BAD = [
    ("no_t.csv", "F_n,theta_gy\n1,2\n", "the first column is 'F_n'", None, None),
    ("t_second.csv", "F_n,t\n1,0\n", "column 't' must come first", None, None),
    ("unsorted.csv", "t,F_n\n0,1\n0.002,1\n0.001,1\n", "is before row 2", "t", 3),
    ("repeated.csv", "t,F_n\n0,1\n0.001,1\n0.001,1\n", "repeats row 2", "t", 3),
    ("nan.csv", "t,F_n\n0,1\n0.001,nan\n", "finite number", "F_n", 2),
    ("word.csv", "t,F_n\n0,1\n0.001,high\n", "is not a number", "F_n", 2),
    ("ragged.csv", "t,F_n\n0,1\n0.001\n", "1 values for the 2 columns", None, 2),
    ("channel.csv", "t,theta_gyy\n0,1\n0.001,1\n", "did you mean 'theta_gy'", "theta_gyy", None),
    ("before.csv", "t,F_n\n-0.001,1\n0.001,1\n", "before the run from rest", "t", 1),
    ("mode.csv", "mode,frequency_Hz\n1,20\n14,30\n", "from 1 to 13", "mode", 2),
    ("peaks.csv", "rpm,theta_gy\n900,1e-7\n900,2e-7\n", "repeats an earlier row", "rpm", 2),
]


@pytest.mark.parametrize("name,text,problem,column,row", BAD, ids=[b[0] for b in BAD])
def test_bad_data_is_refused_naming_file_column_and_row(tmp_path, name, text, problem, column, row):
    path = _csv(tmp_path, name, text)
    with pytest.raises(DataError) as err:
        wormjax.load_measurements(path)
    message = str(err.value)
    assert "\n" not in message and message.startswith(path) and problem in message
    if column is not None:
        assert f"column {column!r}" in message
    if row is not None:
        assert f"row {row}" in message


def test_nan_in_an_npz_file_is_refused(tmp_path):
    path = str(tmp_path / "rig.npz")
    np.savez(path, t=np.array([0.0, 1e-3, 2e-3]), F_n=np.array([1.0, 2.0, np.nan]))
    with pytest.raises(DataError, match=r"rig.npz: column 'F_n', row 3: nan"):
        wormjax.load_measurements(path)


@pytest.mark.parametrize("text,response,problem", [
    ("t,F_n\n0,1\n0.000001,1\n0.01,1\n", "transient", "finer than the run's step"),
    ("t,F_n\n0,1\n0.01,1\n0.02,1\n", "steady", "less than one mesh period"),
], ids=["finer_than_dt", "shorter_than_a_period"])
def test_a_span_the_run_cannot_cover_is_refused_before_any_work(tmp_path, paper, text, response, problem):
    path = _csv(tmp_path, "span.csv", text)
    data = wormjax.load_measurements(path, response=response)
    with pytest.raises(DataError) as err:
        calibration.prepare(paper, data, ("mu",))
    assert str(err.value).startswith(path) and "column 't', row" in str(err.value) and problem in str(err.value)


def test_bad_arguments_are_refused(paper, modal):
    with pytest.raises(ValueError, match="'k_gg' is not a field of Params"):
        calibration.prepare(paper, modal, ("k_gg",))
    with pytest.raises(ValueError, match=r"\[calibrate.bounds\] k_g"):
        calibration.prepare(paper, modal, ("k_g",), bounds={"k_g": (1e8, 2e8)})
    with pytest.raises(ValueError, match="5 values for 6 fitted"):
        calibration.prepare(paper, modal, ("k_g", "k_w", "mu", "m1", "m2", "k_x1"))


# --- the command ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def modal_file(tmp_path_factory, modal):
    path = tmp_path_factory.mktemp("rig") / "modal.csv"
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["mode", "frequency_Hz"])
        writer.writerows(zip(modal.mode.tolist(), modal.frequency.tolist()))
    return str(path)


def test_command_writes_its_results_folder(tmp_path, capsys, modal_file, modal):
    out = tmp_path / "cal"
    rc = cli.main(["calibrate", "--data", modal_file, "--fit", "k_g,backlash", "--noise",
                   f"frequency_Hz={FREQUENCY_NOISE}", "--quiet", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert {"summary.json", "fit.png", "residuals.csv", "table.txt", "manifest.json"} <= set(os.listdir(out))
    summary = json.loads((out / "summary.json").read_text())
    assert {"estimate", "std", "ci95"} <= set(summary)
    lo, hi = summary["ci95"]["k_g"]
    assert lo < HIDDEN_K_G < hi
    assert summary["undetermined"] == ["backlash"] and "not determined by the data: backlash" in text
    with open(out / "residuals.csv") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["data"]) for r in rows] == pytest.approx(modal.frequency.tolist(), rel=1e-12)
    assert [int(float(r["x"])) for r in rows] == MODES
    for r in rows:
        assert float(r["residual"]) == pytest.approx(float(r["data"]) - float(r["model"]), abs=1e-9)


def test_command_refuses_bad_data_and_writes_nothing(tmp_path, capsys):
    path = _csv(tmp_path, "rig.csv", "t,F_n\n0,1\n0.001,1\n0.0005,1\n")
    out = tmp_path / "cal"
    rc = cli.main(["calibrate", "--data", path, "--fit", "mu", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists()
    assert err.count("\n") == 1 and f"{path}: column 't', row 3" in err
    rc = cli.main(["calibrate", "--data", path, "--fit", "muu", "--out", str(out)])
    assert rc == 2 and not out.exists()


# --- histories (slow: each fit compiles its runs and their forward-mode Jacobians) ------------


STEADY_STEPS = 200


def _steady_record(truth, channels, seed, *, noise=0.02, shift=0.3, periods=1.5):
    """A record of the operating state at ``truth`` from wormjax.steady_state, with its time
    origin ``shift`` periods into the period and Gaussian noise of ``noise`` times each
    channel's spread."""
    r = wormjax.steady_state(truth, steps_per_period=STEADY_STEPS)
    T = float(r.t[-1])
    t_model = np.concatenate([[0.0], np.asarray(r.t)])
    t = np.arange(0.0, periods * T, 2 * T / STEADY_STEPS)
    rng = np.random.default_rng(seed)
    out = {}
    for c in channels:
        y = np.asarray(r.channel(c))
        clean = np.interp(np.mod(t + shift * T, T), t_model, np.concatenate([y[-1:], y]))
        out[c] = clean + noise * np.std(clean) * rng.standard_normal(len(t))
    return wormjax.MeasuredHistory(t, out, response="steady"), T


@pytest.mark.slow
def test_steady_record_recovers_parameters_and_phase(paper):
    truth = paper.replace(mu=0.055, k_g=HIDDEN_K_G)
    data, T = _steady_record(truth, ("theta_gy", "F_n"), seed=1)
    r = wormjax.calibrate(paper, data, fit=("mu", "k_g"), dt=T / STEADY_STEPS)
    for name, value in (("mu", 0.055), ("k_g", HIDDEN_K_G)):
        assert r.ci95[name][0] < value < r.ci95[name][1], (name, r.ci95[name])
    assert r.phases["<data>"] == pytest.approx(0.3 * T, abs=2 * T / STEADY_STEPS)
    assert r.noise["theta_gy"]["estimated"] and r.undetermined == ()


@pytest.mark.slow
def test_history_from_rest_recovers_parameters(paper):
    truth = paper.replace(mu=0.055, k_g=HIDDEN_K_G)
    run = wormjax.simulate(truth, t_end=0.05, dt=1e-5, settle_time=0.0, floquet=False, every=10)
    rng = np.random.default_rng(3)
    channels = {}
    for c in ("theta_gy", "F_n"):
        y = np.asarray(run.channel(c))
        channels[c] = y + 0.02 * np.std(y) * rng.standard_normal(len(y))
    r = wormjax.calibrate(paper, wormjax.MeasuredHistory(np.asarray(run.t), channels), fit=("mu", "k_g"), dt=1e-5,
                          starts=2)
    for name, value in (("mu", 0.055), ("k_g", HIDDEN_K_G)):
        assert r.ci95[name][0] < value < r.ci95[name][1], (name, r.ci95[name])
    assert len(r.starts) == 2 and all(s["converged"] for s in r.starts)


@pytest.mark.slow
def test_speed_peaks_recover_the_hidden_stiffness(paper):
    rpm = [600.0, 1200.0, 1500.0]   # 900 rpm is Floquet-unstable: no operating state there
    truth = wormjax.speed_response(paper.replace(k_g=HIDDEN_K_G), rpm, channels=("theta_gy",), dt=2e-4)
    peaks = np.asarray(truth.peaks["theta_gy"])
    sigma = 0.01 * peaks.mean()
    data = wormjax.MeasuredSpeedPeaks(rpm, {"theta_gy": peaks + sigma * np.random.default_rng(5).standard_normal(3)},
                                      noise={"theta_gy": sigma})
    r = wormjax.calibrate(paper, data, fit=("k_g",), dt=2e-4)
    assert r.ci95["k_g"][0] < HIDDEN_K_G < r.ci95["k_g"][1]


@pytest.mark.slow
def test_the_95_percent_interval_covers_the_truth_as_often_as_it_says(paper):
    """100 noise seeds of a steady record, 2 parameters: 200 intervals, of which 88-99 %
    must cover the truth (a binomial count of mean 190 and spread 3)."""
    truth = paper.replace(mu=0.055, k_g=HIDDEN_K_G)
    covered = total = 0
    for seed in range(100):
        data, T = _steady_record(truth, ("theta_gy",), seed=100 + seed, noise=0.05)
        r = wormjax.calibrate(paper, data, fit=("mu", "k_g"), dt=T / STEADY_STEPS)
        for name, value in (("mu", 0.055), ("k_g", HIDDEN_K_G)):
            covered += r.ci95[name][0] < value < r.ci95[name][1]
            total += 1
    assert 0.88 <= covered / total <= 0.99, covered


@pytest.mark.slow
def test_benchmark_case_runs_and_recovers_the_truth():
    import pathlib
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
    from benchmarks import bench_calibration

    res = bench_calibration.run(quick=True)
    assert "error" not in res, res.get("error")
    assert all(res["covers_truth"].values()) and res["wall_s"] >= res["run_s"] > 0


def test_command_help(capsys):
    assert cli.main(["calibrate", "--help"]) == 0 and cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "--fit NAMES" in out and "standard errors, 95 %" in out
