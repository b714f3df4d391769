"""The compiled programs kept between calls: JAX's persistent compilation cache as the
command line turns it on, moves it and turns it off, and a cache that fails."""

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

import wormjax
from wormjax import _cache
from wormjax._app import cli
from wormjax._app import common

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def cache_off_afterwards():
    """The rest of the test process compiles without a cache (these folders are removed)."""
    yield
    wormjax.use_compilation_cache(enable=False)


def args(**given):
    return argparse.Namespace(**{"cache_dir": None, "no_cache": False, **given})


def test_the_default_folder_and_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv(_cache.CACHE_ENV, raising=False)
    assert _cache.cache_dir_from_environment() == str(tmp_path / "wormjax" / "jax")
    for off in ("", "off", "OFF"):
        monkeypatch.setenv(_cache.CACHE_ENV, off)
        assert _cache.cache_dir_from_environment() is None
    monkeypatch.setenv(_cache.CACHE_ENV, str(tmp_path / "elsewhere"))
    assert common.start_cache(args(), "check") == str(tmp_path / "elsewhere")
    assert (tmp_path / "elsewhere").is_dir()
    # the option beats the environment; --no-cache turns it off
    assert common.start_cache(args(cache_dir=str(tmp_path / "opt")), "check") == str(tmp_path / "opt")
    assert common.start_cache(args(no_cache=True), "check") is None
    assert common.start_cache(args(cache_dir="off"), "check") is None
    assert not (tmp_path / "wormjax").exists()


def test_an_unwritable_cache_is_one_warning_and_the_run_goes_on(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert common.start_cache(args(cache_dir=str(blocker / "sub")), "check") is None
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "warning: compilation cache" in err and "goes on" in err
    with pytest.raises(OSError):
        wormjax.use_compilation_cache(blocker / "sub")


def test_no_cache_beside_a_cache_folder_is_refused(tmp_path, capsys):
    assert cli.main(["check", "--no-cache", "--cache-dir", str(tmp_path / "c")]) == common.EXIT_USAGE
    err = capsys.readouterr().err
    assert "--no-cache and --cache-dir" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "c").exists()


def _check(cache, env=None):
    env = dict(os.environ, PYTHONPATH=str(ROOT), **(env or {}))
    return subprocess.run([sys.executable, "-m", "wormjax", "check", "--cache-dir", str(cache)], env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_a_second_call_loads_the_programs_and_a_corrupt_cache_warns_once(tmp_path):
    cache = tmp_path / "cache"
    first = _check(cache)
    assert first.returncode == 0, first.stderr
    entries = sorted(p.name for p in cache.iterdir())
    assert entries, "the first call kept no program"
    second = _check(cache)
    assert second.returncode == 0 and "warning" not in second.stderr, second.stderr   # stages only
    assert sorted(p.name for p in cache.iterdir()) == entries   # every program loaded, none compiled anew
    for path in cache.iterdir():
        if path.is_file():   # the programs (wormjax-runs/ holds the command line's record of runs)
            path.write_bytes(b"garbage")
    third = _check(cache)
    assert third.returncode == 0 and third.stdout == first.stdout
    assert third.stderr.count("warning") == 1 and "compilation cache failed" in third.stderr, third.stderr
