"""Would a structured transition make the batched step faster? A check, not a suite case.

    python benchmarks/structured_step.py

1. The structure: the paper preset's transition L (dt = 1e-5 s) against L0, the step of the
   drive without its mesh (C = alpha M + beta Kc, no mesh force; modal damping 0 in the
   preset): the entries of L0 that are not zero and the singular values of L - L0 (one
   rank-one term when the rest are round-off).
2. The time: 1e4 batched steps of 64 designs in a ``jax.lax.scan`` on one device, with random
   matrices of the drive's shapes: the dense (30 x 28) product per design (wormjax's step),
   2 x 2 blocks per DOF plus the mesh's rank-one terms (the shafts' coupling left out), the
   same with the coupling by index gathers, and one L0 shared by the batch (a sweep of the
   mesh's parameters alone) as one matrix product plus each design's rank-one term. Best of
   5 each.
"""

from __future__ import annotations

import dataclasses
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

import wormjax
from wormjax._model import assembly as model
from wormjax._integrate import step

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_alternatives as alt  # noqa: E402

DESIGNS, STATE, STEPS = 64, 28, 10000
SHAFT_PAIRS = {10: 11, 11: 10, 12: 13, 13: 12}   # theta_wy-theta_M, theta_gx-theta_R


def structure():
    """(nonzero entries of L0, singular values of L - L0 over the largest)."""
    p = wormjax.paper_preset()
    system = model.assemble(p, formulation="consistent").system
    mesh_free = dataclasses.replace(system, C=p.rayleigh_alpha * system.M + p.rayleigh_beta * system.Kc,
                                    kt_force=jnp.zeros_like(system.kt_force))
    L = np.asarray(step.build(system, 1e-5).transition[:STATE])
    L0 = np.asarray(step.build(mesh_free, 1e-5).transition[:STATE])
    sv = np.linalg.svd(L - L0, compute_uv=False)
    return int(np.sum(np.abs(L0) > 1e-12 * np.abs(L0).max())), sv / sv[0]


def _best(fn, *args):
    """us per step of fn(*args), compiled first, best of 5."""
    jax.block_until_ready(fn(*args))
    return alt.best_of(lambda: jax.block_until_ready(fn(*args)), 5)[0] / STEPS * 1e6


def timings():
    """us per batched step of the three forms."""
    rng = np.random.default_rng(0)
    n = STATE // 2
    idx = np.arange(STATE)
    other_half = jnp.asarray((idx + n) % STATE)
    pair = jnp.asarray([SHAFT_PAIRS.get(i % n, i % n) + n * (i // n) for i in idx])
    pair_other = jnp.asarray([SHAFT_PAIRS.get(i % n, i % n) + n * (1 - i // n) for i in idx])
    T = jnp.asarray(rng.normal(size=(DESIGNS, STATE + 2, STATE)) * 0.03)
    D = jnp.asarray(rng.normal(size=(4, DESIGNS, STATE)) * 0.2)
    U = jnp.asarray(rng.normal(size=(3, DESIGNS, STATE)) * 0.03)
    A2 = jnp.asarray(rng.normal(size=(DESIGNS, n, 2, 2)) * 0.2)
    z0 = jnp.asarray(rng.normal(size=(DESIGNS, STATE)))
    f = jnp.asarray(rng.uniform(1.0, 2.0, size=STEPS))

    @jax.jit
    def dense(z0, T, f):
        def one(z, fk):
            y = jnp.einsum("bij,bj->bi", T, z)
            z_next = y[:, :STATE] - (fk * y[:, STATE + 1])[:, None] * T[:, 0, :] * 1e-3
            return z_next, z_next[:, 0]
        return jax.lax.scan(one, z0, f, unroll=2)

    @jax.jit
    def blocks(z0, A2, U, f):
        z0 = z0.reshape(DESIGNS, 2, n).transpose(0, 2, 1)
        U2 = U.reshape(3, DESIGNS, 2, n).transpose(0, 1, 3, 2)

        def one(z, fk):
            base = A2[..., 0] * z[..., :1] + A2[..., 1] * z[..., 1:]
            s = jnp.sum(U2[1] * z, axis=(1, 2)) + fk * jnp.sum(U2[2] * z, axis=(1, 2))
            z_next = base + s[:, None, None] * U2[0] * 1e-3
            return z_next, z_next[:, 0, 0]
        return jax.lax.scan(one, z0, f, unroll=2)

    @jax.jit
    def gathers(z0, D, U, f):
        def one(z, fk):
            base = D[0] * z + D[1] * z[:, other_half] + D[2] * z[:, pair] + D[3] * z[:, pair_other]
            s = jnp.sum(U[1] * z, axis=1) + fk * jnp.sum(U[2] * z, axis=1)
            z_next = base + s[:, None] * U[0] * 1e-3
            return z_next, z_next[:, 0]
        return jax.lax.scan(one, z0, f, unroll=2)

    @jax.jit
    def shared(z0, L0, U, f):
        # A sweep of mesh parameters only (mu, k_w, k_g) shares L0: one matrix product for
        # the batch, and each design's rank-one term.
        def one(z, fk):
            y = z @ L0.T
            s = jnp.sum(U[1] * z, axis=1) + fk * jnp.sum(U[2] * z, axis=1)
            z_next = y[:, :STATE] + s[:, None] * U[0] * 1e-3 - (fk * y[:, STATE + 1])[:, None] * L0[0] * 1e-3
            return z_next, z_next[:, 0]
        return jax.lax.scan(one, z0, f, unroll=2)

    return {"dense 30 x 28 product": _best(dense, z0, T, f),
            "2 x 2 blocks + rank one (no shaft coupling)": _best(blocks, z0, A2, U, f),
            "with the shaft coupling by gathers": _best(gathers, z0, D, U, f),
            "one shared L0 product + rank one": _best(shared, z0, T[0], U, f)}


if __name__ == "__main__":
    nonzero, sv = structure()
    print(f"L0: {nonzero} of {STATE * STATE} entries nonzero; singular values of L - L0 / the largest: "
          + " ".join(f"{x:.1e}" for x in sv[:4]))
    for name, us in timings().items():
        print(f"{name:45s} {us:6.2f} us per batched step of {DESIGNS} designs")
