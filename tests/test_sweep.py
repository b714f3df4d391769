"""Sweeps: vmap == loop, batching, sharding over 2 host devices, input checks, saving."""

import json
import os
import subprocess
import sys
import textwrap
import warnings

import jax
import numpy as np
import pytest

import wormjax
from wormjax._design import metrics as M
from wormjax._design import sweep as S

# End-to-end and sweep cases: each compiles its own programs; run with -m slow.
pytestmark = pytest.mark.slow

KW = dict(response="transient", t_end=0.03, dt=1e-5, settle_time=0.005)  # y2 vibrates after ~0.015 s
VALUES = {"mu": [0.03, 0.07], "k_g": [0.3e8, 0.4e8]}
NAMES = ("peak:y2", "rms:theta_gx", "efficiency", "min_mesh_force")


@pytest.fixture(scope="module")
def paper():
    return wormjax.paper_preset()


@pytest.fixture(scope="module")
def grid(paper):
    return S.sweep(paper, VALUES, metrics=NAMES, **KW)


def test_grid_labels_and_shape(grid):
    assert grid.names == ("mu", "k_g") and grid.shape == (2, 2) and grid.size == 4
    np.testing.assert_array_equal(grid.points[:, 0], [0.03, 0.03, 0.07, 0.07])
    np.testing.assert_array_equal(grid.axis("k_g"), [0.3e8, 0.4e8])
    assert grid.as_grid("efficiency").shape == (2, 2)
    assert grid.header == ["mu", "k_g", *NAMES]
    assert len(grid.to_rows()) == 4 and len(grid.to_rows()[0]) == 6


def test_vmapped_sweep_equals_a_loop_of_single_runs(paper, grid):
    for i, row in enumerate(grid.points):
        p = paper.replace(mu=float(row[0]), k_g=float(row[1]))
        single = M.metrics(p, NAMES, **KW)
        for name, value in zip(NAMES, single):
            np.testing.assert_allclose(grid.metrics[name][i], float(value), rtol=1e-12, atol=0, err_msg=name)


def test_batches_smaller_than_the_sweep_give_the_same_results(paper, grid):
    small = S.sweep(paper, VALUES, metrics=NAMES, batch_size=3, **KW)
    seen = []
    S.sweep(paper, {"mu": [0.03, 0.05, 0.07]}, metrics=("efficiency",), batch_size=2,
            progress=lambda frac, done, total: seen.append((done, total)))
    assert seen == [(2, 3), (3, 3)]
    for name in NAMES:
        np.testing.assert_allclose(small.metrics[name], grid.metrics[name], rtol=1e-12, atol=0)


