"""Reproduce the paper's Figs 5-9 and check its claims (a)-(c) (docs/model.md), from rest
as the paper does and in the drive's operating state, with the paper's linear mesh and
with flanks that separate (contact loss).

    python studies/paper_reproduction.py --out docs/figures            # full 2 s horizon
    python studies/paper_reproduction.py --smoke --out /tmp/paper      # short horizon, CI

The committed docs/figures holds this study's outputs: the first command regenerates
them in place (a folder holding only the files named below may be replaced; any other
file in it stops the study, unless --overwrite). Writes into the output folder: report.md (settings, the claims table), fig5_6_worm.png
(worm displacements), fig7_bearing_theta_gy.png (bronze vs cast-iron wheel, angular
displacement of the wheel bearing about Y), fig8_9_friction.png (rotation amplitudes of
theta_wy and theta_gx against mu, both wheels), fig8_9_friction_steady.png and
operating_period.png (the operating state), fig_contact_loss.png (the friction sweep with
contact="one_sided": peaks, peak impact load and the fraction of time the flanks are apart,
start-up and operating state, against the linear mesh) and claims.json (every number of
the tables). Every amplitude is the peak of the vibration about the static equilibrium after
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
from wormjax._app import output
from wormjax._app import plots

# startup: (t_end, settle_time) of the runs from rest compared with the operating state
FULL = dict(t_end=2.0, dt=5e-6, settle_time=0.5, mus=(0.05, 0.055, 0.06, 0.065, 0.07, 0.075, 0.08),
            claim_mus=(0.05, 0.06, 0.07, 0.08), startup=((2.0, 0.5), (20.0, 19.5), (100.0, 99.5)),
            warmup_periods=wormjax._defaults.WARMUP_PERIODS, backlash_point=("bronze", 0.08))
SMOKE = dict(t_end=0.05, dt=1e-5, settle_time=0.0125, mus=(0.05, 0.065, 0.08), claim_mus=(0.05, 0.08),
             startup=((0.05, 0.0125), (0.1, 0.0875), (0.2, 0.1875)), warmup_periods=20,
             backlash_point=("bronze", 0.08))
WHEELS = ("bronze", "cast_iron")
VARIANTS = (("consistent", True), ("consistent", False), ("paper", True), ("paper", False))
HISTORY_SAMPLE = 1e-4  # s
OWN_OUTPUTS = ("report.md", "claims.json", "fig5_6_worm.png", "fig7_bearing_theta_gy.png", "fig8_9_friction.png",
               "fig8_9_friction_steady.png", "operating_period.png", "fig_contact_loss.png", "manifest.json")
RESPONSES = ("transient", "steady")
PEAK_DOFS = ("theta_wy", "theta_gx", "theta_gy")


def undamped(params):
    return params.replace(rayleigh_alpha=0.0, rayleigh_beta=0.0, mesh_damping_ratio=0.0)


def case(wheel, mu, damped=True):
    p = wormjax.paper_preset(wheel=wheel).replace(mu=mu)
    return p if damped else undamped(p)


def run(params, s, formulation="consistent", history=False, contact="linear"):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return wormjax.simulate(params, t_end=s["t_end"], dt=s["dt"], settle_time=s["settle_time"],
                                formulation=formulation, contact=contact, history=history,
                                every=max(1, int(round(HISTORY_SAMPLE / s["dt"]))))


def peaks(params, s, formulation="consistent"):
    r = run(params, s, formulation)
    return {d: float(r.peak(d)) for d in PEAK_DOFS}, float(r.floquet.radius)


def steady(params, s, formulation="consistent", contact="linear"):
    """The operating state (one mesh period of the periodic orbit, or k periods of a
    subharmonic one with a contact law) at the study's step."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if contact == "linear":
            return wormjax.steady_state(params, dt=s["dt"], formulation=formulation)
        return wormjax.steady_state(params, dt=s["dt"], formulation=formulation, contact=contact,
                                    warmup_periods=s["warmup_periods"])


def steady_peaks(params, s, formulation="consistent"):
    """Peaks of the operating state (NaN where the set is Floquet-unstable) and its radius."""
    r = steady(params, s, formulation)
    return {d: float(r.peak(d)) for d in PEAK_DOFS}, float(r.floquet.radius)


MEASURES = {"transient": peaks, "steady": steady_peaks}


