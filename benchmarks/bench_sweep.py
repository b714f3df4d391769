"""Sweep benchmark on the paper preset: throughput, gradient cost and gradient memory.

1. A 64-point sweep (8 x 8 grid of mu and k_g, metric peak:theta_gx) with
   :func:`wormjax._design.sweep.sweep` against a batched numpy Newmark loop of the same work (the
   same steps of all 64 points at once, a dense ``np.linalg.solve`` per point per step, the
   same output channel and running peak), side by side; parameter-steps per second and
   their ratio (target >= 50x); wormjax's best of SWEEP_RUNS runs, its compile time apart.
2. Cost of ``jax.value_and_grad`` of :func:`wormjax.peak_amplitude` over its forward cost
   (target <= 4x), both compiled beforehand.
3. Peak memory of the gradient of a 2-million-step run (t_end = 2 s at dt = 1e-6) of one
   parameter set, in a fresh subprocess, from ``getrusage(RUSAGE_CHILDREN).ru_maxrss``
   (target <= 2 GB). The quick mode runs fewer steps and says so.

Run: ``python benchmarks/bench_sweep.py [--quick]``.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import textwrap
import time

import numpy as np

import wormjax
from wormjax._design import metrics as _metrics
from wormjax._model import assembly as _assembly
from wormjax._response import drive as _drive
from wormjax._design import sweep as _sweep

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import baselines  # noqa: E402
import bench_alternatives as alt  # noqa: E402

MU = np.linspace(0.02, 0.09, 8)
K_G = np.linspace(0.25e8, 0.45e8, 8)
# Runs of the compiled sweep, best taken: one takes about 40 ms, where the scheduler's noise
# is a tenth of it (the numpy loop it is set against takes 1.4-1.7 s, once).
SWEEP_RUNS = 5


def numpy_batched_sweep(params, points, *, t_end, dt, settle_time, dof="theta_gx"):
    """Peak |vib.<dof>| of every point (mu, k_g) by a numpy Newmark loop vectorised over
    the batch: one batched dense solve of the (B, 14, 14) step matrices per step.
    Returns (peaks, n_steps, seconds of the time loop alone, without the set-up)."""
    mats, obs, fvals, systems = [], [], [], []
    n_steps = max(1, int(np.ceil(t_end / dt - 1e-9)))
    for mu, kg in points:
        p = params.replace(mu=float(mu), k_g=float(kg))
        asm = _assembly.assemble(p)
        static = _assembly.static_equilibrium(asm)
        o = _drive.drive_observables(p, asm, static)
        systems.append(asm.system)
        mats.append(baselines.system_arrays(asm.system))
        obs.append((np.asarray(o.matrix), np.asarray(o.ref), np.asarray(o.scaled, dtype=bool)))
        fvals.append(baselines.fluctuation_values(asm.system, n_steps, dt))
    stack = {k: np.stack([m[k] for m in mats]) for k in mats[0]}
    M, C, Kc, u, w, F = (stack[k] for k in ("M", "C", "Kc", "u", "w", "F"))
    O = np.stack([o[0] for o in obs])
    ref = np.stack([o[1] for o in obs])
    scaled = obs[0][2]
    fv = np.stack(fvals)                        # (B, N + 1)
    # the one output channel the metric needs, as wormjax.metrics computes
    channel = _drive.channel_names().index(_drive.VIBRATION_PREFIX + dof)
    O, ref, scaled = O[:, channel:channel + 1], ref[:, channel:channel + 1], scaled[channel:channel + 1]
    loop_start = time.perf_counter()
    gamma, beta = 0.5, 0.25
    a0, a1, a2 = 1.0 / (beta * dt**2), gamma / (beta * dt), 1.0 / (beta * dt)
    a3, a4, a5 = 1.0 / (2.0 * beta) - 1.0, gamma / beta - 1.0, dt * (gamma / (2.0 * beta) - 1.0)
    A = a0 * M + a1 * C + Kc
    Kt = u[:, :, None] * w[:, None, :]
    # start: static equilibrium at f(0), at rest (as wormjax._integrate.newmark.integrate)
    q = np.stack([np.asarray(wormjax._model.statics.static_solution(s, f[0])) for s, f in zip(systems, fvals)])
    v = np.zeros_like(q)
    a = np.linalg.solve(M, (F - np.einsum("bij,bj->bi", Kc + fv[:, 0, None, None] * Kt, q))[..., None])[..., 0]
    settle = int(np.ceil(settle_time / dt - 1e-9))
    peak = np.zeros(O.shape[:2])

    def record(q, f):
        y = np.einsum("bij,bj->bi", O, q) - ref
        return np.abs(np.where(scaled, y * f[:, None], y))

    if settle == 0:
        peak = np.maximum(peak, record(q, fv[:, 0]))
    for k in range(1, n_steps + 1):
        f = fv[:, k]
        rhs = F + np.einsum("bij,bj->bi", M, a0 * q + a2 * v + a3 * a) \
            + np.einsum("bij,bj->bi", C, a1 * q + a4 * v + a5 * a)
        q_new = np.linalg.solve(A + f[:, None, None] * Kt, rhs[..., None])[..., 0]
        a_new = a0 * (q_new - q) - a2 * v - a3 * a
        v = v + dt * ((1.0 - gamma) * a + gamma * a_new)
        q, a = q_new, a_new
        if k >= settle:
            peak = np.maximum(peak, record(q, f))
    return peak[:, 0], n_steps, time.perf_counter() - loop_start


def _throughput(params, quick):
    t_end, dt, settle = (0.02, 1e-5, 0.005) if quick else (0.1, 1e-5, 0.02)
    values = {"mu": list(MU), "k_g": list(K_G)}
    kw = dict(metrics=("peak:theta_gx",), response="transient", t_end=t_end, dt=dt, settle_time=settle,
              batch_size=64)
    t0 = time.perf_counter()
    first = _sweep.sweep(params, values, **kw)
    t_first = time.perf_counter() - t0
    t_run, res = alt.best_of(lambda: _sweep.sweep(params, values, **kw), SWEEP_RUNS)
    t0 = time.perf_counter()
    ref, n_steps, t_np = numpy_batched_sweep(params, first.points, t_end=t_end, dt=dt, settle_time=settle)
    t_np_setup = time.perf_counter() - t0 - t_np
    work = first.size * n_steps
    agree = float(np.max(np.abs(ref - res.metrics["peak:theta_gx"]) / np.abs(ref)))
    return {
        "points": first.size, "steps": n_steps, "t_end": t_end, "dt": dt,
        "wormjax_compile_s": t_first - t_run, "wormjax_run_s": t_run,
        "numpy_run_s": t_np, "numpy_setup_s": t_np_setup,
        "wormjax_param_steps_per_s": work / t_run, "numpy_param_steps_per_s": work / t_np,
        "ratio": t_np / t_run, "max_rel_difference": agree,
    }


def _grad_cost(params, quick, rounds=5):
    """value_and_grad of a transient peak (all Params) against its forward run, called in
    turn round by round (best of ``rounds``) so that both see the same machine."""
    import jax

    t_end, dt, settle = (0.05, 1e-5, 0.01) if quick else (0.5, 5e-6, 0.1)
    kw = dict(response="transient", t_end=t_end, dt=dt, settle_time=settle)
    fwd = jax.jit(lambda p: _metrics.peak_amplitude(p, "theta_gx", **kw))
    vag = jax.jit(jax.value_and_grad(lambda p: _metrics.peak_amplitude(p, "theta_gx", **kw)))
    out = {"steps": int(round(t_end / dt)), "t_end": t_end, "dt": dt, "rounds": rounds}
    calls = {}
    for name, fn in (("forward", fwd), ("value_and_grad", vag)):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(params))
        out[f"{name}_compile_s"] = time.perf_counter() - t0
        calls[name] = lambda fn=fn: jax.block_until_ready(fn(params))
    best = alt.side_by_side(calls, rounds)
    for name, seconds in best.items():
        out[f"{name}_s"] = seconds
        out[f"{name}_compile_s"] -= seconds
    out["ratio"] = out["value_and_grad_s"] / out["forward_s"]
    return out


MEMORY_SCRIPT = textwrap.dedent("""
    import sys, time, jax, wormjax
    t_end, dt = float(sys.argv[1]), float(sys.argv[2])
    p = wormjax.paper_preset()
    f = jax.jit(jax.value_and_grad(lambda q: wormjax.peak_amplitude(q, "theta_gx", response="transient",
                                                                     t_end=t_end, dt=dt,
                                                                     settle_time=min(0.5, t_end / 4))))
    t0 = time.perf_counter()
    v, g = f(p)
    jax.block_until_ready(g)
    print(float(v), float(g.mu), float(g.k_w), float(g.k_g), time.perf_counter() - t0)
