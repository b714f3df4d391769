"""Cost growth of wormjax with the horizon and with the batch of parameter sets.

- horizon: run time and peak memory of the forward run and of ``jax.grad`` of
  ``simulate(...).peak("theta_gx")`` (history=False, floquet=False) with respect to mu,
  for N steps of the default dt. Every point runs in a fresh subprocess (started by a
  small wrapper process, so ``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss`` is the peak
  resident memory of that point alone, imports and compilation included).
- sweeps: ``jax.vmap`` over B values of mu of the same forward function, B = 1 .. 512:
  parameter-steps per second and the speed-up over B = 1.
- gradient cost: ``jax.value_and_grad`` against the forward run, compiled, measured side
  by side (alternating, best of k), at each horizon point and for a vmapped sweep of
  gradients over 8 values of mu.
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
from wormjax._defaults import DT as DEFAULT_DT  # noqa: E402

_WRAPPER = (
    "import json, resource, subprocess, sys\n"
    "p = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
    "rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss\n"
    "print(json.dumps({'rc': p.returncode, 'stdout': p.stdout, 'stderr': p.stderr[-2000:], 'maxrss_kb': rss}))\n"
)


def child(mode: str, n_steps: int, repeats: int = 2) -> dict:
    """One horizon point in this process: compile and run times. For "grad" the forward
    run is also compiled and both are timed alternately (the gradient/forward ratio)."""
    params = wormjax.paper_preset()
    fn = alt.peak_function(params, n_steps * DEFAULT_DT)
    mu = jnp.asarray(params.mu)
    if mode != "grad":
        _, compile_s, run_s, out = alt.compile_and_time(fn, mu, repeats=repeats)
        return dict(mode=mode, n_steps=n_steps, compile_s=compile_s, run_s=run_s, value=float(out))
    vg, compile_s, _, (value, grad) = alt.compile_and_time(jax.value_and_grad(fn), mu, repeats=1)
    fwd, fwd_compile_s, _, _ = alt.compile_and_time(fn, mu, repeats=1)
    best = alt.side_by_side(dict(gradient=lambda: jax.block_until_ready(vg(mu)),
                                 forward=lambda: jax.block_until_ready(fwd(mu))), max(2, repeats))
    best_g, best_f = best["gradient"], best["forward"]
    return dict(mode=mode, n_steps=n_steps, compile_s=compile_s, run_s=best_g, value=float(value),
                grad=float(grad), forward_s=best_f, forward_compile_s=fwd_compile_s,
                grad_over_forward=best_g / best_f)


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
        points = [10_000] if quick else [10_000, 100_000, 500_000, 1_000_000, 2_000_000]
    jobs = [("forward", n) for n in points] + [("grad", n) for n in (points[:1] if quick else points)]
    if quick:   # two at a time: the quick suite has a minute
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(2) as pool:
            rows = list(pool.map(lambda j: horizon_point(*j), jobs))
    else:
        rows = [horizon_point(*j) for j in jobs]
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


def sweep_child(b: int, t_end: float, repeats: int) -> dict:
    """One batch size in this process: jax.vmap over B values of mu, in the chunks that keep
    the B runs' states of a chunk in the cache (as simulate's docstring says to)."""
    params = wormjax.paper_preset()
    n_steps = math.ceil(t_end / DEFAULT_DT - 1e-9)
    chunk = wormjax._integrate.plan.default_chunk(n_steps, designs=b)
    fn = jax.vmap(alt.peak_function(params, t_end, chunk_steps=chunk))
    mus = jnp.linspace(0.02, 0.08, b)
    _, compile_s, run_s, _ = alt.compile_and_time(fn, mus, repeats=repeats)
    return dict(B=b, compile_s=compile_s, run_s=run_s, n_steps=n_steps,
                param_steps_per_s=b * n_steps / run_s)


def sweep(quick: bool, batches=(1, 8, 64, 512), t_end=None, repeats=None, timeout=None) -> dict:
    """Each B in a fresh process with a time limit (on this machine some batch sizes of the
    vmapped run do not finish: they are reported as such rather than stalling the suite)."""
    t_end = (0.01 if quick else 0.1) if t_end is None else t_end
    repeats = (1 if quick else 3) if repeats is None else repeats
    timeout = 60.0 if timeout is None else timeout
    n_steps = math.ceil(t_end / DEFAULT_DT - 1e-9)
    rows = []
    for b in batches:
        cmd = [sys.executable, str(pathlib.Path(__file__).resolve()), "--sweep-child", str(b),
               repr(t_end), str(repeats)]
        start = time.perf_counter()
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
            if p.returncode == 0:
                rows.append(json.loads(p.stdout.strip().splitlines()[-1]))
            else:
                rows.append(dict(B=b, n_steps=n_steps, error=p.stderr[-400:]))
        except subprocess.TimeoutExpired:
            rows.append(dict(B=b, n_steps=n_steps,
                             error=f"did not finish within {timeout:g} s (process incl. compile)"))
        rows[-1]["process_wall_s"] = time.perf_counter() - start
    ok = [r for r in rows if "param_steps_per_s" in r]
    base = ok[0]["param_steps_per_s"] if ok and ok[0]["B"] == 1 else None
    for r in ok:
        if base:
            r["speedup_vs_B1"] = r["param_steps_per_s"] / base
            r["efficiency_vs_B1"] = r["speedup_vs_B1"] / r["B"]
    return dict(t_end=t_end, n_steps=n_steps, rows=rows)


def gradient_sweep(quick: bool, designs: int = 8, t_end=None, repeats=None) -> dict:
    """``jax.vmap`` of ``jax.value_and_grad`` of the peak over ``designs`` values of mu
    against the vmapped forward run (stepped, every channel reduced), compiled, timed
    alternately (best of k): what a sweep of gradients costs over the sweep."""
    params = wormjax.paper_preset()
    t_end = (0.02 if quick else 0.1) if t_end is None else t_end
    repeats = (2 if quick else 7) if repeats is None else repeats
    n_steps = math.ceil(t_end / DEFAULT_DT - 1e-9)
    fn = alt.peak_function(params, t_end, chunk_steps=wormjax._integrate.plan.default_chunk(n_steps, designs=designs))
    mus = jnp.linspace(0.05, 0.08, designs)
    fwd, c_fwd, _, _ = alt.compile_and_time(jax.vmap(fn), mus, repeats=1)
    vg, c_vg, _, _ = alt.compile_and_time(jax.vmap(jax.value_and_grad(fn)), mus, repeats=1)
    best = alt.side_by_side(dict(forward=lambda: jax.block_until_ready(fwd(mus)),
                                 gradient=lambda: jax.block_until_ready(vg(mus))), repeats)
    return dict(designs=designs, t_end=t_end, n_steps=n_steps, forward_s=best["forward"],
                value_and_grad_s=best["gradient"], ratio=best["gradient"] / best["forward"],
                forward_compile_s=c_fwd, value_and_grad_compile_s=c_vg)


def numpy_batched(n_batch=64, n_steps=1000, dt=DEFAULT_DT):
    """Batched numpy Newmark: one stacked dense solve per step for all parameter sets."""
    params = wormjax.paper_preset()
    mus = np.linspace(0.02, 0.08, n_batch)
    systems = [wormjax.assemble(params.replace(mu=float(m))).system for m in mus]
    M = np.stack([np.asarray(s.M) for s in systems])
    C = np.stack([np.asarray(s.C) for s in systems])
    Kc = np.stack([np.asarray(s.Kc) for s in systems])
    Kt = np.stack([np.outer(np.asarray(s.kt_force), np.asarray(s.kt_deflection)) for s in systems])
    F = np.stack([np.asarray(s.F) for s in systems])
    f = alt.numpy_fluctuation(systems[0])(np.arange(n_steps + 1) * dt)
    q = np.stack([np.asarray(wormjax._model.statics.static_solution(s, float(f[0]))) for s in systems])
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
    s = dict(points=None, batches=(1, 64) if quick else (1, 8, 32, 64, 512), sweep_t_end=None,
             numpy_batch_steps=200 if quick else 1000)
    s.update(sizes or {})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = dict(horizon=horizon(quick, s["points"]))
        out["sweep"] = sweep(quick, s["batches"], s["sweep_t_end"])
        grads = [r for r in out["horizon"]["rows"] if r["mode"] == "grad" and "grad_over_forward" in r]
        out["gradient"] = dict(rows=[dict(n_steps=r["n_steps"], ratio=r["grad_over_forward"],
                                          forward_s=r["forward_s"], value_and_grad_s=r["run_s"])
                                     for r in grads],
                               ratio=grads[-1]["grad_over_forward"] if grads else None,
                               n_steps=grads[-1]["n_steps"] if grads else None)
        out["gradient_sweep"] = gradient_sweep(quick)
        if 64 in s["batches"]:
            nb = numpy_batched(64, s["numpy_batch_steps"])
            w64 = next(r for r in out["sweep"]["rows"] if r["B"] == 64)
            nb["wormjax_param_steps_per_s"] = w64.get("param_steps_per_s")
            nb["ratio"] = (None if "param_steps_per_s" not in w64
                           else w64["param_steps_per_s"] / nb["param_steps_per_s"])
            if "error" in w64:
                nb["wormjax_error"] = w64["error"]
            out["sweep64_vs_numpy"] = nb
    return out


if __name__ == "__main__":
    if len(sys.argv) >= 5 and sys.argv[1] == "--sweep-child":
        warnings.simplefilter("ignore")
        print(json.dumps(sweep_child(int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]))))
    elif len(sys.argv) >= 4 and sys.argv[1] == "--child":
        warnings.simplefilter("ignore")
        print(json.dumps(child(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]) if len(sys.argv) > 4 else 2)))
    else:
        import wormjax._app.output
        print(json.dumps(wormjax._app.output.to_jsonable(run(quick="--quick" in sys.argv)), indent=1))
