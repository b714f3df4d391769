"""Histories too large for memory: a run in segments (newmark.integrate with start_step and
stop_step, combine_stats), the .npz written in blocks (output.NpzStream), and the resource
estimate that streams instead of refusing. Small systems and no integration in the CLI
cases, so the file runs in the default suite; the end-to-end comparison through the
``wormjax`` command is in tests/test_cli.py (slow)."""

import os
import shutil
import zipfile
from collections import namedtuple

import jax.numpy as jnp
import numpy as np
import pytest

import wormjax
from wormjax._app import cli
from wormjax._app import drive_commands
from wormjax._app import common
from wormjax._model import fluctuation
from wormjax._integrate import newmark
from wormjax._app import output


def small_system(n=3):
    """Three masses with a fluctuating mesh stiffness and a static load."""
    rng = np.random.default_rng(1)
    M = np.diag([1.0, 2.0, 1.5])
    Kc = np.array([[40.0, -10, 0], [-10, 50, -5], [0, -5, 30]])
    u = rng.standard_normal(n) * 5.0
    f = fluctuation.Harmonic(1.0, jnp.array([0.3, 0.1]), jnp.array([0.05, 0.0]))
    return wormjax._model.system.from_matrices(M, 0.02 * Kc, Kc, np.outer(u, u), np.ones(n), f, mesh_frequency=3.0)


def _save(**kw):
    obs = newmark.observables(("sum", "first"), np.array([[1.0, 1.0, 1.0], [1.0, 0.0, 0.0]]), scaled=(True, False))
    return newmark.Save(observables=obs, **{"every": 4, "settle_time": 0.9, "envelope": True, **kw})


def _segments(system, bounds, *, t_end=2.0, dt=0.01, save=None):
    q0 = v0 = None
    start, outs = 0, []
    for stop in bounds:
        out = newmark.integrate(system, t_end=t_end, dt=dt, q0=q0, v0=v0, save=save or _save(),
                                start_step=start, stop_step=stop)
        outs.append(out)
        q0, v0, start = out.final.q, out.final.v, stop
    return outs


@pytest.mark.slow
def test_segments_continue_the_one_shot_run():
    system = small_system()
    ref = newmark.integrate(system, t_end=2.0, dt=0.01, save=_save())
    # 200 steps; the settling time (step 90) falls inside the second segment
    outs = _segments(system, (40, 120, 160, 200))
    for key in ("t", "q", "y"):
        np.testing.assert_array_equal(np.concatenate([getattr(o, key) for o in outs]), getattr(ref, key))
    for i in (0, 1):
        np.testing.assert_array_equal(np.concatenate([o.envelope[i] for o in outs]), ref.envelope[i])
    np.testing.assert_array_equal(outs[-1].final.q, ref.final.q)
    assert [o.stats.count for o in outs] == [0, 31, 40, 40] and ref.stats.count == 111
    joined = newmark.combine_stats([o.stats for o in outs])
    for key in ("peak", "max", "min"):
        np.testing.assert_array_equal(getattr(joined, key), getattr(ref.stats, key))
    np.testing.assert_allclose(joined.rms, ref.stats.rms, rtol=1e-13)
    np.testing.assert_allclose(joined.mean, ref.stats.mean, rtol=1e-12)
    assert joined.count == ref.stats.count


@pytest.mark.slow
def test_a_segment_without_the_whole_runs_clock_differs():
    # the check above can fail: a segment started as a new run (its clock at 0, its initial
    # state reduced again) gives other states and another RMS
    system = small_system()
    ref = newmark.integrate(system, t_end=2.0, dt=0.01, save=_save())
    first = _segments(system, (44,))[0]   # t = 0.44 s: not a whole number of mesh periods
    fresh = newmark.integrate(system, t_end=1.56, dt=0.01, q0=first.final.q, v0=first.final.v,
                              save=_save(settle_time=0.0))
    assert fresh.q[1:].shape == ref.q[12:].shape
    assert not np.allclose(fresh.q[1:], ref.q[12:], rtol=1e-6, atol=0)
    assert fresh.stats.count == 157 != ref.stats.count


