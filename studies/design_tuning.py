"""Design tuning: choose tooth stiffnesses k_w, k_g (optionally the shaft torsion
stiffnesses too) within material bounds to minimise a peak amplitude, subject to Floquet
stability, with optax; then check the optimum by a full simulation.

    python studies/design_tuning.py --out results/design_tuning
    python studies/design_tuning.py --smoke --out /tmp/tuning
    python studies/design_tuning.py --more --objective theta_gx

Writes report.md (settings, amplitude before/after, the check), path.csv, tuning.json,
path.png (objective, Floquet radius and parameters per iteration) and before_after.png
(the objective DOF's history at the start and at the optimum).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np

import wormjax
from wormjax import output, plots, tune

FULL = dict(t_end=2.0, dt=5e-6, settle_time=0.5, steps=8)
SMOKE = dict(t_end=0.05, dt=1e-5, settle_time=0.0125, steps=2)
MORE = ("k_wy", "k_gx")


def check_run(params, s):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return wormjax.simulate(params, t_end=s["t_end"], dt=s["dt"], settle_time=s["settle_time"],
                                every=max(1, int(round(1e-4 / s["dt"]))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/design_tuning")
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--overwrite", action="store_true")
    ap.add_argument("--objective", default=tune.DEFAULT_OBJECTIVE)
    ap.add_argument("--more", action="store_true", help="also tune the shaft torsion stiffnesses k_wy, k_gx")
    ap.add_argument("--steps", type=int)
    ap.add_argument("--learning-rate", type=float, default=tune.DEFAULT_LEARNING_RATE)
    args = ap.parse_args(argv)
    folder = output.prepare_results_folder(args.out, overwrite=args.overwrite, option="--out")
    with folder:
        status = _study(args, folder)
        folder.commit(command=["python", f"studies/design_tuning.py", *(sys.argv[1:] if argv is None else argv)],
                      wormjax_version=wormjax.__version__)
    return status


def _study(args, folder) -> int:
    s = dict(SMOKE if args.smoke else FULL)
    if args.steps is not None:
        s["steps"] = args.steps
    names = tune.DEFAULT_PARAMETERS + (MORE if args.more else ())
    base = wormjax.paper_preset()
    t0 = time.monotonic()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = tune.tune(base, names, objective=args.objective, steps=s["steps"],
                           learning_rate=args.learning_rate, t_end=s["t_end"], dt=s["dt"],
                           settle_time=s["settle_time"],
                           progress=lambda i, n, rec: print(f"iteration {i}/{n}: smooth peak {rec['peak']:.5g}, "
                                                            f"r={rec['floquet_radius']:.7g}", file=sys.stderr))
    t_tune = time.monotonic() - t0
    before, after = check_run(base, s), check_run(result.params, s)
    obj = args.objective
    p0, p1 = float(before.peak(obj)), float(after.peak(obj))
    header = ["iteration", "loss", "peak", "floquet_radius", *names]
    folder.write_csv("path.csv", header, [[i] + [r[h] for h in header[1:]] for i, r in enumerate(result.path)])
    from wormjax.simulation import CHANNEL_UNITS, VIBRATION_PREFIX

    fig = plots.tuning_path(result.path, names, objective=f"smooth peak of {obj} [{CHANNEL_UNITS[VIBRATION_PREFIX + obj]}]",
                            title=f"tuning {', '.join(names)}: smooth peak of {obj}")
    folder.write_figure("path.png", fig)
    plots.close(fig)
    fig = plots.time_histories(np.asarray(before.t), {f"{obj} start": np.asarray(before.channel(obj)),
                                                       f"{obj} optimum": np.asarray(after.channel(obj))},
                               settle_time=s["settle_time"], title="check of the optimum by simulation")
    folder.write_figure("before_after.png", fig)
    plots.close(fig)
    check = dict(start=dict(peak=p0, floquet_radius=before.floquet.radius, warnings=list(before.warnings)),
                 optimum=dict(peak=p1, floquet_radius=after.floquet.radius, warnings=list(after.warnings)))
    folder.write_json("tuning.json", dict(result.to_dict(), check=check))
    lines = ["# Design tuning", "",
             f"Command: `python studies/design_tuning.py{' --smoke' if args.smoke else ''}"
             f"{' --more' if args.more else ''} --out {args.out}`; objective: smooth (power mean, order "
             f"{result.settings['sharpness']:g}) peak of {obj} after {s['settle_time']} s of a {s['t_end']} s run, "
             f"dt = {s['dt']} s; Adam, {s['steps']} steps, learning rate {args.learning_rate} on the bounded "
             f"reparametrisation; Floquet constraint radius <= 1 - {result.settings['margin']:g} by penalty. "
             f"Tuning took {t_tune:.0f} s.", "",
             "| parameter | start | optimum | bounds |", "|---|---|---|---|"]
    for n in names:
        lo, hi = result.bounds[n]
        lines.append(f"| {n} | {result.path[0][n]:.5g} | {result.best[n]:.5g} | [{lo:.3g}, {hi:.3g}] |")
    lines += ["", "Check by simulation (exact peak):", "",
              "| | peak " + obj + " | Floquet radius |", "|---|---|---|",
              f"| start | {p0:.5g} | {before.floquet.radius:.7g} |",
              f"| optimum | {p1:.5g} | {after.floquet.radius:.7g} |", "",
              f"Change of the exact peak: {100 * (p1 / p0 - 1):+.1f} %. Figures: `path.png`, `before_after.png`."]
    folder.write_text("report.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(output.script_exit(main, "design_tuning.py"))
