"""Global sensitivity: the estimators against functions with known indices, the unstable
rule, the drive's indices with a seed, the DGSM bound, and the ``wormjax sensitivity`` command."""

import json
import math
import os
import re

import numpy as np
import pytest

import wormjax
from wormjax._app import cli
from wormjax._design import sensitivity

PI = math.pi
A, B = 7.0, 0.1   # the Ishigami function's usual constants
BOX = {"x1": (-PI, PI), "x2": (-PI, PI), "x3": (-PI, PI)}


def ishigami(X):
    return np.sin(X[:, 0]) + A * np.sin(X[:, 1]) ** 2 + B * X[:, 2] ** 4 * np.sin(X[:, 0])


def ishigami_gradient(X):
    return np.stack([np.cos(X[:, 0]) * (1 + B * X[:, 2] ** 4), A * np.sin(2 * X[:, 1]),
                     4 * B * X[:, 2] ** 3 * np.sin(X[:, 0])], axis=1)


# Analytic variances of the Ishigami function on [-pi, pi]^3 (Sobol' and Levitan 1999).
VAR = A**2 / 8 + B * PI**4 / 5 + B**2 * PI**8 / 18 + 0.5
V1, V2, V13 = 0.5 * (1 + B * PI**4 / 5) ** 2, A**2 / 8, 8 * B**2 * PI**8 / 225
FIRST = {"x1": V1 / VAR, "x2": V2 / VAR, "x3": 0.0}
TOTAL = {"x1": (V1 + V13) / VAR, "x2": V2 / VAR, "x3": V13 / VAR}
# nu_i = E[(df/dx_i)^2] with E[x^4] = pi^4 / 5, E[x^6] = pi^6 / 7, E[x^8] = pi^8 / 9 on [-pi, pi]
NU = {"x1": 0.5 * (1 + 2 * B * PI**4 / 5 + B**2 * PI**8 / 9), "x2": A**2 / 2, "x3": 8 * B**2 * PI**6 / 7}


def within(estimate, exact, interval):
    """|estimate - exact| within twice the 95 % half-width (about four standard errors)."""
    half = (interval[1] - interval[0]) / 2
    return abs(estimate - exact) <= 2 * half


@pytest.fixture(scope="module")
def ishigami_sobol():
    X = sensitivity.sample_plan("sobol", BOX, 1024, 1)
    return sensitivity.estimate("sobol", BOX, X, ishigami(X), seed=1)


def test_ishigami_sobol_indices_against_analytic(ishigami_sobol):
    s = ishigami_sobol
    for name in BOX:
        assert within(s["first_order"][name], FIRST[name], s["first_order_ci"][name]), name
        assert within(s["total_order"][name], TOTAL[name], s["total_order_ci"][name]), name
        assert s["total_order_ci"][name][1] - s["total_order_ci"][name][0] < 0.2   # informative intervals
    assert s["unstable"] == s["dropped"] == 0 and s["kept"] == 1024


def test_ishigami_dgsm_against_analytic_and_bound_on_total_index(ishigami_sobol):
    X = sensitivity.sample_plan("dgsm", BOX, 4096, 2)
    d = sensitivity.estimate("dgsm", BOX, X, ishigami(X), ishigami_gradient(X), seed=2)
    for name, (a, b) in BOX.items():
        assert within(d["nu"][name], NU[name], d["nu_ci"][name]), name
        exact_bound = (b - a) ** 2 * NU[name] / (PI**2 * VAR)
        assert exact_bound >= TOTAL[name]                                    # the theorem
        assert d["total_order_bound_ci"][name][1] >= ishigami_sobol["total_order_ci"][name][0]   # estimates


def test_morris_of_a_linear_function_is_its_slopes_over_the_ranges():
    ranges = {"a": (0.0, 2.0), "b": (10.0, 11.0), "c": (-1.0, 3.0)}
    slopes = np.array([3.0, -5.0, 0.25])
    X = sensitivity.sample_plan("morris", ranges, 20, 3)
    m = sensitivity.estimate("morris", ranges, X, X @ slopes, seed=3)
    widths = np.array([b - a for a, b in ranges.values()])
    for name, expected in zip(ranges, slopes * widths):
        assert m["mu"][name] == pytest.approx(expected, rel=1e-9)            # signed: b lowers it
        assert m["mu_star"][name] == pytest.approx(abs(expected), rel=1e-9)
        assert m["sigma"][name] == pytest.approx(0.0, abs=1e-9 * abs(expected))