def test_combine_stats_weights_by_count_and_skips_empty_parts():
    y = np.array([[1.0], [-3.0], [2.0], [0.5]])
    red = newmark.combine_stats
    from wormjax._integrate import response as R

    def stats(rows, count):
        return R.reduction_finalise(R.reduction_update(R.reduction_init(1, 2.0), rows, np.ones(len(rows), bool), 2.0),
                                    count, ("y",), 2.0)
    whole = stats(y, 4)
    empty = R.reduction_finalise(R.reduction_init(1, 2.0), 0, ("y",), 2.0)
    joined = red([stats(y[:1], 1), empty, stats(y[1:], 3)])
    np.testing.assert_allclose(joined.rms, whole.rms, rtol=1e-15)
    np.testing.assert_allclose(joined.smooth_peak, whole.smooth_peak, rtol=1e-15)
    assert float(joined.min[0]) == -3.0 and float(joined.peak[0]) == 3.0 and joined.count == 4
    with pytest.raises(ValueError, match="count > 0"):
        red([empty])


@pytest.mark.parametrize("kwargs, message", [
    (dict(start_step=200), "start_step < stop_step"),
    (dict(start_step=10, stop_step=5), "start_step < stop_step"),
    (dict(start_step=-1), "start_step must be an integer"),
    (dict(start_step=6), "multiple of save.every"),
    (dict(start_step=8), "give q0 and v0"),
])
def test_segment_bounds_are_checked(kwargs, message):
    with pytest.raises(ValueError, match=message):
        newmark.integrate(small_system(), t_end=2.0, dt=0.01, save=_save(), **kwargs)


def test_simulate_in_segments_rejects_what_it_cannot_do():
    p = wormjax.paper_preset()
    with pytest.raises(ValueError, match="multiple of every"):
        wormjax.simulate(p, t_end=0.01, dt=1e-5, every=20, segment_steps=30)
    with pytest.raises(ValueError, match="t_start"):
        wormjax.simulate(p, t_end=0.01, dt=1e-5, every=20, segment_steps=40, t_start=0.001)


# --- the .npz in blocks ---------------------------------------------------------------------


def test_streamed_npz_is_the_file_write_npz_writes(tmp_path):
    rng = np.random.default_rng(0)
    t, q = np.arange(7.0), rng.standard_normal((7, 3))
    output.write_npz(tmp_path / "whole.npz", t=t, q=q, names=np.array(["a", "b", "c"]))
    stream = output.NpzStream(tmp_path / "parts.npz", {"t": ("f8", ()), "q": ("f8", (3,))}, rows=7,
                              constants={"names": np.array(["a", "b", "c"])}, order=["t", "q", "names"])
    for rows in (slice(0, 3), slice(3, 3), slice(3, 7)):
        stream.append(t=t[rows], q=q[rows])
    stream.close()
    assert sorted(os.listdir(tmp_path)) == ["parts.npz", "whole.npz"]   # the parts are gone
    with np.load(tmp_path / "whole.npz") as a, np.load(tmp_path / "parts.npz") as b:
        assert a.files == b.files
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key])
    mapped = output.open_npz_member(tmp_path / "parts.npz", "q")
    assert isinstance(mapped, np.memmap) and not mapped.flags.writeable
    np.testing.assert_array_equal(mapped, q)
    np.testing.assert_array_equal(output.open_npz_member(tmp_path / "whole.npz", "t"), t)


def test_streamed_npz_refuses_missing_or_extra_rows(tmp_path):
    stream = output.NpzStream(tmp_path / "h.npz", {"t": ("f8", ())}, rows=3)
    stream.append(t=np.zeros(2))
    with pytest.raises(ValueError, match="exceed"):
        stream.append(t=np.zeros(2))
    with pytest.raises(ValueError, match="2 of 3 rows"):
        stream.close()
    stream.abort()
    assert os.listdir(tmp_path) == []


