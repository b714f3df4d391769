"""Global sensitivity of the operating peaks over the paper's friction range and the tooth
stiffnesses' material tolerances, for the bronze and the cast-iron wheel.

    python studies/global_sensitivity.py --out results/global_sensitivity
    python studies/global_sensitivity.py --smoke --out /tmp/gsa

Inputs, each uniform: friction mu in 0.05-0.08 (the range of the paper's Figs 8-9) and the
worm's and the wheel's tooth stiffnesses k_w, k_g within +/- ``TOLERANCE`` of each
material's preset value (a stated tolerance: the paper gives none). Metrics of the operating
state: the wheel bearing's peak rotation theta_gy (the paper's Fig. 7 channel) and the
Floquet radius (the stability margin, defined everywhere). For each wheel and metric:
Sobol first-order and total indices (Saltelli's plan) and the DGSM bound on the total
index from exact gradients, with 95 % intervals; designs without an operating state are
counted and treated by :data:`wormjax._design.sensitivity.UNSTABLE_RULE`.

Writes report.md, global_sensitivity.json and one figure per wheel and metric
(``indices_<wheel>_<metric>.png``).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import wormjax
from wormjax._app import output
from wormjax._app import plots
from wormjax._design import sensitivity

FULL = dict(sobol=128, dgsm=128, steps_per_period=None)
SMOKE = dict(sobol=4, dgsm=4, steps_per_period=500)
TOLERANCE = 0.10
FRICTION = (0.05, 0.08)
WHEELS = ("bronze", "cast_iron")
METRICS = ("peak:theta_gy", "floquet_radius")
SEED = 0


def ranges_of(params) -> dict:
    """The study's box about a preset: the friction range and the stiffness tolerances."""
    box = {"mu": FRICTION}
    for name in ("k_w", "k_g"):
        value = float(getattr(params, name))
        box[name] = ((1 - TOLERANCE) * value, (1 + TOLERANCE) * value)
    return box


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/global_sensitivity")
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    return output.run_in_results_folder(_study, args, argv, "studies/global_sensitivity.py")


def _row(name, box, sobol, dgsm):
    def ci(result, key):
        low, high = getattr(result, f"{key}_ci")[name]
        return f"{getattr(result, key)[name]:.3f} [{low:.3f}, {high:.3f}]"

    return (f"| {name} | {box[name][0]:.4g} - {box[name][1]:.4g} | {ci(sobol, 'first_order')} | "
            f"{ci(sobol, 'total_order')} | {ci(dgsm, 'total_order_bound')} |")


def _study(args, folder) -> int:
    s = SMOKE if args.smoke else FULL
    results, lines = {}, []
    flag = " --smoke" if args.smoke else ""
    for wheel in WHEELS:
        base = wormjax.preset("paper", wheel=wheel)
        box = ranges_of(base)
        results[wheel] = {}
        for metric in METRICS:
            t0 = time.monotonic()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sobol = wormjax.global_sensitivity(base, box, metric, method="sobol", samples=s["sobol"], seed=SEED,
                                                   steps_per_period=s["steps_per_period"])
                dgsm = wormjax.global_sensitivity(base, box, metric, method="dgsm", samples=s["dgsm"],
                                                  seed=SEED + 1, steps_per_period=s["steps_per_period"])
            seconds = time.monotonic() - t0
            print(f"{wheel} {metric}: {seconds:.0f} s", file=sys.stderr, flush=True)
            results[wheel][metric] = dict(sobol=sobol.to_dict(), dgsm=dgsm.to_dict(), seconds=seconds)
            lines += [f"## {wheel} wheel: {metric}", "",
                      f"Sobol: {sobol.evaluations} operating states, {sobol.unstable} without an operating state, "
                      f"{sobol.dropped} of {sobol.dropped + sobol.kept} Saltelli blocks left out. DGSM: "
                      f"{dgsm.evaluations} gradients, {dgsm.unstable} without an operating state. "
                      f"{seconds:.0f} s with compilation.", "",
                      "| input | range (SI) | first-order S_i | total S_T,i | DGSM bound on S_T,i |",
                      "|---|---|---|---|---|"]
            lines += [_row(name, box, sobol, dgsm) for name in box] + [""]
            measures = {"first-order index S_i": (sobol.first_order, sobol.first_order_ci),
                        "total index S_T,i": (sobol.total_order, sobol.total_order_ci),
                        "DGSM bound on S_T,i": (dgsm.total_order_bound, dgsm.total_order_bound_ci)}
            name = f"indices_{wheel}_{metric.replace(':', '_')}.png"
            fig = plots.sensitivity_indices(list(box), measures, title=f"{wheel} wheel: {metric} over mu, k_w, k_g")
            folder.write_figure(name, fig)
            plots.close(fig)
            lines += [f"Figure: `{name}`.", ""]
    spp = sobol.settings["steps_per_period"]
    head = ["# Global sensitivity of the operating state", "",
              f"Command: `python studies/global_sensitivity.py{flag} --out {args.out}`; paper preset, "
              f"{spp} steps per mesh period. Inputs uniform: mu in {FRICTION[0]}-{FRICTION[1]}, k_w and k_g "
              f"within +/- {100 * TOLERANCE:.0f} % of the wheel's preset values. Sobol indices from Saltelli's plan "
              f"(N = {s['sobol']}, seed {SEED}), the DGSM bound (b - a)^2 nu / (pi^2 Var) on the total index from "
              f"exact gradients at N = {s['dgsm']} Latin-hypercube points (seed {SEED + 1}); 95 % bootstrap "
              "intervals in brackets.", "",
              f"Unstable designs: {sensitivity.UNSTABLE_RULE}.", ""]
    lines = head + lines
    folder.write_json("global_sensitivity.json", dict(settings=dict(s, tolerance=TOLERANCE, friction=FRICTION,
                                                                    seed=SEED, steps_per_period=spp),
                                                      results=results))
    folder.write_text("report.md", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(output.script_exit(main, "global_sensitivity.py"))
