"""Reproduce the paper's Figs 5-9 and check its claims (a)-(c) (docs/model.md).

    python studies/paper_reproduction.py --out docs/figures            # full 2 s horizon
    python studies/paper_reproduction.py --smoke --out /tmp/paper      # short horizon, CI

The committed docs/figures holds this study's outputs: the first command regenerates
them in place (a folder holding only the files named below may be replaced; any other
file in it stops the study, unless --overwrite). Writes into the output folder: report.md (settings, the claims table), fig5_6_worm.png
(worm displacements), fig7_bearing_theta_gy.png (bronze vs cast-iron wheel, angular
displacement of the wheel bearing about Y), fig8_9_friction.png (rotation amplitudes of
theta_wy and theta_gx against mu, both wheels) and claims.json (every number of the
table). Every amplitude is the peak of the vibration about the static equilibrium after
the settling time and is reported beside the Floquet radius of its parameter set: where
the radius exceeds 1 the set is parametrically unstable and its peak only measures how far
an exponential growth got in the horizon.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import numpy as np

import wormjax
from wormjax import output, plots

FULL = dict(t_end=2.0, dt=5e-6, settle_time=0.5, mus=(0.05, 0.055, 0.06, 0.065, 0.07, 0.075, 0.08),
            claim_mus=(0.05, 0.06, 0.07, 0.08))
SMOKE = dict(t_end=0.05, dt=1e-5, settle_time=0.0125, mus=(0.05, 0.065, 0.08), claim_mus=(0.05, 0.08))
WHEELS = ("bronze", "cast_iron")
VARIANTS = (("consistent", True), ("consistent", False), ("paper", True), ("paper", False))
HISTORY_SAMPLE = 1e-4  # s
OWN_OUTPUTS = ("report.md", "claims.json", "fig5_6_worm.png", "fig7_bearing_theta_gy.png", "fig8_9_friction.png",
               "manifest.json")


def undamped(params):
    return params.replace(rayleigh_alpha=0.0, rayleigh_beta=0.0, mesh_damping_ratio=0.0)


def case(wheel, mu, damped=True):
    p = wormjax.paper_preset(wheel=wheel).replace(mu=mu)
    return p if damped else undamped(p)


def run(params, s, formulation="consistent", history=False):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return wormjax.simulate(params, t_end=s["t_end"], dt=s["dt"], settle_time=s["settle_time"],
                                formulation=formulation, history=history,
                                every=max(1, int(round(HISTORY_SAMPLE / s["dt"]))))


def peaks(params, s, formulation="consistent"):
    r = run(params, s, formulation)
    return {d: float(r.peak(d)) for d in ("theta_wy", "theta_gx", "theta_gy")}, float(r.floquet.radius)


def fmt(x, radius=None):
    text = f"{x:.4g}" if np.isfinite(x) else "overflow"
    return text if radius is None else f"{text} (r={radius:.7g})"


def deviation(values):
    """max(theta_gx(mu)) / theta_gx(mu = 0.08), mu the last entry."""
    v = np.asarray(values, dtype=float)
    return float(np.max(v) / v[-1])


def claims_for(formulation, damped, s, log):
    """Numbers and verdicts of claims (a)-(c) for one variant of the model."""
    mus = s["claim_mus"]
    data = {}
    for wheel in WHEELS:
        rows = []
        for mu in mus:
            pk, radius = peaks(case(wheel, mu, damped), s, formulation)
            rows.append(dict(mu=mu, radius=radius, **pk))
            log(f"  {formulation:10s} damped={damped!s:5s} {wheel:9s} mu={mu:.4g}: theta_gx {pk['theta_gx']:.4g} "
                f"theta_gy {pk['theta_gy']:.4g} r={radius:.7g}")
        data[wheel] = rows
    b, c = data["bronze"], data["cast_iron"]
    out = []
    # (a) at the lowest mu of the list (the preset's mu = 0.05)
    stable = b[0]["radius"] < 1 and c[0]["radius"] < 1
    holds = c[0]["theta_gy"] < b[0]["theta_gy"]
    out.append(dict(claim="a", what=f"peak theta_gy at mu={mus[0]}: cast iron < bronze",
                    bronze=fmt(b[0]["theta_gy"], b[0]["radius"]), cast_iron=fmt(c[0]["theta_gy"], c[0]["radius"]),
                    holds=bool(holds), stable=bool(stable)))
    # (b) monotone decrease over mu, wheel faster than worm (bronze and cast iron)
    for wheel, rows in data.items():
        wy = np.array([r["theta_wy"] for r in rows])
        gx = np.array([r["theta_gx"] for r in rows])
        dec = bool(np.all(np.diff(wy) < 0) and np.all(np.diff(gx) < 0))
        ratio_wy, ratio_gx = wy[-1] / wy[0], gx[-1] / gx[0]
        text = f"A(0.08)/A(0.05): worm {fmt(ratio_wy)}, wheel {fmt(ratio_gx)}"
        out.append(dict(claim="b", what=f"{wheel}: theta_wy, theta_gx fall with mu, wheel faster",
                        bronze=text if wheel == "bronze" else "", cast_iron=text if wheel != "bronze" else "",
                        holds=bool(dec and ratio_gx < ratio_wy),
                        stable=bool(all(r["radius"] < 1 for r in rows)),
                        radii=", ".join(f"{r['radius']:.7g}" for r in rows)))
    db = deviation([r["theta_gx"] for r in b])
    dc = deviation([r["theta_gx"] for r in c])
    out.append(dict(claim="c", what="deviation max(theta_gx)/theta_gx(0.08): cast iron < bronze",
                    bronze=fmt(db), cast_iron=fmt(dc), holds=bool(dc < db),
                    stable=bool(all(r["radius"] < 1 for r in b + c)),
                    radii="bronze " + ", ".join(f"{r['radius']:.7g}" for r in b)
                          + "; cast iron " + ", ".join(f"{r['radius']:.7g}" for r in c)))
    for row in out:
        row.setdefault("radii", f"bronze {b[0]['radius']:.7g}, cast iron {c[0]['radius']:.7g}")
    return out, data


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/paper_reproduction",
                    help="results folder (docs/figures for the README's figures); one that holds only this "
                         "study's own outputs is replaced")
    ap.add_argument("--smoke", action="store_true", help="short horizon and few points (CI)")
    ap.add_argument("--overwrite", action="store_true", help="replace a folder that holds other files too")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    folder = output.prepare_results_folder(args.out, overwrite=args.overwrite, replaces=OWN_OUTPUTS, option="--out")
    with folder:
        status = _study(args, folder)
        folder.commit(command=["python", f"studies/paper_reproduction.py", *(sys.argv[1:] if argv is None else argv)],
                      wormjax_version=wormjax.__version__)
    return status


def _study(args, folder) -> int:
    s = SMOKE if args.smoke else FULL
    log = (lambda *a: None) if args.quiet else (lambda text: print(text, file=sys.stderr, flush=True))
    t0 = time.monotonic()

    # Figs 5-6: worm displacements (bronze, preset mu)
    base = wormjax.paper_preset()
    r = run(base, s, history=True)
    t = np.asarray(r.t)
    fig = plots.time_histories(t, {d: np.asarray(r.channel(d)) for d in ("x1", "y1", "z1", "theta_wy")},
                               settle_time=s["settle_time"],
                               title=f"Figs 5-6: worm displacements, paper preset, mu = {float(base.mu)} "
                                     f"(Floquet radius {r.floquet.radius:.7g})")
    folder.write_figure("fig5_6_worm.png", fig)
    plots.close(fig)
    worm_peaks = {d: float(r.peak(d)) for d in ("x1", "y1", "z1", "theta_wy")}
    log(f"figs 5-6 done ({time.monotonic() - t0:.0f} s)")

    # Fig 7: bronze vs cast iron, theta_gy
    series, radii7, peaks7 = {}, {}, {}
    for wheel in WHEELS:
        rw = run(wormjax.paper_preset(wheel=wheel), s, history=True)
        series[wheel] = np.asarray(rw.channel("theta_gy"))
        radii7[wheel] = float(rw.floquet.radius)
        peaks7[wheel] = float(rw.peak("theta_gy"))
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.4))
    for wheel in WHEELS:
        ax.plot(t, series[wheel], lw=0.6, label=f"{wheel} (peak {peaks7[wheel]:.3g} rad, r={radii7[wheel]:.7g})")
    ax.axvline(s["settle_time"], color="0.5", ls=":", lw=0.8, label=plots.settle_label(s["settle_time"]))
    ax.set_xlabel("t [s]")
    ax.set_ylabel("theta_gy [rad]")
    ax.set_title("Fig 7: wheel bearing angular displacement about Y, bronze vs cast iron", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    folder.write_figure("fig7_bearing_theta_gy.png", fig)
    plots.close(fig)
    log(f"fig 7 done ({time.monotonic() - t0:.0f} s)")

    # Figs 8-9: friction sweep, both wheels (consistent mesh, default damping)
    sweep = {wheel: [] for wheel in WHEELS}
    for wheel in WHEELS:
        for mu in s["mus"]:
            pk, radius = peaks(case(wheel, mu), s)
            sweep[wheel].append(dict(mu=mu, radius=radius, **pk))
        log(f"figs 8-9 {wheel} done ({time.monotonic() - t0:.0f} s)")
    curves = {f"peak {d} [rad]": {w: [row[d] for row in sweep[w]] for w in WHEELS} for d in ("theta_wy", "theta_gx")}
    curves["Floquet radius [-]"] = {w: [row["radius"] for row in sweep[w]] for w in WHEELS}
    fig = plots.sweep_curves(s["mus"], curves, xlabel="friction coefficient mu [-]",
                             stability={w: [row["radius"] for row in sweep[w]] for w in WHEELS},
                             title=f"Figs 8-9: rotation amplitudes against friction (paper preset, consistent "
                                   f"mesh, t_end = {s['t_end']} s, peaks after {s['settle_time']} s)", logy=True)
    folder.write_figure("fig8_9_friction.png", fig)
    plots.close(fig)
    dev = {w: deviation([row["theta_gx"] for row in sweep[w]]) for w in WHEELS}

    # Claims (a)-(c) under both formulations, with and without damping
    claims = []
    for formulation, damped in VARIANTS:
        rows, _ = claims_for(formulation, damped, s, log)
        for row in rows:
            claims.append(dict(formulation=formulation, damping="default" if damped else "off", **row))
    elapsed = time.monotonic() - t0

    mode = "smoke (short horizon: numbers are not the study's)" if args.smoke else "full"
    lines = [
        "# Paper reproduction: Figs 5-9 and claims (a)-(c)", "",
        f"Command: `python studies/paper_reproduction.py{' --smoke' if args.smoke else ''} --out {args.out}` "
        f"({mode}; {elapsed:.0f} s).", "",
        f"Settings: t_end = {s['t_end']} s, dt = {s['dt']} s, peaks after settle_time = {s['settle_time']} s, "
        "vibration about the static equilibrium (rigid rotation removed). `r` is the Floquet radius of the "
        "discretised system over one mesh period; r > 1 means parametrically unstable and the peak is then "
        "only the size an exponential growth reached within the horizon. Damping 'default' is the preset's "
        "(Rayleigh beta 1e-6 s, mesh damping ratio 0.05); 'off' sets rayleigh_beta = mesh_damping_ratio = 0.", "",
        "## Figures", "",
        "- `fig5_6_worm.png`: worm displacements x1, y1, z1 and rotation theta_wy (bronze, mu = 0.05); "
        + ", ".join(f"peak {d} = {v:.4g}" for d, v in worm_peaks.items()) + f"; r = {r.floquet.radius:.6g}.",
        f"- `fig7_bearing_theta_gy.png`: theta_gy, bronze peak {peaks7['bronze']:.4g} rad (r = {radii7['bronze']:.6g}), "
        f"cast iron {peaks7['cast_iron']:.4g} rad (r = {radii7['cast_iron']:.6g}).",
        "- `fig8_9_friction.png`: peak theta_wy and theta_gx against mu for both wheels; hollow markers are "
        "Floquet-unstable points.", "",
        "| wheel | mu | peak theta_wy [rad] | peak theta_gx [rad] | peak theta_gy [rad] | Floquet radius |",
        "|---|---|---|---|---|---|",
    ]
    for wheel in WHEELS:
        for row in sweep[wheel]:
            lines.append(f"| {wheel} | {row['mu']:.4g} | {fmt(row['theta_wy'])} | {fmt(row['theta_gx'])} | "
                         f"{fmt(row['theta_gy'])} | {row['radius']:.6g} |")
    lines += ["", "Deviation max(theta_gx(mu)) / theta_gx(mu = 0.08) over the sweep: "
              + ", ".join(f"{w} {v:.4g}" for w, v in dev.items()) + ".", "",
              "## Claims of the paper", "",
              f"Claims over mu in {list(s['claim_mus'])}. 'holds' compares the numbers as they come out; "
              "'all stable' says whether every parameter set involved has r < 1 (if not, the comparison is not "
              "meaningful).", "",
              "| formulation | damping | claim | what | bronze | cast iron | holds | all stable | Floquet radii |",
              "|---|---|---|---|---|---|---|---|---|"]
    for c in claims:
        lines.append(f"| {c['formulation']} | {c['damping']} | ({c['claim']}) | {c['what']} | {c['bronze']} | "
                     f"{c['cast_iron']} | {'yes' if c['holds'] else 'no'} | {'yes' if c['stable'] else 'no'} | "
                     f"{c['radii']} |")
    folder.write_json("claims.json", dict(settings={k: list(v) if isinstance(v, tuple) else v for k, v in s.items()},
                                          claims=claims, friction_sweep=sweep, deviation=dev,
                                          fig7=dict(peaks=peaks7, radii=radii7), worm_peaks=worm_peaks,
                                          floquet_radius_preset=float(r.floquet.radius)))
    folder.write_text("report.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(output.script_exit(main, "paper_reproduction.py"))