def contact_row(r, mu):
    """Peaks of a contact-law response (start-up after the settling time, or the orbit):
    the claims' DOFs, the mesh loads (F_n max is the peak impact load), the smallest drive
    flank compression delta, and the fraction of the samples with the flanks apart."""
    names = r.channels.names
    mean = lambda name: float(r.channels.mean[..., names.index(name)])
    fn_min, fn_max = (float(x) for x in r.extremes("F_n"))
    return dict(mu=mu, F_n_min=fn_min, F_n_max=fn_max, F_back_max=float(r.extremes("F_back")[1]),
                delta_min=float(r.extremes("delta")[0]), separated=mean("separated"),
                **{d: float(r.peak(d)) for d in PEAK_DOFS})


def contact_startup(params, s, contact="one_sided"):
    """A run from rest over the study's horizon with a contact law, reduced after settle_time."""
    return contact_row(run(params, s, contact=contact), float(params.mu))


def contact_steady(params, s, contact="one_sided"):
    """The operating state with a contact law: its row, orbit length (0: none found) and
    Floquet radius (NaN peaks where no stable orbit was found)."""
    r = steady(params, s, contact=contact)
    return dict(contact_row(r, float(params.mu)), orbit_periods=int(r.orbit_periods),
                radius=float(r.floquet.radius), closure=float(r.closure),
                ok=bool(r.orbit_periods > 0 and r.floquet.radius <= 1.0 + 1e-9), warnings=list(r.warnings))


def contact_figure(s, linear, linear_steady, startup, operating):
    """Peaks, peak mesh load and the flanks-apart fraction against mu: start-up (left) and
    operating state (right), bronze and cast iron, linear (dashed) and one-sided (solid)."""
    import matplotlib.pyplot as plt

    x = np.asarray(s["mus"], dtype=float)
    rows = (("theta_wy", "peak theta_wy [rad]"), ("theta_gx", "peak theta_gx [rad]"),
            ("F_n_max", "max F_n [N] (impact load)"), ("separated", "flanks apart [fraction]"))
    fig, axes = plt.subplots(len(rows), 2, figsize=(10, 9.6), sharex=True)
    columns = ((linear, startup, f"start-up: {s['t_end']:g} s from rest, after {s['settle_time']:g} s"),
               (linear_steady, operating, "operating state (periodic orbit)"))
    for col, (lin, one, title) in enumerate(columns):
        for i, wheel in enumerate(WHEELS):
            color = f"C{i}"
            radius = np.array([row["radius"] for row in lin[wheel]])
            bad = radius > 1.0
            for ax, (key, label) in zip(axes[:, col], rows):
                if key != "separated":
                    y = np.array([row[key] for row in lin[wheel]], dtype=float)
                    ax.plot(x, y, "--", color=color, lw=0.9, label=f"{wheel}, linear")
                    ax.plot(x[~bad], y[~bad], "s", color=color, ms=3.5)
                    ax.plot(x[bad], y[bad], "s", mfc="none", color=color, ms=6)
                y = np.array([row[key] for row in one[wheel]], dtype=float)
                ax.plot(x, y, "-o", color=color, lw=1.2, ms=4, label=f"{wheel}, one_sided")
        for ax, (key, label) in zip(axes[:, col], rows):
            bronze_bad = [row["mu"] for row in lin["bronze"] if row["radius"] > 1.0]
            if bronze_bad:
                ax.axvspan(min(bronze_bad) - 0.0025, max(bronze_bad) + 0.0025, color="0.9", zorder=0)
            if key != "separated":
                ax.set_yscale("log")
            ax.set_ylabel(label, fontsize=8)
            ax.grid(alpha=0.3)
        axes[0, col].set_title(title, fontsize=9)
        axes[-1, col].set_xlabel("friction coefficient mu [-]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Contact loss against mu: one-sided contact (solid) and the linear mesh (dashed, squares; hollow: "
                 "Floquet radius > 1)\ngrey band: the bronze linear drive is parametrically unstable and has no "
                 "operating state", fontsize=9)
    fig.tight_layout()
    return fig


def fmt(x, radius=None):
    if np.isfinite(x):
        text = f"{x:.4g}"
    else:
        text = "NaN" if np.isnan(x) else "overflow"
    return text if radius is None or not np.isfinite(radius) else f"{text} (r={radius:.7g})"


def deviation(values):
    """max(theta_gx(mu)) / theta_gx(mu = 0.08), mu the last entry."""
    v = np.asarray(values, dtype=float)
    return float(np.max(v) / v[-1])


