"""The 64-point time-stepping sweep on 1 and 2 CPU devices and in two processes.

    python benchmarks/bench_devices.py           # t_end = 0.1 s per point
    python benchmarks/bench_devices.py --quick   # t_end = 0.02 s

The sweep of ``bench_sweep.py`` (8 mu x 8 k_g, paper preset, dt = 1e-5 s, peak of
theta_gx after the settling time, ``wormjax.sweep`` with one batch of 64) in fresh
processes, since the CPU device count is fixed when JAX starts:

- ``1 device``: one CPU device (JAX's default);
- ``2 devices``: ``wormjax._design.devices.use_cpu_devices(2)``, the batch split over both with
  ``shard_map`` (what the ``wormjax`` command does on this machine);
- ``2 processes``: two processes of one CPU device each, started with
  ``jax.distributed.initialize`` and a coordinator on localhost (docs/distributed.md);
  both run the same sweep, each its own half, and every process gets the whole result.

Each case reports compilation (first call minus the best run) and the best of five runs,
wall time; the ratio to the batched numpy loop (``bench_sweep.numpy_batched_sweep``, run
once in this process on the same points and steps) and whether every case returns the
same peaks to the last bit.
"""

from __future__ import annotations

import json
import os
import pathlib
import socket
import subprocess
import sys
import textwrap

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import numpy as np  # noqa: E402

import wormjax  # noqa: E402
from benchmarks import bench_sweep  # noqa: E402

# argv: mode ("devices" or "process"), count or process id, coordinator address, values
# and settings as JSON
WORKER = textwrap.dedent("""
    import json, sys, time, warnings
    import jax
    mode, number, address, values, kw = sys.argv[1], int(sys.argv[2]), sys.argv[3], json.loads(sys.argv[4]), json.loads(sys.argv[5])
    if mode == "devices":
        from wormjax import use_cpu_devices
        use_cpu_devices(number)
    else:
        jax.config.update("jax_num_cpu_devices", 1)
        jax.distributed.initialize(coordinator_address=address, num_processes=2, process_id=number,
                                   initialization_timeout=120)
    import numpy as np, wormjax
    from wormjax._design import sweep
    warnings.simplefilter("ignore")
    p = wormjax.paper_preset()
    start = time.perf_counter()
    r = sweep.sweep(p, values, **kw)
    first = time.perf_counter() - start
    runs = []
    for _ in range(5):
        start = time.perf_counter()
        r = sweep.sweep(p, values, **kw)
        runs.append(time.perf_counter() - start)
    peaks = np.asarray(r.metrics["peak:theta_gx"])
    print("RESULT", json.dumps(dict(first_s=first, run_s=min(runs), devices=len(jax.devices()),
                                    processes=jax.process_count(), peaks=peaks.tolist())))
""")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _launch(mode, numbers, values, kw, timeout=900):
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    env.pop("XLA_FLAGS", None)
    env.pop("JAX_NUM_CPU_DEVICES", None)
    address = f"127.0.0.1:{_free_port()}"
    procs = [subprocess.Popen([sys.executable, "-c", WORKER, mode, str(i), address, json.dumps(values),
                               json.dumps(kw)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in numbers]
    outs = []
    try:
        for p in procs:
            out, err = p.communicate(timeout=timeout)
            if p.returncode != 0 or "RESULT" not in out:
                return dict(error=(out + err)[-2000:])
            outs.append(json.loads(out.split("RESULT", 1)[1]))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    # the slowest process decides the wall time of the sweep
    worst = max(outs, key=lambda o: o["run_s"])
    return dict(first_s=max(o["first_s"] for o in outs), run_s=worst["run_s"],
                compile_s=max(o["first_s"] for o in outs) - worst["run_s"], devices=worst["devices"],
                processes=worst["processes"], peaks=outs[0]["peaks"],
                same_in_every_process=all(o["peaks"] == outs[0]["peaks"] for o in outs))


def run(quick: bool = False) -> dict:
    """The three cases and the numpy reference; ratios to the numpy loop side by side."""
    t_end, dt, settle = (0.02, 1e-5, 0.005) if quick else (0.1, 1e-5, 0.02)
    values = {"mu": list(bench_sweep.MU), "k_g": list(bench_sweep.K_G)}
    kw = dict(metrics=["peak:theta_gx"], response="transient", t_end=t_end, dt=dt, settle_time=settle,
              batch_size=64)
    cases = {"1 device": _launch("devices", [1], values, kw),
             "2 devices": _launch("devices", [2], values, kw),
             "2 processes": _launch("process", [0, 1], values, kw)}
    names, points, _ = wormjax._design.sweep.points_of(values)
    ref, n_steps, numpy_s = bench_sweep.numpy_batched_sweep(wormjax.paper_preset(), points, t_end=t_end, dt=dt,
                                                            settle_time=settle)
    base = cases["1 device"].get("peaks")
    for case in cases.values():
        if "error" in case:
            continue
        case["ratio_vs_numpy"] = numpy_s / case["run_s"]
        case["param_steps_per_s"] = points.shape[0] * n_steps / case["run_s"]
        case["max_rel_difference_vs_numpy"] = float(np.max(np.abs(np.asarray(case["peaks"]) - ref) / np.abs(ref)))
        case["bitwise_equal_to_1_device"] = base is not None and case["peaks"] == base
        case.pop("peaks")
    return dict(points=int(points.shape[0]), steps=n_steps, t_end=t_end, dt=dt, numpy_s=numpy_s, cases=cases)


def report(res: dict) -> str:
    lines = [f"64-point sweep, {res['points']} points x {res['steps']} steps (dt = {res['dt']:g} s); "
             f"batched numpy loop {res['numpy_s']:.2f} s"]
    for name, c in res["cases"].items():
        if "error" in c:
            lines.append(f"  {name:12s} error: {c['error'][-300:]}")
            continue
        lines.append(f"  {name:12s} run {c['run_s']:7.3f} s  compile {c['compile_s']:6.2f} s  "
                     f"{c['param_steps_per_s']:10.3g} param-steps/s  {c['ratio_vs_numpy']:6.1f}x numpy  "
                     f"({c['devices']} devices, {c['processes']} processes; same bits as 1 device: "
                     f"{c['bitwise_equal_to_1_device']})")
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(run("--quick" in sys.argv[1:])))
