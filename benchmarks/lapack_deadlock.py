"""Reproduce jaxlib's batched-LAPACK deadlock on the CPU and try XLA's switches against it.

The program is what a sweep's set-up does for each of ``--batch`` parameter sets: several
independent dense solves of a 14 x 14 matrix with 45 right-hand sides (the step operator,
the mass matrix, the static solution), vmapped over the batch (and sharded with
``shard_map`` over the CPU devices). With ``jnp.linalg.solve`` each of them is one batched
LAPACK call (``getrf`` then ``trsm``). jaxlib 0.10's LAPACK kernels split a large batch into
chunks on XLA's intra-op thread pool and block the calling thread until the chunks are done
(``jax::ParallelBatchMap`` -> ``BlockingCounter::Wait``); XLA's thunk executor runs
independent operations of one program on threads of that same pool. When as many
independent batched calls start at once as the pool has threads (2 on a 2-core machine),
every pool thread waits for chunks that no free thread is left to run. It needs only one
device: the independent calls inside one program are enough.

Every case runs in a fresh process with a time limit; a case that does not finish in it is
reported as "deadlock". Run:

    python benchmarks/lapack_deadlock.py                # the table (about 2 minutes on 2 cores)
    python benchmarks/lapack_deadlock.py --json out.json

The ``gauss_jordan`` rows use :func:`wormjax._linalg.solve` (no custom call) and are the
control; ``lax_map`` runs ``jnp.linalg.solve`` one parameter set at a time (a batch of one
is never split).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]

SOLVERS = ("lapack", "lax_map", "gauss_jordan", "eig", "eig_single", "floquet_sweep")
INDEPENDENT_SOLVES = 4


def child(solver: str, devices: int, batch: int, repeats: int) -> None:
    """The program itself (runs in the child process); prints OK and the residual."""
    import jax

    jax.config.update("jax_num_cpu_devices", devices)
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, str(ROOT))
    from wormjax import _linalg as linalg

    n = 14

    def solve(A, B):
        if solver == "gauss_jordan":
            return linalg.solve(A, B)
        return jnp.linalg.solve(A, B)

    if solver == "floquet_sweep":
        # the sweep itself: 64 Floquet radii (one batched eigenvalue call per device)
        import wormjax
        from wormjax._design import sweep as _sweep

        _sweep._serial_floquet = lambda shard: False   # the batched eigenvalue call
        values = {"mu": list(np.linspace(0.02, 0.09, 8)), "k_g": list(np.linspace(0.25e8, 0.45e8, batch // 8))}
        for _ in range(max(1, repeats // 5)):
            r = _sweep.sweep(wormjax.paper_preset(), values, metrics=("floquet_radius",), dt=1e-5,
                             batch_size=batch)
        print("OK", float(np.max(r.metrics["floquet_radius"])) * 0.0)
        return

    def one(A, B):
        if solver == "eig":   # independent eigenvalue problems of 28 x 28 (a monodromy's size)
            Z = jnp.block([[A, B[:, :n]], [B[:, n:2 * n], A.T]])
            return sum(jnp.abs(jnp.linalg.eigvals(Z + i * jnp.eye(2 * n))).max() for i in range(INDEPENDENT_SOLVES))
        if solver == "eig_single":
            Z = jnp.block([[A, B[:, :n]], [B[:, n:2 * n], A.T]])
            return jnp.abs(jnp.linalg.eigvals(Z)).max()
        # independent solves, as the sweep's assembly has: nothing orders them
        return sum(solve(A + i * jnp.eye(n), B) for i in range(INDEPENDENT_SOLVES))

    if solver == "lax_map":
        def local(A, B):
            return jax.lax.map(lambda ab: one(*ab), (A, B))
    else:
        local = jax.vmap(one)
    spec = jax.sharding.PartitionSpec("batch")
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("batch",))
    fn = jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(spec, spec), out_specs=spec))
    rng = np.random.default_rng(0)
    A = rng.standard_normal((batch, n, n)) + n * np.eye(n)
    B = rng.standard_normal((batch, n, 3 * n + 3))
    for _ in range(repeats):
        X = np.asarray(jax.block_until_ready(fn(A, B)))
    if solver.startswith("eig"):
        print("OK", 0.0)
        return
    ref = sum(np.linalg.solve(A + i * np.eye(n), B) for i in range(INDEPENDENT_SOLVES))
    print("OK", float(np.max(np.abs(X - ref) / np.max(np.abs(ref)))))


def cases(batch: int) -> list[dict]:
    """(label, solver, devices, extra environment, command prefix) of every case tried."""
    out = []
    for devices in (1, 2):
        out.append(dict(solver="lapack", devices=devices, switch="none"))
    switches = [
        ("XLA_FLAGS=--xla_cpu_multi_thread_eigen=false", {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false"}),
        ("XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false",
         {"XLA_FLAGS": "--xla_cpu_enable_concurrency_optimized_scheduler=false"}),
        ("JAX_CPU_ENABLE_ASYNC_DISPATCH=false", {"JAX_CPU_ENABLE_ASYNC_DISPATCH": "false"}),
        ("OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1", {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}),
    ]
    for label, env in switches:
        out.append(dict(solver="lapack", devices=2, switch=label, env=env))
    if shutil.which("taskset") and (os.cpu_count() or 1) > 1:
        out.append(dict(solver="lapack", devices=1, switch="taskset -c 0 (intra-op pool of one thread)",
                        prefix=["taskset", "-c", "0"]))
    for devices in (1, 2):
        out.append(dict(solver="lax_map", devices=devices, switch="none"))
        out.append(dict(solver="gauss_jordan", devices=devices, switch="none"))
    return out


def run_case(case: dict, *, batch: int, repeats: int, timeout: float) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    env.update(case.get("env", {}))
    cmd = case.get("prefix", []) + [sys.executable, str(pathlib.Path(__file__).resolve()), "--child",
                                    case["solver"], str(case["devices"]), str(batch), str(repeats)]
    start = time.perf_counter()
    try:
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return dict(case, outcome="deadlock", wall_s=time.perf_counter() - start)
    wall = time.perf_counter() - start
    if p.returncode != 0 or not p.stdout.startswith("OK"):
        return dict(case, outcome="error", wall_s=wall, stderr=p.stderr[-800:])
    return dict(case, outcome="ok", wall_s=wall, max_rel_error=float(p.stdout.split()[1]))


def run(batch: int = 64, repeats: int = 20, timeout: float = 30.0) -> dict:
    import jax

    rows = [run_case(c, batch=batch, repeats=repeats, timeout=timeout) for c in cases(batch)]
    for r in rows:
        r.pop("prefix", None)
    return dict(jax=jax.__version__, cpu_count=os.cpu_count(), batch=batch, repeats=repeats,
                independent_solves=INDEPENDENT_SOLVES, timeout_s=timeout, rows=rows)


def table(res: dict) -> str:
    lines = [f"{res['independent_solves']} independent 14x14 solves vmapped over {res['batch']} parameter sets, "
             f"{res['repeats']} calls, limit {res['timeout_s']:g} s per case (jax {res['jax']}, "
             f"{res['cpu_count']} CPUs)",
             f"{'solver':13s} {'devices':>7s}  {'outcome':9s} {'wall s':>7s}  switch"]
    for r in res["rows"]:
        lines.append(f"{r['solver']:13s} {r['devices']:7d}  {r['outcome']:9s} {r['wall_s']:7.1f}  {r['switch']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--child", nargs=4, metavar=("SOLVER", "DEVICES", "BATCH", "REPEATS"),
                        help=argparse.SUPPRESS)
    parser.add_argument("--batch", type=int, default=64, help="parameter sets (default 64)")
    parser.add_argument("--timeout", type=float, default=30.0, help="seconds per case before 'deadlock'")
    parser.add_argument("--json", help="also write the rows to this JSON file")
    args = parser.parse_args(argv)
    if args.child:
        solver, devices, batch, repeats = args.child
        if solver not in SOLVERS:
            raise SystemExit(f"--child: solver must be one of {SOLVERS}, got {solver!r}")
        child(solver, int(devices), int(batch), int(repeats))
        return 0
    res = run(batch=args.batch, timeout=args.timeout)
    print(table(res))
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