def claims_for(formulation, damped, s, log, response="transient"):
    """Numbers and verdicts of claims (a)-(c) for one variant of the model, from the runs
    from rest (``response="transient"``) or the operating state (``"steady"``)."""
    mus = s["claim_mus"]
    measure = MEASURES[response]
    data = {}
    for wheel in WHEELS:
        rows = []
        for mu in mus:
            pk, radius = measure(case(wheel, mu, damped), s, formulation)
            rows.append(dict(mu=mu, radius=radius, **pk))
            log(f"  {response:9s} {formulation:10s} damped={damped!s:5s} {wheel:9s} mu={mu:.4g}: theta_gx {pk['theta_gx']:.4g} "
                f"theta_gy {pk['theta_gy']:.4g} r={radius:.7g}")
        data[wheel] = rows
    return verdicts(data, mus, response), data


def verdicts(data, mus, response):
    """Claims (a)-(c) from the rows of each wheel over ``mus`` (one row per mu with the peaks
    of PEAK_DOFS, ``radius`` and ``ok``: whether the set's value is meaningful, by default
    radius < 1; a radius of None is not shown)."""
    b, c = data["bronze"], data["cast_iron"]
    ok = lambda row: bool(row["ok"] if "ok" in row else row["radius"] < 1)
    radius = lambda row: "n/a" if row["radius"] is None else f"{row['radius']:.7g}"
    out = []
    # (a) at the lowest mu of the list (the preset's mu = 0.05)
    stable = ok(b[0]) and ok(c[0])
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
                        stable=bool(all(ok(r) for r in rows)),
                        radii=", ".join(radius(r) for r in rows)))
    db = deviation([r["theta_gx"] for r in b])
    dc = deviation([r["theta_gx"] for r in c])
    out.append(dict(claim="c", what="deviation max(theta_gx)/theta_gx(0.08): cast iron < bronze",
                    bronze=fmt(db), cast_iron=fmt(dc), holds=bool(dc < db),
                    stable=bool(all(ok(r) for r in b + c)),
                    radii="bronze " + ", ".join(radius(r) for r in b)
                          + "; cast iron " + ", ".join(radius(r) for r in c)))
    finite = lambda rows, dofs: bool(all(np.isfinite(r[d]) for r in rows for d in dofs))
    out[0]["defined"] = finite([b[0], c[0]], ("theta_gy",))
    out[1]["defined"] = finite(b, ("theta_wy", "theta_gx"))
    out[2]["defined"] = finite(c, ("theta_wy", "theta_gx"))
    out[3]["defined"] = finite(b + c, ("theta_gx",))
    for row in out:
        row.setdefault("radii", f"bronze {radius(b[0])}, cast iron {radius(c[0])}")
        row["response"] = response
    return out


def lower_amplitude(data, response):
    """Fig 9's reading of claim (c): the cast-iron wheel's theta_gx below the bronze one's at
    every mu of the rows."""
    b, c = data["bronze"], data["cast_iron"]
    ratios = [rc["theta_gx"] / rb["theta_gx"] for rb, rc in zip(b, c)]
    return dict(claim="c", what="theta_gx at every mu: cast iron < bronze (Fig 9's lower amplitudes)",
                bronze="", cast_iron=f"cast iron / bronze {fmt(min(ratios))} .. {fmt(max(ratios))}",
                holds=bool(all(x < 1 for x in ratios)),
                stable=bool(all(r["ok"] for r in b + c)),
                defined=bool(all(np.isfinite(x) for x in ratios)), response=response,
                radii="bronze " + ", ".join("n/a" if r["radius"] is None else f"{r['radius']:.7g}" for r in b)
                      + "; cast iron " + ", ".join("n/a" if r["radius"] is None else f"{r['radius']:.7g}" for r in c))


def pct(x):
    return f"{100 * x:.1f} %" if np.isfinite(x) else "NaN"


