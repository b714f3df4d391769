"""A global-sensitivity workload: the operating states of a Saltelli plan over 5 parameters
with their values and gradients with respect to 3 (mu, k_w, k_g), by ``sweep_gradients``.

    python benchmarks/bench_sensitivity.py            # Saltelli N = 128 (896 states), scaled
    python benchmarks/bench_sensitivity.py --quick    # N = 16 (112 states), batch 64 and values only

The target (issue 25): N = 8192, 57,344 states, in at most 60 s wall with compilation on the
machine's cores. Each case runs in a fresh process with one CPU device per core (as the
``wormjax`` command runs) and the compilation cache off: the first call is the wall time with
compilation, a second call on the same points the run time; the figure for 57,344 states is
the compilation plus the run time per state times 57,344 (stated as scaled). Cases, side by
side in this run: the plain call (default batch of 64, 8000 steps per mesh period), the same
with batches of 512, and with 2000 steps per period; and the forward sweep alone (values,
no gradients) for the gradient's cost.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
TARGET_STATES = 57_344
TARGET_S = 60.0
RANGES = {"mu": (0.05, 0.065), "k_w": (0.9e8, 1.1e8), "k_g": (0.45e8, 0.55e8), "k_wy": None, "k_gx": None}

_SCRIPT = """
import json, sys, time, warnings
from wormjax._design import devices
count = devices.use_cpu_devices()
import numpy as np, wormjax
from wormjax._design import sensitivity
warnings.simplefilter("ignore")
base, batch, spp, kind = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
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
t = time.perf_counter(); call(); again = time.perf_counter() - t
print(json.dumps(dict(states=len(X), batch=batch, steps_per_period=spp, kind=kind, devices=count, wall_s=first,
                      run_s=again, compile_s=first - again,
                      nan=int(np.isnan(r.metrics["peak:theta_gy"]).sum()))))
"""


def _case(base, batch, spp, kind):
    env = dict(os.environ, WORMJAX_CACHE_DIR="off")
    out = subprocess.run([sys.executable, "-c", _SCRIPT, str(base), str(batch), str(spp), kind, json.dumps(RANGES)],
                         cwd=ROOT, capture_output=True, text=True, timeout=1800, env=env)
    if out.returncode != 0:
        return dict(error=out.stderr[-2000:])
    row = json.loads(out.stdout.strip().splitlines()[-1])
    row["scaled_wall_s"] = row["compile_s"] + row["run_s"] / row["states"] * TARGET_STATES
    row["met"] = row["scaled_wall_s"] <= TARGET_S
    return row


def run(quick: bool = False) -> dict:
    base = 16 if quick else 128
    cases = {"sweep_gradients (batch 64)": (64, 8000, "gradient"),
             "sweep_gradients (batch 512)": (512, 8000, "gradient"),
             "sweep_gradients (batch 64, 2000 steps/period)": (64, 2000, "gradient"),
             "sweep, values only (batch 64)": (64, 8000, "forward")}
    # --quick: the plain call and its forward sweep, the gradients' cost side by side
    rows = {name: (dict(skipped="not run in --quick (time budget)") if quick and settings[:2] != (64, 8000)
                   else _case(base, *settings)) for name, settings in cases.items()}
    return dict(saltelli_base=base, target_states=TARGET_STATES, target_s=TARGET_S, cases=rows)


def report(res: dict) -> str:
    lines = [f"Saltelli plan N = {res['saltelli_base']} over 5 parameters, gradients w.r.t. mu, k_w, k_g; "
             f"scaled to {res['target_states']} states (target {res['target_s']:g} s with compilation)"]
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
