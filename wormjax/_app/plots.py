"""Figures of runs, sweeps, modes, tuning and calibration (matplotlib, Agg backend).

Only the command line and the studies import this module; the core modules never do, so
the simulator works without a display and without matplotlib being imported. Every
function returns a ``matplotlib.figure.Figure``; write it with
:func:`wormjax._app.output.write_figure` (atomic) or ``ResultsFolder.write_figure``.
"""

from __future__ import annotations

import textwrap

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from wormjax._response.drive import CHANNEL_UNITS, VIBRATION_PREFIX  # noqa: E402


WIDE_RANGE = 10.0  # a log axis only where the positive values span more than this factor


def _unit(name: str) -> str:
    return CHANNEL_UNITS.get(name, CHANNEL_UNITS.get(VIBRATION_PREFIX + name, ""))


def title(fig, text: str, *, fontsize: float = 9) -> None:
    """The figure's title, wrapped to the figure's width (a character about 0.6 em wide),
    never inside ``name = value``."""
    width = max(20, int(fig.get_figwidth() * 72.0 / (0.6 * fontsize)))
    kept = textwrap.fill(text.replace(" = ", "\0=\0"), width).replace("\0", " ")
    fig.suptitle(kept, fontsize=fontsize)


def scale_y(ax, values, *, log: bool | None = None) -> None:
    """A log y axis where the finite values are positive and span more than ``WIDE_RANGE``
    (or where ``log`` says so), else a linear one with plain tick labels."""
    y = np.asarray(values, dtype=float).ravel()
    y = y[np.isfinite(y)]
    wide = bool(y.size) and bool(np.all(y > 0)) and y.max() / y.min() > WIDE_RANGE
    if wide if log is None else log:
        ax.set_yscale("log")
    else:
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useOffset=False)


def unstable_note(ax, floquet: dict) -> None:
    """Say above the panel that the run is Floquet-unstable (its vibration grows)."""
    ax.set_title(f"Floquet-unstable: radius {floquet['radius']:.6g} > 1, the vibration grows (no operating state)",
                 loc="left", fontsize=8, color="C3")


def time_histories(t, series: dict, *, title: str | None = None, settle_time: float | None = None,
                   envelopes: dict | None = None, floquet: dict | None = None):
    """One panel per entry of ``series`` (name -> (k,) history), against t (s); a dotted
    line, named in the legend, marks ``settle_time`` (peaks are taken after it).
    ``envelopes`` (name -> (min, max) histories): shaded, the extremes between samples.
    ``floquet`` (the run's Floquet report: radius, stable): an unstable run says so."""
    names = list(series)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 1.9 * len(names) + 0.6), sharex=True, squeeze=False)
    for ax, name in zip(axes[:, 0], names):
        if envelopes and name in envelopes:
            low, high = envelopes[name]
            ax.fill_between(np.asarray(t), np.asarray(low), np.asarray(high), color="C0", alpha=0.3, lw=0,
                            label="min-max between samples")
        ax.plot(np.asarray(t), np.asarray(series[name]), lw=0.6)
        ax.set_ylabel(f"{name}\n[{_unit(name)}]", fontsize=8)
        ax.grid(alpha=0.3)
        if settle_time:
            ax.axvline(settle_time, color="0.5", ls=":", lw=0.8, label=settle_label(settle_time))
    if settle_time or envelopes:
        axes[0, 0].legend(fontsize=7, loc="upper right")
    if floquet and not floquet.get("stable", True):
        unstable_note(axes[0, 0], floquet)
    axes[-1, 0].set_xlabel("t [s]")
    _finish(fig, title)
    return fig


def _finish(fig, text: str | None, fontsize: float = 9) -> None:
    if text:
        title(fig, text, fontsize=fontsize)
    fig.tight_layout()


def settle_label(settle_time: float) -> str:
    """Legend text of the dotted settling-time line."""
    return f"settle_time = {settle_time:g} s (peaks after it)"


