"""The operating state and the default call: cost of the periodic steady state, of a
10,000-design steady-state sweep, of its gradient, and of ``simulate`` with its defaults.

    python benchmarks/bench_steady.py           # full sizes
    python benchmarks/bench_steady.py --quick   # smaller sweep

Cases (paper preset, dt = 5e-6 s unless stated, compiled, best of k, compile time apart,
ratios side by side in this process):

1. ``wormjax.steady_state`` against one default 2 s ``simulate(history=False)`` (target:
   at most 0.2 of it).
2. A sweep of 10 mu x 10 k_w x 100 k_g = 10,000 designs of the steady peak of theta_gy
   (target: at most 20 s on the machine's cores, wall time with compilation), in a fresh
   process with one CPU device per core (as the ``wormjax`` command runs), beside the
   same designs' 2 s transients, timed on 64 of them on one device and scaled to 10,000
   (stated as such: running them all would take tens of minutes).
3. ``jax.value_and_grad`` of the steady peak over its forward cost (target: at most 3x),
   interleaved, best of 100 rounds; with the top-level operation counts of both programs.
4. ``simulate(p, t_end=0.5, dt=1e-5)`` with its defaults (Floquet report, history) against
   a plain numpy Newmark loop over the same steps (target: at least 50x).
"""

from __future__ import annotations

import math
import pathlib
import re
import sys
import time
import warnings

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import numpy as np  # noqa: E402

import wormjax  # noqa: E402
from benchmarks import baselines  # noqa: E402
from benchmarks.bench_alternatives import best_of, drive_arrays, side_by_side  # noqa: E402
from wormjax._design import metrics
from wormjax._design import sweep  # noqa: E402

DT = 5e-6


def _steady_vs_simulate(p, repeats):
    r = wormjax.steady_state(p)                   # compile
    wormjax.simulate(p, history=False)
    steady_s, _ = best_of(lambda: jax.block_until_ready(wormjax.steady_state(p).channels.peak), repeats)
    sim_s, _ = best_of(lambda: jax.block_until_ready(wormjax.simulate(p, history=False).channels.peak), repeats)
    return dict(steady_s=steady_s, simulate_s=sim_s, ratio=steady_s / sim_s, steps_per_period=r.n_steps,
                closure=float(r.closure), peak_theta_gy=float(r.peak("theta_gy")))


def _grid(quick):
    mus = np.linspace(0.03, 0.065, 10)
    k_w = np.linspace(0.8e8, 1.2e8, 10)
    k_g = np.linspace(0.3e8, 0.5e8, 10 if quick else 100)
    return {"mu": list(mus), "k_w": list(k_w), "k_g": list(k_g)}


_SWEEP_SCRIPT = """
import json, sys, time, warnings
from wormjax import use_cpu_devices
devices = use_cpu_devices()          # every core, as the wormjax command does
import numpy as np, wormjax
from wormjax._design import sweep
warnings.simplefilter("ignore")
values = json.loads(sys.argv[1])
p = wormjax.paper_preset()
start = time.perf_counter()
r = sweep.sweep(p, values, metrics=("peak:theta_gy",), dt=float(sys.argv[2]))
first = time.perf_counter() - start
start = time.perf_counter()
sweep.sweep(p, values, metrics=("peak:theta_gy",), dt=float(sys.argv[2]))
again = time.perf_counter() - start
peaks = np.asarray(r.metrics["peak:theta_gy"])
print(json.dumps(dict(designs=r.size, wall_s=first, run_s=again, compile_s=first - again,
                      designs_per_s=r.size / again, nan_designs=int(np.sum(~np.isfinite(peaks))),
                      devices=devices, steps_per_period=r.settings["steps_per_period"])))
"""


