"""The commands that run the drive itself: ``wormjax simulate`` (with histories streamed to
disk above the memory limit), ``wormjax modes`` and ``wormjax check``."""

from __future__ import annotations

import sys

import numpy as np

from wormjax._app import common


# --- simulate -----------------------------------------------------------------------------


def _natural_frequencies(params, formulation):
    from wormjax._model import modal

    state = modal.modes(params, formulation=formulation).states["mean"]
    return [float(f) for f in state.elastic_frequencies if np.isfinite(f)]


def run_simulation(cfg, *, progress=None, every: int | None = None, history: bool = True,
                   segment_steps: int | None = None, on_segment=None, stages=None):
    """(response, summary dict) of the run a configuration describes (in segments of
    ``segment_steps`` steps, each passed to ``on_segment``, where given: wormjax.simulate);
    ``stages``: a :class:`wormjax._app.common.Stages` told as each stage starts (run, report)."""
    from wormjax._model import assembly as model
    from wormjax._response import simulation

    sim = cfg.simulation
    stage = stages or (lambda name: None)
    stage("run")
    response = simulation.simulate(
        cfg.params, t_end=sim.t_end, dt=sim.dt, formulation=cfg.formulation, contact=cfg.contact,
        settle_time=sim.settle,
        dofs=sim.dofs, every=common.history_every(sim) if every is None else every, gamma=sim.gamma, beta=sim.beta,
        progress=progress, history=history, envelope=history, segment_steps=segment_steps, on_segment=on_segment)
    summary = response.summary()
    stage("report")
    summary["load"] = model.load_report(cfg.params, formulation=cfg.formulation)
    summary["mesh_frequency"] = float(model.mesh_frequency(cfg.params))
    summary["natural_frequencies_mean_f"] = _natural_frequencies(cfg.params, cfg.formulation)
    summary["amplitudes_about"] = ("static equilibrium at the mean mesh stiffness (rigid-body rotation "
                                   "removed), after settle_time")
    return response, summary


def summary_text(summary: dict) -> str:
    from wormjax._app.output import summary_table
    from wormjax._response.drive import CHANNEL_UNITS, VIBRATION_PREFIX

    rows = [{"DOF": d, "peak amplitude": v, "unit": CHANNEL_UNITS[VIBRATION_PREFIX + d]}
            for d, v in summary["peak_amplitude"].items()]
    lines = [summary_table(rows, title=f"Peak amplitudes about equilibrium for t >= {summary['settle_time']:g} s")]
    load = summary["load"]
    fl = summary.get("floquet", {})
    facts = [
        {"quantity": "efficiency", "value": load["efficiency"], "unit": "-"},
        {"quantity": "back-driving efficiency", "value": load["back_driving_efficiency"], "unit": "-"},
        {"quantity": "self-locking friction", "value": load["self_locking_friction"], "unit": "-"},
        {"quantity": "mesh frequency", "value": summary["mesh_frequency"], "unit": "Hz"},
        {"quantity": "F_n min", "value": summary["channels"]["F_n"]["min"], "unit": "N"},
        {"quantity": "F_n max", "value": summary["channels"]["F_n"]["max"], "unit": "N"},
        {"quantity": "Floquet radius", "value": fl.get("radius"), "unit": "-"},
    ]
    lines += ["", summary_table(facts)]
    nat = summary["natural_frequencies_mean_f"]
    lines += ["", "Natural frequencies at mean f (Hz): " + ", ".join(f"{f:.5g}" for f in nat)]
    if fl:
        lines.append(f"Floquet: {fl['message']}")
    for w in summary["warnings"]:
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def cmd_simulate(args) -> int:

    cfg = common.build_config(args)
    if args.print_config:
        sys.stdout.write(common.config_text(cfg))
        return 0
    history = args.history != "off"
    every = common.history_every(cfg.simulation, args)
    folder = common.results_folder(args, "results/simulate")
    est = common.check_resources(args, cfg, "simulate", every=every, history=history)
    common.announce(args, cfg)
    from wormjax._app import plots  # matplotlib, imported after every refusal
    if est["streamed"]:
        return simulate_streamed(args, cfg, folder, est, every)
    stages = common.Stages(args, "simulate", est)
    response, summary = run_simulation(cfg, progress=common.progress_bar(args, "simulate"), every=every,
                                       history=history, stages=stages)
    stages("files")
    folder.write_json(common.SUMMARY_JSON, summary)
    folder.write_text(common.CONFIG_TOML, common.config_text(cfg))
    text = summary_text(summary)
    if history:
        text += (f"\nhistory.npz: every {every} steps ({every * cfg.simulation.dt:g} s), with the min and max "
                 f"over each sample's {every} steps (vibration_min/max, F_n_min/max) reaching the peaks above")
    folder.write_text(common.TABLE_TXT, text + "\n")
    if not history:
        common.say(args, text)
        common.finish(args, folder, cfg, estimate=est)
        return 0
    names = list(response.dof_names)
    t = np.asarray(response.t)
    vib = np.stack([np.asarray(response.channel(d)) for d in names], axis=1)
    envelope = {d: [np.asarray(x) for x in response.channel_envelope(d)] for d in names + ["F_n"]}
    folder.write_npz(common.HISTORY_NPZ, t=t, q=np.asarray(response.q), vibration=vib, dof_names=np.array(names),
                     vibration_min=np.stack([envelope[d][0] for d in names], axis=1),
                     vibration_max=np.stack([envelope[d][1] for d in names], axis=1),
                     F_n=np.asarray(response.channel("F_n")), F_n_min=envelope["F_n"][0],
                     F_n_max=envelope["F_n"][1], every=np.array(every),
                     transmission_error=np.asarray(response.channel("transmission_error")))
    series = {d: vib[:, names.index(d)] for d in shown_dofs(names)}
    envelopes = {d: envelope[d] for d in series} if every > 1 else None
    for name, fig in history_figures(cfg, t, series, summary, envelopes=envelopes).items():
        folder.write_figure(name, fig)
        plots.close(fig)
    common.say(args, text)
    common.finish(args, folder, cfg, estimate=est)
    return 0


