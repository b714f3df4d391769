"""Cost growth of wormjax with the horizon and with the batch of parameter sets.

- horizon: run time and peak memory of the forward run and of ``jax.grad`` of
  ``simulate(...).peak("theta_gx")`` (history=False, floquet=False) with respect to mu,
  for N steps of the default dt. Every point runs in a fresh subprocess (started by a
  small wrapper process, so ``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss`` is the peak
  resident memory of that point alone, imports and compilation included).
- sweeps: ``jax.vmap`` over B values of mu of the same forward function, B = 1 .. 512:
  parameter-steps per second and the speed-up over B = 1.
- gradient cost: ``jax.value_and_grad`` against the forward run, compiled, measured side
  by side (alternating, best of k).
- the 64-point sweep against a batched numpy Newmark loop (one batched dense solve per
  step), unless benchmarks/bench_sweep.py provides it.

Compile time is reported apart from run time everywhere.
"""

from __future__ import annotations

import json
import math
import pathlib
import subprocess
import sys
import time
import warnings

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import wormjax  # noqa: E402
from benchmarks import bench_alternatives as alt  # noqa: E402
from wormjax.simulation import DEFAULT_DT  # noqa: E402

_WRAPPER = (
    "import json, resource, subprocess, sys\n"
    "p = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
    "rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss\n"
    "print(json.dumps({'rc': p.returncode, 'stdout': p.stdout, 'stderr': p.stderr[-2000:], 'maxrss_kb': rss}))\n"
)


def child(mode: str, n_steps: int, repeats: int = 2) -> dict:
    """One horizon point in this process: compile and run times."""
    params, _ = alt.paper()
    fn = alt.peak_function(params, n_steps * DEFAULT_DT)
    if mode == "grad":
        fn = jax.grad(fn)
    mu = jnp.asarray(params.mu)
    _, compile_s, run_s, out = alt.compile_and_time(fn, mu, repeats=repeats)
    return dict(mode=mode, n_steps=n_steps, compile_s=compile_s, run_s=run_s, value=float(out))


def horizon_point(mode: str, n_steps: int, repeats: int = 2, timeout: float = 300.0) -> dict:
    """Run :func:`child` in a fresh process; adds its peak resident memory (MB)."""
    cmd = [sys.executable, "-c", _WRAPPER, sys.executable, str(pathlib.Path(__file__).resolve()),
           "--child", mode, str(n_steps), str(repeats)]
    start = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - start
    wrap = json.loads(p.stdout.strip().splitlines()[-1])
    if wrap["rc"] != 0:
        return dict(mode=mode, n_steps=n_steps, error=wrap["stderr"][-500:])
    out = json.loads(wrap["stdout"].strip().splitlines()[-1])
    # ru_maxrss is in kilobytes on Linux.
    out.update(peak_rss_mb=wrap["maxrss_kb"] / 1024.0, process_wall_s=wall,
               us_per_step=1e6 * out["run_s"] / n_steps)
    return out


def horizon(quick: bool, points=None) -> dict:
    if points is None:
        points = [10_000, 100_000] if quick else [10_000, 100_000, 500_000, 1_000_000, 2_000_000]
    rows = [horizon_point(mode, n) for mode in ("forward", "grad") for n in points]
    fits = {}
    for mode in ("forward", "grad"):
        ok = [r for r in rows if r["mode"] == mode and "run_s" in r]
        if len(ok) >= 2:
            n = np.array([r["n_steps"] for r in ok], float)
            t = np.array([r["run_s"] for r in ok])
            slope = float(np.polyfit(np.log(n), np.log(t), 1)[0])   # 1 = linear time
            mem = [r["peak_rss_mb"] for r in ok]
            fits[mode] = dict(time_exponent=slope, rss_mb_min=min(mem), rss_mb_max=max(mem),
                              rss_growth_mb=mem[-1] - mem[0])
    return dict(points=points, rows=rows, fits=fits)


def sweep(quick: bool, batches=(1, 8, 64, 512), t_end=None, repeats=None) -> dict:
    params, _ = alt.paper()
    t_end = (0.02 if quick else 0.1) if t_end is None else t_end
    repeats = (2 if quick else 3) if repeats is None else repeats
    n_steps = math.ceil(t_end / DEFAULT_DT - 1e-9)
    fn = jax.vmap(alt.peak_function(params, t_end))
    rows = []
    for b in batches:
        mus = jnp.linspace(0.02, 0.08, b)
        _, compile_s, run_s, _ = alt.compile_and_time(fn, mus, repeats=repeats)
        rows.append(dict(B=b, compile_s=compile_s, run_s=run_s, n_steps=n_steps,
                         param_steps_per_s=b * n_steps / run_s))
    base = rows[0]["param_steps_per_s"]
    for r in rows:
        r["speedup_vs_B1"] = r["param_steps_per_s"] / base
        r["efficiency_vs_B1"] = r["speedup_vs_B1"] / r["B"]   # per-set rate vs B = 1
    return dict(t_end=t_end, n_steps=n_steps, rows=rows)


