"""The slow tier of the test suite: one pytest process per test file, two files at a time.

A process per file keeps each process's compiled programs to those of one file
(docs/internals.md, "The XLA compiler crash") and lets the two cores work on two files.
Prints one line per file (result and wall time), then the output of every file that
failed; exits 1 if any file failed or ran past its time limit.

    python .ci/slow_tier.py            # every file with slow tests
    python .ci/slow_tier.py tests/test_cli.py tests/test_sweep.py
"""

from __future__ import annotations

import concurrent.futures
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PARALLEL = 2
FILE_LIMIT_S = 1500   # a file that takes longer is reported as failed (a hang, not a slow test)


def files_with_slow_tests() -> list[str]:
    """The test files with at least one slow test, those with the most first."""
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-m", "slow", "-n", "0",
                          "-p", "no:cacheprovider"], cwd=ROOT, capture_output=True, text=True)
    counts: dict[str, int] = {}
    for line in out.stdout.splitlines():
        if "::" in line:
            name = line.split("::", 1)[0]
            counts[name] = counts.get(name, 0) + 1
    if not counts:
        raise SystemExit(f"no slow tests collected:\n{out.stdout}\n{out.stderr}")
    return sorted(counts, key=lambda name: -counts[name])


def run_file(name: str) -> tuple[str, int, float, str]:
    start = time.perf_counter()
    try:
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-m", "slow", "-n", "0", "-p", "no:cacheprovider",
                               name], cwd=ROOT, capture_output=True, text=True, timeout=FILE_LIMIT_S)
        code, text = done.returncode, done.stdout + done.stderr
    except subprocess.TimeoutExpired as exc:
        code = -1
        text = f"timed out after {FILE_LIMIT_S} s\n{exc.stdout or ''}{exc.stderr or ''}"
    return name, code, time.perf_counter() - start, text


def main(argv: list[str]) -> int:
    names = argv or files_with_slow_tests()
    start = time.perf_counter()
    failed = []
    with concurrent.futures.ThreadPoolExecutor(PARALLEL) as pool:
        for future in concurrent.futures.as_completed([pool.submit(run_file, name) for name in names]):
            name, code, wall, text = future.result()
            last = text.strip().splitlines()[-1] if text.strip() else ""
            print(f"{'ok  ' if code == 0 else 'FAIL'} {wall:7.1f} s  {name}  {last}", flush=True)
            if code != 0:
                failed.append((name, text))
    for name, text in failed:
        print(f"\n===== {name} =====\n{text[-20000:]}")
    print(f"slow tier: {len(names)} files, {len(failed)} failed, {time.perf_counter() - start:.0f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
