"""What each hand-written derivative rule and special path of :mod:`wormjax._integrate.newmark` buys.

Each rule is switched off by putting the plain forward code in its place (JAX then
differentiates that code), the variants are compiled in one process and timed in turn with
the forward run (best of ``rounds``), and the gain of a rule is the ratio of the gradient's
time without it to the time with it, on the suite's rows that use it:

- ``sweep_grad``: ``bench_sweep``'s one-channel gradient (value_and_grad of
  ``peak_amplitude``, 1e5 steps, in blocks): ``_block_chain``.
- ``grad_2e6``: ``bench_scaling``'s 2e6-step gradient of the peak (stepped, every channel):
  ``_fold``, ``_steps`` (with ``_fold`` off, the chunks' reverse pass).
- ``grad_sweep``: ``bench_scaling``'s vmapped sweep of gradients (8 mu, 2e4 steps):
  ``_fold`` with ``_anywhere``, ``_anywhere`` alone, ``_steps``.
- ``sweep64``: ``bench_sweep``'s 64-point forward sweep: the blocks (``block_steps=0``).

Run: ``python benchmarks/bench_rules.py [ROW ...] [--rounds K]`` (all rows by default; a
few minutes on 2 cores). Prints one JSON object per row.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import pathlib
import sys
import time
import warnings

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import wormjax  # noqa: E402
from benchmarks import bench_alternatives as alt  # noqa: E402
from wormjax._design import metrics as _metrics  # noqa: E402
from wormjax._integrate import response as _response  # noqa: E402
from wormjax._design import sweep as _sweep  # noqa: E402
from wormjax._defaults import DT  # noqa: E402
from wormjax._integrate import adjoints as _adjoints  # noqa: E402
from wormjax._integrate import plan as _plan  # noqa: E402


def _plain_fold(unroll, dofs, op, obs, z0, red, xs, f_next, mask):
    """The chunk's steps (``_steps``, itself switched off with "steps"), channels and
    reductions as the plain chunk forms them."""
    z_end, Z = _adjoints._steps(unroll, op, z0, xs)
    q = Z[:, :op.size // 2]
    red = _response.reduction_update(red, _response.channels_of(dofs, obs, q, f_next), mask)
    return z_end, red, _response.first_nonfinite(jnp.asarray(-1), q, -1)


# What replaces each rule: its own forward code, which JAX differentiates.
OFF = {
    "fold": (_adjoints, dict(fold=_plain_fold)),
    "steps": (_adjoints, dict(_steps=_adjoints.steps_forward)),
    "anywhere": (_adjoints, dict(_anywhere=lambda flag: flag)),
    "chain": (_adjoints, dict(_block_chain=_adjoints.chain_forward)),
    "blocks": (_plan, dict(_block_steps=lambda *args: 0)),
}
ROWS = {
    "sweep_grad": ("-", "chain"),
    "grad_2e6": ("-", "fold", "fold+steps"),
    "grad_sweep": ("-", "fold", "anywhere", "fold+steps"),
    "sweep64": ("-", "blocks"),
}


@contextlib.contextmanager
def switched_off(variant: str, clear: bool = True):
    """The modules with the rules of ``variant`` ("-": none; "a+b": both) replaced; with
    ``clear``, the jit caches emptied on entry and exit, so that no variant runs a program
    traced for another (compiled objects are kept)."""
    names = [] if variant == "-" else variant.split("+")
    saved = []
    for name in names:
        module, rules = OFF[name]
        for attr, value in rules.items():
            saved.append((module, attr, getattr(module, attr)))
            setattr(module, attr, value)
    if clear:
        jax.clear_caches()
    try:
        yield
    finally:
        for module, attr, value in reversed(saved):
            setattr(module, attr, value)
        if clear:
            jax.clear_caches()


def _compiled(fn, arg, variant):
    with switched_off(variant):
        c = jax.jit(fn).lower(arg).compile()
        jax.block_until_ready(c(arg))
    return lambda: jax.block_until_ready(c(arg))


def gradient_row(row: str, rounds: int) -> dict:
    """The forward run and the gradient of each variant of ``row``, timed in turn."""
    params = wormjax.paper_preset()
    if row == "sweep_grad":
        kw = dict(response="transient", t_end=0.5, dt=5e-6, settle_time=0.1)
        forward = lambda p: _metrics.peak_amplitude(p, "theta_gx", **kw)   # noqa: E731
        arg, gradient = params, jax.value_and_grad(forward)
    elif row == "grad_2e6":
        forward = alt.peak_function(params, 2_000_000 * DT)
        arg, gradient = jnp.asarray(params.mu), jax.value_and_grad(forward)
    else:
        n_steps = math.ceil(0.1 / DT - 1e-9)
        one = alt.peak_function(params, 0.1, chunk_steps=_plan.default_chunk(n_steps, designs=8))
        arg, forward, gradient = jnp.linspace(0.05, 0.08, 8), jax.vmap(one), jax.vmap(jax.value_and_grad(one))
    calls = {"forward": _compiled(forward, arg, "-")}
    for variant in ROWS[row]:
        calls[variant] = _compiled(gradient, arg, variant)
    best = alt.side_by_side(calls, rounds)
    ratio = {v: best[v] / best["forward"] for v in ROWS[row]}
    return dict(row=row, seconds=best, gradient_over_forward=ratio,
                gain={v: ratio[v] / ratio["-"] for v in ROWS[row] if v != "-"})


def sweep_row(rounds: int) -> dict:
    """bench_sweep's 64-point forward sweep with and without blocks, timed in turn."""
    from benchmarks.bench_sweep import K_G, MU
    params = wormjax.paper_preset()
    values = {"mu": list(MU), "k_g": list(K_G)}
    kw = dict(metrics=("peak:theta_gx",), response="transient", t_end=0.1, dt=1e-5, settle_time=0.02,
              batch_size=64)
    # The sweep caches its compiled function by its settings: keep one per variant instead.
    build, programs, current = _sweep._compiled.__wrapped__, {}, ["-"]

    def per_variant(*args):
        key = (current[0],) + args
        if key not in programs:
            programs[key] = build(*args)
        return programs[key]

    jax.clear_caches()
    saved, _sweep._compiled = _sweep._compiled, per_variant
    try:
        calls = {}
        for variant in ROWS["sweep64"]:
            current[0] = variant
            # a new jitted function per variant; its plan (block 0 or b) is its own key
            with switched_off(variant, clear=False):
                _sweep.sweep(params, values, **kw)   # traced and compiled with the rules replaced

            def call(variant=variant):
                current[0] = variant
                return _sweep.sweep(params, values, **kw)
            calls[variant] = call
        best = alt.side_by_side(calls, rounds)
    finally:
        _sweep._compiled = saved
    return dict(row="sweep64", seconds=best, gain={"blocks": best["blocks"] / best["-"]})


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rows", nargs="*", default=list(ROWS), choices=list(ROWS))
    parser.add_argument("--rounds", type=int, default=15)
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore")
    for row in args.rows:
        t0 = time.perf_counter()
        out = sweep_row(args.rounds) if row == "sweep64" else gradient_row(row, args.rounds)
        out["wall_s"] = time.perf_counter() - t0
        print(json.dumps(out))


if __name__ == "__main__":
    main()