def contact_report(s, linear, linear_steady, startup, operating, claims, backlash):
    """The report's contact-loss section (markdown lines)."""
    lines = ["", "## Contact loss: flanks that separate (contact = one_sided)", "",
             "The paper's linear mesh pulls on the teeth when their compression goes negative. The same friction "
             "sweep with `contact=\"one_sided\"` (consistent mesh, default damping): the flank carries no load while "
             "its spring-damper would pull (docs/model.md section 10). **Start-up**: "
             f"`simulate(..., contact=\"one_sided\")`, {s['t_end']:g} s from rest, reduced over t >= "
             f"{s['settle_time']:g} s. **Operating state**: `steady_state(..., contact=\"one_sided\")`, Newton "
             "shooting from the linear orbit, else after "
             f"{s['warmup_periods']} mesh periods of stepping, orbits of 1 to {wormjax._defaults.MAX_ORBIT_PERIODS} "
             "periods; 'orbit' is its length in mesh periods (0: no stable orbit found, NaN values), r its Floquet "
             "radius. 'apart' is the fraction of the samples (after the settling time; over the orbit) with the "
             "flanks apart, max F_n the peak impact load, 'linear r' the linear drive's radius (its start-up "
             "peaks beside it are an exponential growth where r > 1, and it has no operating state there). "
             "`fig_contact_loss.png` draws both against mu.", "",
             "### Start-up, one-sided contact", "",
             "| wheel | mu | linear r | peak theta_wy [rad] | peak theta_gx [rad] | peak theta_gy [rad] | "
             "max F_n [N] | apart | linear: peak theta_gx [rad] | linear: F_n min .. max [N] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for wheel in WHEELS:
        for row, lin in zip(startup[wheel], linear[wheel]):
            lines.append(f"| {wheel} | {row['mu']:.4g} | {lin['radius']:.6g} | {fmt(row['theta_wy'])} | "
                         f"{fmt(row['theta_gx'])} | {fmt(row['theta_gy'])} | {fmt(row['F_n_max'])} | "
                         f"{pct(row['separated'])} | {fmt(lin['theta_gx'])} | {fmt(lin['F_n_min'])} .. "
                         f"{fmt(lin['F_n_max'])} |")
    lines += ["", "### Operating state, one-sided contact", "",
              "| wheel | mu | linear r | orbit | r | closure | peak theta_wy [rad] | peak theta_gx [rad] | "
              "peak theta_gy [rad] | F_n min .. max [N] | apart | linear: peak theta_gx [rad] |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for wheel in WHEELS:
        for row, lin in zip(operating[wheel], linear_steady[wheel]):
            lines.append(f"| {wheel} | {row['mu']:.4g} | {lin['radius']:.6g} | {row['orbit_periods']} | "
                         f"{row['radius']:.7g} | {row['closure']:.2g} | {fmt(row['theta_wy'])} | "
                         f"{fmt(row['theta_gx'])} | {fmt(row['theta_gy'])} | {fmt(row['F_n_min'])} .. "
                         f"{fmt(row['F_n_max'])} | {pct(row['separated'])} | {fmt(lin['theta_gx'])} |")
    lines += ["", f"### Claims under contact loss (one-sided contact, mu in {list(s['claim_mus'])})", "",
              "'all defined': every value is meaningful: bounded for the start-up, a stable orbit found for the "
              "operating state (r: the orbits' Floquet radii).", "",
              "| response | claim | what | bronze | cast iron | holds | all defined | Floquet radii |",
              "|---|---|---|---|---|---|---|---|"]
    for c in claims:
        verdict = ("yes" if c["holds"] else "no") if c["defined"] else "n/a"
        response = "start-up" if c["response"] == "transient" else "operating state"
        lines.append(f"| {response} | ({c['claim']}) | {c['what']} | {c['bronze']} | {c['cast_iron']} | {verdict} | "
                     f"{'yes' if c['stable'] else 'no'} | {c['radii']} |")
    b = backlash
    lines += ["", f"### Backlash: is the back flank reached? ({b['wheel']}, mu = {b['mu']:g})", "",
              f"`contact=\"backlash\"` with the preset's backlash {b['backlash'] * 1e3:.4g} mm (ISO/TR 10064-2 "
              "minimum, along the normal). F_back is the back flank's normal load; delta min the smallest "
              "compression of the drive flank (negative: the gap opened along its normal); the last column the "
              "largest relative difference of the peaks and max F_n from the one-sided drive over the same "
              "window (the start-up from t = 0 here, both laws).", "",
              "| response | max F_back [N] | delta min [um] | max F_n [N] | peak theta_gx [rad] | apart | "
              "difference to one_sided |", "|---|---|---|---|---|---|---|"]
    for key, name in (("startup", f"start-up, whole run 0 .. {s['t_end']:g} s"), ("steady", "operating state")):
        row = b[key]
        extra = f" (orbit {row['orbit_periods']}, r = {row['radius']:.7g})" if key == "steady" else ""
        lines.append(f"| {name}{extra} | {fmt(row['F_back_max'])} | {fmt(row['delta_min'] * 1e6)} | "
                     f"{fmt(row['F_n_max'])} | {fmt(row['theta_gx'])} | {pct(row['separated'])} | "
                     f"{row['max_rel_diff_to_one_sided']:.2g} |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/paper_reproduction",
                    help="results folder (docs/figures for the README's figures); one that holds only this "
                         "study's own outputs is replaced")
    ap.add_argument("--smoke", action="store_true", help="short horizon and few points (CI)")
    ap.add_argument("--overwrite", action="store_true", help="replace a folder that holds other files too")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    return output.run_in_results_folder(_study, args, argv, "studies/paper_reproduction.py", replaces=OWN_OUTPUTS)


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
            rr = run(case(wheel, mu), s)
            fn_min, fn_max = (float(x) for x in rr.extremes("F_n"))
            sweep[wheel].append(dict(mu=mu, radius=float(rr.floquet.radius), F_n_min=fn_min, F_n_max=fn_max,
                                     **{d: float(rr.peak(d)) for d in PEAK_DOFS}))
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

    # The same friction sweep in the operating state (periodic orbit; NaN where unstable)
    sweep_steady = {wheel: [] for wheel in WHEELS}
    for wheel in WHEELS:
        for mu in s["mus"]:
            rs = steady(case(wheel, mu), s)
            fn_min, fn_max = (float(x) for x in rs.extremes("F_n"))
            sweep_steady[wheel].append(dict(mu=mu, radius=float(rs.floquet.radius), F_n_min=fn_min, F_n_max=fn_max,
                                            **{d: float(rs.peak(d)) for d in PEAK_DOFS}))
    curves = {f"peak {d} [rad]": {w: [row[d] for row in sweep_steady[w]] for w in WHEELS}
              for d in ("theta_wy", "theta_gx")}
    curves["Floquet radius [-]"] = {w: [row["radius"] for row in sweep_steady[w]] for w in WHEELS}
    fig = plots.sweep_curves(s["mus"], curves, xlabel="friction coefficient mu [-]",
                             stability={w: [row["radius"] for row in sweep_steady[w]] for w in WHEELS},
                             title="Figs 8-9, operating state: peaks over one period of the orbit", logy=True)
    folder.write_figure("fig8_9_friction_steady.png", fig)
    plots.close(fig)
    dev_steady = {w: deviation([row["theta_gx"] for row in sweep_steady[w]]) for w in WHEELS}
    log(f"figs 8-9 operating state done ({time.monotonic() - t0:.0f} s)")

    # One mesh period of the operating state, bronze vs cast iron (the counterpart of Fig 7)
    period = {wheel: steady(wormjax.paper_preset(wheel=wheel), s) for wheel in WHEELS}
    fig, axes = plt.subplots(3, 1, figsize=(8, 6.4), sharex=True)
    for ax, name, unit in zip(axes, ("theta_wy", "theta_gy", "F_n"), ("rad", "rad", "N")):
        for wheel, rs in period.items():
            ax.plot(np.asarray(rs.t) * 1e3, np.asarray(rs.channel(name)), lw=0.8,
                    label=f"{wheel} (r={rs.floquet.radius:.7g})")
        ax.set_ylabel(f"{name} [{unit}]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("t within the mesh period [ms]")
    fig.suptitle("Operating state: one mesh period of the periodic orbit (paper preset, mu = "
                 f"{float(base.mu)}, dt = {s['dt']} s)", fontsize=9)
    fig.tight_layout()
    folder.write_figure("operating_period.png", fig)
    plots.close(fig)
    operating = {wheel: dict(radius=float(rs.floquet.radius), closure=float(rs.closure),
                             F_n_min=float(rs.extremes("F_n")[0]), F_n_max=float(rs.extremes("F_n")[1]),
                             **{d: float(rs.peak(d)) for d in PEAK_DOFS}) for wheel, rs in period.items()}

    # Start-up against operating state, paper preset: runs from rest of growing length
    startup = []
    for t_end, settle in s["startup"]:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rr = wormjax.simulate(base, t_end=t_end, dt=s["dt"], settle_time=settle, history=False)
        startup.append(dict(run=f"{t_end:g} s from rest, peaks over t >= {settle:g} s", t_end=t_end,
                            settle_time=settle, theta_wy=float(rr.peak("theta_wy")),
                            theta_gy=float(rr.peak("theta_gy")), F_n_min=float(rr.extremes("F_n")[0]),
                            F_n_max=float(rr.extremes("F_n")[1]), radius=float(rr.floquet.radius)))
        log(f"start-up run of {t_end:g} s done ({time.monotonic() - t0:.0f} s)")
    ob = operating["bronze"]
    startup.append(dict(run="periodic orbit (steady_state)", t_end=None, settle_time=None, theta_wy=ob["theta_wy"],
                        theta_gy=ob["theta_gy"], F_n_min=ob["F_n_min"], F_n_max=ob["F_n_max"], radius=ob["radius"]))

    # Claims (a)-(c) under both formulations, with and without damping, from rest and in operation
    claims, claims_steady = [], []
    for response, target in (("transient", claims), ("steady", claims_steady)):
        for formulation, damped in VARIANTS:
            rows, _ = claims_for(formulation, damped, s, log, response=response)
            for row in rows:
                target.append(dict(formulation=formulation, damping="default" if damped else "off", **row))

    # Contact loss: the same friction sweep with flanks that separate (contact="one_sided"),
    # from rest over the study's horizon and in the operating state; one backlash point
    contact_startup_rows = {wheel: [] for wheel in WHEELS}
    contact_steady_rows = {wheel: [] for wheel in WHEELS}
    for wheel in WHEELS:
        for mu in s["mus"]:
            contact_startup_rows[wheel].append(contact_startup(case(wheel, mu), s))
            row = contact_steady(case(wheel, mu), s)
            contact_steady_rows[wheel].append(row)
            up = contact_startup_rows[wheel][-1]
            log(f"  contact   {wheel:9s} mu={mu:.4g}: start-up theta_gx {up['theta_gx']:.4g} apart "
                f"{up['separated']:.3f}; orbit of {row['orbit_periods']} period(s), r={row['radius']:.7g}, "
                f"theta_gx {row['theta_gx']:.4g}, apart {row['separated']:.3f}")
        log(f"contact loss {wheel} done ({time.monotonic() - t0:.0f} s)")
    fig = contact_figure(s, sweep, sweep_steady, contact_startup_rows, contact_steady_rows)
    folder.write_figure("fig_contact_loss.png", fig)
    plots.close(fig)
    pick = lambda rows: {w: [r for r in rows[w] if r["mu"] in s["claim_mus"]] for w in WHEELS}
    claims_contact = []
    startup_claim_rows = {w: [dict(r, radius=None, ok=bool(all(np.isfinite(r[d]) for d in PEAK_DOFS)))
                              for r in rows] for w, rows in pick(contact_startup_rows).items()}
    for response, data in (("transient", startup_claim_rows), ("steady", pick(contact_steady_rows))):
        for row in verdicts(data, s["claim_mus"], response) + [lower_amplitude(data, response)]:
            claims_contact.append(dict(formulation="consistent", damping="default", contact="one_sided", **row))
    # the back flank over the whole start-up (from t = 0) and in operation
    bw, bmu = s["backlash_point"]
    whole = dict(s, settle_time=0.0)
    backlash = dict(wheel=bw, mu=bmu, backlash=float(case(bw, bmu).backlash),
                    startup=contact_startup(case(bw, bmu), whole, contact="backlash"),
                    steady=contact_steady(case(bw, bmu), s, contact="backlash"))
    one = dict(startup=contact_startup(case(bw, bmu), whole),
               steady=next(r for r in contact_steady_rows[bw] if r["mu"] == bmu))
    for key in ("startup", "steady"):
        backlash[key]["max_rel_diff_to_one_sided"] = max(
            abs(backlash[key][d] - one[key][d]) / abs(one[key][d]) for d in PEAK_DOFS + ("F_n_max",))
    log(f"backlash point done ({time.monotonic() - t0:.0f} s)")
    f_torsion = float(wormjax.modes(base).states["mean"].frequencies[1])
    period_s = period["bronze"].n_steps * period["bronze"].dt
    tau = -period_s / np.log(ob["radius"])
    elapsed = time.monotonic() - t0

    mode = "smoke (short horizon: numbers are not the study's)" if args.smoke else "full"
    lines = [
        "# Paper reproduction: Figs 5-9, claims (a)-(c), contact loss", "",
        f"Command: `python studies/paper_reproduction.py{' --smoke' if args.smoke else ''} --out {args.out}` "
        f"({mode}; {elapsed:.0f} s).", "",
        "Two questions, two responses. **Start-up** (the paper's figures): a run of "
        f"{s['t_end']:g} s from rest in the static equilibrium, peaks after {s['settle_time']:g} s. It carries the "
        f"start-up transient, which at the paper preset decays slowly: the slowest elastic decay, -T / ln r "
        f"with T = {period_s:g} s the mesh period, has the time constant {tau:.3g} s (the first torsional mode, "
        f"{f_torsion:.3g} Hz at the mean mesh stiffness). "
        "**Operating state**: the periodic steady state of the same discretised drive under its constant load, "
        "one mesh period of the orbit the time stepping converges to (`wormjax.steady_state`, the default "
        "design metric of sweeps, sensitivities and tuning). A Floquet-unstable set (r > 1) has no operating "
        "state: its values are NaN, beside its radius. `fig5_6_worm.png`, `fig7_bearing_theta_gy.png` and "
        "`fig8_9_friction.png` answer the start-up question; `fig8_9_friction_steady.png` and "
        "`operating_period.png` the operating one.", "",
        f"Settings: t_end = {s['t_end']} s, dt = {s['dt']} s, peaks after settle_time = {s['settle_time']} s, "
        "vibration about the static equilibrium (rigid rotation removed). `r` is the Floquet radius of the "
        "discretised system over one mesh period; r > 1 means parametrically unstable and the peak is then "
        "only the size an exponential growth reached within the horizon. Damping 'default' is the preset's "
        "(Rayleigh beta 1e-6 s, mesh damping ratio 0.05); 'off' sets rayleigh_beta = mesh_damping_ratio = 0.", "",
        "## Start-up and operating state", "",
        f"Paper preset (bronze, mu = {float(base.mu)}, default damping), dt = {s['dt']} s, runs with "
        "history=False; peaks of the vibration about the static equilibrium, F_n the normal mesh load "
        "(F_n < 0 would mean the flanks separate).", "",
        "| run | peak theta_wy [rad] | peak theta_gy [rad] | F_n min [N] | F_n max [N] | / orbit (theta_wy, theta_gy) |",
        "|---|---|---|---|---|---|",
    ]
    for row in startup:
        lines.append(f"| {row['run']} | {row['theta_wy']:.4g} | {row['theta_gy']:.4g} | {row['F_n_min']:.4g} | "
                     f"{row['F_n_max']:.4g} | {row['theta_wy'] / ob['theta_wy']:.3f}, "
                     f"{row['theta_gy'] / ob['theta_gy']:.3f} |")
    lines += ["", f"Floquet radius {ob['radius']:.7g}; closure of the orbit over one period {ob['closure']:.2g} "
              "(relative).", "",
              "## Figures", "",
        "- `fig5_6_worm.png` (start-up): worm displacements x1, y1, z1 and rotation theta_wy (bronze, mu = 0.05); "
        + ", ".join(f"peak {d} = {v:.4g}" for d, v in worm_peaks.items()) + f"; r = {r.floquet.radius:.6g}.",
        f"- `fig7_bearing_theta_gy.png` (start-up): theta_gy, bronze peak {peaks7['bronze']:.4g} rad "
        f"(r = {radii7['bronze']:.6g}), cast iron {peaks7['cast_iron']:.4g} rad (r = {radii7['cast_iron']:.6g}).",
        f"- `operating_period.png` (operating state): one mesh period of theta_wy, theta_gy and F_n; theta_gy "
        f"bronze {operating['bronze']['theta_gy']:.4g} rad, cast iron {operating['cast_iron']['theta_gy']:.4g} rad; "
        f"F_n from {operating['bronze']['F_n_min']:.4g} to {operating['bronze']['F_n_max']:.4g} N (bronze), "
        f"{operating['cast_iron']['F_n_min']:.4g} to {operating['cast_iron']['F_n_max']:.4g} N (cast iron).",
        "- `fig8_9_friction.png` (start-up): peak theta_wy and theta_gx against mu for both wheels; hollow "
        "markers are Floquet-unstable points.",
        "- `fig8_9_friction_steady.png` (operating state): the same against mu; unstable points have no "
        "operating state and no value (hollow markers on the radius panel).",
        "- `fig_contact_loss.png` (contact loss): peaks of theta_wy and theta_gx, the peak impact load max F_n "
        "and the fraction of time the flanks are apart against mu, start-up and operating state, linear mesh "
        "against one-sided contact (section 'Contact loss').", "",
        "| wheel | mu | peak theta_wy [rad] | peak theta_gx [rad] | peak theta_gy [rad] | Floquet radius |",
        "|---|---|---|---|---|---|",
    ]
    for wheel in WHEELS:
        for row in sweep[wheel]:
            lines.append(f"| {wheel} | {row['mu']:.4g} | {fmt(row['theta_wy'])} | {fmt(row['theta_gx'])} | "
                         f"{fmt(row['theta_gy'])} | {row['radius']:.6g} |")
    lines += ["", "Deviation max(theta_gx(mu)) / theta_gx(mu = 0.08) over the sweep: "
              + ", ".join(f"{w} {v:.4g}" for w, v in dev.items()) + ".", "",
              "Operating state over the same sweep:", "",
              "| wheel | mu | peak theta_wy [rad] | peak theta_gx [rad] | peak theta_gy [rad] | F_n min [N] | "
              "F_n max [N] | Floquet radius |",
              "|---|---|---|---|---|---|---|---|"]
    for wheel in WHEELS:
        for row in sweep_steady[wheel]:
            lines.append(f"| {wheel} | {row['mu']:.4g} | {fmt(row['theta_wy'])} | {fmt(row['theta_gx'])} | "
                         f"{fmt(row['theta_gy'])} | {fmt(row['F_n_min'])} | {fmt(row['F_n_max'])} | "
                         f"{row['radius']:.6g} |")
    lines += ["", "Deviation max(theta_gx(mu)) / theta_gx(mu = 0.08), operating state: "
              + ", ".join(f"{w} {fmt(v)}" for w, v in dev_steady.items()) + ".", "",
              "## Claims of the paper", "",
              f"Claims over mu in {list(s['claim_mus'])}. 'holds' compares the numbers as they come out; "
              "'all stable' says whether every parameter set involved has r < 1 (if not, the comparison is not "
              "meaningful).", "",
              f"### As the paper: {s['t_end']:g} s from rest, peaks after {s['settle_time']:g} s", "",
              "| formulation | damping | claim | what | bronze | cast iron | holds | all stable | Floquet radii |",
              "|---|---|---|---|---|---|---|---|---|"]
    for c in claims:
        lines.append(f"| {c['formulation']} | {c['damping']} | ({c['claim']}) | {c['what']} | {c['bronze']} | "
                     f"{c['cast_iron']} | {'yes' if c['holds'] else 'no'} | {'yes' if c['stable'] else 'no'} | "
                     f"{c['radii']} |")
    lines += ["", "### In the operating state: one period of the periodic orbit", "",
              "Same parameter sets; an unstable set has no operating state (NaN beside its radius), and a claim "
              "that needs one has no verdict ('n/a').", "",
              "| formulation | damping | claim | what | bronze | cast iron | holds | all stable | Floquet radii |",
              "|---|---|---|---|---|---|---|---|---|"]
    for c in claims_steady:
        verdict = ("yes" if c["holds"] else "no") if c["defined"] else "n/a"
        lines.append(f"| {c['formulation']} | {c['damping']} | ({c['claim']}) | {c['what']} | {c['bronze']} | "
                     f"{c['cast_iron']} | {verdict} | {'yes' if c['stable'] else 'no'} | {c['radii']} |")
    lines += contact_report(s, sweep, sweep_steady, contact_startup_rows, contact_steady_rows, claims_contact,
                            backlash)
    folder.write_json("claims.json", dict(settings={k: list(v) if isinstance(v, tuple) else v for k, v in s.items()},
                                          claims=claims, claims_steady=claims_steady, friction_sweep=sweep,
                                          friction_sweep_steady=sweep_steady, deviation=dev,
                                          contact_loss=dict(contact="one_sided", startup=contact_startup_rows,
                                                            steady=contact_steady_rows, claims=claims_contact,
                                                            backlash=backlash),
                                          deviation_steady=dev_steady, startup=startup, operating=operating,
                                          fig7=dict(peaks=peaks7, radii=radii7), worm_peaks=worm_peaks,
                                          floquet_radius_preset=float(r.floquet.radius),
                                          first_torsional_mode_hz=f_torsion, slowest_decay_time_constant_s=tau))
    folder.write_text("report.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(output.script_exit(main, "paper_reproduction.py"))