def shown_dofs(names) -> list[str]:
    """The DOFs the figures of a run draw: the main rotations and the worm bearing's y1."""
    return [d for d in ("theta_wy", "theta_gx", "theta_gy", "y1") if d in names] or list(names[:4])


def history_figures(cfg, t, series: dict, summary: dict, *, envelopes: dict | None = None) -> dict:
    """time_histories.png and spectra.png (after settling, where it holds more than 8 samples)
    of a run held in memory.

    Args:
        cfg: the configuration. t: (k,) sample times (s). series: DOF -> (k,) vibration.
        summary: the run's summary (Floquet report, mesh and natural frequencies).
        envelopes: DOF -> (min, max) over each sample's steps, or None.

    Returns:
        File name -> matplotlib figure.
    """
    from wormjax._app import plots

    out = {"time_histories.png": plots.time_histories(
        t, series, settle_time=cfg.simulation.settle, envelopes=envelopes, floquet=summary.get("floquet"),
        title=f"{common.drive_label(cfg)}: vibration about equilibrium")}
    keep = np.asarray(t) >= cfg.simulation.settle
    if keep.sum() > 8:
        out["spectra.png"] = plots.spectra(np.asarray(t)[keep], {d: np.asarray(s)[keep] for d, s in series.items()},
                                           summary["mesh_frequency"], natural=summary["natural_frequencies_mean_f"],
                                           title="amplitude spectra after settling")
    return out


# The arrays of history.npz in the order a run in memory writes them.
HISTORY_KEYS = ("t", "q", "vibration", "dof_names", "vibration_min", "vibration_max", "F_n", "F_n_min",
                "F_n_max", "every", "transmission_error")


