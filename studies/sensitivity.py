"""Sensitivities of peak amplitudes to friction and stiffnesses at the paper point, in the
operating state (gradients through the implicit function theorem) and from rest (reverse
mode through the whole Newmark run), each against central finite differences.

    python studies/sensitivity.py --out results/sensitivity
    python studies/sensitivity.py --smoke --out /tmp/sens
    python studies/sensitivity.py --no-transient --out results/sensitivity_steady

Reports normalised sensitivities d log(peak) / d log(p) = (p / peak) d peak / d p of the
exact peaks of theta_gx (wheel rotation), theta_wy (worm rotation) and theta_gy (wheel
bearing angle about Y), ranked by size:

- operating state (``response="steady"``, the design metric): peaks over one mesh period
  of the periodic orbit of the discretised drive (:func:`wormjax.steady_state`); the
  gradient is one adjoint solve with the transposed fixed-point matrix per peak.
- start-up (``response="transient"``, unless ``--no-transient``): peaks after the
  settling time of a run from rest (the paper's 2 s horizon).

Finite differences are central with the relative step ``FD_STEP``; their noise is
estimated by repeating them with ``FD_STEP / 10`` (the column "FD spread" is the
difference of the two, in the same normalised units). Writes report.md,
sensitivity.json and one ranked bar chart per peak and response.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

import wormjax
from wormjax._design import metrics
from wormjax._app import output
from wormjax._app import plots

FULL = dict(t_end=2.0, dt=5e-6, settle_time=0.5,
            params=("mu", "k_w", "k_g", "k_wy", "k_gx", "k_x1", "k_y1", "k_z1", "k_x2", "k_y2", "k_z2",
                    "k_wx", "k_wz", "k_gy", "k_gz"))
SMOKE = dict(t_end=0.05, dt=1e-5, settle_time=0.0125, params=("mu", "k_w", "k_g", "k_wy"))
DOFS = ("theta_gx", "theta_wy", "theta_gy")
FD_STEP = 1e-4  # relative
FD_CHECK_STEP = FD_STEP / 10  # relative, for the noise estimate
RESPONSES = ("steady", "transient")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/sensitivity")
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--no-transient", action="store_true",
                    help="only the operating state (skip the runs from rest and their gradients)")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    return output.run_in_results_folder(_study, args, argv, "studies/sensitivity.py")


def peak_function(base, names, s, response):
    """x (the parameters named) -> the peaks of DOFS, for one response."""
    run = dict(response=response, dt=s["dt"])
    if response == "transient":
        run.update(t_end=s["t_end"], settle_time=s["settle_time"])

    def peaks(x):
        p = base.replace(**{n: x[i] for i, n in enumerate(names)})
        return jnp.stack(metrics.metrics(p, tuple(f"peak:{d}" for d in DOFS), **run))

    return peaks


def sensitivities(base, names, s, response):
    """Peaks, autodiff and finite-difference Jacobians (dofs x params), raw and normalised."""
    x0 = jnp.array([float(getattr(base, n)) for n in names])
    peaks = peak_function(base, names, s, response)
    t0 = time.monotonic()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        f_peaks = jax.jit(peaks)
        y0 = np.asarray(f_peaks(x0))
        jac = np.asarray(jax.jit(jax.jacrev(peaks))(x0))
        t_ad = time.monotonic() - t0

        def central(rel):
            out = np.zeros_like(jac)
            for j in range(len(names)):
                h = rel * float(x0[j])
                out[:, j] = (np.asarray(f_peaks(x0.at[j].add(h))) - np.asarray(f_peaks(x0.at[j].add(-h)))) / (2 * h)
            return out

        fd = central(FD_STEP)
        fd_check = central(FD_CHECK_STEP)
    t_fd = time.monotonic() - t0 - t_ad
    scale = np.asarray(x0)[None, :] / y0[:, None]
    return dict(peaks=y0, gradient=jac, fd_gradient=fd, autodiff=jac * scale, finite_difference=fd * scale,
                fd_spread=np.abs(fd - fd_check) * scale, seconds_autodiff=t_ad, seconds_fd=t_fd)


def _table(names, res, i):
    ad_n, fd_n, spread = res["autodiff"], res["finite_difference"], res["fd_spread"]
    lines = ["| rank | parameter | d log peak / d log p (autodiff) | finite difference | rel. difference | FD spread |",
             "|---|---|---|---|---|---|"]
    for rank, j in enumerate(np.argsort(-np.abs(ad_n[i])), 1):
        rel = abs(ad_n[i, j] - fd_n[i, j]) / max(abs(fd_n[i, j]), 1e-12)
        lines.append(f"| {rank} | {names[j]} | {ad_n[i, j]:.6g} | {fd_n[i, j]:.6g} | {rel:.2g} | {spread[i, j]:.2g} |")
    return lines


def _study(args, folder) -> int:
    s = SMOKE if args.smoke else FULL
    names = s["params"]
    base = wormjax.paper_preset()
    responses = ("steady",) if args.no_transient else RESPONSES
    results = {}
    for response in responses:
        results[response] = sensitivities(base, names, s, response)
        print(f"{response} done ({results[response]['seconds_autodiff'] + results[response]['seconds_fd']:.0f} s)",
              file=sys.stderr, flush=True)
    radius = float(wormjax.floquet_radius(base, dt=s["dt"]))
    period = 1.0 / float(wormjax._model.assembly.mesh_frequency(base))
    tau = -period / np.log(radius)
    flag = (" --smoke" if args.smoke else "") + (" --no-transient" if args.no_transient else "")
    lines = ["# Sensitivities of peak amplitudes at the paper point", "",
             f"Command: `python studies/sensitivity.py{flag} --out {args.out}`; paper preset (bronze, "
             f"mu = {float(base.mu)}), dt = {s['dt']} s, Floquet radius {radius:.7g}. Normalised sensitivities "
             "d log(peak) / d log(p), ranked by the size of the autodiff value. Finite differences: central, "
             f"relative step {FD_STEP:g}; 'FD spread' is |FD(step {FD_STEP:g}) - FD(step {FD_CHECK_STEP:g})| in "
             "the same units: an estimate of the finite differences' own error (truncation, round-off, and "
             "the sample attaining the maximum changing between the two runs), on the high side since the "
             "smaller step has ten times the round-off. Where an autodiff value differs from its finite "
             "difference by about the spread or less, the two agree to within what the finite difference "
             "can resolve.", "",
             "Two responses, two questions: the **operating state** (the periodic orbit, one mesh period; the "
             "design metric) and the **start-up** (a run from rest, as the paper's figures). At the paper preset "
             f"the start-up transient decays with the time constant -T / ln r = {tau:.3g} s (T = {period:g} s the "
             "mesh period), so the two rankings describe different things: how the drive runs, and how its start-up "
             "transient looks after the settling time.", ""]
    titles = {"steady": "Operating state (response=\"steady\": one period of the periodic orbit; gradients "
                        "through the implicit function theorem)",
              "transient": f"Start-up (response=\"transient\": {s['t_end']} s from rest, peaks after "
                           f"settle_time = {s['settle_time']} s; reverse mode through the run)"}
    for response, res in results.items():
        ad_n, fd_n, spread = res["autodiff"], res["finite_difference"], res["fd_spread"]
        lead = np.abs(fd_n) > 1e-2
        worst = float(np.max(np.abs(ad_n - fd_n)[lead] / np.abs(fd_n)[lead])) if lead.any() else float("nan")
        lines += [f"## {titles[response]}", "",
                  f"Autodiff Jacobian {res['seconds_autodiff']:.1f} s (with compilation), finite differences "
                  f"(two steps, {4 * len(names)} evaluations) {res['seconds_fd']:.1f} s. Largest relative "
                  f"difference autodiff vs finite difference where |FD| > 1e-2: {worst:.2g}; largest FD spread: "
                  f"{float(np.max(spread)):.2g}.", ""]
        suffix = "" if response == "steady" else "_transient"
        for i, dof in enumerate(DOFS):
            lines += [f"### peak {dof} = {res['peaks'][i]:.6g} rad", ""] + _table(names, res, i) + [""]
            fig = plots.sensitivity_bars(list(names), ad_n[i], fd_n[i],
                                         title=f"normalised sensitivity of peak {dof} ({response})")
            folder.write_figure(f"sensitivity{suffix}_{dof}.png", fig)
            plots.close(fig)
            lines += [f"Figure: `sensitivity{suffix}_{dof}.png`.", ""]
        res["worst_relative_difference"] = worst
    data = dict(settings=dict(s, params=list(names), fd_step=FD_STEP, fd_check_step=FD_CHECK_STEP),
                parameters=list(names), floquet_radius=radius, decay_time_constant_s=tau, dofs=list(DOFS),
                **{response: {k: v for k, v in res.items()} for response, res in results.items()})
    folder.write_json("sensitivity.json", data)
    folder.write_text("report.md", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(output.script_exit(main, "sensitivity.py"))