def amplitude_spectrum(t, x):
    """(frequencies Hz, one-sided amplitude) of a uniformly sampled history (mean removed, Hann)."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    x = x - x.mean()
    window = np.hanning(len(x))
    spectrum = np.fft.rfft(x * window)
    amp = 2.0 * np.abs(spectrum) / window.sum()
    freqs = np.fft.rfftfreq(len(x), d=float(t[1] - t[0]))
    return freqs, amp


def spectra(t, series: dict, mesh_frequency: float, *, harmonics: int = 8, natural=None,
            title: str | None = None):
    """Amplitude spectra of ``series`` with the mesh-frequency harmonics k f_mesh marked
    (dashed) and, if given, natural frequencies (dotted, Hz)."""
    names = list(series)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 1.9 * len(names) + 0.6), sharex=True, squeeze=False)
    f_max = (harmonics + 0.5) * mesh_frequency
    for ax, name in zip(axes[:, 0], names):
        freqs, amp = amplitude_spectrum(t, series[name])
        keep = freqs <= f_max
        ax.semilogy(freqs[keep], np.maximum(amp[keep], 1e-300), lw=0.7)
        for k in range(1, harmonics + 1):
            ax.axvline(k * mesh_frequency, color="C3", ls="--", lw=0.6, alpha=0.6,
                       label=f"k f_mesh, f_mesh = {mesh_frequency:.4g} Hz" if k == 1 else None)
        shown = [f for f in (() if natural is None else natural) if 0 < f <= f_max]
        for j, f in enumerate(shown):
            ax.axvline(f, color="C2", ls=":", lw=0.8, label="natural frequencies (mean f)" if j == 0 else None)
        ax.set_ylabel(f"|{name}|\n[{_unit(name)}]", fontsize=8)
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("frequency [Hz]  (dashed: harmonics k f_mesh; dotted: natural frequencies)")
    _finish(fig, title)
    return fig


def campbell(rpm, natural, mesh_frequency_per_rpm: float, *, harmonics: int = 4, operating_rpm=None,
             f_max: float | None = None, title: str | None = None):
    """Interference diagram: natural frequencies (horizontal lines, Hz) against the lines
    k f_mesh(n) over motor speeds n (rpm); crossings are the resonant speeds."""
    rpm = np.asarray(rpm, dtype=float)
    fig, ax = plt.subplots(figsize=(8, 5))
    top = harmonics * mesh_frequency_per_rpm * rpm.max() * 1.05 if f_max is None else f_max
    for f in natural:
        if f <= top:
            ax.axhline(f, color="0.4", lw=0.7)
            ax.text(rpm.max(), f, f" {f:.4g} Hz", va="center", fontsize=7)
    for k in range(1, harmonics + 1):
        ax.plot(rpm, k * mesh_frequency_per_rpm * rpm, lw=1.2, label=f"{k} x f_mesh")
        for f in natural:
            n = f / (k * mesh_frequency_per_rpm)
            if rpm.min() <= n <= rpm.max():
                ax.plot(n, f, "o", ms=4, color="C3")
    if operating_rpm is not None:
        ax.axvline(operating_rpm, color="k", ls="--", lw=0.8, label=f"operating {operating_rpm:.4g} rpm")
    ax.set_ylim(0, top)
    ax.set_xlim(rpm.min(), rpm.max())
    ax.set_xlabel("motor (worm) speed [rpm]")
    ax.set_ylabel("frequency [Hz]")
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    _finish(fig, title)
    return fig


def sweep_curves(x, curves: dict, *, xlabel: str, stability=None, title: str | None = None,
                 logy: bool | None = None):
    """One panel per metric (name -> {label: (n,) values}) against x. With ``stability``
    ({label: (n,) Floquet radii}) the points of radius > 1 are drawn hollow and apart: the
    line joins only neighbouring stable points. A label of None draws no legend entry (a
    sweep of one parameter). A panel whose name starts with "Floquet radius" has a linear
    axis and a dashed line at radius 1, the stability limit; the others a log axis where
    their values span more than ``WIDE_RANGE`` (``logy``: always or never). Name the
    panels with their units, e.g. ``"peak theta_gx [rad]"``."""
    names = list(curves)
    fig, axes = plt.subplots(len(names), 1, figsize=(7, 2.4 * len(names) + 0.6), sharex=True, squeeze=False)
    x = np.asarray(x, dtype=float)
    for ax, name in zip(axes[:, 0], names):
        for i, (label, y) in enumerate(curves[name].items()):
            y = np.asarray(y, dtype=float)
            radius = None if stability is None else stability.get(label)
            ok = np.ones(x.shape, dtype=bool) if radius is None else np.asarray(radius, dtype=float) <= 1.0
            ax.plot(x, np.where(ok, y, np.nan), "o-", color=f"C{i}", lw=1.0, ms=4, label=label)
            if not ok.all():
                ax.plot(x[~ok], y[~ok], "o", mfc="none", color=f"C{i}", ms=6, ls="none")
        radius_panel = is_radius(name)
        if radius_panel:
            ax.axhline(1.0, color="C3", ls="--", lw=0.8, label="radius 1: stability limit")
            ax.ticklabel_format(axis="y", style="plain", useOffset=False)
        else:
            scale_y(ax, [v for y in curves[name].values() for v in np.ravel(y)], log=logy)
        ax.set_ylabel(name, fontsize=8)
        ax.grid(alpha=0.3)
        if any(label is not None for label in curves[name]) or radius_panel:
            ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel(xlabel)
    _finish(fig, None if title is None else title + ("" if stability is None else "  (hollow: Floquet radius > 1)"))
    return fig


def is_radius(name: str) -> bool:
    """Whether a panel name is a Floquet radius (drawn linear, with the line at 1)."""
    return name.lower().replace("_", " ").startswith("floquet radius")


def sensitivity_bars(names, autodiff, finite_difference=None, *, title: str | None = None):
    """Ranked horizontal bars of normalised sensitivities d log peak / d log p."""
    autodiff = np.asarray(autodiff, dtype=float)
    order = np.argsort(np.abs(autodiff))
    fig, ax = plt.subplots(figsize=(7, 0.35 * len(names) + 1.2))
    y = np.arange(len(names))
    ax.barh(y, autodiff[order], height=0.4, label="autodiff", color="C0")
    if finite_difference is not None:
        fd = np.asarray(finite_difference, dtype=float)
        ax.barh(y + 0.4, fd[order], height=0.4, label="finite difference", color="C1")
    ax.set_yticks(y + (0.2 if finite_difference is not None else 0.0))
    ax.set_yticklabels([names[i] for i in order], fontsize=8)
    ax.axvline(0, color="k", lw=0.6)
    ax.set_xlabel("d log(peak) / d log(p)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="x")
    _finish(fig, title)
    return fig


def sensitivity_indices(names, measures: dict, *, title: str | None = None, unstable_note: str | None = None):
    """Global sensitivity measures with their intervals: one panel per measure, one bar per
    input. measures: label -> (values, intervals), values name -> float and intervals
    name -> (low, high); unstable_note: a line under the panels (designs left out)."""
    fig, axes = plt.subplots(1, len(measures), figsize=(3.2 * len(measures) + 1.5, 0.4 * len(names) + 1.8),
                             squeeze=False)
    y = np.arange(len(names))
    for ax, (label, (values, intervals)) in zip(axes[0], measures.items()):
        v = np.array([values[n] for n in names], dtype=float)
        lo = np.array([intervals[n][0] for n in names], dtype=float)
        hi = np.array([intervals[n][1] for n in names], dtype=float)
        ax.barh(y, v, height=0.5, color="C0", xerr=np.abs(np.stack([v - lo, hi - v])), capsize=3,
                error_kw=dict(lw=0.8))
        ax.set_yticks(y)
        ax.set_yticklabels(names, fontsize=8)
        ax.axvline(0, color="k", lw=0.6)
        ax.set_xlabel(label, fontsize=8)
        ax.grid(alpha=0.3, axis="x")
    if title:
        fig.suptitle(title, fontsize=9)
    if unstable_note:
        fig.text(0.01, 0.01, unstable_note, fontsize=7)
    fig.tight_layout(rect=(0, 0.05 if unstable_note else 0, 1, 1))
    return fig


def tuning_path(path, names, *, peak_label: str = "smooth peak amplitude", units=None,
                title: str | None = None):
    """Objective, Floquet radius and normalised parameters per iteration of a tuning run
    (``path``: list of dicts with 'peak' (the smooth peak), 'floquet_radius' and the
    parameter values). peak_label: its axis label with unit; units: name -> the
    parameter's unit (e.g. ``{"k_g": "N/m"}``), for the legend."""
    units = units or {}
    it = np.arange(len(path))
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    peaks = [p["peak"] for p in path]
    axes[0].plot(it, peaks, "o-", ms=3)
    scale_y(axes[0], peaks)
    axes[0].set_ylabel(peak_label, fontsize=8)
    axes[1].plot(it, [p["floquet_radius"] for p in path], "o-", ms=3)
    axes[1].axhline(1.0, color="C3", ls="--", lw=0.8, label="radius 1: stability limit")
    axes[1].ticklabel_format(axis="y", style="plain", useOffset=False)
    axes[1].set_ylabel("Floquet radius [-]", fontsize=8)
    axes[1].legend(fontsize=7)
    for name in names:
        v = np.array([p[name] for p in path])
        unit = units.get(name, "")
        shown = "" if unit in ("", "-") else f" {unit}"
        axes[2].plot(it, v / v[0], "o-", ms=3, label=f"{name}, start {v[0]:.4g}{shown}")
    axes[2].set_ylabel("value / start value [-]", fontsize=8)
    axes[2].ticklabel_format(axis="y", style="plain", useOffset=False)
    axes[2].legend(fontsize=8)
    axes[2].set_xlabel("iteration [-]")
    for ax in axes:
        ax.grid(alpha=0.3)
    _finish(fig, title)
    return fig


