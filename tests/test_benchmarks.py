"""Smoke test of the benchmark suite's code paths on tiny sizes (no timing assertions)."""

import json
import math
import pathlib
import sys

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks import bench_alternatives as alt  # noqa: E402
from benchmarks import bench_limit, bench_scaling  # noqa: E402
from benchmarks import run as suite  # noqa: E402

import numpy_reference  # noqa: E402

# End-to-end and sweep cases: each compiles its own programs; run with -m slow.
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def drive():
    params, assembly = alt.paper()
    return params, alt.drive_arrays(params, assembly)


def _rate_ok(r):
    assert r["steps_per_s"] > 0 and math.isfinite(r["steps_per_s"])
    assert r["compile_s"] >= 0.0


def test_trajectory_cases_run_on_tiny_sizes(drive):
    params, d = drive
    _rate_ok(alt.case_wormjax(params, 2e-4, repeats=1))
    _rate_ok(alt.case_numpy(d, 10, repeats=1))


def test_numba_and_ross_cases(drive):
    _, d = drive
    pytest.importorskip("numba")
    _rate_ok(alt.case_numba(d, 10, repeats=1))
    r = alt.case_ross(d, 10, repeats=1)
    if "skipped" not in r:
        _rate_ok(r)
        # ROSS integrates the same equations: from the static state it stays near it.
        assert np.allclose(r["q_final"], d["q0"], rtol=1e-6, atol=1e-12)


