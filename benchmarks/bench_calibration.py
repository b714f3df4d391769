"""Calibration: wall time of ``wormjax.calibrate`` fitting mu and k_g to a history from rest.

    python benchmarks/bench_calibration.py           # a 0.3 s record (target: at most 60 s)
    python benchmarks/bench_calibration.py --quick   # a 0.05 s record

The record: ``theta_gy`` and ``F_n`` of the paper preset at hidden mu = 0.055 and
k_g = 4.2e7 N/m, 0.3 s from rest at dt = 5e-6 s, sampled every 1e-4 s, with Gaussian noise
of 2 % of each channel's spread (noise estimated by the fit). The fit starts at the preset
(mu = 0.05, k_g = 5e7 N/m). Timed in a fresh process, with compilation: the wall time a
user waits, importing JAX apart.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
TRUTH = dict(mu=0.055, k_g=4.2e7)

_SCRIPT = """
import json, sys, time, warnings
import numpy as np
import wormjax
warnings.simplefilter("ignore")
record, truth = float(sys.argv[1]), json.loads(sys.argv[2])
p = wormjax.paper_preset()
run = wormjax.simulate(p.replace(**truth), t_end=record, dt=5e-6, settle_time=0.0, floquet=False, every=20)
rng = np.random.default_rng(0)
channels = {c: np.asarray(run.channel(c)) for c in ("theta_gy", "F_n")}
channels = {c: y + 0.02 * np.std(y) * rng.standard_normal(len(y)) for c, y in channels.items()}
data = wormjax.MeasuredHistory(np.asarray(run.t), channels)
start = time.perf_counter()
r = wormjax.calibrate(p, data, fit=("mu", "k_g"))
wall = time.perf_counter() - start
start = time.perf_counter()
wormjax.calibrate(p, data, fit=("mu", "k_g"))
again = time.perf_counter() - start
print(json.dumps(dict(record_s=record, samples=len(run.t), wall_s=wall, run_s=again, compile_s=wall - again,
                      estimate=r.estimate, ci95=r.ci95, solver_steps=[s["steps"] for s in r.starts],
                      covers_truth={k: r.ci95[k][0] < v < r.ci95[k][1] for k, v in truth.items()})))
"""


def run(quick: bool = False) -> dict:
    """The calibration's wall time (s) with compilation, and again compiled, in a fresh process."""
    record = 0.05 if quick else 0.3
    out = subprocess.run([sys.executable, "-c", _SCRIPT, repr(record), json.dumps(TRUTH)], cwd=ROOT,
                         capture_output=True, text=True, timeout=1800,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    if out.returncode != 0:
        return dict(error=out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def report(res: dict) -> str:
    if "error" in res:
        return f"calibration: error {res['error'][-300:]}"
    est = ", ".join(f"{k} = {v:.5g} [{res['ci95'][k][0]:.5g}, {res['ci95'][k][1]:.5g}]"
                    for k, v in res["estimate"].items())
    return (f"calibration of mu, k_g to a {res['record_s']:g} s history from rest ({res['samples']} samples of 2 "
            f"channels): {res['wall_s']:.1f} s with compilation ({res['run_s']:.1f} s again); {est}; "
            f"covers the truth: {res['covers_truth']}")


if __name__ == "__main__":
    print(report(run("--quick" in sys.argv)))
