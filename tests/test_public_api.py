"""Every public function of ``wormjax`` at small size, each checked against another public
route to the same number (so a break in either fails), and every command of ``wormjax``
end to end in a results folder.

Small sizes: 200 steps per mesh period for the operating state, 0.01 s runs from rest.
"""

import hashlib
import json
import math
import os

import jax
import numpy as np
import pytest

import numpy_reference
import wormjax
from wormjax._app import cli

STEPS = 200
FAST = dict(steps_per_period=STEPS)


@pytest.fixture(scope="module")
def paper():
    return wormjax.paper_preset()


def test_the_namespace_is_the_documented_api():
    for name in wormjax.__all__:
        assert hasattr(wormjax, name), name
    # No module of the package leaks into the public namespace except by name in __all__.
    public = {n for n in dir(wormjax) if not n.startswith("_")}
    assert public == set(wormjax.__all__) - {"__version__"}


def test_presets_geometry_and_statics(paper):
    assert wormjax.preset("paper") == paper
    cast = wormjax.paper_preset(wheel="cast_iron")
    assert float(cast.k_g) < float(paper.k_g)                   # cast iron is the softer wheel
    consistent = wormjax.consistent_preset()
    assert wormjax.check_geometry(consistent) == []             # consistent by construction
    assert wormjax.check_geometry(paper)                        # Table 2 is not
    a = wormjax.assemble(paper)
    q = wormjax.static_equilibrium(a)
    K = np.asarray(a.K(float(a.mean_fluctuation)))
    residual = K @ np.asarray(q) - np.asarray(a.F)
    assert np.linalg.norm(residual) <= 1e-8 * np.linalg.norm(np.asarray(a.F))
    eta = float(wormjax.efficiency(paper))
    assert 0.0 < eta < 1.0
    assert float(wormjax.efficiency(paper.replace(mu=0.0))) == pytest.approx(1.0, rel=1e-9)
    report = wormjax.load_report(paper)
    assert report["efficiency"] == pytest.approx(eta, rel=1e-12)
    mu_lock = wormjax.self_locking_friction(paper)
    assert float(wormjax.back_driving_efficiency(paper.replace(mu=1.01 * mu_lock))) <= 0.0
    f = np.asarray(wormjax.mesh_fluctuation(paper, np.linspace(0.0, 0.04, 9)))
    assert f.min() >= 0.0 and f.max() > f.min()
    assert isinstance(paper.fluctuation, wormjax.Rectangular)
    assert "vib.theta_gy" in wormjax.channel_names() and wormjax.CHANNEL_UNITS["F_n"] == "N"


@pytest.mark.large_compile
def test_simulate_and_its_metrics_agree(paper):
    kw = dict(response="transient", t_end=0.01, dt=1e-4, settle_time=0.0)
    # a short, coarse run, and simulate says that it resolves none of the mesh's modes
    with pytest.warns(UserWarning, match="resolves none of the modes"):
        r = wormjax.simulate(paper, t_end=0.01, dt=1e-4, settle_time=0.0, history=True, floquet=False)
    y = np.asarray(r.channel("theta_gy"))
    assert float(r.peak("theta_gy")) == pytest.approx(np.abs(y[1:]).max(), rel=1e-12)
    # one channel for both: one compiled program
    assert float(wormjax.peak_amplitude(paper, "F_n", **kw)) == pytest.approx(float(r.peak("F_n")), rel=1e-10)
    assert float(wormjax.rms_amplitude(paper, "F_n", **kw)) == pytest.approx(float(r.rms("F_n")), rel=1e-10)


@pytest.mark.large_compile
def test_steady_state_metrics_and_floquet_radius_agree(paper):
    s = wormjax.steady_state(paper, **FAST)
    assert s.n_steps == STEPS and float(s.closure) < 1e-9
    peak, rms, radius, eff = wormjax.metrics(paper, ["peak:theta_gy", "rms:theta_gy", "floquet_radius", "efficiency"],
                                             **FAST)
    assert float(peak) == pytest.approx(float(s.peak("theta_gy")), rel=1e-9)
    assert float(rms) == pytest.approx(float(s.rms("theta_gy")), rel=1e-9)
    assert float(radius) == pytest.approx(float(wormjax.floquet_radius(paper, **FAST)), rel=1e-12)
    assert float(radius) == pytest.approx(s.floquet.radius, rel=1e-6)
    assert float(eff) == pytest.approx(float(wormjax.efficiency(paper)), rel=1e-12)


def test_modes_are_those_of_the_mean_stiffness(paper):
    m = wormjax.modes(paper)
    a = wormjax.assemble(paper)
    K = np.asarray(a.K(float(a.mean_fluctuation)))
    lam = np.linalg.eigvals(np.linalg.solve(np.asarray(a.M), K))
    expected = np.sort(np.sqrt(np.abs(lam.real)) / (2 * math.pi))
    got = np.sort(np.asarray(m.states["mean"].frequencies, dtype=float))
    np.testing.assert_allclose(got[1:], expected[1:], rtol=1e-6)   # mode 0: the rigid rotation


