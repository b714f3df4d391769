"""Run the slow test tier in one process and log, after every test, what a long run of
compilations accumulates: XLA backend compilations so far, their total seconds, resident
memory, virtual size, memory maps (Linux caps them at vm.max_map_count) and threads.

Two whole slow-tier runs in one process ended in a segmentation fault inside XLA's
compiler; this is the harness that looks for it (docs/internals.md, "The XLA compiler
crash"). A crash shows as the process's exit by signal 11, with faulthandler's traceback
and the last logged line before it.

    python benchmarks/xla_compile_crash.py --log crash.log            # the whole slow tier
    python benchmarks/xla_compile_crash.py --log crash.log tests/test_cli.py tests/test_sweep.py
    python benchmarks/xla_compile_crash.py --log loop.log --compile-loop 120

``--compile-loop N`` is the minimal reproduction: one process compiles the operating-state
peak of the paper preset at N different steps per period (N distinct programs, each kept
alive by JAX's cache) and logs the memory maps after each; it stops at N or where the
process dies.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]

PLUGIN = r'''
import os, time
import jax.monitoring

_LOG = open(os.environ["XLA_CRASH_LOG"], "a", buffering=1)
_START = time.time()
_COUNT = [0, 0.0, 0]


def _on_duration(event, seconds, **kwargs):
    if event == "/jax/core/compile/backend_compile_duration":
        _COUNT[0] += 1
        _COUNT[1] += seconds


jax.monitoring.register_event_duration_secs_listener(_on_duration)


def _status():
    fields = {}
    with open("/proc/self/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key in ("VmRSS", "VmHWM", "VmSize", "Threads"):
                fields[key] = value.split()[0]
    with open("/proc/self/maps") as f:
        fields["maps"] = sum(1 for _ in f)
    return fields


def pytest_runtest_logfinish(nodeid, location):
    _COUNT[2] += 1
    s = _status()
    _LOG.write(f"{_COUNT[2]:4d} {time.time() - _START:7.0f} s compilations={_COUNT[0]} compile_s={_COUNT[1]:.0f} "
               f"rss_mb={int(s['VmRSS']) // 1024} peak_mb={int(s['VmHWM']) // 1024} vsz_mb={int(s['VmSize']) // 1024} "
               f"maps={s['maps']} threads={s['Threads']} {nodeid}\n")
'''


LOOP = r'''
import sys, time
import wormjax

log = open(sys.argv[1], "a", buffering=1)
p = wormjax.paper_preset()
start = time.time()
for i in range(int(sys.argv[2])):
    float(wormjax.peak_amplitude(p, "theta_gy", steps_per_period=100 + i))
    with open("/proc/self/maps") as f:
        maps = sum(1 for _ in f)
    with open("/proc/self/status") as f:
        rss = next(int(line.split()[1]) // 1024 for line in f if line.startswith("VmRSS"))
    log.write(f"{i + 1:4d} {time.time() - start:7.0f} s programs={i + 1} maps={maps} rss_mb={rss}\n")
'''


def compile_loop(log: pathlib.Path, programs: int) -> int:
    """The minimal reproduction (module docstring); the child's exit status."""
    with tempfile.TemporaryDirectory() as folder:
        script = pathlib.Path(folder) / "loop.py"
        script.write_text(LOOP)
        return subprocess.run([sys.executable, "-X", "faulthandler", str(script), str(log), str(programs)],
                              cwd=ROOT).returncode


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", required=True, help="the per-test log (appended)")
    parser.add_argument("--compile-loop", type=int, metavar="N", help="the minimal reproduction (N programs)")
    parser.add_argument("files", nargs="*", help="test files (default: the whole slow tier)")
    args = parser.parse_args(argv)
    log = pathlib.Path(args.log).resolve()
    with open("/proc/sys/vm/max_map_count") as f:
        print(f"vm.max_map_count = {f.read().strip()}", flush=True)
    if args.compile_loop:
        start = time.perf_counter()
        code = compile_loop(log, args.compile_loop)
        lines = log.read_text().splitlines() if log.exists() else []
        what = "killed by signal %d" % -code if code < 0 else f"exit status {code}"
        print(f"compile loop: {len(lines)} programs logged, {time.perf_counter() - start:.0f} s: {what}")
        if lines:
            print("last logged:", lines[-1])
        return 0
    with tempfile.TemporaryDirectory() as plugin_dir:
        (pathlib.Path(plugin_dir) / "xla_crash_log.py").write_text(PLUGIN)
        env = dict(os.environ, XLA_CRASH_LOG=str(log),
                   PYTHONPATH=os.pathsep.join([plugin_dir, os.environ.get("PYTHONPATH", "")]))
        start = time.perf_counter()
        done = subprocess.run([sys.executable, "-X", "faulthandler", "-m", "pytest", "-q", "-m", "slow", "-n", "0",
                               "-p", "no:cacheprovider", "-p", "xla_crash_log", *args.files], cwd=ROOT, env=env)
    code = done.returncode
    lines = log.read_text().splitlines() if log.exists() else []
    what = "killed by signal %d" % -code if code < 0 else f"exit status {code}"
    print(f"one process, {len(lines)} tests logged, {time.perf_counter() - start:.0f} s: {what}")
    if lines:
        print("last logged test:", lines[-1])
    return 0 if code >= 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