def test_streamed_npz_in_a_results_folder_goes_with_it(tmp_path):
    folder = output.ResultsFolder(tmp_path / "run")
    stream = folder.stream_npz("h.npz", {"t": ("f8", ())}, rows=2)
    stream.append(t=np.ones(2))
    assert (folder.stage / ".h.npz.parts" / "t.npy").exists()
    folder.abort()                      # an interrupt: the parts go with the temporary folder
    assert os.listdir(tmp_path) == []
    folder = output.ResultsFolder(tmp_path / "run")
    stream = folder.stream_npz("h.npz", {"t": ("f8", ())}, rows=2)
    stream.append(t=np.ones(2))
    stream.close()
    folder.commit()
    assert sorted(os.listdir(tmp_path / "run")) == ["h.npz", "manifest.json"]
    assert [f["name"] for f in folder.manifest["files"]] == ["h.npz"]
    with zipfile.ZipFile(tmp_path / "run" / "h.npz") as zf:
        assert zf.namelist() == ["t.npy"]


# --- the estimate streams instead of refusing -------------------------------------------------


def _args(*argv):
    args = cli.build_parser().parse_args(["simulate", *argv])
    return args, common.build_config(args)


def test_estimate_streams_histories_above_the_memory_limit():
    _, cfg = _args("--t-end", "300")
    est = common.estimate(cfg, "simulate", every=20)
    assert est["streamed"] and est["history_memory_bytes"] <= common.MEMORY_LIMIT
    assert est["segment_steps"] % 20 == 0 and est["segments"] * est["segment_steps"] >= est["steps"]
    assert est["history_disk_bytes"] == 2 * est["history_file_bytes"]
    small = common.estimate(cfg, "simulate", every=20, memory_limit=1e12)
    assert not small["streamed"] and small["segments"] is None
    assert small["history_memory_bytes"] > est["history_memory_bytes"]


def test_streaming_is_said_in_one_line_and_nothing_is_refused(tmp_path, capsys):
    args, cfg = _args("--t-end", "0.05", "--dt", "1e-5", "--memory-limit", "100kB", "--out", str(tmp_path / "o"))
    est = common.check_resources(args, cfg, "simulate", every=10)
    err = capsys.readouterr().err
    assert est["streamed"] and est["memory_limit_bytes"] == 1e5
    lines = [line for line in err.splitlines() if "streamed" in line]
    assert len(lines) == 1 and "--memory-limit" in lines[0] and f"{est['segments']} segments" in lines[0]
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("text, value", [("2e9", 2e9), ("500MB", 5e8), ("1.5 GB", 1.5e9), ("64kb", 64e3),
                                         ("100B", 100.0)])
def test_memory_limit_values(text, value):
    assert common.parse_bytes(text) == value


@pytest.mark.parametrize("text", ["0", "-1", "abc", "5XB", "nan", "inf", ""])
def test_bad_memory_limit_is_one_line_exit_2(tmp_path, capsys, text):
    rc = cli.main(["simulate", "--memory-limit", text, "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert f"--memory-limit {text}" in err and "Traceback" not in err
    assert os.listdir(tmp_path) == []


def test_a_history_larger_than_the_free_disk_is_refused_even_with_force(tmp_path, capsys, monkeypatch):
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(10**9, 10**9 - 10**5, 10**5))
    rc = cli.main(["simulate", "--t-end", "0.5", "--force", "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "--t-end 0.5" in err and "on disk" in err and "100 kB free" in err and "--every" in err
    assert os.listdir(tmp_path) == []
    args, cfg = _args("--t-end", "0.5", "--history", "off", "--out", str(tmp_path / "o"))
    common.check_disk(args, cfg, common.estimate(cfg, "simulate", history=False))   # no history: nothing to fit


def test_binned_history_of_a_streamed_file_keeps_every_bins_extremes(tmp_path):
    # time_histories.png of a streamed run: at most `points` bins, read in blocks of rows
    n, rng = 1003, np.random.default_rng(0)
    v = rng.standard_normal((n, 3))
    path = tmp_path / "h.npz"
    output.write_npz(path, t=np.arange(n) * 1.0, vibration=v, vibration_min=v - 1, vibration_max=v + 1)
    t, samples, low, high = drive_commands.binned_history(path, [0, 2], points=10, block_rows=250)
    starts = range(0, n, 101)
    np.testing.assert_array_equal(t, np.arange(0, n, 101.0))
    np.testing.assert_array_equal(samples, v[::101][:, [0, 2]])
    np.testing.assert_array_equal(low[:, 0], [(v[i:i + 101, 0] - 1).min() for i in starts])
    np.testing.assert_array_equal(high[:, 1], [(v[i:i + 101, 2] + 1).max() for i in starts])
