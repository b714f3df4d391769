"""How close wormjax is to what this machine can do: floating-point work per Newmark step
against the measured peak of a batched 14 x 14 matrix product.

Work per step, counted from ``_run_impl`` in :mod:`wormjax._integrate.newmark` with the shapes of the
paper preset (n = 14 DOFs, m = 30 observables, 44 channels):

- the step itself (``step``): ``y = R @ z`` with R of shape (2n + 2, 2n) is
  2 (2n + 2)(2n) flops; the update ``z' = y + b - (f p) s - (phi c) S`` is 5 (2n) flops
  plus a few scalars;
- per step, in the chunk: the channels ``q @ O.T - ref`` (2 m n + m, and m for the f
  scaling), the five running reductions over the 44 channels (about 7 flops each), and
  f and phi (a few flops).

A run in blocks (:mod:`wormjax._integrate.blocks`, the 64-point sweep's two channels) does other work per
step (``block_flops_per_step``): the samples ``rows G^i x_0`` are 2 c (2n + 1) flops, the block's
``G^b x_0`` 2 (2n + 1)^2 / b, the reductions 7 c, and the blocks that hold a switch of f (two
per mesh period of P steps) are stepped: a fraction 2 b / P of the steps at the step's cost.

The peak is ``jnp.matmul`` of (B, 14, 14) by (B, 14, 14) float64 for a large B (best of k).
One trajectory is a serial chain of small matrix-vector products, so it is bound by the
latency of one step rather than by this throughput; the bench also times the bare chain
``z = R @ z + b`` in a ``lax.scan`` (no channels), the floor for one trajectory written
this way, and the batched sweep's flop rate against the peak.
"""

from __future__ import annotations

import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import wormjax  # noqa: E402
from benchmarks import bench_alternatives as alt  # noqa: E402


def flops_per_step(n: int = 14, m: int = 30, channels: int | None = None) -> dict:
    channels = n + m if channels is None else channels
    matvec = 2 * (2 * n + 2) * (2 * n)
    update = 5 * (2 * n) + 6
    obs = 2 * m * n + 2 * m
    reductions = 7 * channels
    scalars = 8
    step = matvec + update
    return dict(n=n, observables=m, channels=channels, step_matvec=matvec, step_update=update,
                step=step, observables_flops=obs, reductions=reductions, scalars=scalars,
                total=step + obs + reductions + scalars)


def block_flops_per_step(n: int = 14, channels: int = 2, block: int = 64, steps_per_period: int = 4000) -> dict:
    """Flops per step of a run in blocks (the 64-point sweep: 2 channels, b = 64, 4000 steps per
    mesh period at dt = 1e-5 s)."""
    d = 2 * n + 1
    samples = 2 * channels * d
    advance = 2 * d * d / block
    reductions = 7 * channels
    stepped = 2 * block / steps_per_period * (flops_per_step(n, channels=channels)["step"] + 2 * channels * d)
    return dict(n=n, channels=channels, block=block, steps_per_period=steps_per_period, samples=samples,
                advance=advance, reductions=reductions, stepped=stepped,
                total=samples + advance + reductions + stepped)


# Runs of the peak's product, best taken: one takes about 9 ms, and on the shared machine a
# run of five once came out 10 times slower than the others (1.3 against 12.8 GFLOP/s).
PEAK_RUNS = 25


def peak_matmul(batch: int = 20_000, n: int = 14, repeats: int = PEAK_RUNS) -> dict:
    key = jax.random.PRNGKey(0)
    a = jax.random.normal(key, (batch, n, n), dtype=jnp.float64)
    b = jax.random.normal(jax.random.PRNGKey(1), (batch, n, n), dtype=jnp.float64)
    mm = jax.jit(jnp.matmul)
    jax.block_until_ready(mm(a, b))
    run_s, _ = alt.best_of(lambda: jax.block_until_ready(mm(a, b)), repeats)
    flops = 2.0 * n**3 * batch
    return dict(batch=batch, n=n, run_s=run_s, gflops=flops / run_s / 1e9)


def bare_chain(n_steps: int = 200_000, n: int = 14, repeats: int = 3) -> dict:
    """steps/s of ``z = R @ z + b`` (R (2n+2, 2n) like the step; no channels)."""
    rng = np.random.default_rng(0)
    R = jnp.asarray(rng.standard_normal((2 * n, 2 * n)) * (0.9 / (2 * n)))
    b = jnp.asarray(rng.standard_normal(2 * n))

    @jax.jit
    def chain(z):
        def body(z, _):
            return R @ z + b, None
        return jax.lax.scan(body, z, None, length=n_steps, unroll=2)[0]

    z0 = jnp.zeros(2 * n)
    start = time.perf_counter()
    jax.block_until_ready(chain(z0))
    first = time.perf_counter() - start
    run_s, _ = alt.best_of(lambda: jax.block_until_ready(chain(z0)), repeats)
    return dict(n_steps=n_steps, run_s=run_s, compile_s=first - run_s, steps_per_s=n_steps / run_s)


def run(quick: bool = False, wormjax_steps_per_s: float | None = None,
        sweep_param_steps_per_s: float | None = None, sizes: dict | None = None,
        block_sweep_param_steps_per_s: float | None = None) -> dict:
    """The work per step, the peak and the bare chain, and the given rates against them
    (``block_sweep_param_steps_per_s``: the 64-point sweep of bench_sweep, in blocks)."""
    s = dict(batch=5_000 if quick else 20_000, chain_steps=50_000 if quick else 400_000,
             t_end=0.2 if quick else 2.0)
    s.update(sizes or {})
    w = flops_per_step()
    peak = peak_matmul(s["batch"])
    chain = bare_chain(s["chain_steps"])
    if wormjax_steps_per_s is None:
        params = wormjax.paper_preset()
        wormjax_steps_per_s = alt.case_wormjax(params, s["t_end"], repeats=2)["steps_per_s"]
    peak_rate = peak["gflops"] * 1e9
    out = dict(work=w, peak_matmul=peak, bare_chain=chain,
               limit_steps_per_s=peak_rate / w["total"],
               limit_steps_per_s_step_only=peak_rate / w["step"],
               wormjax_steps_per_s=wormjax_steps_per_s,
               wormjax_gflops=wormjax_steps_per_s * w["total"] / 1e9,
               fraction_of_peak=wormjax_steps_per_s * w["total"] / peak_rate,
               fraction_of_bare_chain=wormjax_steps_per_s / chain["steps_per_s"])
    if sweep_param_steps_per_s is not None:
        out["sweep_param_steps_per_s"] = sweep_param_steps_per_s
        out["sweep_fraction_of_peak"] = sweep_param_steps_per_s * w["total"] / peak_rate
    blocks = block_flops_per_step()
    out["block_work"] = blocks
    out["block_limit_param_steps_per_s"] = peak_rate / blocks["total"]
    if block_sweep_param_steps_per_s is not None:
        out["block_sweep_param_steps_per_s"] = block_sweep_param_steps_per_s
        out["block_sweep_limit_over_achieved"] = out["block_limit_param_steps_per_s"] / block_sweep_param_steps_per_s
    return out


if __name__ == "__main__":
    import json
    import wormjax._app.output
    print(json.dumps(wormjax._app.output.to_jsonable(run(quick="--quick" in sys.argv)), indent=1))
