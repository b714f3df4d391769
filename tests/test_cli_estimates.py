"""The command line's estimates, before any work: a run expected above the time limit is
refused in one line naming what to change, for every command that integrates; the estimate
counts a run's programs loaded from the compilation cache only where the same run finished
with that cache. (Estimate against wall time: benchmarks/bench_cli.py and the slow test of
tests/test_cli.py.)"""

import argparse
import os

import pytest

from wormjax._app import cli
from wormjax._app import common


@pytest.mark.parametrize("argv, option, change", [
    (["sweep", "--set", "mu=" + ",".join(f"{0.05 + 1e-5 * i:.5f}" for i in range(1000)),
      "--set", "k_g=" + ",".join(f"{3e7 + 1e4 * i:g}" for i in range(1000))], "--set (1000000 points)", "sweep fewer values"),
    (["tune", "--iterations", "100000"], "--iterations 100000", "fewer --iterations"),
    (["response", "--speed", "300:3000:300000"], "--speed 300:3000:300000", "fewer speeds"),
    (["response", "--contact", "one_sided", "--speed", "700:760:13", "--sweep-periods", "100000"],
     "--sweep-periods 100000", "fewer --sweep-periods"),
    (["response", "--contact", "one_sided", "--speed", "700:760:13"], "--dt 5e-06 (17143 steps", "raise --dt"),
    (["simulate", "--t-end", "10000", "--history", "off"], "--t-end 10000", "shorten --t-end"),
])
def test_a_run_expected_above_the_limit_is_refused_naming_what_to_change(tmp_path, capsys, argv, option, change):
    rc = cli.main([*argv, "--out", str(tmp_path / "out"), "--quiet", "--no-cache"])
    err = capsys.readouterr().err
    assert rc == common.EXIT_USAGE and len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"wormjax {argv[0]}: {option}") and change in err and "--force" in err, err
    assert f"above the limit of {common.TIME_LIMIT:.0f} s" in err
    assert os.listdir(tmp_path) == []


def _args(argv, cache):
    args = argparse.Namespace(argv=argv, cache_dir=str(cache), no_cache=False, config=None)
    common.start_cache(args, argv[0])
    return args


def test_the_estimate_counts_the_cache_only_for_a_run_that_finished_with_it(tmp_path):
    cache = tmp_path / "cache"
    first = _args(["sweep", "--set", "mu=0.05,0.06", "--out", "a"], cache)
    assert not first.cache_warm
    common.done(first)   # the run finished: its programs are in the cache
    again = _args(["sweep", "--set", "mu=0.05,0.06", "--out", "b", "--overwrite", "--quiet"], cache)
    assert again.cache_warm   # where the results go and how they are reported compile nothing new
    other = _args(["sweep", "--set", "mu=0.05,0.06,0.07"], cache)
    assert not other.cache_warm
    (tmp_path / "run.toml").write_text('preset = "paper"\n')
    from_file = argparse.Namespace(argv=["simulate", "--config", str(tmp_path / "run.toml")], cache_dir=str(cache),
                                   no_cache=False, config=str(tmp_path / "run.toml"))
    common.start_cache(from_file, "simulate")
    common.done(from_file)
    (tmp_path / "run.toml").write_text('preset = "consistent"\n')   # the same words, another file
    common.start_cache(from_file, "simulate")
    assert not from_file.cache_warm


def test_the_cached_estimate_is_shorter_and_both_are_said(tmp_path, capsys):
    cfg = common.build_config(cli.build_parser().parse_args(["sweep", "--set", "mu=0.05,0.06"]))
    afresh = common.estimate(cfg, "sweep", history=False, points=2, response="steady")
    cached = common.estimate(cfg, "sweep", history=False, points=2, response="steady", cached=True)
    assert cached["expected_seconds"] < afresh["expected_seconds"]
    assert [s["key"] for s in afresh["stages"]] == ["run", "files"]
    assert afresh["expected_seconds"] == pytest.approx(afresh["start_seconds"]
                                                       + sum(s["seconds"] for s in afresh["stages"]))