""")


def _gradient_memory(quick):
    t_end, dt = (0.2, 1e-6) if quick else (2.0, 1e-6)
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT, str(t_end), str(dt)],
                         capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    rss_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    value, gmu, gkw, gkg, t_grad = (float(x) for x in out.stdout.split()[-5:])
    return {
        "steps": int(round(t_end / dt)), "t_end": t_end, "dt": dt,
        "peak_rss_MB": rss_kb / 1024.0, "earlier_children_rss_MB": before / 1024.0,
        "subprocess_wall_s": wall, "grad_compile_and_run_s": t_grad,
        "d_peak_d_mu": gmu, "d_peak_d_k_w": gkw, "d_peak_d_k_g": gkg, "quick": quick,
    }


def run(quick: bool = False) -> dict:
    """All three measurements (quick: shorter runs, and a 2e5-step gradient for memory)."""
    # The memory run first, so that RUSAGE_CHILDREN holds that subprocess alone.
    memory = _gradient_memory(quick)
    params = wormjax.paper_preset()
    return {"throughput": _throughput(params, quick), "gradient_cost": _grad_cost(params, quick),
            "gradient_memory": memory, "quick": quick}


def report(res: dict) -> str:
    """The figures of :func:`run` as lines of text."""
    th, gc, mem = res["throughput"], res["gradient_cost"], res["gradient_memory"]
    lines = [
        f"sweep: {th['points']} points x {th['steps']} steps (paper preset, mu x k_g, dt = {th['dt']:g} s)",
        f"  wormjax sweep      run {th['wormjax_run_s']:9.3f} s   compile {th['wormjax_compile_s']:7.2f} s   "
        f"{th['wormjax_param_steps_per_s']:12.4g} param-steps/s",
        f"  numpy batched loop run {th['numpy_run_s']:9.3f} s   set-up  {th['numpy_setup_s']:7.2f} s   "
        f"{th['numpy_param_steps_per_s']:12.4g} param-steps/s",
        f"  speed-up {th['ratio']:.1f}x (target >= 50x: {'met' if th['ratio'] >= 50 else 'not met'}); "
        f"max relative difference of the peaks {th['max_rel_difference']:.2g}",
        f"value_and_grad / forward of peak_amplitude ({gc['steps']} steps): forward {gc['forward_s']:.3f} s, "
        f"value_and_grad {gc['value_and_grad_s']:.3f} s -> {gc['ratio']:.2f}x "
        f"(target <= 4x: {'met' if gc['ratio'] <= 4 else 'not met'}); compile {gc['forward_compile_s']:.2f} s / "
        f"{gc['value_and_grad_compile_s']:.2f} s",
        f"gradient memory, {mem['steps']} steps (t_end = {mem['t_end']:g} s, dt = {mem['dt']:g} s)"
        f"{' [quick: fewer steps than the 2e6 target run]' if mem['quick'] else ''}: peak RSS "
        f"{mem['peak_rss_MB']:.0f} MB (target <= 2048 MB: {'met' if mem['peak_rss_MB'] <= 2048 else 'not met'}); "
        f"compile + run {mem['grad_compile_and_run_s']:.1f} s",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    from wormjax._design.devices import use_cpu_devices

    use_cpu_devices()   # every core, as in benchmarks/run.py and the wormjax command
    print(report(run(quick="--quick" in sys.argv[1:])))
