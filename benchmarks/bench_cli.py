"""The command line's estimates against its wall time: every command of the README and
docs/cli.md, as a user runs it, compiled afresh (an empty compilation cache) and again with
its programs in the cache.

    python benchmarks/bench_cli.py            # every documented command
    python benchmarks/bench_cli.py --quick    # check, modes and the default sweep

Each call is a fresh ``python -m wormjax`` process; its wall time is measured around the
process, its estimate read from its first line on stderr ("expected about N s"), the time at
which each stage started from the stage lines. The load average (1 min) is taken before and
after each call: the machine is shared, and a loaded machine runs slower than the estimate,
which counts the costs measured stage by stage on it.
"""

from __future__ import annotations

import os
import pathlib
import re
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]

# The commands of the README and docs/cli.md (the one with --force is run as documented).
COMMANDS = (
    ("check",),
    ("modes",),
    ("sweep", "--set", "mu=0.05,0.06,0.07"),
    ("tune", "--iterations", "5"),
    ("response", "--speed", "300:3000:271"),
    ("response", "--contact", "one_sided", "--speed", "650:750:5", "--dt", "8.57e-5", "--sweep-periods", "20",
     "--force"),
    ("response", "--contact", "one_sided", "--speed", "700:760:13"),
    ("simulate",),
)
QUICK = COMMANDS[:3]
# Refusals as a user meets them: the process started, JAX and wormjax imported, the refusal
# printed ({full}: a results folder that is not empty). The aim is at most 2.5 s each.
REFUSALS = (
    ("simulate", "--out", "{full}"),
    ("sweep", "--set", "mu=0.05,0.06", "--out", "{full}"),
    ("simulate", "--t_end", "1"),
)
REFUSAL_AIM_S = 2.5
FACTOR = 2.0   # the estimate holds where wall / expected is within [1 / FACTOR, FACTOR]


def call(words, cache: str, out: str, timeout: float = 1800.0) -> dict:
    """One ``wormjax`` call in a fresh process: its estimate, stages, wall time and load."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), WORMJAX_CACHE_DIR=cache)
    load_before = os.getloadavg()[0]
    start = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "wormjax", *words, "--out", out, "--overwrite"], env=env,
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    wall = time.monotonic() - start
    row = dict(command="wormjax " + " ".join(words), status=done.returncode, wall_s=round(wall, 2),
               load_before=load_before, load_after=os.getloadavg()[0])
    expected = re.search(r"expected (?:to take )?about ([0-9.]+) (s|h)", done.stderr)
    if expected is not None:
        row["expected_s"] = float(expected.group(1)) * (3600.0 if expected.group(2) == "h" else 1.0)
    if done.returncode == 2 and expected is not None:   # refused before any work, above the time limit
        row["refused"] = done.stderr.strip().splitlines()[-1]
        return row
    if done.returncode != 0 or expected is None:
        row["error"] = done.stderr.strip().splitlines()[-1:] or ["no estimate"]
        return row
    row["ratio"] = round(wall / row["expected_s"], 2)
    row["stages"] = [dict(stage=m.group(1), started_s=float(m.group(2)))
                     for m in re.finditer(r"\] (.*) \(([0-9.]+) s of about", done.stderr)]
    row["within_factor"] = 1.0 / FACTOR <= row["ratio"] <= FACTOR
    return row


def refusals() -> list[dict]:
    """The wall time of each refusal of ``REFUSALS``, in a fresh process, with its status."""
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_cli-refusal-") as scratch:
        full = os.path.join(scratch, "full")
        os.mkdir(full)
        pathlib.Path(full, "keep.txt").write_text("keep")
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        for words in REFUSALS:
            words = [w.format(full=full) for w in words]
            load_before = os.getloadavg()[0]
            start = time.monotonic()
            done = subprocess.run([sys.executable, "-m", "wormjax", *words], env=env, capture_output=True,
                                  text=True, timeout=120, cwd=scratch)
            rows.append(dict(command="wormjax " + " ".join(words).replace(full, "FULL"), status=done.returncode,
                             wall_s=round(time.monotonic() - start, 2), load_before=load_before,
                             line=done.stderr.strip().splitlines()[-1:]))
    return rows


def run(quick: bool = False) -> dict:
    """Estimate and wall of each documented command, afresh then from the cache, and the
    wall of each refusal."""
    rows = []
    refused_early = refusals()
    with tempfile.TemporaryDirectory(prefix="bench_cli-") as scratch:
        for i, words in enumerate(QUICK if quick else COMMANDS):
            cache = os.path.join(scratch, f"cache{i}")
            for when in ("afresh", "cached"):
                row = call(words, cache, os.path.join(scratch, f"out{i}"))
                rows.append(dict(row, compiled=when))
    ratios = [r["ratio"] for r in rows if "ratio" in r]
    rows = [r for r in rows if not ("refused" in r and r["compiled"] == "cached")]   # a refusal compiles nothing
    return dict(rows=rows, refusals=refused_early, refusal_aim_s=REFUSAL_AIM_S,
                slowest_refusal_s=max(r["wall_s"] for r in refused_early), factor=FACTOR, within_factor=sum(r.get("within_factor", False) for r in rows),
                calls=sum("ratio" in r for r in rows), refused=sum("refused" in r for r in rows),
                ratio_min=min(ratios, default=None), ratio_max=max(ratios, default=None))


def report(res: dict) -> str:
    lines = [f"{'command':92s} {'compiled':8s} {'expected s':>10s} {'wall s':>8s} {'wall/exp':>8s} {'load':>9s}"]
    for r in res["rows"]:
        load = f"{r['load_before']:.1f}-{r['load_after']:.1f}"
        if "refused" in r:
            lines.append(f"{r['command'][:92]:92s} {r['compiled']:8s} {r['expected_s']:10.0f} refused before any work")
            continue
        if "error" in r:
            lines.append(f"{r['command'][:92]:92s} {r['compiled']:8s} error: {r['error'][0][:80]}")
            continue
        lines.append(f"{r['command'][:92]:92s} {r['compiled']:8s} {r['expected_s']:10.0f} {r['wall_s']:8.1f} "
                     f"{r['ratio']:8.2f} {load:>9s}")
    for r in res.get("refusals", []):
        lines.append(f"{r['command'][:92]:92s} {'refusal':8s} {'':>10s} {r['wall_s']:8.1f} {'':>8s} "
                     f"{r['load_before']:9.1f}  exit {r['status']}")
    lines.append(f"{res['within_factor']} of {res['calls']} calls within a factor of {res['factor']:g} of their "
                 f"estimate (wall / expected {res['ratio_min']} to {res['ratio_max']}); {res['refused']} refused")
    return "\n".join(lines)


if __name__ == "__main__":
    import json

    result = run("--quick" in sys.argv)
    print(report(result))
    print(json.dumps(result, indent=1))
