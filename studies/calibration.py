"""A synthetic test rig: a history measured from rest at hidden parameters, with noise,
fitted by ``wormjax.calibrate``; what a shorter record or another channel does to the
intervals.

    python studies/calibration.py --out results/calibration
    python studies/calibration.py --smoke --out /tmp/calibration

The rig: the paper preset with hidden mu and k_g (``HIDDEN``), run from rest at dt; the
"measured" channels sampled every ``SAMPLE`` s with Gaussian noise of ``NOISE`` times each
channel's spread, one noise draw (``SEED``) for every case. Each case fits mu and k_g from
the preset's values (noise estimated from the residuals) and reports the estimates, their
95 % intervals (Gauss-Newton, in log-parameters), whether the intervals cover the hidden
values, the correlation of the two estimates and the wall time; the reference case is
then fitted again to ``seeds`` other noise draws, and the report counts how often its
intervals cover the hidden values. Writes report.md,
calibration.json, intervals.png (every case's intervals against the hidden values) and
fit.png (the reference case's data, fitted model and residuals).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np

import wormjax
from wormjax._app import output
from wormjax._app import plots

HIDDEN = dict(mu=0.055, k_g=4.2e7)
NOISE = 0.02
SEED = 0
SAMPLE = 1e-4
FULL = dict(dt=5e-6, record=0.3, short=0.1, seeds=20)
SMOKE = dict(dt=1e-5, record=0.06, short=0.04, seeds=2)


def cases(s) -> list[dict]:
    """The reference record, a shorter one, and each channel alone."""
    return [dict(name="reference", record=s["record"], channels=("theta_gy", "F_n")),
            dict(name="shorter record", record=s["short"], channels=("theta_gy", "F_n")),
            dict(name="theta_gy alone", record=s["record"], channels=("theta_gy",)),
            dict(name="F_n alone", record=s["record"], channels=("F_n",)),
            dict(name="transmission_error alone", record=s["record"], channels=("transmission_error",))]


def measured(base, s, seed=SEED) -> dict:
    """The rig's record over the longest span: t and every channel with its noise."""
    every = int(round(SAMPLE / s["dt"]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # the start-up's flank separation: said in the report
        run = wormjax.simulate(base.replace(**HIDDEN), t_end=s["record"], dt=s["dt"], settle_time=0.0,
                               floquet=False, every=every)
    rng = np.random.default_rng(seed)
    names = ("theta_gy", "F_n", "transmission_error")
    out = {"t": np.asarray(run.t)}
    for c in names:
        y = np.asarray(run.channel(c))
        out[c] = y + NOISE * np.std(y) * rng.standard_normal(len(y))
    return out


def fit_case(base, record, case, s):
    keep = record["t"] <= case["record"] + 1e-12
    data = wormjax.MeasuredHistory(record["t"][keep], {c: record[c][keep] for c in case["channels"]},
                                   source=case["name"])
    start = time.perf_counter()
    r = wormjax.calibrate(base, data, fit=tuple(HIDDEN), dt=s["dt"])
    wall = time.perf_counter() - start
    row = dict(case=case["name"], record_s=case["record"], channels=list(case["channels"]), n=r.n, wall_s=wall,
               correlation=float(r.correlation[0, 1]), undetermined=list(r.undetermined))
    for k, v in HIDDEN.items():
        lo, hi = r.ci95[k]
        row[k] = dict(estimate=r.estimate[k], std=r.std[k], ci95=[lo, hi], covers=bool(lo < v < hi),
                      half_width_percent=50.0 * (hi - lo) / r.estimate[k])
    return row, r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/calibration")
    ap.add_argument("--smoke", action="store_true", help="short records at a coarser step (a minute or two)")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    return output.run_in_results_folder(_study, args, argv, "studies/calibration.py")


def _study(args, folder) -> int:
    s = SMOKE if args.smoke else FULL
    base = wormjax.paper_preset()
    record = measured(base, s)
    rows, reference = [], None
    for case in cases(s):
        row, r = fit_case(base, record, case, s)
        rows.append(row)
        reference = reference or r
        print(f"{case['name']}: {row['wall_s']:.0f} s", file=sys.stderr, flush=True)
    # One noise draw gives one draw of each interval: the reference case again with other draws
    draws = [fit_case(base, measured(base, s, seed), cases(s)[0], s)[0] for seed in range(SEED + 1, SEED + 1 + s["seeds"])]
    coverage = {k: sum(d[k]["covers"] for d in draws) for k in HIDDEN}
    flag = " --smoke" if args.smoke else ""
    lines = ["# Calibration of a synthetic test rig", "",
             f"Command: `python studies/calibration.py{flag} --out {args.out}`. The paper preset with hidden "
             f"mu = {HIDDEN['mu']} and k_g = {HIDDEN['k_g']:g} N/m, run from rest at dt = {s['dt']:g} s; the "
             f"channels sampled every {SAMPLE:g} s with Gaussian noise of {NOISE * 100:g} % of each channel's spread "
             f"(seed {SEED}). Each case fits mu and k_g from the preset's values (mu = {float(base.mu)}, "
             f"k_g = {float(base.k_g):g} N/m), the noise estimated from the residuals; 95 % intervals from the "
             "Gauss-Newton covariance in log-parameters.", "",
             "| case | record [s] | channels | values | mu (95 % interval) | k_g [N/m] (95 % interval) | "
             "half-width mu, k_g [%] | correlation | covers both | wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        mu, kg = row["mu"], row["k_g"]
        lines.append(f"| {row['case']} | {row['record_s']:g} | {', '.join(row['channels'])} | {row['n']} | "
                     f"{mu['estimate']:.5g} [{mu['ci95'][0]:.5g}, {mu['ci95'][1]:.5g}] | "
                     f"{kg['estimate']:.5g} [{kg['ci95'][0]:.5g}, {kg['ci95'][1]:.5g}] | "
                     f"{mu['half_width_percent']:.3g}, {kg['half_width_percent']:.3g} | {row['correlation']:.3f} | "
                     f"{'yes' if mu['covers'] and kg['covers'] else 'no'} | {row['wall_s']:.0f} |")
    ref = rows[0]
    lines += ["", "Half-widths relative to the reference case (the case's / the reference's):", ""]
    for row in rows[1:]:
        ratios = ", ".join(f"{k} {row[k]['half_width_percent'] / ref[k]['half_width_percent']:.3g}x"
                           for k in HIDDEN)
        lines.append(f"- {row['case']}: {ratios}")
    lines += ["", f"The reference case again with {s['seeds']} other noise draws (seeds {SEED + 1} to "
                  f"{SEED + s['seeds']}): the 95 % intervals cover the hidden values "
                  + ", ".join(f"{k} {coverage[k]} times" for k in HIDDEN) + f" of {s['seeds']}.", ""]
    lines += ["", "Figures: `intervals.png` (each case's estimates and intervals over the hidden values), "
                  "`fit.png` (the reference case's data, fitted model and residuals).", ""]
    fig = plots.calibration_intervals(rows, HIDDEN, title="calibration of a synthetic rig: 95 % intervals")
    folder.write_figure("intervals.png", fig)
    plots.close(fig)
    fig = plots.calibration_fit(reference.residuals, title="reference case: data, fitted model, residuals")
    folder.write_figure("fit.png", fig)
    plots.close(fig)
    folder.write_json("calibration.json", dict(settings=dict(s, hidden=HIDDEN, noise=NOISE, seed=SEED, sample=SAMPLE),
                                               cases=rows, other_draws=draws, coverage=coverage))
    folder.write_text("report.md", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(output.script_exit(main, "calibration.py"))