@pytest.mark.parametrize("method,samples", [("sobol", 64), ("morris", 16), ("dgsm", 64)])
def test_unstable_designs_leave_their_unit_out_and_are_counted(method, samples):
    from SALib.analyze import sobol

    X = sensitivity.sample_plan(method, BOX, samples, 4)
    Y = ishigami(X)
    G = ishigami_gradient(X) if method == "dgsm" else None
    per = {"sobol": 5, "morris": 4, "dgsm": 1}[method]
    bad = [0, 1, 3 * per + 2, 7 * per]                 # two in the first unit, one in the fourth and eighth
    Y[bad] = np.nan
    s = sensitivity.estimate(method, BOX, X, Y, G, seed=4)
    units = len(Y) // per
    assert (s["unstable"], s["dropped"], s["kept"]) == (4, 3 if per > 1 else 4, units - (3 if per > 1 else 4))
    for values in (v for k, v in s.items() if k in ("first_order", "total_order", "mu", "mu_star", "sigma", "nu")):
        assert all(math.isfinite(x) for x in values.values())
    if method == "sobol":
        keep = np.ones(units, bool)
        keep[[0, 3, 7]] = False
        problem = dict(num_vars=3, names=list(BOX), bounds=[list(b) for b in BOX.values()])
        direct = sobol.analyze(problem, Y.reshape(units, per)[keep].ravel(), calc_second_order=False,
                               num_resamples=10, seed=5)
        assert [s["total_order"][n] for n in BOX] == pytest.approx(direct["ST"], rel=1e-12)


def test_too_few_units_kept_gives_nan_measures():
    X = sensitivity.sample_plan("dgsm", BOX, 4, 0)
    Y = ishigami(X)
    Y[1:] = np.nan
    s = sensitivity.estimate("dgsm", BOX, X, Y, ishigami_gradient(X))
    assert s["kept"] == 1 and all(math.isnan(v) for v in s["total_order_bound"].values())


