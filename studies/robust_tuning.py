"""Nominal against robust tuning when friction is uncertain: tooth stiffnesses k_w, k_g
tuned for the paper's nominal mu = 0.05, and for mu anywhere in 0.05-0.08 over the drive's
life (a quantile of the peak over samples of mu, stable at every sample).

    python studies/robust_tuning.py --out results/robust_tuning
    python studies/robust_tuning.py --smoke --out /tmp/robust

The cast-iron drive (stable over the whole friction range, docs/results.md), started from
k_g = ``START_K_G`` (inside the material bounds; the cast-iron preset's own 3.5e7 N/m is
their lower end). Both tunings minimise the smooth peak of theta_gy in the operating state
with Adam within ``wormjax._design.tune.MATERIAL_BOUNDS``; the robust one its
``QUANTILE``-quantile over ``SAMPLES`` Latin-hypercube samples of mu. The start and both
optima are then evaluated at friction values across the range (exact peaks and Floquet
radii by a sweep), which is what the comparison is about: the mean and the worst peak over
the range.

Writes report.md, robust_tuning.json and over_friction.png.
"""

from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np

import wormjax
from wormjax._app import output
from wormjax._app import plots

FULL = dict(iterations=8, samples=8, grid=13, steps_per_period=None)
SMOKE = dict(iterations=1, samples=3, grid=3, steps_per_period=500)
FRICTION = (0.05, 0.08)
QUANTILE = 0.9
START_K_G = 4e7
PARAMETERS = ("k_w", "k_g")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/robust_tuning")
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    return output.run_in_results_folder(_study, args, argv, "studies/robust_tuning.py")


def _study(args, folder) -> int:
    s = SMOKE if args.smoke else FULL
    start = wormjax.preset("paper", wheel="cast_iron").replace(k_g=START_K_G, mu=FRICTION[0])
    objective = wormjax.RobustObjective({"mu": FRICTION}, statistic="quantile", quantile=QUANTILE,
                                        samples=s["samples"])
    run = dict(iterations=s["iterations"], steps_per_period=s["steps_per_period"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        nominal = wormjax.tune(start, PARAMETERS, **run)
        robust = wormjax.tune(start, PARAMETERS, objective=objective, **run)
        designs = {"start": start, "nominal optimum": nominal.params, "robust optimum": robust.params}
        mus = list(np.linspace(*FRICTION, s["grid"]))
        over = {}
        for label, p in designs.items():
            r = wormjax.sweep(p, {"mu": mus}, metrics=("peak:theta_gy", "floquet_radius"),
                              steps_per_period=s["steps_per_period"])
            over[label] = dict(peak=np.asarray(r.metrics["peak:theta_gy"]).tolist(),
                               radius=np.asarray(r.metrics["floquet_radius"]).tolist(),
                               **{k: float(getattr(p, k)) for k in PARAMETERS})
    fig = plots.sweep_curves(mus, {"peak theta_gy [rad]": {k: v["peak"] for k, v in over.items()},
                                   "Floquet radius [-]": {k: v["radius"] for k, v in over.items()}},
                             xlabel="mu [-]", stability={k: v["radius"] for k, v in over.items()},
                             title="cast-iron drive: operating peak over the friction range")
    folder.write_figure("over_friction.png", fig)
    plots.close(fig)
    flag = " --smoke" if args.smoke else ""
    lines = ["# Nominal against robust tuning over the friction range", "",
             f"Command: `python studies/robust_tuning.py{flag} --out {args.out}`; paper preset, cast-iron wheel, "
             f"start k_g = {START_K_G:g} N/m, {s['iterations']} Adam iterations each, "
             f"{nominal.settings['steps_per_period']} steps per mesh period. Nominal: the smooth peak of theta_gy "
             f"at mu = {FRICTION[0]}. Robust: its {QUANTILE}-quantile over {s['samples']} samples of mu in "
             f"{FRICTION[0]}-{FRICTION[1]}, Floquet-stable at every sample. Then each design's exact operating "
             f"peak at {s['grid']} values of mu across the range.", "",
             "| design | k_w [N/m] | k_g [N/m] | peak at mu = 0.05 [rad] | mean over mu [rad] | worst over mu [rad] "
             "| largest Floquet radius |", "|---|---|---|---|---|---|---|"]
    for label, v in over.items():
        peaks = np.asarray(v["peak"])
        lines.append(f"| {label} | {v['k_w']:.4g} | {v['k_g']:.4g} | {peaks[0]:.4g} | {np.mean(peaks):.4g} | "
                     f"{np.max(peaks):.4g} | {max(v['radius']):.6f} |")
    lines += ["", "Figure: `over_friction.png`.", ""]
    folder.write_json("robust_tuning.json", dict(settings=dict(s, friction=FRICTION, quantile=QUANTILE,
                                                               start_k_g=START_K_G), mus=mus, designs=over,
                                                 nominal=nominal.to_dict(), robust=robust.to_dict()))
    folder.write_text("report.md", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(output.script_exit(main, "robust_tuning.py"))
