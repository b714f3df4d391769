"""Steps per second of one 14-DOF trajectory: wormjax against the plain numpy loop.

Both integrate the same system (the paper preset, ``wormjax.assemble(wormjax.paper_preset())``)
with the same scheme, step and outputs, in one run:

- reductions only: peak / max / min / RMS / mean of every DOF and of the mesh force
  channel after a settle time, and the final state;
- decimated history: the same plus every DOF and the mesh force every 10th step.

The numpy loop (:func:`benchmarks.baselines.newmark_dense`) solves the dense 14 x 14
system at every step; it runs fewer steps (its rate does not depend on the length). The
wormjax rate is measured on a compiled computation (best of a few repeats); the compile
time is reported apart. Target: wormjax >= 50x the numpy loop.

Usage: python benchmarks/bench_trajectory.py [--quick]
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import jax
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import wormjax  # noqa: E402
from benchmarks import baselines  # noqa: E402
from wormjax._integrate import newmark  # noqa: E402

TARGET = 50.0


def _system():
    if hasattr(wormjax, "assemble") and hasattr(wormjax, "paper_preset"):
        return wormjax.assemble(wormjax.paper_preset()).system, "paper preset"
    return _random_system(), "random realistic 14-DOF"


def _random_system(seed=0):
    """14 DOFs of realistic scales, for when the model is not there."""
    rng = np.random.default_rng(seed)
    n = 14
    m = np.concatenate([rng.uniform(0.05, 3.0, 6), rng.uniform(1e-5, 2.5, 8)])
    k = np.exp(rng.uniform(np.log(1e5), np.log(2.5e8), n))
    Kc = np.diag(k)
    for i in range(n - 1):
        Kc[i, i + 1] = Kc[i + 1, i] = -0.3 * min(k[i], k[i + 1])
    w = rng.standard_normal(n) * 0.1
    u = -2e8 * w
    C = 1e-5 * Kc + 1.0 * np.diag(m)
    F = rng.standard_normal(n)
    return wormjax._model.system.from_matrices(np.diag(m), C, Kc, np.outer(u, w), F,
                                        wormjax._model.fluctuation.Rectangular(1.7), mesh_frequency=25.0)


def _mesh_force(system):
    """A mesh-force-like channel f(t) k (d . q), k of the order of the pair stiffness."""
    k = np.linalg.norm(np.asarray(system.kt_force)) / np.linalg.norm(np.asarray(system.kt_deflection))
    return newmark.observables(["F_n"], k * np.asarray(system.kt_deflection), scaled=True)


def _time_wormjax(system, *, t_end, dt, save, repeats):
    def run():
        out = newmark.integrate(system, t_end=t_end, dt=dt, save=save, check_dt=False)
        jax.block_until_ready(out)
        return out

    start = time.perf_counter()
    out = run()
    first = time.perf_counter() - start
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return out, best, first - best


def _time_numpy(system, *, n_steps, dt, every, settle_step, history, observables):
    arrays = baselines.system_arrays(system)
    f_values = baselines.fluctuation_values(system, n_steps, dt)
    q0 = np.asarray(wormjax._model.statics.static_solution(system, float(f_values[0])))
    obs = (np.asarray(observables.matrix), np.asarray(observables.ref), np.array(observables.scaled))
    start = time.perf_counter()
    out = baselines.newmark_dense(**arrays, f_values=f_values, dt=dt, q0=q0, v0=np.zeros(len(q0)),
                                  every=every, settle_step=settle_step, history=history,
                                  observables=obs)
    return out, time.perf_counter() - start


def run(quick: bool = False) -> dict:
    """Measure both integrators side by side; returns a dict of the figures."""
    system, label = _system()
    dt = 1e-5
    t_end = 0.2 if quick else 1.0
    numpy_steps = 2_000 if quick else 20_000
    repeats = 2 if quick else 3
    obs = _mesh_force(system)
    settle = 0.01
    cases = {
        "reductions only": dict(history=False, every=1),
        "history every 10": dict(history=True, every=10),
    }
    rows = []
    for name, case in cases.items():
        save = newmark.Save(observables=obs, settle_time=settle, history=case["history"], every=case["every"])
        out, seconds, compile_s = _time_wormjax(system, t_end=t_end, dt=dt, save=save, repeats=repeats)
        ref, np_seconds = _time_numpy(system, n_steps=numpy_steps, dt=dt, every=case["every"],
                                      settle_step=int(round(settle / dt)), history=case["history"],
                                      observables=obs)
        jax_rate = out.n_steps / seconds
        np_rate = numpy_steps / np_seconds
        rows.append(dict(case=name, wormjax_steps_per_s=jax_rate, numpy_steps_per_s=np_rate,
                         ratio=jax_rate / np_rate, compile_s=compile_s, wormjax_steps=out.n_steps,
                         numpy_steps=numpy_steps))
    return {
        "system": label, "dt": dt, "device": str(jax.devices()[0]), "rows": rows, "target": TARGET,
        "met": all(r["ratio"] >= TARGET for r in rows),
    }


def report(result: dict) -> str:
    """The figures of :func:`run` as lines of text."""
    header = f"{'case':18s} {'wormjax steps/s':>16s} {'numpy steps/s':>14s} {'ratio':>8s} {'compile s':>10s}"
    lines = [f"system: {result['system']}, dt = {result['dt']:g} s, {result['device']}", header, "-" * len(header)]
    lines += [f"{r['case']:18s} {r['wormjax_steps_per_s']:16.4g} {r['numpy_steps_per_s']:14.4g} "
              f"{r['ratio']:7.1f}x {r['compile_s']:10.2f}" for r in result["rows"]]
    lines.append(f"target >= {result['target']:g}x: {'met' if result['met'] else 'NOT met'}")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    args = parser.parse_args(argv)
    print(report(run(quick=args.quick)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