def test_solve_ivp_case_tightens_the_tolerance(drive):
    """From the static state at the mean of f, f = 2 stays constant over the horizon: the
    motion is the matrix exponential of the first-order system about the equilibrium at
    f = 2. The case tightens rtol until the peaks settle, and its peaks are those."""
    from scipy.linalg import expm

    _, d = drive
    d = dict(d, q0=d["static"])
    dt, horizon = alt.DEFAULT_DT, 2e-4
    r = alt.case_solve_ivp(d, horizon, method="DOP853", rtols=(1e-4, 1e-7, 1e-12), match=0.05,
                           limit_s=30.0)
    assert [t["rtol"] for t in r["tries"]] == [1e-4, 1e-7]   # settled: the third is not run
    assert r["matched"] and r["rtol"] == 1e-7
    assert 0.0 <= r["tries"][1]["change_from_previous"] < 0.05

    s = d["system"]
    assert float(s.fluctuation(0.0)) == 2.0 and float(s.fluctuation(horizon * float(s.mesh_frequency))) == 2.0
    M, C, Kc, Kt, F = numpy_reference.arrays(s)
    K = Kc + 2.0 * Kt
    n = len(F)
    q_eq = np.linalg.lstsq(K, F, rcond=None)[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    step = expm(A * dt)
    z = np.concatenate([d["static"] - q_eq, np.zeros(n)])
    peaks = np.zeros(n)   # the sample at t = 0 is the static state itself
    for _ in range(round(horizon / dt)):
        z = step @ z
        peaks = np.maximum(peaks, np.abs(z[:n] + q_eq - d["static"]))
    moving = peaks > 1e-6 * peaks.max()
    assert moving.sum() >= 10
    np.testing.assert_allclose(np.asarray(r["peaks"])[moving], peaks[moving], rtol=1e-6)
    # a match the tolerances cannot reach: every rtol is tried and the result says so
    r = alt.case_solve_ivp(d, horizon, method="DOP853", rtols=(1e-4, 1e-7), match=1e-12, limit_s=30.0)
    assert [t["rtol"] for t in r["tries"]] == [1e-4, 1e-7] and not r["matched"]
    assert "did not settle" in r["note"]


def test_limit_pieces():
    w = bench_limit.flops_per_step()
    assert w["step_matvec"] == 2 * 30 * 28 and w["total"] > w["step"]
    blocks = bench_limit.block_flops_per_step(channels=2, block=64, steps_per_period=4000)
    assert blocks["samples"] == 2 * 2 * 29 and blocks["advance"] == pytest.approx(2 * 29 ** 2 / 64)
    assert blocks["total"] < w["step"] / 4   # the two channels' blocks: a quarter of a step's work
    assert bench_limit.peak_matmul(batch=64, repeats=1)["gflops"] > 0
    assert bench_limit.bare_chain(n_steps=100, repeats=1)["steps_per_s"] > 0


def test_scaling_pieces():
    r = bench_scaling.child("forward", 100, repeats=1)
    assert r["run_s"] > 0 and r["value"] > 0
    nb = bench_scaling.numpy_batched(n_batch=2, n_steps=5)
    assert nb["param_steps_per_s"] > 0
    gs = bench_scaling.gradient_sweep(True, designs=2, t_end=0.002, repeats=1)
    assert gs["n_steps"] == 400 and gs["value_and_grad_s"] > 0 and gs["ratio"] > 0


def test_table_and_targets_from_a_result():
    res = {
        "alternatives": {"wormjax": dict(steps=10, compile_s=1.0, run_s=0.1, steps_per_s=100.0),
                         "numpy": dict(steps=10, compile_s=0.0, run_s=1.0, steps_per_s=10.0, wormjax_ratio=10.0),
                         "ross": dict(skipped="not installed")},
        "scaling": {"horizon": {"rows": [dict(mode="grad", n_steps=2_000_000, run_s=1.0, us_per_step=0.5,
                                              compile_s=1.0, peak_rss_mb=600.0, grad_over_forward=3.0)],
                                "fits": {}},
                    "sweep": {"n_steps": 10, "rows": [dict(B=1, param_steps_per_s=1.0, speedup_vs_B1=1.0,
                                                           run_s=1.0, compile_s=1.0),
                                                      dict(B=64, error="did not finish")]},
                    "gradient": {"ratio": 3.0},
                    "gradient_sweep": dict(designs=8, n_steps=20_000, forward_s=0.1, value_and_grad_s=0.3, ratio=3.0)},
    }
    res["targets"] = suite.targets(res)
    by_name = {t["target"]: t for t in res["targets"]}
    assert by_name["one trajectory vs numpy loop"]["met"] is False
    assert by_name["gradient / forward (largest N)"]["met"] is True
    assert by_name["peak memory of the 2M-step gradient"]["met"] is True
    text = suite.table(res)
    assert "Targets" in text and "did not finish" in text and "= 3.00x" in text


def test_quick_run_never_writes_over_the_committed_results(monkeypatch, capsys):
    written = []
    monkeypatch.setattr(suite.bench_alternatives, "run", lambda quick: written.append("ran"))
    with pytest.raises(SystemExit) as exc:
        suite.main(["--quick", "--out", str(suite.RESULTS)])
    assert exc.value.code == 2 and not written
    assert "overwrite the committed" in capsys.readouterr().err
    assert suite.QUICK_RESULTS != suite.RESULTS and suite.QUICK_RESULTS.is_relative_to(suite.RESULTS.parent)


def test_device_cases_in_the_table_and_targets():
    case = dict(run_s=0.1, compile_s=1.0, param_steps_per_s=1e6, ratio_vs_numpy=20.0, devices=2, processes=2,
                bitwise_equal_to_1_device=True)
    res = {"devices": {"points": 64, "steps": 100, "t_end": 0.001, "dt": 1e-5, "numpy_s": 2.0,
                       "cases": {"1 device": dict(case, devices=1, processes=1), "2 devices": dict(case, processes=1),
                                 "2 processes": case, }}}
    res["targets"] = suite.targets(res)
    by_name = {t["target"]: t for t in res["targets"]}
    for name in ("1 device", "2 devices", "2 processes"):
        row = by_name[f"64-point sweep vs batched numpy ({name})"]
        assert row["value"] == 20.0 and row["met"] is False
    text = suite.table(res)
    assert "two processes" in text and "2 processes" in text


def test_rules_are_switched_off_and_back():
    import jax
    import jax.numpy as jnp

    import wormjax
    from benchmarks import bench_rules
    from wormjax._integrate import newmark

    sysm = wormjax._model.system.from_matrices(np.eye(2), 0.1 * np.eye(2), np.diag([1.0, 4.0]), 0.5 * np.ones((2, 2)),
                                        np.ones(2))

    def program():
        return str(jax.make_jaxpr(lambda q0: newmark.integrate(
            sysm, t_end=1.0, dt=1e-2, q0=q0, v0=jnp.zeros(2), save=newmark.Save(history=False)).stats.peak)(
            jnp.ones(2)))

    before = {(module, attr): getattr(module, attr) for module, rule in bench_rules.OFF.values() for attr in rule}
    assert "_fold" in program()
    with bench_rules.switched_off("fold"):
        assert "_fold" not in program() and "_steps" in program()
    with bench_rules.switched_off("fold+steps+anywhere+chain+blocks"):
        assert "custom_vjp" not in program()
        assert bench_rules._adjoints._block_chain is bench_rules._adjoints.chain_forward
    assert all(getattr(module, attr) is value for (module, attr), value in before.items())
    assert "_fold" in program()


def _section(readme: str) -> str:
    return readme.split(suite.TABLE_START, 1)[1].split(suite.TABLE_END, 1)[0]


def test_readme_section_is_the_table_of_the_committed_results():
    """benchmarks/README.md's generated section holds table() of benchmarks/results/latest.json,
    the table that run stored beside its figures, and the full run's command."""
    res = json.loads((suite.RESULTS / "latest.json").read_text())
    section = _section(suite.README.read_text())
    block = section.split("```text\n", 1)[1].rsplit("\n```", 1)[0]
    assert block == suite.table(res) == res["table"]
    assert f"`{res['command']}` on {res['machine']['date']}" in section
    assert res["command"] == "python benchmarks/run.py" and not res["quick"]


def test_only_a_full_run_into_the_results_folder_redraws_the_readme_section(tmp_path, monkeypatch, capsys):
    saved = suite.RESULTS / "latest.json"
    res = json.loads(saved.read_text())
    readme = tmp_path / "README.md"
    text = f"# Benchmarks\n\nbefore\n{suite.TABLE_START}\nold table\n{suite.TABLE_END}\nafter\n"
    readme.write_text(text)
    monkeypatch.setattr(suite, "README", readme)
    monkeypatch.setattr(suite, "RESULTS", tmp_path / "results")

    suite.save(dict(res, quick=True), tmp_path / "quick")
    suite.save(dict(res), tmp_path / "elsewhere")
    assert readme.read_text() == text and (tmp_path / "elsewhere" / "latest.json").exists()

    quick_json = tmp_path / "quick" / "latest.json"
    with pytest.raises(SystemExit) as exc:
        suite.main(["--from-json", str(quick_json), "--out", str(tmp_path / "results")])
    assert exc.value.code == 2 and "quick run's results" in capsys.readouterr().err
    assert not (tmp_path / "results").exists() and readme.read_text() == text

    assert suite.main(["--from-json", str(saved), "--out", str(tmp_path / "results")]) == 0
    new = readme.read_text()
    assert new.startswith(f"# Benchmarks\n\nbefore\n{suite.TABLE_START}\n") and new.endswith(f"{suite.TABLE_END}\nafter\n")
    assert "old table" not in new and suite.table(res) in _section(new)
    assert json.loads((tmp_path / "results" / "latest.json").read_text())["table"] == suite.table(res)


def test_a_readme_without_its_markers_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    readme = tmp_path / "README.md"
    readme.write_text(f"# Benchmarks\n{suite.TABLE_END}\n{suite.TABLE_START}\n")
    monkeypatch.setattr(suite, "README", readme)
    monkeypatch.setattr(suite, "RESULTS", tmp_path / "results")
    res = json.loads((pathlib.Path(ROOT) / "benchmarks" / "results" / "latest.json").read_text())
    with pytest.raises(ValueError, match="once each, in that order"):
        suite.save(res, tmp_path / "results")
    assert not (tmp_path / "results").exists()


def test_the_table_lists_what_a_run_left_out():
    res = {"alternatives": {"wormjax": dict(steps=10, compile_s=1.0, run_s=0.1, steps_per_s=100.0),
                            "ross": dict(skipped="not installed")},
           "bench_sweep": dict(skipped="not run in --quick"),
           "devices": {"points": 64, "steps": 100, "t_end": 0.001, "dt": 1e-5, "numpy_s": 2.0,
                       "cases": {"2 processes": dict(error="Traceback (most recent call last):\nRuntimeError: port")}}}
    text = suite.table(res)
    left_out = text.split("Not run in this run\n", 1)[1].split("\n\n", 1)[0].splitlines()
    assert left_out == ["  alternatives: ross: not installed", "  bench_sweep: not run in --quick",
                        "  devices: cases: 2 processes: error: RuntimeError: port"]
