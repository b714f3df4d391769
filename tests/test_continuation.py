"""Pseudo-arclength continuation of contact-law orbits (wormjax.continuation) against
brute-force time stepping: a one-degree-of-freedom oscillator whose mesh spring (half the
stiffness, fluctuating by 30 %) is one-sided, excited parametrically near its resonance.
Its response bends to an S: a lower stable branch up to a fold, an unstable middle branch
back to a second fold, an upper stable branch; sweeping up and down by ordinary time
stepping jumps between them."""

import json
import math
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import wormjax
from wormjax._app import cli
from wormjax._model import contact
from wormjax._periodic import continuation
from wormjax._model import fluctuation
from wormjax._periodic import shooting

W0, ZETA0, ZETA_M, EPS, KC = 2.0 * math.pi, 0.02, 0.03, 0.3, 0.5
STEPS = 128
START, STOP = 0.8, 1.05
GRID = np.round(np.arange(0.86, 0.985, 0.01), 10)   # three speeds inside the band
PERIODS = 150


def _oscillator():
    law = contact.Contact(damping=jnp.asarray(2 * ZETA_M / W0), back_force=jnp.zeros(1),
                          back_deflection=jnp.zeros(1), clearance=jnp.asarray(0.0), law="one_sided")
    f = fluctuation.Harmonic(1.0, jnp.array([EPS]), jnp.array([0.0]))
    return wormjax._model.system.from_matrices(
        np.eye(1), np.full((1, 1), 2 * ZETA0 * W0), np.full((1, 1), KC * W0**2), np.full((1, 1), (1 - KC) * W0**2),
        np.full(1, W0**2), f, contact=law)   # static deflection 1


@pytest.fixture(scope="module")
def case():
    sys_ = _oscillator()
    branch = continuation.follow(sys_, START, STOP, steps=STEPS)
    sweep = continuation.sweep_up_down(sys_, GRID, steps=STEPS, periods=PERIODS)
    peak = lambda v, z: float(continuation.period_stats(sys_, v, z, steps=STEPS)[0].peak[0])   # noqa: E731
    up = np.array([peak(v, z) for v, z in zip(GRID, sweep.up)])
    down = np.array([peak(v, z) for v, z in zip(GRID, sweep.down)])
    return dict(system=sys_, branch=branch, sweep=sweep, up=up, down=down, peak=peak)


def _orbits_at(case, value):
    """Every orbit of the branch at lambda = value: Newton shooting at that value from the
    state interpolated between the two branch points that bracket it, per crossing."""
    b, sys_ = case["branch"], case["system"]
    out = []
    for i in range(len(b.values) - 1):
        lo, hi = b.values[i], b.values[i + 1]
        if min(lo, hi) <= value <= max(lo, hi) and lo != hi:
            a = (value - lo) / (hi - lo)
            z = (1 - a) * b.states[i] + a * b.states[i + 1]
            at = sys_.__class__(**{**sys_.__dict__, "mesh_frequency": jnp.asarray(value)})
            shot = shooting.shoot(at, 1.0 / (value * STEPS), jnp.asarray(z), steps=STEPS)
            assert float(shot.residual) < 1e-8
            out.append(dict(z=np.asarray(shot.orbit.z0), stable=bool(b.stable[i] and b.stable[i + 1]),
                            radius=float(shot.orbit.radius)))
    return out


@pytest.mark.slow   # the branch and the sweeps of the module's case take about a minute
def test_every_point_is_a_periodic_orbit_of_the_time_stepping(case):
    """R = 0 at each point, and one period of ordinary stepping from it returns to it."""
    b, sys_ = case["branch"], case["system"]
    assert b.complete and b.values[0] == START and b.values[-1] == STOP
    assert np.all(b.residual < 1e-9)
    for v, z in zip(b.values, b.states):
        _, z_end = continuation.period_stats(sys_, v, z, steps=STEPS)
        vibration = np.linalg.norm(z - np.array([1.0, 0.0]))
        assert np.linalg.norm(np.asarray(z_end) - z) < 1e-8 * vibration