def calibration_fit(blocks, *, title: str | None = None):
    """Measured data against the fitted model (top of each pair of panels) and the residuals
    data - model (below), one pair per block of a calibration (``blocks``: dicts with
    ``channel``, ``x_name``, ``x``, ``data``, ``model``, ``residual``, ``source``)."""
    fig, axes = plt.subplots(2 * len(blocks), 1, figsize=(8, 2.6 * len(blocks) + 0.6), squeeze=False)
    for k, block in enumerate(blocks):
        top, bottom = axes[2 * k, 0], axes[2 * k + 1, 0]
        x = np.asarray(block["x"])
        label = block["channel"]
        unit = _unit(label.partition(":")[2] or label) or ("Hz" if label == "frequency_Hz" else "-")
        many = len(x) > 50
        top.plot(x, block["data"], "." if many else "o", ms=2 if many else 4, color="0.4", label="measured")
        top.plot(x, block["model"], "-" if many else "x", lw=0.8, color="C3", label="fitted model")
        top.set_ylabel(f"{label}\n[{unit}]", fontsize=8)
        top.set_title(block["source"], fontsize=7, loc="left")
        top.legend(fontsize=7, loc="upper right")
        bottom.plot(x, block["residual"], "." if many else "o", ms=2 if many else 4, color="C0")
        bottom.axhline(0.0, color="0.5", lw=0.6)
        bottom.set_ylabel(f"residual\n[{unit}]", fontsize=8)
        bottom.set_xlabel({"t": "t [s]", "mode": "mode", "rpm": "worm speed [rpm]"}.get(block["x_name"],
                                                                                      block["x_name"]))
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def calibration_intervals(rows, truth: dict, *, title: str | None = None):
    """Each case's estimates with their 95 % intervals, divided by the true values (``rows``:
    dicts with ``case`` and, per parameter of ``truth``, ``estimate`` and ``ci95``)."""
    names = list(truth)
    fig, axes = plt.subplots(1, len(names), figsize=(4.5 * len(names), 0.5 * len(rows) + 1.6), squeeze=False,
                             sharey=True)
    y = np.arange(len(rows))[::-1]
    for ax, name in zip(axes[0], names):
        est = np.array([r[name]["estimate"] for r in rows]) / truth[name]
        lo = np.array([r[name]["ci95"][0] for r in rows]) / truth[name]
        hi = np.array([r[name]["ci95"][1] for r in rows]) / truth[name]
        ax.errorbar(est, y, xerr=[est - lo, hi - est], fmt="o", ms=4, capsize=3)
        ax.axvline(1.0, color="C3", ls="--", lw=0.8, label="the true value")
        ax.set_xlabel(f"{name} / true {name} [-]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0, 0].set_yticks(y, [r["case"] for r in rows], fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def close(fig) -> None:
    plt.close(fig)


def speed_response(response, *, title: str | None = None):
    """Steady peaks (log axis), dynamic factor and Floquet radius against worm speed (rpm) of
    a :class:`wormjax._design.speed.SpeedResponse`: unstable bands shaded (no operating state),
    resonances (mode, harmonic) as dotted lines."""
    rpm = np.asarray(response.rpm, dtype=float)
    names = list(response.peaks)
    fig, axes = plt.subplots(len(names) + 2, 1, figsize=(8, 1.9 * (len(names) + 2) + 0.8), sharex=True,
                             squeeze=False)
    axes = axes[:, 0]
    for ax, name in zip(axes, names):
        ax.plot(rpm, response.peaks[name], "-", lw=1.0)
        scale_y(ax, response.peaks[name])
        ax.set_ylabel(f"peak {name} [{_unit(name) or '-'}]", fontsize=8)
    axes[-2].plot(rpm, response.dynamic_factor, "-", lw=1.0, color="C1")
    axes[-2].set_ylabel("K_v = max F_n / F_static [-]", fontsize=8)
    axes[-1].plot(rpm, response.floquet_radius, "-", lw=1.0, color="C2")
    axes[-1].axhline(1.0, color="C3", ls="--", lw=0.8, label="radius 1: stability limit")
    axes[-1].ticklabel_format(axis="y", style="plain", useOffset=False)
    axes[-1].set_ylabel("Floquet radius [-]", fontsize=8)
    unstable = np.asarray(response.unstable)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], unstable.astype(int), [0]])))
    # each unstable speed stands for the interval half-way to its neighbours
    mids = np.concatenate([[rpm[0]], 0.5 * (rpm[1:] + rpm[:-1]), [rpm[-1]]])
    for ax in axes:
        for i, (start, stop) in enumerate(zip(edges[::2], edges[1::2])):
            ax.axvspan(mids[start], mids[stop], color="C3", alpha=0.15, lw=0,
                       label="unstable: no operating state" if (i == 0 and ax is axes[-1]) else None)
        for res in response.resonances:
            ax.axvline(res["resonant_rpm"], color="0.5", ls=":", lw=0.7)
        ax.grid(alpha=0.3)
    for res in response.resonances:
        axes[0].text(res["resonant_rpm"], 1.0, f"{res['mode']}/{res['harmonic']}x", fontsize=6, rotation=90,
                     va="top", transform=axes[0].get_xaxis_transform())
    axes[-1].legend(fontsize=7)
    axes[-1].set_xlabel("worm speed [rpm]")
    _finish(fig, None if title is None else title + "  (dotted: resonance mode/harmonic)")
    return fig


