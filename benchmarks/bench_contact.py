"""Cost of a contact law's step: one-sided and backlash runs against the linear mesh.

    python benchmarks/bench_contact.py           # full sizes
    python benchmarks/bench_contact.py --quick   # shorter runs

Cases (paper preset, dt = 1e-5 s, compiled, best of k rounds that run the three laws in
turn, side by side in this process;
issue target: a one-sided or backlash run costs at most 1.5x the linear run per step):

1. ``simulate(history=False, floquet=False)`` of 0.5 s (0.05 s quick) with each law: the run
   a user makes, with every channel reduced (a law's channels read the velocities and the
   law's loads at every step).
2. The bare stepping: a ``lax.scan`` of ``step.apply`` over the same steps, nothing kept.
"""

from __future__ import annotations

import pathlib
import sys
import warnings

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import wormjax  # noqa: E402
from benchmarks.bench_alternatives import side_by_side  # noqa: E402
from wormjax._model import contact
from wormjax._model import assembly as model
from wormjax._integrate import step  # noqa: E402

DT = 1e-5


def _bare(p, law, n_steps):
    """The compiled bare stepping of one law, as a callable that blocks on its result."""
    a = model.assemble(p, contact=law)
    op = step.build(a.system, DT)
    xs = step.inputs(a.system, op, DT, 0, n_steps)
    z0 = jnp.concatenate([model.static_equilibrium(a), jnp.zeros(a.M.shape[0])])
    run = jax.jit(lambda z, xs: jax.lax.scan(lambda zz, x: (step.apply(op, zz, x), None), z, xs, unroll=2)[0])
    run(z0, xs).block_until_ready()
    return lambda: run(z0, xs).block_until_ready()


def _simulate(p, law, t_end):
    """The user's run of one law, compiled, as a callable that blocks on its result."""
    def once():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = wormjax.simulate(p, t_end=t_end, dt=DT, contact=law, history=False, floquet=False)
        return jax.block_until_ready(r.channels.peak)

    once()
    return once


def run(quick: bool = False) -> dict:
    """Every case; per-step times (us) and the ratios to the linear mesh."""
    p = wormjax.paper_preset()
    t_end = 0.05 if quick else 0.5
    n_steps = int(round(t_end / DT))
    repeats = 2 if quick else 7
    out = {"dt": DT, "t_end": t_end, "steps": n_steps, "repeats": repeats}
    for case, make in (("simulate", lambda law: _simulate(p, law, t_end)),
                       ("bare_step", lambda law: _bare(p, law, n_steps))):
        seconds = side_by_side({law: make(law) for law in contact.LAWS}, repeats)
        out[case] = {law: dict(us_per_step=seconds[law] / n_steps * 1e6,
                               ratio=seconds[law] / seconds["linear"]) for law in contact.LAWS}
    out["worst_ratio"] = max(out["simulate"][law]["ratio"] for law in ("one_sided", "backlash"))
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run("--quick" in sys.argv), indent=2))