@pytest.mark.slow   # the branch and the sweeps of the module's case take about a minute
def test_the_branch_is_continuous(case):
    b = case["branch"]
    step = np.abs(np.diff(b.values)) / (STOP - START) + np.abs(np.diff(b.states[:, 0])) / b.settings["y_ref"]
    assert step.max() < 2.5 * b.settings["ds_max"]
    assert np.all((b.values >= START - 1e-12) & (b.values <= STOP + 1e-12))


@pytest.mark.slow   # the branch and the sweeps of the module's case take about a minute
def test_two_folds_bracket_the_brute_force_jumps(case):
    """The sweep up jumps past the upper fold, the sweep down past the lower one: each jump's
    grid interval holds a fold, and between the folds the branch is unstable."""
    b, up, down = case["branch"], case["up"], case["down"]
    assert len(b.folds) == 2
    low, high = sorted(f["value"] for f in b.folds)
    j = continuation.jumps(GRID, up, down)
    assert j["up_interval"][0] < high < j["up_interval"][1]
    assert j["down_interval"][0] < low < j["down_interval"][1]
    assert j["up"] > j["down"] and len(j["band"]) >= 2
    assert all(low <= v <= high for v in j["band"])
    i0, i1 = sorted(f["index"] for f in b.folds)
    middle = slice(i0 + 2, i1)           # strictly between the two folds
    assert i1 - i0 > 3 and not np.any(b.stable[middle])
    assert np.all(b.stable[: i0 - 1]) and np.all(b.stable[i1 + 2:])
    # inside the band three orbits: two stable, the middle one unstable
    for v in j["band"]:
        orbits = _orbits_at(case, v)
        assert len(orbits) == 3 and [o["stable"] for o in orbits] == [True, False, True]
        assert orbits[1]["radius"] > 1.0


@pytest.mark.slow   # the branch and the sweeps of the module's case take about a minute
def test_stable_points_equal_the_brute_force_peaks(case):
    """Where a sweep sits on a stable part of the branch, the orbit's peak and state equal
    the sweep's after 150 periods of time stepping."""
    peak = case["peak"]
    for direction in ("up", "down"):
        states, peaks = getattr(case["sweep"], direction), case[direction]
        for v, z, p in zip(GRID, states, peaks):
            stable = [o for o in _orbits_at(case, v) if o["stable"]]
            assert stable
            best = min(stable, key=lambda o: abs(peak(v, o["z"]) - p))
            assert peak(v, best["z"]) == pytest.approx(p, rel=1e-6)
            np.testing.assert_allclose(z, best["z"], rtol=0, atol=1e-6 * np.abs(best["z"]).max())


def test_bad_input_is_refused():
    sys_ = _oscillator()
    with pytest.raises(ValueError, match="start"):
        continuation.follow(sys_, 0.9, 0.9, steps=STEPS)
    with pytest.raises(ValueError, match="periods must be an integer >= 1, got 0"):
        continuation.follow(sys_, 0.8, 0.9, steps=STEPS, periods=0)
    with pytest.raises(ValueError, match="increasing"):
        continuation.sweep_up_down(sys_, [0.9, 0.8], steps=STEPS, periods=2)
    with pytest.raises(ValueError, match="contact law"):
        continuation.follow(shooting.linear_system(sys_), 0.8, 0.9, steps=STEPS)