def simulate_streamed(args, cfg, folder, est: dict, every: int) -> int:
    """``wormjax simulate`` whose histories do not fit the memory limit: the run in
    segments of ``est["segment_steps"]`` steps, each segment's samples appended to
    history.npz (:class:`wormjax._app.output.NpzStream`, the same arrays as a run in memory),
    the figures drawn from the file in blocks; returns the exit status.

    Args:
        args: the command line. cfg: the configuration. folder: the checked results folder.
        est: the :func:`wormjax._app.common.estimate` (streamed). every: steps per history sample.
    """
    from wormjax._app import plots
    from wormjax._app.output import open_npz_member

    names = list(cfg.simulation.dofs)
    columns = dict(t=("f8", ()), q=("f8", (len(names),)), vibration=("f8", (len(names),)),
                   vibration_min=("f8", (len(names),)), vibration_max=("f8", (len(names),)),
                   F_n=("f8", ()), F_n_min=("f8", ()), F_n_max=("f8", ()), transmission_error=("f8", ()))
    stream = folder.stream_npz(common.HISTORY_NPZ, columns, rows=est["history_samples"], order=HISTORY_KEYS,
                               constants=dict(dof_names=np.array(names), every=np.array(every)))

    def append(segment):
        envelope = {d: segment.channel_envelope(d) for d in names + ["F_n"]}
        stream.append(t=segment.t, q=segment.q, vibration=np.stack([segment.channel(d) for d in names], axis=1),
                      vibration_min=np.stack([envelope[d][0] for d in names], axis=1),
                      vibration_max=np.stack([envelope[d][1] for d in names], axis=1),
                      F_n=segment.channel("F_n"), F_n_min=envelope["F_n"][0], F_n_max=envelope["F_n"][1],
                      transmission_error=segment.channel("transmission_error"))

    stages = common.Stages(args, "simulate", est)
    _, summary = run_simulation(cfg, progress=common.progress_bar(args, "simulate"), every=every,
                                segment_steps=est["segment_steps"], on_segment=append, stages=stages)
    stages("files")
    summary["history_streamed"] = dict(segments=est["segments"], segment_steps=est["segment_steps"],
                                       memory_limit_bytes=est["memory_limit_bytes"])
    path = stream.close()
    folder.write_json(common.SUMMARY_JSON, summary)
    folder.write_text(common.CONFIG_TOML, common.config_text(cfg))
    text = summary_text(summary) + (
        f"\nhistory.npz: every {every} steps ({every * cfg.simulation.dt:g} s), with the min and max over each "
        f"sample's {every} steps (vibration_min/max, F_n_min/max) reaching the peaks above; streamed to disk "
        f"in {est['segments']} segments of {est['segment_steps']} steps (above --memory-limit "
        f"{common.format_bytes(est['memory_limit_bytes'])}); wormjax._app.output.open_npz_member maps one array without loading it")
    folder.write_text(common.TABLE_TXT, text + "\n")
    t = open_npz_member(path, "t")
    shown = shown_dofs(names)
    cols = [names.index(d) for d in shown]
    t_plot, series, low, high = binned_history(path, cols)
    fig = plots.time_histories(t_plot, {d: series[:, j] for j, d in enumerate(shown)},
                               settle_time=cfg.simulation.settle,
                               envelopes={d: (low[:, j], high[:, j]) for j, d in enumerate(shown)},
                               floquet=summary.get("floquet"),
                               title=f"{common.drive_label(cfg)}: "
                                     f"vibration about equilibrium ({len(t_plot)} of {len(t)} samples drawn)")
    folder.write_figure("time_histories.png", fig)
    plots.close(fig)
    # The spectrum of the last segment's worth of samples after settling (bounded memory).
    first = max(int(np.searchsorted(t, cfg.simulation.settle)), len(t) - est["segment_steps"] // every)
    if len(t) - first > 8:
        vib = open_npz_member(path, "vibration")
        tail = np.asarray(t[first:])
        fig = plots.spectra(tail, {d: np.asarray(vib[first:, names.index(d)]) for d in shown},
                            summary["mesh_frequency"], natural=summary["natural_frequencies_mean_f"],
                            title=f"amplitude spectra of the last {tail[-1] - tail[0]:.4g} s")
        folder.write_figure("spectra.png", fig)
        plots.close(fig)
    common.say(args, text)
    common.finish(args, folder, cfg, estimate=est)
    return 0


def binned_history(path, cols, *, points: int = common.PLOT_POINTS, block_rows: int = 1_000_000):
    """(t, samples, min, max) of the columns ``cols`` of history.npz's vibration, in bins of
    consecutive samples (at most ``points`` bins), read in blocks of about ``block_rows``
    rows (whole bins) so that memory does not grow with the file."""
    from wormjax._app.output import open_npz_member

    t, vib = open_npz_member(path, "t"), open_npz_member(path, "vibration")
    vmin, vmax = open_npz_member(path, "vibration_min"), open_npz_member(path, "vibration_max")
    size = -(-len(t) // points)
    block_bins = max(1, block_rows // size)
    out = ([], [], [], [])
    for start in range(0, len(t), size * block_bins):
        rows = slice(start, min(start + size * block_bins, len(t)))
        edges = np.arange(0, rows.stop - rows.start, size)
        out[0].append(np.asarray(t[rows][::size]))
        out[1].append(np.asarray(vib[rows][::size][:, cols]))
        out[2].append(np.minimum.reduceat(np.asarray(vmin[rows][:, cols]), edges, axis=0))
        out[3].append(np.maximum.reduceat(np.asarray(vmax[rows][:, cols]), edges, axis=0))
    return tuple(np.concatenate(part) for part in out)


# --- modes --------------------------------------------------------------------------------


def modes_result(cfg, *, rpm_range=(0.1, 2.0), harmonics: int = 4, stages=None):
    """Modal analysis, Floquet radius and resonant speeds of a configuration (plain data);
    ``stages``: a :class:`wormjax._app.common.Stages` told as each stage starts (modal, floquet)."""
    from wormjax._model import modal
    from wormjax._model import assembly as model
    from wormjax._response import steady_state
    from wormjax._design import speed
    from wormjax._model.params import RPM

    stage = stages or (lambda name: None)
    stage("modal")
    m = modal.modes(cfg.params, formulation=cfg.formulation)
    f_mesh = float(model.mesh_frequency(cfg.params))
    rpm0 = float(cfg.params.worm_speed) / RPM
    per_rpm = f_mesh / rpm0
    mean = m.states["mean"]
    natural = sorted(float(f) for i, f in enumerate(mean.frequencies) if i not in mean.rigid and np.isfinite(f))
    resonances = speed.resonances(cfg.params, harmonics=harmonics, formulation=cfg.formulation)
    stage("floquet")
    radius = float(steady_state.floquet_radius(cfg.params, dt=cfg.simulation.dt, formulation=cfg.formulation))
    return dict(modes=m, natural=natural, mesh_frequency=f_mesh, operating_rpm=rpm0, per_rpm=per_rpm,
                rpm=np.linspace(rpm_range[0] * rpm0, rpm_range[1] * rpm0, 200), resonances=resonances,
                floquet_radius=radius, harmonics=harmonics)


def campbell_figure(res: dict):
    """campbell.png of :func:`modes_result`'s result (rpm, natural, per_rpm, harmonics, operating_rpm)."""
    from wormjax._app import plots

    return plots.campbell(res["rpm"], res["natural"], res["per_rpm"], harmonics=res["harmonics"],
                          operating_rpm=res["operating_rpm"], title="interference diagram (mean f)")


def mode_numbers(state) -> list[int]:
    """The number of each mode of a modal state, the same in every output of ``modes``:
    0 for the rigid-body mode, 1, 2, ... for the elastic modes in the order of the list."""
    out, n = [], 0
    for i in range(len(state.frequencies)):
        if i in state.rigid:
            out.append(0)
        else:
            n += 1
            out.append(n)
    return out


def cmd_modes(args) -> int:
    from wormjax._app.output import summary_table

    cfg = common.build_config(args)
    if args.harmonics < 1:
        raise common.UsageError(f"--harmonics {args.harmonics}: must be >= 1")
    folder = common.results_folder(args, "results/modes")
    est = common.check_resources(args, cfg, "modes", history=False)
    common.announce(args, cfg)
    from wormjax._app import plots  # matplotlib, imported after every refusal
    stages = common.Stages(args, "modes", est)
    res = modes_result(cfg, harmonics=args.harmonics, stages=stages)
    stages("files")
    m = res["modes"]
    rows = []
    for level_name, state in m.states.items():
        numbers = mode_numbers(state)
        for i, f in enumerate(state.frequencies):
            rows.append([level_name, state.level, numbers[i], float(f), i in state.rigid, i in state.divergent,
                         i in state.flutter])
    folder.write_csv("frequencies.csv", ["level", "f", "mode", "frequency_Hz", "rigid", "divergent", "flutter"], rows)
    folder.write_npz("shapes.npz", dof_names=np.array(m.dof_names),
                     **{f"shapes_{k}": np.real(s.shapes) for k, s in m.states.items()},
                     **{f"frequencies_{k}": s.frequencies for k, s in m.states.items()})
    folder.write_csv("campbell.csv", ["mode", "frequency_Hz", "harmonic", "resonant_rpm"],
                     [[r["mode"], r["frequency"], r["harmonic"], r["resonant_rpm"]] for r in res["resonances"]])
    fig = campbell_figure(res)
    folder.write_figure("campbell.png", fig)
    plots.close(fig)
    near = sorted(res["resonances"], key=lambda r: abs(r["resonant_rpm"] - res["operating_rpm"]))[:5]
    summary = dict(frequencies={k: [float(f) for f in s.frequencies] for k, s in m.states.items()},
                   mode_numbers={k: mode_numbers(s) for k, s in m.states.items()},
                   mesh_frequency=res["mesh_frequency"], operating_rpm=res["operating_rpm"],
                   floquet_radius=res["floquet_radius"], nearest_resonances=near, warnings=m.warnings())
    folder.write_json(common.SUMMARY_JSON, summary)
    numbers = mode_numbers(m.states["mean"])
    table = summary_table([{"mode": numbers[i], **{f"{k} f [Hz]": float(s.frequencies[i])
                                                   for k, s in m.states.items()}}
                           for i in range(len(m.dof_names))],
                          title="Natural frequencies at min/mean/max of f (mode 0: rigid-body rotation)")
    text = [table, "", f"mesh frequency {res['mesh_frequency']:.5g} Hz at {res['operating_rpm']:.5g} rpm; "
                       f"Floquet radius {res['floquet_radius']:.6g}",
            summary_table(near, title="Resonant speeds nearest the operating speed")]
    text += [f"warning: {w}" for w in m.warnings()]
    folder.write_text(common.TABLE_TXT, "\n".join(text) + "\n")
    common.say(args, "\n".join(text))
    common.finish(args, folder, cfg, estimate=est)
    return 0


# --- check --------------------------------------------------------------------------------


LOAD_UNITS = {"motor_torque": "N m", "receiver_torque": "N m"}  # every other entry is a ratio (-)


def check_text(cfg) -> tuple[str, dict]:
    from wormjax._model import geometry
    from wormjax._model import assembly as model
    from wormjax._app.output import summary_table
    from wormjax._model.params import field_info

    lines = [common.describe(cfg), "", f"Geometry check of preset {cfg.preset} ({cfg.wheel} wheel):"]
    found = geometry.check(cfg.params)
    lines += [f"  - {line}" for line in found] or ["  consistent"]
    from wormjax._app.config import unit_note

    rows = []
    for info in field_info():
        value = getattr(cfg.params, info["name"])
        unit = info["unit"]
        if info["check"] == "shape":
            value = type(value).__name__
        else:
            value = float(value)
            unit = unit_note(info["name"], value)   # an angle also in degrees, a speed in rpm
        rows.append({"parameter": info["name"], "value": value, "unit": unit, "meaning": info["doc"]})
    lines += ["", summary_table(rows, title="Parameters (SI)")]
    load = model.load_report(cfg.params, formulation=cfg.formulation)
    lines += ["", summary_table([{"quantity": k, "value": v, "unit": LOAD_UNITS.get(k, "-")}
                                 for k, v in load.items()], title=f"Load report ({cfg.formulation} mesh)")]
    return "\n".join(lines), dict(geometry=found, parameters=rows, load=load)


def cmd_check(args) -> int:
    cfg = common.build_config(args)
    folder = common.results_folder(args, "") if args.out else None
    est = common.check_resources(args, cfg, "check", history=False)
    stages = common.Stages(args, "check", est)
    stages("report")
    text, data = check_text(cfg)
    common.say(args, text)
    stages("files")
    if folder is None:
        common.done(args)
        return 0
    folder.write_json(common.SUMMARY_JSON, data)
    folder.write_text(common.TABLE_TXT, text + "\n")
    common.finish(args, folder, cfg, estimate=est)
    return 0
