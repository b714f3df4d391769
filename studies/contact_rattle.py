"""What the one-sided drive does past the fold of its resonance near 445 rpm, and why.

    python studies/contact_rattle.py --out results/contact_rattle
    python studies/contact_rattle.py --smoke --out /tmp/rattle

The brute-force sweep of ``wormjax response --contact one_sided`` from 400 rpm jumps between
442 and 444 rpm into a state whose flanks stay apart for whole mesh periods. This study
starts on the drive's stable one-sided orbit at 442 rpm (flanks in contact) and steps the
drive at 444 rpm, block by block of mesh periods, recording per block how far the flanks
part (the back flank's approach ``delta_back`` against the preset's clearance ``backlash``),
the largest drive flank load and the fraction of the time the flanks are apart:

- ``one_sided``: the paper preset (mu = 0.05), N steps a period (dt about 1e-4 s);
- ``one_sided, dt / k``: the same start with k times as many steps (is it the scheme?);
- ``one_sided, mu = 0``: from the first run's final state with friction off (is it the
  friction, whose direction the model fixes by the nominal sliding?);
- ``backlash``: the same start with the back flank and the preset's ISO clearance.

Writes report.md and rattle.json.
"""

from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np

import wormjax
from wormjax._app import output
from wormjax._model.params import RPM

FULL = dict(blocks=6, block_periods=500, refine=10, refined_blocks=3)
SMOKE = dict(blocks=2, block_periods=10, refine=2, refined_blocks=1)
START_RPM, RPM_PAST_JUMP = 442.0, 444.0
DT = 1e-4


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/contact_rattle")
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    return output.run_in_results_folder(_study, args, argv, "studies/contact_rattle.py")


def blocks(params, contact, z, *, steps, count, periods):
    """``count`` blocks of ``periods`` mesh periods of time stepping from the state z.

    Returns:
        (rows, z_end): per block the largest back flank approach (m), the largest drive and
        back flank loads (N) and the fraction of the time apart; the final state.
    """
    dt = 1.0 / (float(wormjax._model.assembly.mesh_frequency(params)) * steps)
    rows = []
    for i in range(count):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = wormjax.simulate(params, t_end=periods * steps * dt, dt=dt, contact=contact, q0=z[:14], v0=z[14:],
                                 history=False, floquet=False, settle_time=0.0)
        z = np.concatenate([np.asarray(r.final.q), np.asarray(r.final.v)])
        apart = float(r.channels.mean[r.channels.names.index("separated")])
        rows.append(dict(periods=(i + 1) * periods, back_reach=float(r.extremes("delta_back")[1]),
                         max_mesh_force=float(r.extremes("F_n")[1]), max_back_force=float(r.extremes("F_back")[1]),
                         separated=apart))
    return rows, z


def _study(args, folder) -> int:
    s = SMOKE if args.smoke else FULL
    paper = wormjax.paper_preset()
    start_params = paper.replace(worm_speed=START_RPM * RPM)
    past = paper.replace(worm_speed=RPM_PAST_JUMP * RPM)
    steps, _ = wormjax._integrate.step.steps_per_period(wormjax._model.assembly.mesh_frequency(past), DT)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        start = wormjax.steady_state(start_params, steps_per_period=steps, contact="one_sided")
    z0 = np.concatenate([np.asarray(start.final.q), np.asarray(start.final.v)])
    backlash = float(paper.backlash)
    runs = {}
    count, periods = s["blocks"], s["block_periods"]
    runs["one_sided"], z_rattle = blocks(past, "one_sided", z0, steps=steps, count=count, periods=periods)
    print("one_sided done", file=sys.stderr, flush=True)
    runs[f"one_sided, dt / {s['refine']}"], _ = blocks(past, "one_sided", z0, steps=s["refine"] * steps,
                                                       count=s["refined_blocks"], periods=periods)
    print("refined done", file=sys.stderr, flush=True)
    runs["one_sided, mu = 0"], _ = blocks(past.replace(mu=0.0), "one_sided", z_rattle, steps=steps, count=count,
                                          periods=periods)
    runs["backlash"], _ = blocks(past, "backlash", z0, steps=steps, count=count, periods=periods)
    flag = " --smoke" if args.smoke else ""
    lines = ["# The one-sided drive past the fold near 445 rpm", "",
             f"Command: `python studies/contact_rattle.py{flag} --out {args.out}`; paper preset "
             f"(mu = {float(paper.mu)}), "
             f"started on the stable one-sided orbit at {START_RPM:g} rpm (flanks apart "
             f"{float(start.channels.mean[start.channels.names.index('separated')]):.3g} of the period, "
             f"{start.orbit_periods} period orbit), then stepped at {RPM_PAST_JUMP:g} rpm with {steps} steps a mesh "
             f"period (dt = {1.0 / (float(wormjax._model.assembly.mesh_frequency(past)) * steps):.4g} s). The run with mu = 0 "
             f"starts from the first run's final state. back reach: the largest back flank approach delta_back of "
             f"the block; the back flank closes at backlash = {backlash:.4g} m.", "",
             "| run | periods | back reach (m) | back reach / backlash | max F_n (N) | max F_back (N) | apart |",
             "|---|---|---|---|---|---|---|"]
    for name, rows in runs.items():
        for row in rows:
            lines.append(f"| {name} | {row['periods']} | {row['back_reach']:.4g} | {row['back_reach'] / backlash:.4g} "
                         f"| {row['max_mesh_force']:.4g} | {row['max_back_force']:.4g} | {row['separated']:.3f} |")
    text = "\n".join(lines) + "\n"
    folder.write_text("report.md", text)
    folder.write_json("rattle.json", dict(backlash=backlash, steps_per_period=steps, start_rpm=START_RPM,
                                          rpm=RPM_PAST_JUMP, block_periods=periods, runs=runs))
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
