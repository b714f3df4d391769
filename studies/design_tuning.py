"""Design tuning: choose tooth stiffnesses k_w, k_g (optionally the shaft torsion
stiffnesses too) within material bounds to minimise a peak amplitude of the operating
state, subject to Floquet stability, with optax; then check the optimum by a long
simulation from rest that reaches the same orbit.

    python studies/design_tuning.py --out results/design_tuning
    python studies/design_tuning.py --smoke --out /tmp/tuning
    python studies/design_tuning.py --more --channel theta_gx

The objective is the smooth peak (power mean) of the DOF's vibration over one mesh period
of the periodic steady state (``response="steady"``, :func:`wormjax.steady_state`), whose
gradient goes through the implicit function theorem. The check: the start and the optimum
are evaluated by :func:`wormjax.steady_state` (exact peaks); then the optimum is simulated
from rest with history=False for n mesh periods, n the smallest with r^n <= ``DECAY`` (r
its Floquet radius: the start-up transient left is about r^n of its initial size), and
the peaks over its last period are compared with the orbit's; they must agree to
``TOLERANCE`` (relative). In --smoke mode the preset gets Rayleigh alpha = ``SMOKE_ALPHA``
(1/s), which damps the first torsional mode so that a short run reaches the orbit.

Writes report.md (settings, amplitude before/after, the check), path.csv, tuning.json,
path.png (objective, Floquet radius and parameters per iteration) and before_after.png
(one mesh period of the objective DOF's operating state at the start and at the optimum).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings

import numpy as np

import wormjax
from wormjax._app import output
from wormjax._app import plots
from wormjax._design import tune

FULL = dict(dt=5e-6, iterations=8, max_check_t_end=600.0)
SMOKE = dict(dt=1e-5, iterations=2, max_check_t_end=2.0)
SMOKE_ALPHA = 60.0  # 1/s
MORE = ("k_wy", "k_gx")
DECAY = 1e-3  # remaining start-up transient, relative to its initial size, at the end of the check run
TOLERANCE = 1e-2  # relative agreement of the check run's last period with the orbit
CHECK_CHANNELS = ("theta_gy", "theta_wy", "theta_gx")


def quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*args, **kwargs)


def long_run_check(params, s, objective):
    """Simulate from rest until the start-up transient has decayed to DECAY and compare the
    last mesh period's peaks with the periodic orbit's."""
    orbit = quiet(wormjax.steady_state, params, dt=s["dt"])
    radius = float(orbit.floquet.radius)
    period = orbit.n_steps * orbit.dt
    needed = math.ceil(math.log(DECAY) / math.log(radius)) if 0.0 < radius < 1.0 else None
    cap = int(s["max_check_t_end"] // period)
    periods = cap if needed is None else min(needed, cap)
    t_end = periods * period
    t0 = time.monotonic()
    run = quiet(wormjax.simulate, params, t_end=t_end, dt=orbit.dt, settle_time=t_end - period, history=False)
    seconds = time.monotonic() - t0
    names = tuple(dict.fromkeys((objective,) + CHECK_CHANNELS))
    rows = {}
    for name in names:
        a, b = float(run.peak(name)), float(orbit.peak(name))
        rows[name] = dict(long_run=a, orbit=b, relative_difference=abs(a - b) / abs(b))
    fn_long, fn_orbit = float(run.extremes("F_n")[0]), float(orbit.extremes("F_n")[0])
    rows["F_n min"] = dict(long_run=fn_long, orbit=fn_orbit, relative_difference=abs(fn_long - fn_orbit) / abs(fn_orbit))
    worst = max(r["relative_difference"] for r in rows.values())
    return dict(t_end=t_end, settle_time=t_end - period, periods=periods, periods_needed=needed,
                floquet_radius=radius, remaining_transient=radius ** periods, seconds=seconds, rows=rows,
                worst_relative_difference=worst, tolerance=TOLERANCE, decay=DECAY,
                agrees=bool(needed is not None and periods >= needed and worst <= TOLERANCE))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/design_tuning")
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--overwrite", action="store_true")
    ap.add_argument("--channel", default=tune.DEFAULT_CHANNEL)
    ap.add_argument("--more", action="store_true", help="also tune the shaft torsion stiffnesses k_wy, k_gx")
    ap.add_argument("--iterations", type=int)
    ap.add_argument("--learning-rate", type=float, default=tune.DEFAULT_LEARNING_RATE)
    args = ap.parse_args(argv)
    return output.run_in_results_folder(_study, args, argv, "studies/design_tuning.py")


def _study(args, folder) -> int:
    s = dict(SMOKE if args.smoke else FULL)
    if args.iterations is not None:
        s["iterations"] = args.iterations
    names = tune.DEFAULT_PARAMETERS + (MORE if args.more else ())
    base = wormjax.paper_preset()
    if args.smoke:
        base = base.replace(rayleigh_alpha=SMOKE_ALPHA)
    t0 = time.monotonic()
    result = quiet(tune.tune, base, names, channel=args.channel, iterations=s["iterations"],
                   learning_rate=args.learning_rate, response="steady", dt=s["dt"],
                   progress=lambda i, n, rec: print(f"iteration {i}/{n}: smooth peak {rec['peak']:.5g}, "
                                                    f"r={rec['floquet_radius']:.7g}", file=sys.stderr))
    t_tune = time.monotonic() - t0
    obj = args.channel
    before, after = quiet(wormjax.steady_state, base, dt=s["dt"]), quiet(wormjax.steady_state, result.params, dt=s["dt"])
    p0, p1 = float(before.peak(obj)), float(after.peak(obj))
    check = long_run_check(result.params, s, obj)
    print(f"long-run check: {check['t_end']:.4g} s in {check['seconds']:.0f} s, worst relative difference "
          f"{check['worst_relative_difference']:.2g}", file=sys.stderr)

    header = ["iteration", "loss", "peak", "floquet_radius", *names]
    folder.write_csv("path.csv", header, [[i] + [r[h] for h in header[1:]] for i, r in enumerate(result.path)])
    from wormjax._response.drive import CHANNEL_UNITS, VIBRATION_PREFIX

    unit = CHANNEL_UNITS[VIBRATION_PREFIX + obj] if VIBRATION_PREFIX + obj in CHANNEL_UNITS else CHANNEL_UNITS[obj]
    fig = plots.tuning_path(result.path, names, peak_label=f"smooth steady peak of {obj} [{unit}]",
                            title=f"tuning {', '.join(names)}: smooth peak of {obj} in the operating state")
    folder.write_figure("path.png", fig)
    plots.close(fig)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.4))
    for label, rs in (("start", before), ("optimum", after)):
        ax.plot(np.asarray(rs.t) * 1e3, np.asarray(rs.channel(obj)), lw=0.8,
                label=f"{label}: peak {float(rs.peak(obj)):.4g} {unit} (r={rs.floquet.radius:.7g})")
    ax.set_xlabel("t within the mesh period [ms]")
    ax.set_ylabel(f"{obj} [{unit}]")
    ax.set_title("operating state (one mesh period of the periodic orbit) at the start and the optimum", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    folder.write_figure("before_after.png", fig)
    plots.close(fig)

    summary = dict(start=dict(peak=p0, floquet_radius=before.floquet.radius, warnings=list(before.warnings)),
                   optimum=dict(peak=p1, floquet_radius=after.floquet.radius, warnings=list(after.warnings)),
                   long_run=check)
    folder.write_json("tuning.json", dict(result.to_dict(), check=summary,
                                          base=dict(rayleigh_alpha=float(base.rayleigh_alpha))))
    flag = (" --smoke" if args.smoke else "") + (" --more" if args.more else "")
    lines = ["# Design tuning in the operating state", "",
             f"Command: `python studies/design_tuning.py{flag} --out {args.out}`; paper preset"
             + (f" with Rayleigh alpha = {SMOKE_ALPHA:g} 1/s (smoke: so that a short run reaches the orbit)"
                if args.smoke else "")
             + f"; objective: smooth (power mean, order {result.settings['sharpness']:g}) peak of {obj} over one "
             f"mesh period of the periodic steady state (response=\"steady\"), dt = {s['dt']} s; Adam, "
             f"{s['iterations']} iterations, learning rate {args.learning_rate} on the bounded reparametrisation; Floquet "
             f"constraint radius <= 1 - {result.settings['margin']:g} by penalty. Tuning took {t_tune:.0f} s "
             "(with compilation).", "",
             "| parameter | start | optimum | bounds |", "|---|---|---|---|"]
    for n in names:
        lo, hi = result.bounds[n]
        lines.append(f"| {n} | {result.path[0][n]:.5g} | {result.best[n]:.5g} | [{lo:.3g}, {hi:.3g}] |")
    lines += ["", "Operating state (`wormjax.steady_state`, exact peak):", "",
              f"| | peak {obj} [{unit}] | Floquet radius |", "|---|---|---|",
              f"| start | {p0:.5g} | {before.floquet.radius:.7g} |",
              f"| optimum | {p1:.5g} | {after.floquet.radius:.7g} |", "",
              f"Change of the exact steady peak: {100 * (p1 / p0 - 1):+.1f} %. Figures: `path.png`, "
              "`before_after.png`.", "",
              "## Check of the optimum by a long simulation", "",
              f"The optimum simulated from rest (history=False) for {check['periods']} mesh periods "
              f"({check['t_end']:.4g} s, {check['seconds']:.0f} s of computing), peaks over the last period "
              f"(t >= {check['settle_time']:.6g} s). With its Floquet radius r = {check['floquet_radius']:.7g} "
              f"the start-up transient left is about r^n = {check['remaining_transient']:.2g} of its initial "
              f"size (n chosen as the smallest with r^n <= {DECAY:g}"
              + ("" if check["periods_needed"] is None or check["periods"] >= check["periods_needed"]
                 else f"; capped at {s['max_check_t_end']:g} s, short of the {check['periods_needed']} periods needed")
              + f"). Tolerance: relative difference <= {TOLERANCE:g}.", "",
              "| | long run, last period | periodic orbit | relative difference |", "|---|---|---|---|"]
    for name, row in check["rows"].items():
        label = name if name == "F_n min" else f"peak {name}"
        lines.append(f"| {label} | {row['long_run']:.7g} | {row['orbit']:.7g} | {row['relative_difference']:.2g} |")
    lines += ["", f"Largest relative difference {check['worst_relative_difference']:.2g}: the long run "
              + ("reaches the orbit within the tolerance." if check["agrees"] else "does NOT reach the orbit within "
                 "the tolerance.")]
    folder.write_text("report.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(output.script_exit(main, "design_tuning.py"))