@pytest.mark.large_compile
def test_sweep_and_its_gradients_equal_single_runs(paper):
    values = {"mu": [0.05, 0.06]}
    # dt: STEPS steps of the 0.04 s mesh period, as the command line's sweep below (one program)
    r = wormjax.sweep(paper, values, metrics=("peak:theta_gy", "floquet_radius"), dt=0.04 / STEPS)
    g = wormjax.sweep_gradients(paper, values, "peak:theta_gy", wrt=("mu",), **FAST)
    peak = lambda mu: float(wormjax.steady_state(paper.replace(mu=mu), **FAST).peak("theta_gy"))  # noqa: E731
    h = 1e-7
    for i, mu in enumerate(values["mu"]):
        assert float(r.metrics["peak:theta_gy"][i]) == pytest.approx(peak(mu), rel=1e-10)
        assert float(g.metrics["peak:theta_gy"][i]) == pytest.approx(peak(mu), rel=1e-10)
        central = (peak(mu + h) - peak(mu - h)) / (2 * h)
        assert float(g.gradients["peak:theta_gy"]["mu"][i]) == pytest.approx(central, rel=1e-5)
    assert float(r.metrics["floquet_radius"][0]) == pytest.approx(
        float(wormjax.floquet_radius(paper.replace(mu=0.05), **FAST)), rel=1e-12)


def test_a_sweep_in_several_batches_keeps_the_points_in_order(paper):
    """Batches run ahead of their results: the points and progress still come back in order."""
    mus = [0.03, 0.04, 0.05, 0.06, 0.07]
    seen = []
    r = wormjax.sweep(paper, {"mu": mus}, metrics=("efficiency",), batch_size=2,
                      progress=lambda frac, done, total: seen.append((done, total)))
    assert seen == [(2, 5), (4, 5), (5, 5)]
    for i, mu in enumerate(mus):
        (single,) = wormjax.metrics(paper.replace(mu=mu), ("efficiency",))
        assert float(r.metrics["efficiency"][i]) == pytest.approx(float(single), rel=1e-12)


@pytest.mark.large_compile
def test_tune_lowers_the_smooth_peak_within_its_bounds(paper):
    r = wormjax.tune(paper, ["k_g"], iterations=2, **FAST)
    assert len(r.path) == 3 and r.stopped is None
    lo, hi = r.bounds["k_g"]
    assert all(lo <= rec["k_g"] <= hi for rec in r.path)
    assert r.best["loss"] <= r.path[0]["loss"]

    def smooth_peak(params):   # the power mean of order 100 of |y| over the period's samples
        return numpy_reference.power_mean(wormjax.steady_state(params, **FAST).channel("theta_gy"), 100.0)

    assert smooth_peak(r.params) == pytest.approx(r.best["peak"], rel=1e-9)
    # a second call with the same settings traces nothing (so neither compiles nor loads a
    # program from the session's compilation cache) and runs on its own parameters
    other, compiled = paper.replace(mu=0.06), []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, seconds, **_: compiled.append(event) if event.startswith("/jax/core/compile/") else None)
    again = wormjax.tune(other, ["k_g"], iterations=0, **FAST)
    assert len(compiled) == 0
    assert again.path[0]["peak"] == pytest.approx(smooth_peak(other), rel=1e-9)


@pytest.mark.large_compile
def test_speed_response_equals_the_operating_state_at_each_speed(paper):
    rpm = [1200.0, 1500.0]
    # dt: STEPS steps per period at the lowest speed (20 Hz), the operating states' programs
    r = wormjax.speed_response(paper, rpm, channels=("theta_gy",), dt=1.0 / (20.0 * STEPS))
    assert r.settings["steps_per_period"] == STEPS
    for i, speed in enumerate(rpm):
        state = wormjax.steady_state(paper.replace(worm_speed=speed * 2 * math.pi / 60),
                                     steps_per_period=r.settings["steps_per_period"])
        assert float(r.peaks["theta_gy"][i]) == pytest.approx(float(state.peak("theta_gy")), rel=1e-9)


def test_use_cpu_devices_reports_what_jax_has():
    assert wormjax.use_cpu_devices(if_started="keep") == len(jax.devices())


# --- the command line ------------------------------------------------------------------------

SMALL = ["--t-end", "0.01", "--dt", "2e-4", "--quiet", "--force"]   # a coarse step: --force


def _command(tmp_path, *argv):
    out = tmp_path / argv[0]
    assert cli.main([*argv, "--out", str(out)]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["files"]
    for entry in manifest["files"]:
        path = out / entry["name"]
        assert os.path.getsize(path) == entry["size"], entry["name"]
        assert hashlib.sha256(path.read_bytes()).hexdigest() == entry["sha256"], entry["name"]
    return out


@pytest.mark.large_compile
def test_every_command_writes_its_results(tmp_path):
    out = _command(tmp_path, "simulate", *SMALL)
    summary = json.loads((out / "summary.json").read_text())
    assert math.isfinite(summary["peak_amplitude"]["theta_gy"])
    with np.load(out / "history.npz") as h:
        q = h["q"]
    assert q.shape[1] == 14
    np.testing.assert_array_equal(np.asarray(wormjax.open_npz_member(str(out / "history.npz"), "q")), q)
    _command(tmp_path, "modes", "--quiet")
    _command(tmp_path, "check", "--quiet")
    out = _command(tmp_path, "sweep", "--set", "mu=0.05,0.06", "--metrics", "peak:theta_gy,floquet_radius",
                   "--dt", "2e-4", "--quiet", "--force")
    assert (out / "sweep.csv").read_text().count("\n") == 3
    out = _command(tmp_path, "tune", "--parameters", "k_g", "--iterations", "1", "--dt", "2e-4", "--quiet", "--force")
    assert len(json.loads((out / "summary.json").read_text())["path"]) == 2
    # the speed response above: STEPS steps of the 0.05 s period at 1200 rpm, one channel (one program)
    out = _command(tmp_path, "response", "--speed", "1200:1500:2", "--channels", "theta_gy", "--dt", str(0.05 / STEPS),
                   "--quiet", "--force")
    assert (out / "speed_response.csv").read_text().count("\n") == 3