@pytest.mark.parametrize("ranges,method,samples,seed,message", [
    ({"nu": (0.0, 1.0)}, "sobol", 8, 0, "'nu': not a scalar field"),
    ({"mu": (0.08, 0.05)}, "sobol", 8, 0, "'mu' = (0.08, 0.05): must have low < high"),
    ({"k_g": (-1.0, 5e7)}, "sobol", 8, 0, "'k_g' = (-1.0, 50000000.0)"),
    ({"mu": (0.05,)}, "sobol", 8, 0, "must be (low, high)"),
    ({"mu": (0.05, 0.08)}, "fast", 8, 0, "method must be one of"),
    ({"mu": (0.05, 0.08)}, "sobol", 12, 0, "samples = 12"),
    ({"mu": (0.05, 0.08)}, "morris", 1, 0, "samples = 1"),
    ({"mu": (0.05, 0.08)}, "sobol", 8, -3, "seed = -3"),
])
def test_bad_input_is_refused_naming_it(ranges, method, samples, seed, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        wormjax.global_sensitivity(wormjax.paper_preset(), ranges, "peak:theta_gy", method=method,
                                   samples=samples, seed=seed)


# ---------------------------------------------------------------------------- the drive

DRIVE = {"mu": (0.05, 0.075), "k_g": (4.5e7, 5.5e7)}   # crosses the bronze drive's stability limit
RUN = dict(steps_per_period=200)   # the command's --dt 2e-4, and the steps of test_public_api's states


@pytest.fixture(scope="module")
def drive_sobol():
    return wormjax.global_sensitivity(wormjax.paper_preset(), DRIVE, "peak:theta_gy", samples=4, seed=7, **RUN)


@pytest.mark.large_compile
def test_drive_indices_reproducible_with_a_seed(drive_sobol):
    r = drive_sobol
    again = wormjax.global_sensitivity(wormjax.paper_preset(), DRIVE, "peak:theta_gy", samples=4, seed=7, **RUN)
    other = sensitivity.sample_plan("sobol", DRIVE, 4, 8)
    assert r.evaluations == 16 and r.points.shape == (16, 2)
    np.testing.assert_array_equal(r.points, again.points)
    np.testing.assert_array_equal(r.values, again.values)
    assert r.total_order == again.total_order and r.first_order_ci == again.first_order_ci
    assert not np.array_equal(r.points, other)
    # the evaluations are the operating states' peaks, NaN where the drive has none
    i = int(np.argmin(r.points[:, 0]))   # the lowest friction: stable
    state = wormjax.steady_state(wormjax.paper_preset().replace(mu=float(r.points[i, 0]), k_g=float(r.points[i, 1])),
                                 **RUN)
    assert float(state.floquet.radius) < 1.0
    assert r.values[i] == pytest.approx(float(state.peak("theta_gy")), rel=1e-9)
    assert r.unstable == int(np.isnan(r.values).sum()) and r.kept + r.dropped == 4


@pytest.mark.slow
def test_drive_dgsm_bound_holds_over_sobol_total_indices():
    p, ranges = wormjax.paper_preset(), {"mu": (0.05, 0.06), "k_g": (4.5e7, 5.5e7), "k_w": (0.9e8, 1.1e8)}
    run = dict(steps_per_period=500, batch_size=64)
    s = wormjax.global_sensitivity(p, ranges, "peak:theta_gy", method="sobol", samples=256, seed=1, **run)
    d = wormjax.global_sensitivity(p, ranges, "peak:theta_gy", method="dgsm", samples=512, seed=2, **run)
    assert s.unstable == d.unstable == 0
    for name in ranges:
        assert d.total_order_bound_ci[name][1] >= s.total_order_ci[name][0], name
        assert d.total_order_bound[name] >= s.total_order[name] - 0.05, name


# ---------------------------------------------------------------------------- the command

@pytest.mark.large_compile
def test_sensitivity_command_writes_its_folder(tmp_path, capsys, drive_sobol):
    out = tmp_path / "sens"
    rc = cli.main(["sensitivity", "--range", "mu=0.05:0.075", "--range", "k_g=4.5e7:5.5e7", "--samples", "4",
                   "--seed", "7", "--dt", "2e-4", "--force", "--quiet", "--out", str(out)])
    text, err = capsys.readouterr()
    assert rc == 0, err
    assert set(os.listdir(out)) == {"summary.json", "samples.csv", "indices.png", "table.txt", "manifest.json"}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["total_order"] == pytest.approx(drive_sobol.total_order, nan_ok=True)
    rows = np.genfromtxt(out / "samples.csv", delimiter=",", skip_header=1)
    assert rows.shape == (16, 3)
    assert summary["unstable"] == int(np.isnan(rows[:, 2]).sum()) == drive_sobol.unstable
    assert f"{summary['unstable']} of 16 designs have no operating state" in text or summary["unstable"] == 0


@pytest.mark.parametrize("argv,message", [
    (["--range", "mu=0.05"], "--range mu=0.05: expected NAME=LOW:HIGH"),
    (["--range", "mu=0.08:0.05"], "must have low < high"),
    (["--range", "mu=0.05:x"], "--range mu: 'x' is not a number"),
    (["--range", "mu=0.05:0.08", "--samples", "6"], "--samples: samples must be a power of 2"),
    (["--range", "mu=0.05:0.08", "--metric", "peak:nothing"], "--metric peak:nothing"),
    (["--range", "mu=0.05:0.08", "--t-end", "1"], "--t-end 1: applies to --response transient"),
    (["--range", "mu=0.05:0.08", "--samples", str(2**22)], "above the limit"),
    ([], "--range: give at least one"),
])
def test_sensitivity_command_refuses_bad_input(tmp_path, capsys, argv, message):
    out = tmp_path / "never"
    rc = cli.main(["sensitivity", *argv, "--quiet", "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()