def test_a_wide_batch_runs_in_short_chunks_with_the_same_results(paper):
    """32 designs a batch: chunks short enough for their states to stay in the cache (shorter
    than a single run's default chunk); every point as its single run."""
    mus = list(np.linspace(0.03, 0.07, 32))
    names = ("peak:y2", "rms:theta_gx")
    kw = dict(KW, t_end=0.1)
    r = S.sweep(paper, {"mu": mus}, metrics=names, batch_size=32, **kw)
    designs = -(-32 // len(jax.devices()))
    chunk = wormjax._integrate.plan.default_chunk(10_000, designs=designs)
    assert r.settings["chunk_steps"] == chunk < wormjax._integrate.plan.default_chunk(10_000)
    for i in (0, 19):
        single = M.metrics(paper.replace(mu=float(mus[i])), names, **kw)
        for name, value in zip(names, single):
            np.testing.assert_allclose(r.metrics[name][i], float(value), rtol=1e-12, atol=0, err_msg=name)


def test_zip_mode_and_floquet_radius(paper):
    r = S.sweep(paper, {"mu": [0.03, 0.06], "rayleigh_beta": [1e-6, 2e-6]}, mode="zip",
                metrics=("floquet_radius",), dt=1e-5)
    assert r.shape == (2,)
    for i, (mu, b) in enumerate(r.points):
        ref = wormjax.floquet_radius(paper.replace(mu=mu, rayleigh_beta=b), dt=1e-5)
        np.testing.assert_allclose(r.metrics["floquet_radius"][i], float(ref), rtol=1e-9)


def test_sweep_gradients_match_single_gradients(paper):
    r = S.sweep_gradients(paper, {"mu": [0.03, 0.07]}, "peak:y2", wrt=("mu", "k_w", "k_g"), **KW)
    assert list(r.gradients["peak:y2"]) == ["mu", "k_w", "k_g"]
    assert r.header[-3:] == ["d(peak:y2)/d(mu)", "d(peak:y2)/d(k_w)", "d(peak:y2)/d(k_g)"]
    for i, mu in enumerate(r.points[:, 0]):
        v, g = jax.value_and_grad(lambda q: M.metric(q, "peak:y2", **KW))(paper.replace(mu=float(mu)))
        np.testing.assert_allclose(r.metrics["peak:y2"][i], float(v), rtol=1e-12)
        for f in ("mu", "k_w", "k_g"):
            np.testing.assert_allclose(r.gradients["peak:y2"][f][i], float(getattr(g, f)), rtol=1e-10)


@pytest.mark.parametrize("values, mode, match", [
    ({"nope": [1.0]}, "grid", "nope"),
    ({"fluctuation": [1.0]}, "grid", "fluctuation"),
    ({"mu": [0.03, float("nan")]}, "grid", "mu=nan"),
    ({"k_g": [0.3e8, -1.0]}, "grid", "k_g"),
    ({"mu": [0.03, 0.05], "k_g": [0.3e8]}, "zip", "equal length"),
    ({"mu": []}, "grid", "non-empty"),
    ({"mu": ["a"]}, "grid", "not a real number"),
    ({"mu": [0.03]}, "diagonal", "mode"),
])
def test_bad_sweeps_raise_before_computing(paper, monkeypatch, values, mode, match):
    def boom(*a, **k):
        raise AssertionError("computed before checking")
    monkeypatch.setattr(S, "_evaluate", boom)
    with pytest.raises(ValueError, match=match):
        S.sweep(paper, values, mode=mode, metrics=("efficiency",))


def test_bad_metric_and_run_options_of_the_other_response_raise(paper, monkeypatch):
    monkeypatch.setattr(S, "_evaluate", lambda *a, **k: (_ for _ in ()).throw(AssertionError()))
    with pytest.raises(ValueError, match="unknown metric"):
        S.sweep(paper, {"mu": [0.03]}, metrics=("bogus",))
    with pytest.raises(ValueError, match="t_end applies to response='transient'"):
        S.sweep(paper, {"mu": [0.03]}, metrics=("peak:y2",), t_end=0.1)
    with pytest.raises(ValueError, match="response must be one of"):
        S.sweep(paper, {"mu": [0.03]}, metrics=("peak:y2",), response="stationary")
    with pytest.raises(ValueError, match="k_g=-1"):
        S.sweep(paper, {"k_g": [-1.0]}, metrics=("peak:y2",))
    with pytest.raises(ValueError, match="batch_size"):
        S._batches(4, 0)
    with pytest.raises(ValueError, match="dt must be a finite number > 0, got 0.0"):
        S.sweep(paper, {"mu": [0.03]}, metrics=("peak:y2",), **{**KW, "dt": 0.0})
    with pytest.raises(TypeError, match="dt must be a real number, got 'x'"):
        S.sweep_gradients(paper, {"mu": [0.03]}, "peak:y2", **{**KW, "dt": "x"})


def test_steady_sweep_over_worm_speed_equals_single_steady_states(paper):
    """Every point takes the base's steps per period, so the worm speed sweeps; each point is
    the steady state of that drive (vmap == loop), unstable points NaN."""
    speeds = [140.0, 157.08]
    steps = 2000
    r = S.sweep(paper, {"worm_speed": speeds}, metrics=("peak:theta_gy", "floquet_radius"),
                dt=1.0 / 25.0 / steps)
    assert r.settings["steps_per_period"] == steps
    for i, speed in enumerate(speeds):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # 140 rad/s is near the first torsional resonance
            single = wormjax.steady_state(paper.replace(worm_speed=speed), steps_per_period=steps)
        np.testing.assert_allclose(r.metrics["peak:theta_gy"][i], float(single.peak("theta_gy")), rtol=1e-10)
        np.testing.assert_allclose(r.metrics["floquet_radius"][i], single.floquet.radius, rtol=1e-10)


def test_save_writes_csv_npz_json(grid, tmp_path):
    paths = grid.save(tmp_path / "out")
    lines = open(paths["csv"]).read().strip().splitlines()
    assert lines[0].split(",")[:2] == ["mu", "k_g"] and len(lines) == 5
    with np.load(paths["npz"]) as z:
        np.testing.assert_array_equal(z["metric:peak:y2"], grid.metrics["peak:y2"])
        np.testing.assert_array_equal(z["points"], grid.points)
    meta = json.loads(open(paths["json"]).read())
    assert meta["shape"] == [2, 2] and meta["settings"]["dt"] == 1e-5


SHARDED = textwrap.dedent("""
    import jax, numpy as np, wormjax
    from wormjax._design import sweep as S
    from wormjax import use_cpu_devices
    use_cpu_devices(2)
    assert len(jax.devices()) == 2, jax.devices()
    kw = dict(response="transient", t_end=0.03, dt=1e-5, settle_time=0.005, metrics=("peak:y2", "efficiency"))
    values = {"mu": [0.03, 0.05, 0.07], "k_w": [0.8e8, 1.0e8]}  # 6 points -> batches of 4 padded
    p = wormjax.paper_preset()
    a = S.sweep(p, values, shard=True, batch_size=4, **kw)
    b = S.sweep(p, values, shard=False, batch_size=4, **kw)
    for m in a.metrics:
        x, y = np.asarray(a.metrics[m]), np.asarray(b.metrics[m])
        ulp = np.max(np.abs(x.view(np.int64) - y.view(np.int64)))
        print(m, "max ulp", ulp)
        assert ulp == 0, (m, x, y)
    # 40 Floquet radii in one batch, 20 per device (one point at a time on each: no batched
    # LAPACK eigenvalue call that could deadlock the two devices)
    many = {"mu": list(np.linspace(0.02, 0.07, 40))}
    a = S.sweep(p, many, shard=True, metrics=("floquet_radius",), dt=1e-5).metrics["floquet_radius"]
    b = S.sweep(p, many, shard=False, metrics=("floquet_radius",), dt=1e-5).metrics["floquet_radius"]
    # one point at a time against vmapped: another compiled program, agreeing to rounding
    print("floquet max relative difference", np.max(np.abs(a - b) / b))
    # (the period map is a product of matrix powers: its round-off differs between programs)
    np.testing.assert_allclose(a, b, rtol=1e-11, atol=0)
    assert len(set(a.tolist())) > 30
    print("OK")
""")


def test_sharded_over_two_devices_equals_unsharded():
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env.pop("XLA_FLAGS", None)
    out = subprocess.run([sys.executable, "-c", SHARDED], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "OK" in out.stdout
