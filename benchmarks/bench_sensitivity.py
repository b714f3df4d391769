"""A global-sensitivity workload: the operating states of a Saltelli plan over 5 parameters
with their values and gradients with respect to 3 (mu, k_w, k_g), by ``sweep_gradients``.

    python benchmarks/bench_sensitivity.py            # N = 8192 (57,344 states), and N = 128 cases
    python benchmarks/bench_sensitivity.py --quick    # N = 16 (112 states), scaled

The target (issue 25): N = 8192, 57,344 states, in at most 60 s wall with compilation on the
machine's cores. Each case runs in a fresh process with one CPU device per core (as the
``wormjax`` command runs) and the compilation cache off. The full run times the default call
on all 57,344 states once (its wall time includes compilation). Side by side, on the 896
states of N = 128: the default call (16 designs per device), batches of 64, 2000 steps per
period, and the forward sweep alone (values, no gradients) for the gradient's cost; each
calls twice on the same points (the first call's wall time less the second's is the
compilation) and is scaled to 57,344 states as the compilation plus the run time per state
times 57,344.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
TARGET_STATES = 57_344
TARGET_BASE = 8192   # Saltelli N: (5 + 2) N states
TARGET_S = 60.0
RANGES = {"mu": (0.05, 0.065), "k_w": (0.9e8, 1.1e8), "k_g": (0.45e8, 0.55e8), "k_wy": None, "k_gx": None}

_SCRIPT = """
import json, sys, time, warnings
from wormjax._design import devices
count = devices.use_cpu_devices()
import numpy as np, wormjax
from wormjax._design import sensitivity
warnings.simplefilter("ignore")
base, spp, kind = int(sys.argv[1]), int(sys.argv[3]), sys.argv[4]
batch = None if sys.argv[2] == "default" else int(sys.argv[2])
once = sys.argv[6] == "once"
p = wormjax.paper_preset()
ranges = json.loads(sys.argv[5])
ranges = {k: tuple(v) if v else (0.9 * float(getattr(p, k)), 1.1 * float(getattr(p, k))) for k, v in ranges.items()}
X = sensitivity.sample_plan("sobol", ranges, base, 0)
values = {n: list(X[:, j]) for j, n in enumerate(ranges)}
def call():
    if kind == "forward":
        return wormjax.sweep(p, values, mode="zip", metrics=("peak:theta_gy",), steps_per_period=spp, batch_size=batch)
    return wormjax.sweep_gradients(p, values, "peak:theta_gy", wrt=("mu", "k_w", "k_g"), mode="zip",
                                   steps_per_period=spp, batch_size=batch)
t = time.perf_counter(); r = call(); first = time.perf_counter() - t
row = dict(states=len(X), batch=batch, steps_per_period=spp, kind=kind, devices=count, wall_s=first,
           nan=int(np.isnan(r.metrics["peak:theta_gy"]).sum()))
if not once:
    t = time.perf_counter(); call(); again = time.perf_counter() - t
    row.update(run_s=again, compile_s=first - again)
print(json.dumps(row))
"""


def _case(base, batch, spp, kind, once=False):
    env = dict(os.environ, WORMJAX_CACHE_DIR="off")
    out = subprocess.run([sys.executable, "-c", _SCRIPT, str(base), str(batch or "default"), str(spp), kind,
                          json.dumps(RANGES), "once" if once else "twice"],
                         cwd=ROOT, capture_output=True, text=True, timeout=1800, env=env)
    if out.returncode != 0:
        return dict(error=out.stderr[-2000:])
    row = json.loads(out.stdout.strip().splitlines()[-1])
    if once:
        row["scaled_wall_s"] = row["wall_s"]
    else:
        row["scaled_wall_s"] = row["compile_s"] + row["run_s"] / row["states"] * TARGET_STATES
    row["met"] = row["scaled_wall_s"] <= TARGET_S
    return row


def run(quick: bool = False) -> dict:
    base = 16 if quick else 128
    cases = {"sweep_gradients (default batch)": (None, 8000, "gradient"),
             "sweep_gradients (batch 64)": (64, 8000, "gradient"),
             "sweep_gradients (default batch, 2000 steps/period)": (None, 2000, "gradient"),
             "sweep, values only (default batch)": (None, 8000, "forward")}
    # --quick: the default call and its forward sweep, the gradients' cost side by side
    rows = {name: (dict(skipped="not run in --quick (time budget)") if quick and settings[:2] != (None, 8000)
                   else _case(base, *settings)) for name, settings in cases.items()}
    full = (dict(skipped="not run in --quick (time budget)") if quick
            else _case(TARGET_BASE, None, 8000, "gradient", once=True))
    return dict(saltelli_base=base, target_states=TARGET_STATES, target_s=TARGET_S, target_run=full, cases=rows)


def report(res: dict) -> str:
    lines = []
    full = res.get("target_run") or {}
    if "wall_s" in full:
        lines.append(f"Saltelli plan N = {TARGET_BASE} over 5 parameters: {full['states']} states with gradients "
                     f"w.r.t. mu, k_w, k_g, default call: {full['wall_s']:.1f} s wall with compilation "
                     f"(target {res['target_s']:g} s: {'met' if full['met'] else 'missed'})")
    elif full:
        lines.append(f"Saltelli plan N = {TARGET_BASE}: {full.get('skipped') or 'error ' + full['error'][-200:]}")
    lines.append(f"Saltelli plan N = {res['saltelli_base']} over 5 parameters, gradients w.r.t. mu, k_w, k_g; "
                 f"scaled to {res['target_states']} states (target {res['target_s']:g} s with compilation)")
    for name, r in res["cases"].items():
        if "error" in r or "skipped" in r:
            lines.append(f"  {name}: {r['skipped'] if 'skipped' in r else 'error ' + r['error'][-200:]}")
            continue
        lines.append(f"  {name}: {r['states']} states, compile {r['compile_s']:.1f} s, run {r['run_s']:.2f} s "
                     f"({1e3 * r['run_s'] / r['states']:.2f} ms/state) -> {r['scaled_wall_s']:.0f} s for "
                     f"{res['target_states']} ({'met' if r['met'] else 'missed'})")
    return "\n".join(lines)


if __name__ == "__main__":
    result = run("--quick" in sys.argv)
    print(report(result))
    print(json.dumps(result))