def _steady_sweep(values):
    """The sweep in a fresh process that uses every core (the CPU device count is fixed at
    start-up)."""
    import json
    import subprocess

    out = subprocess.run([sys.executable, "-c", _SWEEP_SCRIPT, json.dumps(values), repr(DT)], cwd=ROOT,
                         capture_output=True, text=True, timeout=1800)
    if out.returncode != 0:
        return dict(error=out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def _transient_sweep(p, values, designs, t_end=2.0):
    """64 designs' transients of ``t_end`` seconds, scaled to ``designs`` 2 s transients."""
    sub = {"mu": values["mu"][:4], "k_w": values["k_w"][:4], "k_g": values["k_g"][:4]}   # 64 designs
    kw = dict(metrics=("peak:theta_gy",), response="transient", t_end=t_end, dt=DT)
    sweep.sweep(p, sub, **kw)
    start = time.perf_counter()
    r = sweep.sweep(p, sub, **kw)
    run_s = time.perf_counter() - start
    return dict(measured_designs=r.size, t_end=t_end, run_s=run_s, scaled_to=designs,
                scaled_run_s=run_s * designs / r.size * 2.0 / t_end)


def _top_level_operations(compiled) -> int:
    """Operations of a compiled program's entry computation (loops count once), less the
    free ones (parameters, constants, tuples, bitcasts): each costs the CPU executor a few
    microseconds whatever its size."""
    text = compiled.as_text()
    entry = text[text.index("ENTRY"):]
    entry = entry[: entry.index("\n}\n")]
    free = {"parameter", "constant", "bitcast", "get-tuple-element", "tuple"}
    kinds = (re.search(r"= \S+ ([\w-]+)\(", line) for line in entry.split("\n"))
    return sum(1 for k in kinds if k and k.group(1) not in free)


def _gradient(p, rounds):
    kw = dict(steps_per_period=round(0.04 / DT))   # under jit the step count must be given
    fwd = jax.jit(lambda q: metrics.peak_amplitude(q, "theta_gy", **kw)).lower(p).compile()
    vag = jax.jit(jax.value_and_grad(lambda q: metrics.peak_amplitude(q, "theta_gy", **kw))).lower(p).compile()
    jax.block_until_ready(fwd(p))
    jax.block_until_ready(vag(p))
    # A few milliseconds each: interleaved, best of many.
    best = side_by_side(dict(forward=lambda: jax.block_until_ready(fwd(p)),
                             gradient=lambda: jax.block_until_ready(vag(p))), rounds)
    f_s, g_s = best["forward"], best["gradient"]
    return dict(forward_s=f_s, value_and_grad_s=g_s, ratio=g_s / f_s, rounds=rounds,
                forward_operations=_top_level_operations(fwd),
                value_and_grad_operations=_top_level_operations(vag))


def _default_simulate(p, repeats):
    t_end, dt = 0.5, 1e-5
    wormjax.simulate(p, t_end=t_end, dt=dt)
    sim_s, _ = best_of(lambda: jax.block_until_ready(wormjax.simulate(p, t_end=t_end, dt=dt).q), repeats)
    d = drive_arrays(p, wormjax.assemble(p))
    n_steps = math.ceil(t_end / dt - 1e-9)
    f_values = baselines.fluctuation_values(d["system"], n_steps, dt)
    np_s, _ = best_of(lambda: baselines.newmark_dense(**d["arrays"], f_values=f_values, dt=dt, q0=d["q0"],
                                                      v0=np.zeros(len(d["q0"])), observables=d["obs"]),
                      max(1, repeats - 1))
    return dict(steps=n_steps, simulate_s=sim_s, numpy_s=np_s, ratio=np_s / sim_s)


def run(quick: bool = False) -> dict:
    warnings.simplefilter("ignore")
    p = wormjax.paper_preset()
    repeats = 2 if quick else 5
    values = _grid(quick)
    out = dict(steady_vs_simulate=_steady_vs_simulate(p, repeats))
    out["steady_sweep"] = _steady_sweep(values)
    out["transient_sweep"] = _transient_sweep(p, values, out["steady_sweep"]["designs"], 0.2 if quick else 2.0)
    out["steady_gradient"] = _gradient(p, 10 if quick else 100)
    out["default_simulate"] = _default_simulate(p, repeats)
    return out


def report(res: dict) -> str:
    s, w, t, g, d = (res[k] for k in ("steady_vs_simulate", "steady_sweep", "transient_sweep", "steady_gradient",
                                      "default_simulate"))
    return "\n".join([
        f"steady_state {s['steady_s'] * 1e3:.1f} ms vs simulate(history=False) 2 s {s['simulate_s'] * 1e3:.0f} ms: "
        f"{s['ratio']:.3f} (closure {s['closure']:.1e})",
        f"steady sweep of {w['designs']} designs on {w['devices']} device(s): {w['wall_s']:.1f} s with compilation "
        f"({w['run_s']:.1f} s again, {w['designs_per_s']:.0f} designs/s; {w['nan_designs']} unstable)",
        f"  the same designs' 2 s transients: {t['run_s']:.1f} s for {t['measured_designs']} "
        f"({t.get('t_end', 2.0):g} s each), scaled to {t['scaled_to']} of 2 s: {t['scaled_run_s']:.0f} s",
        f"steady peak value_and_grad / forward: {g['ratio']:.2f} ({g['value_and_grad_s'] * 1e3:.2f} / "
        f"{g['forward_s'] * 1e3:.2f} ms; {g['value_and_grad_operations']} / {g['forward_operations']} "
        f"top-level operations)",
        f"simulate(t_end=0.5, dt=1e-5) defaults {d['simulate_s'] * 1e3:.0f} ms vs numpy loop {d['numpy_s']:.2f} s: "
        f"{d['ratio']:.0f}x",
    ])


if __name__ == "__main__":
    res = run("--quick" in sys.argv)
    print(report(res))
