"""Sensitivities of peak amplitudes to friction and stiffnesses at the paper point:
reverse-mode gradients through the whole Newmark run against central finite differences.

    python studies/sensitivity.py --out results/sensitivity
    python studies/sensitivity.py --smoke --out /tmp/sens

Reports normalised sensitivities d log(peak) / d log(p) = (p / peak) d peak / d p of the
exact peaks (after the settling time) of theta_gx (wheel rotation), theta_wy (worm
rotation) and theta_gy (wheel bearing angle about Y), ranked by size, with the relative
finite-difference step ``FD_STEP``. Writes report.md, sensitivity.json and one ranked bar
chart per peak.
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
from wormjax import output, plots

FULL = dict(t_end=2.0, dt=5e-6, settle_time=0.5,
            params=("mu", "k_w", "k_g", "k_wy", "k_gx", "k_x1", "k_y1", "k_z1", "k_x2", "k_y2", "k_z2",
                    "k_wx", "k_wz", "k_gy", "k_gz"))
SMOKE = dict(t_end=0.05, dt=1e-5, settle_time=0.0125, params=("mu", "k_w", "k_g", "k_wy"))
DOFS = ("theta_gx", "theta_wy", "theta_gy")
FD_STEP = 1e-4  # relative


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/sensitivity")
    ap.add_argument("--smoke", action="store_true")
    ap.add_argument("--overwrite", action="store_true")
    args = ap.parse_args(argv)
    folder = output.prepare_results_folder(args.out, overwrite=args.overwrite, option="--out")
    with folder:
        status = _study(args, folder)
        folder.commit(command=["python", f"studies/sensitivity.py", *(sys.argv[1:] if argv is None else argv)],
                      wormjax_version=wormjax.__version__)
    return status


def _study(args, folder) -> int:
    s = SMOKE if args.smoke else FULL
    names = s["params"]
    base = wormjax.paper_preset()
    x0 = jnp.array([float(getattr(base, n)) for n in names])
    t0 = time.monotonic()

    def peaks(x):
        p = base.replace(**{n: x[i] for i, n in enumerate(names)})
        r = wormjax.simulate(p, t_end=s["t_end"], dt=s["dt"], settle_time=s["settle_time"], history=False,
                             floquet=False)
        return jnp.stack([r.peak(d) for d in DOFS])

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        y0 = np.asarray(peaks(x0))
        jac = np.asarray(jax.jacrev(peaks)(x0))  # (dofs, params)
        t_ad = time.monotonic() - t0
        fd = np.zeros_like(jac)
        f_peaks = jax.jit(peaks)
        for j in range(len(names)):
            h = FD_STEP * float(x0[j])
            up = np.asarray(f_peaks(x0.at[j].add(h)))
            down = np.asarray(f_peaks(x0.at[j].add(-h)))
            fd[:, j] = (up - down) / (2 * h)
        radius = float(wormjax.floquet_radius(base, s["dt"]))
    t_fd = time.monotonic() - t0 - t_ad
    scale = np.asarray(x0)[None, :] / y0[:, None]
    ad_n, fd_n = jac * scale, fd * scale
    lines = ["# Sensitivities of peak amplitudes at the paper point", "",
             f"Command: `python studies/sensitivity.py{' --smoke' if args.smoke else ''} --out {args.out}`; "
             f"t_end = {s['t_end']} s, dt = {s['dt']} s, settle_time = {s['settle_time']} s, paper preset "
             f"(bronze, mu = {float(base.mu)}), Floquet radius {radius:.6g}. Reverse-mode gradient "
             f"{t_ad:.0f} s (with compilation); finite differences (central, relative step {FD_STEP:g}) {t_fd:.0f} s.",
             "",
             "The peaks are maxima over the sampled steps, so a finite difference of one carries a noise "
             "floor (the step that attains the maximum can change between the two runs); where the finite "
             "difference of a normalised sensitivity is below about 1e-2 the two columns are expected to "
             "differ for that reason, not because of the gradient.", ""]
    for i, dof in enumerate(DOFS):
        order = np.argsort(-np.abs(ad_n[i]))
        lines += [f"## peak {dof} = {y0[i]:.5g}", "",
                  "| rank | parameter | d log peak / d log p (autodiff) | finite difference | rel. difference |",
                  "|---|---|---|---|---|"]
        for rank, j in enumerate(order, 1):
            rel = abs(ad_n[i, j] - fd_n[i, j]) / max(abs(fd_n[i, j]), 1e-12)
            lines.append(f"| {rank} | {names[j]} | {ad_n[i, j]:.5g} | {fd_n[i, j]:.5g} | {rel:.2g} |")
        lines.append("")
        fig = plots.sensitivity_bars(list(names), ad_n[i], fd_n[i], title=f"normalised sensitivity of peak {dof}")
        folder.write_figure(f"sensitivity_{dof}.png", fig)
        plots.close(fig)
        lines.append(f"Figure: `sensitivity_{dof}.png`.")
        lines.append("")
    folder.write_json("sensitivity.json", dict(settings=dict(s, params=list(names)), peaks=dict(zip(DOFS, y0)),
                                               floquet_radius=radius, autodiff=ad_n, finite_difference=fd_n,
                                               gradient=jac, fd_gradient=fd, parameters=list(names)))
    folder.write_text("report.md", "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(output.script_exit(main, "sensitivity.py"))