def contact_speed_response(response, *, title: str | None = None):
    """The speed response of a drive with a contact law
    (:class:`wormjax._design.speed.ContactSpeedResponse`): per channel, and for the dynamic factor
    and the fraction of the period the flanks are apart, the continued branch against worm
    speed, stable solid and unstable dashed, folds as crosses, and the brute-force sweeps'
    points (up: triangles up, down: triangles down); the Floquet radius of the branch last."""
    rpm = np.asarray(response.rpm, dtype=float)
    stable = np.asarray(response.stable, dtype=bool)
    names = list(response.peaks)
    panels = [(f"peak {n} [{_unit(n) or '-'}]", np.asarray(response.peaks[n]),
               {d: response.sweep[d]["peaks"][n] for d in ("up", "down")}, True) for n in names]
    panels.append(("K_v = max F_n / F_static [-]", np.asarray(response.dynamic_factor),
                   {d: response.sweep[d]["dynamic_factor"] for d in ("up", "down")}, False))
    panels.append(("flanks apart [fraction of T]", np.asarray(response.separated),
                   {d: response.sweep[d]["separated"] for d in ("up", "down")}, False))
    panels.append(("Floquet radius [-]", np.asarray(response.floquet_radius), None, False))
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 1.9 * len(panels) + 0.8), sharex=True, squeeze=False)
    axes = axes[:, 0]
    fold_index = [f["index"] for f in response.folds]
    for ax, (label, y, sweeps, log) in zip(axes, panels):
        # draw each run of equal stability as one line, joined to the next run's first point
        start = 0
        for i in range(1, len(rpm) + 1):
            if i == len(rpm) or stable[i] != stable[start]:
                stop = min(i + 1, len(rpm))
                ax.plot(rpm[start:stop], y[start:stop], "-" if stable[start] else "--", color="C0", lw=1.1,
                        label=("stable branch" if stable[start] else "unstable branch")
                        if ax is axes[0] and (stable[start] not in [stable[j] for j in range(start)]) else None)
                start = i
        if fold_index:
            ax.plot(rpm[fold_index], y[fold_index], "x", color="C3", ms=6,
                    label="fold" if ax is axes[0] else None)
        if sweeps is not None:
            ax.plot(response.sweep_rpm, sweeps["up"], "^", color="C1", ms=4, mfc="none",
                    label="sweep up (time stepping)" if ax is axes[0] else None)
            ax.plot(response.sweep_rpm, sweeps["down"], "v", color="C2", ms=4, mfc="none",
                    label="sweep down (time stepping)" if ax is axes[0] else None)
        if log:
            scale_y(ax, np.concatenate([np.ravel(y), *([] if sweeps is None else
                                                        [np.ravel(v) for v in sweeps.values()])]))
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
        for res in response.resonances:
            ax.axvline(res["resonant_rpm"], color="0.5", ls=":", lw=0.7)
    axes[-1].axhline(1.0, color="C3", ls="--", lw=0.8)
    axes[-1].ticklabel_format(axis="y", style="plain", useOffset=False)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel("worm speed [rpm]")
    _finish(fig, None if title is None else title + "  (dotted: resonance)")
    return fig