@pytest.mark.parametrize("argv, needle", [
    (["--contact", "one_sided", "--speed", "700"], "--speed 700"),
    (["--contact", "one_sided", "--speed", "700,-5"], "--speed"),
    (["--contact", "one_sided", "--speed", "700,710", "--sweep-periods", "0"], "--sweep-periods 0"),
    (["--speed", "700,710", "--sweep-periods", "5"], "--sweep-periods 5"),
    (["--contact", "backlash", "--speed", "700,710", "--max-points", "1"], "--max-points 1"),
    (["--speed", "700,710", "--max-points", "50"], "--max-points 50"),
    (["--contact", "backlash", "--speed", "700,710", "--periods", "0"], "--periods 0"),
    (["--contact", "backlash", "--speed", "700,710", "--accept-residual", "2"], "--accept-residual 2"),
    (["--speed", "700,710", "--periods", "2"], "--periods 2"),
    (["--contact", "one_sided", "--speed", "700,720,710"], "--speed 700,720,710"),
])
def test_cli_bad_input_names_the_option(argv, needle, tmp_path, capsys):
    out = tmp_path / "r"
    assert cli.main(["response", *argv, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not out.exists()


@pytest.mark.slow
def test_cli_response_with_contact_end_to_end(tmp_path):
    """``wormjax response --contact one_sided`` on a short range around the 2x resonance of
    the first torsional mode: the branch, the sweeps, the summary and the figure."""
    out = tmp_path / "r"
    run = subprocess.run([sys.executable, "-m", "wormjax", "response", "--contact", "one_sided", "--speed",
                          "700:720:3", "--dt", "8.57e-5", "--sweep-periods", "20", "--max-points", "200", "--out",
                          str(out), "--quiet", "--force"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    import csv
    rows = list(csv.DictReader(open(out / "speed_response.csv")))
    assert len(rows) >= 3 and {"rpm", "stable", "floquet_radius", "residual", "peak:theta_gy"} <= set(rows[0])
    assert max(float(r["residual"]) for r in rows) < 1e-8
    assert float(rows[0]["rpm"]) == 700.0 and float(rows[-1]["rpm"]) == 720.0
    sweep = list(csv.DictReader(open(out / "sweep_up_down.csv")))
    assert [r["direction"] for r in sweep] == ["up"] * 3 + ["down"] * 3
    summary = json.load(open(out / "summary.json"))
    assert "folds_rpm" in summary and "jump_up_rpm" in summary and "hysteresis_band_rpm" in summary
    assert summary["settings"]["max_points"] == 200
    # the orbit near 700 rpm parts the flanks by about 0.8 mm, beyond the ISO backlash
    backlash = float(wormjax.preset("paper").backlash)
    beyond = summary["beyond_clearance"]
    assert beyond["branch_points"] == sum(float(r["back_reach"]) > backlash for r in rows) == len(rows)
    assert beyond["sweep_up_rpm"] == [float(r["rpm"]) for r in sweep[:3] if float(r["back_reach"]) > backlash]
    assert (out / "speed_response.png").stat().st_size > 1000


@pytest.mark.slow   # about a minute: the branch over 100 rpm and two steady states
def test_the_drive_branch_agrees_with_steady_state():
    """The one-sided paper drive from 650 to 750 rpm (flanks apart about 73 % of the period
    near 700 rpm). Its steps k = 0, N, 2N, ... sit on f(t)'s edge; before the edge took one
    side whatever the rounding, the branch there was a staircase with folds between two
    period maps and the continuation turned back near 700.8 rpm. The branch reaches 750 rpm
    without a fold. Below 700 rpm steady_state (warm-up and shooting from the linear orbit)
    finds the same orbit independently; above 710 rpm it settles on a second, coexisting
    orbit whose flanks are mostly in contact, so there the branch's orbit is one of two
    operating states."""
    from wormjax._response import steady_state
    from wormjax._design import speed
    from wormjax._model.params import RPM

    params = wormjax.preset("paper")
    result = speed.contact_speed_response(params, [650.0, 750.0], contact="one_sided", dt=8.57e-5, sweep_periods=1)
    branch = result.branch
    assert branch.complete and branch.values[0] == 650.0 and branch.values[-1] == 750.0
    assert np.all(branch.residual < 1e-8) and branch.folds == [] and np.all(np.diff(branch.values) > 0)
    peaks = result.peaks["theta_gy"]
    trend = np.polyval(np.polyfit(branch.values, peaks, 3), branch.values)
    assert np.max(np.abs(peaks / trend - 1.0)) < 1e-3
    steps = result.settings["steps_per_period"]
    for rpm, same in ((662.5, True), (687.5, True), (725.0, False)):
        state = steady_state.steady_state(params.replace(worm_speed=rpm * RPM), steps_per_period=steps,
                                        contact="one_sided")
        assert state.orbit_periods == 1 and np.isfinite(float(state.peak("theta_gy")))
        on_branch = np.interp(rpm, branch.values, peaks)
        if same:
            assert float(state.peak("theta_gy")) == pytest.approx(on_branch, rel=1e-4)
        else:
            assert float(state.peak("theta_gy")) < 0.5 * on_branch
            assert branch.stable[np.argmin(np.abs(branch.values - rpm))]


@pytest.mark.slow
def test_the_drive_branch_passes_its_corner_below_the_fold():
    """The one-sided paper drive from 400 rpm, in contact, up to the fold of its resonance at
    444.95 rpm and back along the unstable branch where the flanks part. Near 412.6 rpm that
    branch has a corner (a step grazes contact), where a tangent oriented along the secant
    turned the continuation back and forth until no step converged; oriented by det [J; t]
    it goes on below 412 rpm with no second fold. Every point is a periodic orbit of one
    period of ordinary time stepping."""
    from wormjax._model import assembly as model
    from wormjax._response import steady_state
    from wormjax._model import statics
    from wormjax._integrate import step
    from wormjax._model.params import RPM

    params = wormjax.preset("paper").replace(worm_speed=400.0 * RPM)
    steps, _ = step.steps_per_period(model.mesh_frequency(params), 1e-4)
    assembly = model.assemble(params, contact="one_sided")
    per_rpm = float(model.mesh_frequency(params)) / 400.0
    start = steady_state.steady_state(params, steps_per_period=steps, contact="one_sided")
    z0 = np.concatenate([np.asarray(start.final.q), np.asarray(start.final.v)])
    branch = continuation.follow(assembly.system, 400.0, 1000.0, steps=steps, frequency_per_unit=per_rpm,
                                 z_start=z0, max_points=300)
    assert np.all(branch.residual < 1e-8)
    assert len(branch.folds) == 1 and branch.folds[0]["value"] == pytest.approx(444.95, abs=0.01)
    after = slice(branch.folds[0]["index"] + 1, None)
    assert np.min(branch.values[after]) < 412.0     # past the corner, where it used to stop
    assert not np.any(branch.stable[after][5:])
    # the vibration closes after one period; the rigid rotation goes on (the orbit's drift)
    project = np.asarray(statics.rigid_projector(assembly.system))
    static = np.asarray(model.static_equilibrium(assembly))
    for i in range(0, len(branch.values), 15):
        z = branch.states[i]
        _, z_end = continuation.period_stats(assembly.system, branch.values[i], z, steps=steps,
                                             frequency_per_unit=per_rpm)
        n = z.size // 2
        moved = project @ (np.asarray(z_end) - z).reshape(2, n).T
        size = np.linalg.norm(project @ (z[:n] - static)), np.linalg.norm(project @ z[n:])
        assert np.linalg.norm(moved[:, 0]) < 1e-6 * size[0] and np.linalg.norm(moved[:, 1]) < 1e-6 * size[1], i


@pytest.mark.slow
def test_a_subharmonic_branch_of_the_backlash_drive():
    """At 448 rpm the backlash drive's operating state is an orbit of two mesh periods that
    strikes the back flank (steady_state: the one-period orbit is unstable there). Followed to
    460 rpm with periods = 2, its first point is steady_state's orbit, and every point closes
    after two periods of ordinary time stepping (not after one)."""
    from wormjax._model import assembly as model
    from wormjax._response import steady_state
    from wormjax._model import statics
    from wormjax._integrate import step
    from wormjax._model.params import RPM

    paper = wormjax.preset("paper")
    low = paper.replace(worm_speed=400.0 * RPM)
    steps, _ = step.steps_per_period(model.mesh_frequency(low), 1e-4)
    per_rpm = float(model.mesh_frequency(low)) / 400.0
    assembly = model.assemble(paper, contact="backlash")
    state = steady_state.steady_state(paper.replace(worm_speed=448.0 * RPM), steps_per_period=steps,
                                    contact="backlash")
    assert state.orbit_periods == 2 and float(state.extremes("F_back")[1]) > 0.0
    z0 = np.concatenate([np.asarray(state.final.q), np.asarray(state.final.v)])
    branch = continuation.follow(assembly.system, 448.0, 460.0, steps=steps, frequency_per_unit=per_rpm,
                                 z_start=z0, periods=2, max_points=200)
    assert branch.complete and branch.periods == 2 and np.all(branch.residual < 1e-8)
    project = np.asarray(statics.rigid_projector(assembly.system))
    elastic = lambda z: (project @ z.reshape(2, -1).T).T   # noqa: E731 (q and v without the rigid motion)
    for got, want in zip(elastic(branch.states[0]), elastic(z0)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-6 * np.abs(want).max())
    for i in range(0, len(branch.values), 10):
        z = branch.states[i]
        n = z.size // 2
        moved = {k: project @ (np.asarray(continuation.period_stats(
            assembly.system, branch.values[i], z, steps=steps, frequency_per_unit=per_rpm, periods=k)[1]) - z)[:n]
            for k in (1, 2)}
        size = np.linalg.norm(project @ (z[:n] - np.asarray(model.static_equilibrium(assembly))))
        assert np.linalg.norm(moved[2]) < 1e-6 * size and np.linalg.norm(moved[1]) > 1e-3 * size, i


@pytest.mark.slow
def test_cli_response_follows_a_subharmonic_branch_down(tmp_path):
    """``wormjax response --periods 2`` from 448 rpm down, on the backlash drive's two-period
    operating state: the branch starts on steady_state's orbit (its peak, computed apart),
    runs towards the last speed, and every point's peak is over two mesh periods. Where the
    operating state at the first speed has one period, --periods 2 is refused in one line."""
    from wormjax._response import steady_state
    from wormjax._integrate import step
    from wormjax._model.params import RPM

    out = tmp_path / "r"
    common = ["--contact", "backlash", "--dt", "1e-4", "--sweep-periods", "2", "--quiet", "--force"]
    assert cli.main(["response", "--speed", "448:440:3", "--periods", "2", "--accept-residual", "1e-6",
                     "--max-points", "25", "--out", str(out), *common]) == 0
    import csv
    rows = list(csv.DictReader(open(out / "speed_response.csv")))
    summary = json.load(open(out / "summary.json"))
    assert summary["settings"]["periods"] == 2 and summary["settings"]["accept_residual"] == 1e-6
    rpm = [float(r["rpm"]) for r in rows]
    assert rpm[0] == 448.0 and min(rpm) < 447.0 and max(float(r["residual"]) for r in rows) < 1e-6
    paper = wormjax.preset("paper")
    steps, _ = step.steps_per_period(wormjax._model.assembly.mesh_frequency(paper.replace(worm_speed=440.0 * RPM)), 1e-4)
    state = steady_state.steady_state(paper.replace(worm_speed=448.0 * RPM), steps_per_period=steps,
                                    contact="backlash")
    assert state.orbit_periods == 2
    assert float(rows[0]["peak:theta_gy"]) == pytest.approx(float(state.peak("theta_gy")), rel=1e-6)
    refused = tmp_path / "x"
    assert cli.main(["response", "--speed", "440:444:3", "--periods", "2", "--out", str(refused), *common]) == 2
    assert not refused.exists()