def gradient_cost(quick: bool, t_end=None, repeats=None) -> dict:
    params, _ = alt.paper()
    t_end = (0.05 if quick else 0.5) if t_end is None else t_end
    repeats = (3 if quick else 5) if repeats is None else repeats
    fn = alt.peak_function(params, t_end)
    mu = jnp.asarray(params.mu)
    fwd, c_fwd, _, _ = alt.compile_and_time(fn, mu, repeats=1)
    vg, c_vg, _, _ = alt.compile_and_time(jax.value_and_grad(fn), mu, repeats=1)
    best_f = best_g = math.inf
    for _ in range(repeats):   # alternate so both see the same machine load
        t, _ = alt.best_of(lambda: jax.block_until_ready(fwd(mu)), 1)
        best_f = min(best_f, t)
        t, _ = alt.best_of(lambda: jax.block_until_ready(vg(mu)), 1)
        best_g = min(best_g, t)
    return dict(t_end=t_end, n_steps=math.ceil(t_end / DEFAULT_DT - 1e-9), forward_s=best_f,
                value_and_grad_s=best_g, ratio=best_g / best_f, forward_compile_s=c_fwd,
                value_and_grad_compile_s=c_vg)


def numpy_batched(n_batch=64, n_steps=1000, dt=DEFAULT_DT):
    """Batched numpy Newmark: one stacked dense solve per step for all parameter sets."""
    params, _ = alt.paper()
    mus = np.linspace(0.02, 0.08, n_batch)
    systems = [wormjax.assemble(params.replace(mu=float(m))).system for m in mus]
    M = np.stack([np.asarray(s.M) for s in systems])
    C = np.stack([np.asarray(s.C) for s in systems])
    Kc = np.stack([np.asarray(s.Kc) for s in systems])
    Kt = np.stack([np.outer(np.asarray(s.kt_force), np.asarray(s.kt_deflection)) for s in systems])
    F = np.stack([np.asarray(s.F) for s in systems])
    f = alt.numpy_fluctuation(systems[0])(np.arange(n_steps + 1) * dt)
    q = np.stack([np.asarray(wormjax.newmark.static_equilibrium(s, float(f[0]))) for s in systems])
    gamma, beta = 0.5, 0.25
    a0, a1, a2 = 1 / (beta * dt**2), gamma / (beta * dt), 1 / (beta * dt)
    a3, a4, a5 = 1 / (2 * beta) - 1, gamma / beta - 1, dt * (gamma / (2 * beta) - 1)
    A = a0 * M + a1 * C + Kc

    def go():
        qq, v = q.copy(), np.zeros_like(q)
        a = np.linalg.solve(M, (F - np.einsum("bij,bj->bi", Kc + f[0] * Kt, qq))[..., None])[..., 0]
        peak = np.zeros_like(q)
        for k in range(1, n_steps + 1):
            rhs = F + np.einsum("bij,bj->bi", M, a0 * qq + a2 * v + a3 * a) \
                + np.einsum("bij,bj->bi", C, a1 * qq + a4 * v + a5 * a)
            qn = np.linalg.solve(A + f[k] * Kt, rhs[..., None])[..., 0]
            an = a0 * (qn - qq) - a2 * v - a3 * a
            v = v + dt * ((1 - gamma) * a + gamma * an)
            qq, a = qn, an
            peak = np.maximum(peak, np.abs(qq))
        return peak
    run_s, _ = alt.best_of(go, 2)
    return dict(B=n_batch, n_steps=n_steps, run_s=run_s, param_steps_per_s=n_batch * n_steps / run_s)


def run(quick: bool = False, sizes: dict | None = None) -> dict:
    s = dict(points=None, batches=(1, 8, 64, 512), sweep_t_end=None, grad_t_end=None,
             numpy_batch_steps=300 if quick else 1000)
    s.update(sizes or {})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = dict(horizon=horizon(quick, s["points"]))
        out["sweep"] = sweep(quick, s["batches"], s["sweep_t_end"])
        out["gradient"] = gradient_cost(quick, s["grad_t_end"])
        if 64 in s["batches"]:
            nb = numpy_batched(64, s["numpy_batch_steps"])
            w64 = next(r for r in out["sweep"]["rows"] if r["B"] == 64)
            nb["wormjax_param_steps_per_s"] = w64["param_steps_per_s"]
            nb["ratio"] = w64["param_steps_per_s"] / nb["param_steps_per_s"]
            out["sweep64_vs_numpy"] = nb
    return out


if __name__ == "__main__":
    if len(sys.argv) >= 4 and sys.argv[1] == "--child":
        warnings.simplefilter("ignore")
        print(json.dumps(child(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]) if len(sys.argv) > 4 else 2)))
    else:
        import wormjax.output
        print(json.dumps(wormjax.output.to_jsonable(run(quick="--quick" in sys.argv)), indent=1))
