"""The ``wormjax`` command: simulate, modes, sweep, tune, response, check.

Every subcommand reads an optional TOML configuration (``--config``; without one the
built-in ``paper`` preset), applies the command-line overrides to it, and checks the whole
configuration and the results folder before computing anything. A bad configuration
prints one message naming the key and value to stderr and exits with status 2, writing
nothing. Before any work it also estimates the run (steps, memory of the histories,
expected time) and refuses one above ``TIME_LIMIT`` unless ``--force``, or one whose history
would not fit the free disk; histories above ``MEMORY_LIMIT`` (``--memory-limit``) are
streamed to disk in segments of the run (:func:`simulate_streamed`).

Results go to a folder that must not exist or be empty unless ``--overwrite`` (which
replaces its whole contents). Writability is proven by a probe file before any work; the
files are written into a temporary sibling folder, ``<name>.incomplete-<random>``, that is
renamed into place with its ``manifest.json`` when complete, so an interrupted run (Ctrl-C:
exit status 130; SIGTERM: 143) leaves nothing.

Examples:
    wormjax simulate                          # paper preset, 2 s, results/simulate
    wormjax simulate --t-end 0.2 --out run1
    wormjax simulate --print-config > my.toml
    wormjax modes --out results/modes
    wormjax sweep --set mu=0.05,0.06,0.07 --metrics peak:theta_gx,floquet_radius
    wormjax tune --steps 5
    wormjax response --speed 300:3000:271
    wormjax check --wheel cast_iron
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import sys
import time
import warnings

import numpy as np

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143  # 128 + SIGTERM, what a scheduler's kill leaves

SUMMARY_JSON = "summary.json"
HISTORY_NPZ = "history.npz"
TABLE_TXT = "table.txt"
CONFIG_TOML = "config.toml"
HISTORY_SAMPLE = 1e-4  # s between kept samples of the saved histories (unless [simulation] every > 1)

# Resource limits, checked before any work (--force runs anyway).
MEMORY_LIMIT = 1e9  # bytes of histories held in memory (--memory-limit); above it they are streamed
PLOT_POINTS = 20_000  # samples of a streamed history drawn in time_histories.png (bins of min and max)
DISK_MARGIN = 1.1  # free space asked for beyond the estimated size of the files
TIME_LIMIT = 600.0  # s of expected run time
# Stated costs of the estimate: one Newmark step with histories kept took 0.9 us on the
# project's 2 shared CPU cores (wormjax simulate --t-end 300: 53 s for 6e7 steps); a
# vmapped sweep step costs about 9 us per batch of 64 points (README, Performance).
STEP_COST = 1e-6  # s per step of one run
SWEEP_STEP_COST = 2e-7  # s per step and parameter set of a sweep
TUNE_EVALUATION_COST = 6.0  # one tuning iteration (forward, gradient, Floquet) in forward runs
START_COST = 10.0  # s: compilation, Floquet radius, figures
HISTORY_COPIES = 2  # the integrator's arrays and their copies on the host while the files are written
PROGRESS_MARKS = 4  # lines of progress written into a stream that is not a terminal


class TextProgress:
    """A text progress bar on stderr, for simulate's ``progress=`` callback.

    On a terminal the bar is redrawn in place (carriage returns); into a file or a pipe it
    writes one plain line at each quarter of the run.
    """

    def __init__(self, label: str, *, stream=None, width: int = 30):
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.start = time.monotonic()
        self._last = -1
        isatty = getattr(self.stream, "isatty", None)
        self.terminal = bool(isatty and isatty())
        self.open_line = False

    def __call__(self, fraction, done=None, total=None):
        fraction = min(max(float(fraction), 0.0), 1.0)
        percent = int(fraction * 100)
        step = percent if self.terminal else percent * PROGRESS_MARKS // 100
        if step == self._last and fraction < 1.0:
            return
        self._last = step
        elapsed = time.monotonic() - self.start
        if not self.terminal:
            self.stream.write(f"{self.label}: {percent:3d}% {elapsed:6.1f} s\n")
            self.stream.flush()
            return
        filled = int(round(fraction * self.width))
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {percent:3d}% "
                          f"{elapsed:6.1f} s")
        self.open_line = fraction < 1.0
        if fraction >= 1.0:
            self.stream.write("\n")
        self.stream.flush()


class UsageError(Exception):
    """A bad command line (reported like a configuration error, exit status 2)."""


# --- configuration ------------------------------------------------------------------------


def _parse_number(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise UsageError(f"{what}: {text!r} is not a number") from None


def _parse_set(items) -> dict:
    """``["mu=0.05,0.06", "k_g=3.5e7"]`` -> ``{"mu": [0.05, 0.06], "k_g": [3.5e7]}``."""
    out = {}
    for item in items or ():
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not key or not values.strip():
            raise UsageError(f"--set {item!r}: expected NAME=V1,V2,... e.g. mu=0.05,0.06,0.07")
        out[key] = [_parse_number(v.strip(), f"--set {key}") for v in values.split(",")]
    return out


def _parse_param(items) -> dict:
    """``["mu=0.06"]`` -> ``{"mu": 0.06}`` (overrides of [params])."""
    out = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--param {item!r}: expected NAME=VALUE, e.g. mu=0.06")
        out[key.strip()] = _parse_number(value.strip(), f"--param {key.strip()}")
    return out


def build_config(args, *, sweep: dict | None = None, tune: dict | None = None, tune_defaults: dict | None = None):
    """The checked :class:`wormjax._app.config.Config` of a command line (raises ConfigError)."""
    from wormjax._app import config as _config

    source = "<command line>"
    data: dict = {}
    if getattr(args, "config", None):
        source = args.config
        data = _config.read_toml(args.config)
        if not data:
            raise UsageError(f"--config {args.config}: the file holds no settings (an empty configuration is "
                             "refused; leave out --config for the built-in preset)")
    if not isinstance(data, dict):
        data = {"": data}
    for key in ("preset", "wheel", "formulation", "contact"):
        value = getattr(args, key, None)
        if value is not None:
            data[key] = value
    params = _parse_param(getattr(args, "param", None))
    if params:
        table = data.setdefault("params", {})
        if isinstance(table, dict):
            table.update(params)
    simulation = {}
    if getattr(args, "t_end", None) is not None:
        simulation["t_end"] = args.t_end
    if getattr(args, "dt", None) is not None:
        simulation["dt"] = args.dt
    if getattr(args, "every", None) is not None:
        simulation["every"] = args.every
    if simulation:
        table = data.setdefault("simulation", {})
        if isinstance(table, dict):
            table.update(simulation)
    if sweep:
        table = data.setdefault("sweep", {})
        if isinstance(table, dict):
            if "values" in sweep:
                table["values"] = sweep["values"]
            table.update({k: v for k, v in sweep.items() if k != "values"})
    if tune is not None:
        table = data.setdefault("tune", {})
        if isinstance(table, dict):
            table.update(tune)
            for key, value in (tune_defaults or {}).items():
                table.setdefault(key, value)
    return _config.from_dict(data, source=source)


def _folder(args, default: str):
    """The checked results folder of a command (kept on ``args`` so that an interrupt or an
    error removes what it holds)."""
    from wormjax._app.output import prepare_results_folder

    folder = prepare_results_folder(args.out or default, overwrite=args.overwrite, option="--out")
    args.results = folder
    return folder


def _finish(args, folder, cfg, **extra):
    """Complete the results folder: manifest.json with the command line, the version and
    the resolved configuration, then the rename into place."""
    from wormjax import __version__
    from wormjax._app import config as _config

    folder.commit(command=["wormjax", *args.argv], wormjax_version=__version__,
                  configuration=_config.resolve(cfg), **extra)
    _say(args, f"\nwrote {', '.join([*folder.written, 'manifest.json'])} to {folder.path}")


def _say(args, text: str = "") -> None:
    print(text)


def _progress(args, label: str):
    if args.quiet:
        return None
    args.progress = TextProgress(label)
    return args.progress


def _every(sim, args=None) -> int:
    if sim.every > 1 or getattr(args, "every", None) is not None:
        return sim.every
    return max(1, int(round(HISTORY_SAMPLE / sim.dt)))


def _bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def _duration(s: float) -> str:
    return f"{s:.0f} s" if s < 3600 else f"{s / 3600:.3g} h"


def estimate(cfg, command: str, *, every: int = 1, history: bool = True, points: int = 1,
             iterations: int = 0, response: str = "transient", memory_limit: float = MEMORY_LIMIT) -> dict:
    """Steps, bytes of the histories held in memory and written, and expected run time (s)
    of a command, from the stated costs ``STEP_COST``, ``SWEEP_STEP_COST`` and ``START_COST``
    (a steady state costs about one mesh period of steps).

    Histories that need more than ``memory_limit`` bytes are streamed: ``streamed`` is then
    True, ``segment_steps`` the steps of each segment (a multiple of ``every``),
    ``segments`` their number and ``history_memory_bytes`` what one segment holds;
    ``history_disk_bytes`` is the disk the files need while they are written (a streamed
    history is written in parts, then assembled: twice its size)."""
    from wormjax._model import assembly as model
    from wormjax._response.drive import channel_names

    sim = cfg.simulation
    if response == "steady":
        steps = max(1, int(round(1.0 / (float(model.mesh_frequency(cfg.params)) * sim.dt))))
    else:
        steps = int(math.ceil(sim.t_end / sim.dt - 1e-9))
    samples = steps // every + 1 if history and command == "simulate" else 0
    # t, the kept DOFs and channels, and their min and max over each sample's steps
    per_sample = 8 * (1 + 3 * (len(sim.dofs) + len(channel_names())))
    memory = HISTORY_COPIES * samples * per_sample
    # t, q, vibration with its min and max, F_n with its min and max, transmission error
    file_bytes = samples * 8 * (1 + 4 * len(sim.dofs) + 4)
    streamed = memory > memory_limit
    segment_steps = segments = None
    if streamed:
        per_segment = max(1, int(memory_limit // (HISTORY_COPIES * per_sample)))
        segment_steps = per_segment * every
        segments = -(-steps // segment_steps)
        memory = HISTORY_COPIES * per_segment * per_sample
    if command in ("sweep", "response"):
        run_time = steps * points * SWEEP_STEP_COST
    elif command == "tune":
        run_time = steps * (iterations + 1) * TUNE_EVALUATION_COST * STEP_COST
    else:
        run_time = steps * STEP_COST
    return dict(steps=steps, points=points, history_samples=samples, history_memory_bytes=memory,
                history_file_bytes=file_bytes, history_disk_bytes=file_bytes * (2 if streamed else 1),
                streamed=streamed, segment_steps=segment_steps, segments=segments,
                expected_seconds=START_COST + run_time,
                step_cost_s=SWEEP_STEP_COST if command in ("sweep", "response") else STEP_COST,
                memory_limit_bytes=memory_limit, time_limit_s=TIME_LIMIT)


def check_resources(args, cfg, command: str, **kwargs) -> dict:
    """The run's :func:`estimate`, said on stderr (unless --quiet); above a limit (or where
    the step resolves no mode that carries the response) a :class:`UsageError` naming the
    option to change, unless --force."""
    from wormjax._model import assembly as model
    from wormjax._integrate import newmark

    limit = memory_limit(args)
    est = estimate(cfg, command, memory_limit=limit, **kwargs)
    sim = cfg.simulation
    force = getattr(args, "force", False)
    check_disk(args, cfg, est, every=kwargs.get("every", 1))   # not solved by --force
    if not force:
        for warning in newmark.check_time_step(model.assemble(cfg.params, cfg.formulation).system, sim.dt):
            raise UsageError(f"--dt {sim.dt:g}: {warning.replace(f'dt = {sim.dt:g} s ', '')} "
                             "(or give --force to run anyway)")
        if est["expected_seconds"] > TIME_LIMIT:
            raise UsageError(
                f"--t-end {sim.t_end:g}: {est['steps'] * est['points']:.3g} steps at --dt {sim.dt:g} are expected "
                f"to take about {_duration(est['expected_seconds'])}, above the limit of {_duration(TIME_LIMIT)}: "
                "shorten --t-end, raise --dt, or give --force")
    if not args.quiet:
        memory = (f", histories {_bytes(est['history_memory_bytes'])} in memory and "
                  f"{_bytes(est['history_file_bytes'])} on disk" if est["history_samples"] else "")
        runs = f" x {est['points']} points" if est["points"] > 1 else ""
        print(f"wormjax {command}: {est['steps']} steps{runs}{memory}, expected about "
              f"{_duration(est['expected_seconds'])}", file=sys.stderr)
        if est["streamed"]:
            print(f"wormjax {command}: the histories ({est['history_samples']} samples) do not fit the memory "
                  f"limit of {_bytes(limit)} (--memory-limit): streamed to {HISTORY_NPZ} in {est['segments']} "
                  f"segments of {est['segment_steps']} steps", file=sys.stderr)
    return est


def parse_bytes(text, option: str = "--memory-limit") -> float:
    """``"2e9"``, ``"500MB"``, ``"1.5 GB"`` -> bytes (decimal units B, kB, MB, GB, TB).

    Args:
        text: the value given. option: how messages name it.

    Returns:
        The number of bytes, finite and > 0 (else a :class:`UsageError` naming the value).
    """
    units = {"": 1.0, "b": 1.0, "kb": 1e3, "mb": 1e6, "gb": 1e9, "tb": 1e12}
    match = re.fullmatch(r"\s*([-+0-9.eE]+|nan|inf)\s*([a-zA-Z]*)\s*", str(text), flags=re.IGNORECASE)
    try:
        value = float(match.group(1)) * units[match.group(2).lower()]
    except (AttributeError, KeyError, ValueError):
        raise UsageError(f"{option} {text}: must be a number of bytes, e.g. 2e9 or 500MB") from None
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"{option} {text}: must be finite and > 0 (bytes)")
    return value


def memory_limit(args) -> float:
    """The memory (bytes) the histories may hold: ``--memory-limit`` or ``MEMORY_LIMIT``."""
    text = getattr(args, "memory_limit", None)
    return MEMORY_LIMIT if text is None else parse_bytes(text)


def _existing(path: str) -> str:
    """The nearest existing folder at or above ``path`` (where the files will be written)."""
    current = os.path.abspath(path)
    while not os.path.isdir(current) and os.path.dirname(current) != current:
        current = os.path.dirname(current)
    return current


def check_disk(args, cfg, est: dict, *, every: int = 1) -> None:
    """Refuse (:class:`UsageError`, whatever --force says) a run whose files would not fit
    the free space of the results folder's disk (``shutil.disk_usage``).

    Args:
        args: the command line (``out``, the folder). cfg: the configuration.
        est: the run's :func:`estimate`. every: steps per history sample.
    """
    import shutil

    need = est.get("history_disk_bytes", 0) * DISK_MARGIN
    if not need:
        return
    where = _existing(args.out or ".")
    try:
        usage = shutil.disk_usage(where)
    except OSError:   # the folder check that follows names the problem
        return
    if usage.total == 0 or not os.access(where, os.W_OK):   # /proc and the like: the folder check says why
        return
    free = usage.free
    if need > free:
        how = " (written in parts, then assembled)" if est["streamed"] else ""
        raise UsageError(
            f"--t-end {cfg.simulation.t_end:g}: the history ({est['history_samples']} samples, every {every} "
            f"steps) needs about {_bytes(need)} on disk{how}, but {where} has {_bytes(free)} free: raise --every "
            f"(now {every}), give --history off, shorten --t-end, or choose another --out")


def _header(cfg) -> str:
    return (f"wormjax configuration: preset {cfg.preset}, wheel {cfg.wheel}, formulation {cfg.formulation}, "
            f"contact {cfg.contact} (from {cfg.source})")


# --- simulate -----------------------------------------------------------------------------


def _natural_frequencies(params, formulation):
    from wormjax._model import modal

    state = modal.modes(params, formulation).states["mean"]
    return [float(f) for f in state.elastic_frequencies if np.isfinite(f)]


def run_simulation(cfg, *, progress=None, every: int | None = None, history: bool = True,
                   segment_steps: int | None = None, on_segment=None):
    """(response, summary dict) of the run a configuration describes (in segments of
    ``segment_steps`` steps, each passed to ``on_segment``, where given: wormjax.simulate)."""
    from wormjax._model import assembly as model
    from wormjax._response import simulation

    sim = cfg.simulation
    response = simulation.simulate(
        cfg.params, t_end=sim.t_end, dt=sim.dt, formulation=cfg.formulation, contact=cfg.contact,
        settle_time=sim.settle,
        dofs=sim.dofs, every=_every(sim) if every is None else every, gamma=sim.gamma, beta=sim.beta,
        progress=progress, history=history, envelope=history, segment_steps=segment_steps, on_segment=on_segment)
    summary = response.summary()
    summary["load"] = model.load_report(cfg.params, cfg.formulation)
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
    from wormjax._app import config as _config
    from wormjax._app import plots

    cfg = build_config(args)
    if args.print_config:
        sys.stdout.write(_config.dumps_toml(_config.resolve(cfg), header=_header(cfg)))
        return 0
    history = args.history != "off"
    every = _every(cfg.simulation, args)
    est = check_resources(args, cfg, "simulate", every=every, history=history)
    folder = _folder(args, "results/simulate")
    if est["streamed"]:
        return simulate_streamed(args, cfg, folder, est, every)
    response, summary = run_simulation(cfg, progress=_progress(args, "simulate"), every=every, history=history)
    folder.write_json(SUMMARY_JSON, summary)
    folder.write_text(CONFIG_TOML, _config.dumps_toml(_config.resolve(cfg), header=_header(cfg)))
    text = summary_text(summary)
    if history:
        text += (f"\nhistory.npz: every {every} steps ({every * cfg.simulation.dt:g} s), with the min and max "
                 f"over each sample's {every} steps (vibration_min/max, F_n_min/max) reaching the peaks above")
    folder.write_text(TABLE_TXT, text + "\n")
    if not history:
        _say(args, text)
        _finish(args, folder, cfg, estimate=est)
        return 0
    names = list(response.dof_names)
    t = np.asarray(response.t)
    vib = np.stack([np.asarray(response.channel(d)) for d in names], axis=1)
    envelope = {d: [np.asarray(x) for x in response.channel_envelope(d)] for d in names + ["F_n"]}
    folder.write_npz(HISTORY_NPZ, t=t, q=np.asarray(response.q), vibration=vib, dof_names=np.array(names),
                     vibration_min=np.stack([envelope[d][0] for d in names], axis=1),
                     vibration_max=np.stack([envelope[d][1] for d in names], axis=1),
                     F_n=np.asarray(response.channel("F_n")), F_n_min=envelope["F_n"][0],
                     F_n_max=envelope["F_n"][1], every=np.array(every),
                     transmission_error=np.asarray(response.channel("transmission_error")))
    shown = [d for d in ("theta_wy", "theta_gx", "theta_gy", "y1") if d in names] or names[:4]
    series = {d: vib[:, names.index(d)] for d in shown}
    fig = plots.time_histories(t, series, settle_time=cfg.simulation.settle,
                               envelopes={d: envelope[d] for d in shown} if every > 1 else None,
                               title=f"{cfg.preset} preset, {cfg.wheel} wheel, {cfg.formulation} mesh: "
                                     "vibration about equilibrium")
    folder.write_figure("time_histories.png", fig)
    plots.close(fig)
    keep = t >= cfg.simulation.settle
    if keep.sum() > 8:
        fig = plots.spectra(t[keep], {d: s[keep] for d, s in series.items()}, summary["mesh_frequency"],
                            natural=summary["natural_frequencies_mean_f"], title="amplitude spectra after settling")
        folder.write_figure("spectra.png", fig)
        plots.close(fig)
    _say(args, text)
    _finish(args, folder, cfg, estimate=est)
    return 0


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
        est: the run's :func:`estimate` (streamed). every: steps per history sample.
    """
    from wormjax._app import config as _config
    from wormjax._app import plots
    from wormjax._app.output import open_npz_member

    names = list(cfg.simulation.dofs)
    columns = dict(t=("f8", ()), q=("f8", (len(names),)), vibration=("f8", (len(names),)),
                   vibration_min=("f8", (len(names),)), vibration_max=("f8", (len(names),)),
                   F_n=("f8", ()), F_n_min=("f8", ()), F_n_max=("f8", ()), transmission_error=("f8", ()))
    stream = folder.stream_npz(HISTORY_NPZ, columns, rows=est["history_samples"], order=HISTORY_KEYS,
                               constants=dict(dof_names=np.array(names), every=np.array(every)))

    def append(segment):
        envelope = {d: segment.channel_envelope(d) for d in names + ["F_n"]}
        stream.append(t=segment.t, q=segment.q, vibration=np.stack([segment.channel(d) for d in names], axis=1),
                      vibration_min=np.stack([envelope[d][0] for d in names], axis=1),
                      vibration_max=np.stack([envelope[d][1] for d in names], axis=1),
                      F_n=segment.channel("F_n"), F_n_min=envelope["F_n"][0], F_n_max=envelope["F_n"][1],
                      transmission_error=segment.channel("transmission_error"))

    _, summary = run_simulation(cfg, progress=_progress(args, "simulate"), every=every,
                                segment_steps=est["segment_steps"], on_segment=append)
    summary["history_streamed"] = dict(segments=est["segments"], segment_steps=est["segment_steps"],
                                       memory_limit_bytes=est["memory_limit_bytes"])
    path = stream.close()
    folder.write_json(SUMMARY_JSON, summary)
    folder.write_text(CONFIG_TOML, _config.dumps_toml(_config.resolve(cfg), header=_header(cfg)))
    text = summary_text(summary) + (
        f"\nhistory.npz: every {every} steps ({every * cfg.simulation.dt:g} s), with the min and max over each "
        f"sample's {every} steps (vibration_min/max, F_n_min/max) reaching the peaks above; streamed to disk "
        f"in {est['segments']} segments of {est['segment_steps']} steps (above --memory-limit "
        f"{_bytes(est['memory_limit_bytes'])}); wormjax._app.output.open_npz_member maps one array without loading it")
    folder.write_text(TABLE_TXT, text + "\n")
    t = open_npz_member(path, "t")
    shown = [d for d in ("theta_wy", "theta_gx", "theta_gy", "y1") if d in names] or names[:4]
    cols = [names.index(d) for d in shown]
    t_plot, series, low, high = _binned_history(path, cols)
    fig = plots.time_histories(t_plot, {d: series[:, j] for j, d in enumerate(shown)},
                               settle_time=cfg.simulation.settle,
                               envelopes={d: (low[:, j], high[:, j]) for j, d in enumerate(shown)},
                               title=f"{cfg.preset} preset, {cfg.wheel} wheel, {cfg.formulation} mesh: "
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
    _say(args, text)
    _finish(args, folder, cfg, estimate=est)
    return 0


def _binned_history(path, cols, *, points: int = PLOT_POINTS, block_rows: int = 1_000_000):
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


def modes_result(cfg, *, rpm_range=(0.1, 2.0), harmonics: int = 4):
    """Modal analysis, Floquet radius and resonant speeds of a configuration (plain data)."""
    from wormjax._model import modal
    from wormjax._model import assembly as model
    from wormjax._response import steady_state
    from wormjax._design import speed
    from wormjax._model.params import RPM

    m = modal.modes(cfg.params, cfg.formulation)
    f_mesh = float(model.mesh_frequency(cfg.params))
    rpm0 = float(cfg.params.worm_speed) / RPM
    per_rpm = f_mesh / rpm0
    mean = m.states["mean"]
    natural = sorted(float(f) for i, f in enumerate(mean.frequencies) if i not in mean.rigid and np.isfinite(f))
    resonances = speed.resonances(cfg.params, harmonics=harmonics, formulation=cfg.formulation)
    radius = float(steady_state.floquet_radius(cfg.params, dt=cfg.simulation.dt, formulation=cfg.formulation))
    return dict(modes=m, natural=natural, mesh_frequency=f_mesh, operating_rpm=rpm0, per_rpm=per_rpm,
                rpm=np.linspace(rpm_range[0] * rpm0, rpm_range[1] * rpm0, 200), resonances=resonances,
                floquet_radius=radius, harmonics=harmonics)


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
    from wormjax._app import plots
    from wormjax._app.output import summary_table

    cfg = build_config(args)
    if args.harmonics < 1:
        raise UsageError(f"--harmonics {args.harmonics}: must be >= 1")
    folder = _folder(args, "results/modes")
    res = modes_result(cfg, harmonics=args.harmonics)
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
    fig = plots.campbell(res["rpm"], res["natural"], res["per_rpm"], harmonics=res["harmonics"],
                         operating_rpm=res["operating_rpm"], title="interference diagram (mean f)")
    folder.write_figure("campbell.png", fig)
    plots.close(fig)
    near = sorted(res["resonances"], key=lambda r: abs(r["resonant_rpm"] - res["operating_rpm"]))[:5]
    summary = dict(frequencies={k: [float(f) for f in s.frequencies] for k, s in m.states.items()},
                   mode_numbers={k: mode_numbers(s) for k, s in m.states.items()},
                   mesh_frequency=res["mesh_frequency"], operating_rpm=res["operating_rpm"],
                   floquet_radius=res["floquet_radius"], nearest_resonances=near, warnings=m.warnings())
    folder.write_json(SUMMARY_JSON, summary)
    numbers = mode_numbers(m.states["mean"])
    table = summary_table([{"mode": numbers[i], **{f"{k} f [Hz]": float(s.frequencies[i])
                                                   for k, s in m.states.items()}}
                           for i in range(len(m.dof_names))],
                          title="Natural frequencies at min/mean/max of f (mode 0: rigid-body rotation)")
    text = [table, "", f"mesh frequency {res['mesh_frequency']:.5g} Hz at {res['operating_rpm']:.5g} rpm; "
                       f"Floquet radius {res['floquet_radius']:.6g}",
            summary_table(near, title="Resonant speeds nearest the operating speed")]
    text += [f"warning: {w}" for w in m.warnings()]
    folder.write_text(TABLE_TXT, "\n".join(text) + "\n")
    _say(args, "\n".join(text))
    _finish(args, folder, cfg)
    return 0


# --- sweep --------------------------------------------------------------------------------


def run_sweep(cfg, *, progress=None):
    """Rows (dicts of the swept values and metric values) of a configuration's [sweep],
    vmapped in batches by :func:`wormjax._design.sweep.sweep`; every row carries its Floquet radius."""
    from wormjax._design import sweep as _sweep

    metrics = list(cfg.sweep.metrics)
    if "floquet_radius" not in metrics:
        metrics.append("floquet_radius")
    result = _sweep.sweep(cfg.params, {name: list(values) for name, values in cfg.sweep.values},
                          mode=cfg.sweep.mode, metrics=tuple(metrics), formulation=cfg.formulation,
                          contact=cfg.contact, progress=progress, **response_options(cfg, cfg.sweep.response))
    header = result.header
    rows = [dict(zip(header, row)) for row in result.to_rows()]
    return rows, metrics


def response_options(cfg, response: str) -> dict:
    """The keyword arguments of a metric for the response asked for (wormjax.metrics)."""
    sim = cfg.simulation
    if response == "steady":
        return dict(response="steady", dt=sim.dt)
    return dict(response="transient", t_end=sim.t_end, dt=sim.dt, settle_time=sim.settle)


def check_response_flags(args, response: str) -> None:
    """--t-end sets the length of a run from rest: refused for the steady state."""
    if response == "steady" and getattr(args, "t_end", None) is not None:
        raise UsageError(f"--t-end {args.t_end:g}: applies to --response transient (a run from rest); "
                         "the steady state is one mesh period of the periodic orbit")


def response_text(cfg, response: str) -> str:
    sim = cfg.simulation
    if response == "steady":
        return f"operating state (one mesh period of the periodic orbit), dt = {sim.dt:g} s"
    return f"t_end = {sim.t_end:g} s from rest, dt = {sim.dt:g} s, peaks after {sim.settle:g} s"


def cmd_sweep(args) -> int:
    from wormjax._app import plots
    from wormjax._app.output import summary_table

    sweep_table = {}
    values = _parse_set(args.set)
    if values:
        sweep_table["values"] = values
    if args.mode:
        sweep_table["mode"] = args.mode
    if args.metrics:
        sweep_table["metrics"] = [m.strip() for m in args.metrics.split(",") if m.strip()]
    if args.response:
        sweep_table["response"] = args.response
    cfg = build_config(args, sweep=sweep_table or None)
    if cfg.sweep is None:
        raise UsageError("nothing to sweep: give [sweep] in the configuration or --set NAME=V1,V2,...")
    check_response_flags(args, cfg.sweep.response)
    est = check_resources(args, cfg, "sweep", history=False, points=cfg.sweep.size,
                          response=cfg.sweep.response)
    folder = _folder(args, "results/sweep")
    rows, metrics = run_sweep(cfg, progress=_progress(args, f"sweep ({cfg.sweep.size} runs)"))
    names = list(cfg.sweep.names)
    header = names + metrics
    folder.write_csv("sweep.csv", header, [[row[h] for h in header] for row in rows])
    folder.write_json(SUMMARY_JSON, dict(sweep=cfg.sweep.to_dict(), rows=rows,
                                         unstable_points=sum(r["floquet_radius"] > 1.0 for r in rows)))
    x_name = names[0]
    groups: dict = {}
    for row in rows:
        label = ", ".join(f"{n}={row[n]:.4g}" for n in names[1:]) or "all"
        groups.setdefault(label, []).append(row)
    xs = sorted({row[x_name] for row in rows})
    curves = {m: {label: [next((r[m] for r in g if r[x_name] == x), math.nan) for x in xs]
                  for label, g in groups.items()} for m in metrics}
    stability = {label: [next((r["floquet_radius"] for r in g if r[x_name] == x), math.nan) for x in xs]
                 for label, g in groups.items()}
    sim = cfg.simulation
    fig = plots.sweep_curves(xs, {metric_label(m): c for m, c in curves.items()}, xlabel=param_label(x_name),
                             stability=stability,
                             title=f"sweep of {', '.join(names)}: {cfg.preset} preset, {cfg.wheel} wheel, "
                                   f"{cfg.formulation} mesh, {response_text(cfg, cfg.sweep.response)}")
    folder.write_figure("sweep.png", fig)
    plots.close(fig)
    text = summary_table(rows, header, title=f"sweep ({cfg.sweep.mode}, {len(rows)} runs)")
    folder.write_text(TABLE_TXT, text + "\n")
    _say(args, text)
    unstable = [r for r in rows if r["floquet_radius"] > 1.0]
    if unstable:
        peaks = [m for m in metrics if m.startswith(("peak", "rms", "smooth_peak"))]
        if not peaks:
            consequence = "the drive is parametrically unstable there"
        elif cfg.sweep.response == "steady":
            consequence = f"they have no operating state: their {', '.join(peaks)} values are NaN"
        else:
            consequence = f"their {', '.join(peaks)} values only show how far a growing vibration got in t_end"
        _say(args, f"warning: {len(unstable)} of {len(rows)} points are Floquet-unstable (radius > 1); "
                   f"{consequence}")
    _finish(args, folder, cfg, estimate=est)
    return 0


def param_label(name: str) -> str:
    """A parameter's name with its SI unit, for an axis: ``"k_g [N/m]"``."""
    from wormjax._model.params import field_info

    unit = next((info["unit"] for info in field_info() if info["name"] == name), "")
    return f"{name} [{unit or '-'}]"


def metric_label(metric: str) -> str:
    """A sweep metric with its unit, for an axis: ``"peak theta_gx [rad]"``."""
    from wormjax._response.drive import CHANNEL_UNITS, VIBRATION_PREFIX

    kind, _, target = metric.partition(":")
    if target:
        unit = CHANNEL_UNITS.get(VIBRATION_PREFIX + target, CHANNEL_UNITS.get(target, ""))
        return f"{kind} {target} [{unit or '-'}]"
    return {"floquet_radius": "Floquet radius [-]"}.get(metric, f"{metric} [-]")


# --- tune ---------------------------------------------------------------------------------


def cmd_tune(args) -> int:
    from wormjax._app import plots
    from wormjax._design import tune
    from wormjax._app.output import summary_table
    from wormjax._app import config as _config

    tune_table = {}
    if args.channel:
        tune_table["channel"] = args.channel
    if args.parameters:
        tune_table["parameters"] = [p.strip() for p in args.parameters.split(",") if p.strip()]
    if args.iterations is not None:
        tune_table["iterations"] = args.iterations
    if args.learning_rate is not None:
        tune_table["learning_rate"] = args.learning_rate
    if args.response:
        tune_table["response"] = args.response
    cfg = build_config(args, tune=tune_table, tune_defaults={
        "channel": tune.DEFAULT_CHANNEL, "parameters": list(tune.DEFAULT_PARAMETERS),
        "learning_rate": tune.DEFAULT_LEARNING_RATE, "iterations": tune.DEFAULT_ITERATIONS})
    tc = cfg.tune
    bounds = tune.default_bounds(cfg.params, tc.parameters)
    bounds.update(tc.bounds_dict())
    try:
        tune.check_bounds(cfg.params, bounds)
        tune.check_margin(args.margin)
    except ValueError as err:
        raise _config.ConfigError(f"config error: {err}") from None
    if tc.iterations < 1:
        raise UsageError(f"--iterations {tc.iterations}: must be >= 1")
    check_response_flags(args, tc.response)
    est = check_resources(args, cfg, "tune", history=False, iterations=tc.iterations, response=tc.response)
    folder = _folder(args, "results/tune")
    progress = _progress(args, f"tune ({tc.iterations} iterations)")
    result = tune.tune(cfg.params, tc.parameters, channel=tc.channel, bounds=bounds, iterations=tc.iterations,
                       learning_rate=tc.learning_rate, formulation=cfg.formulation, contact=cfg.contact,
                       margin=args.margin,
                       **response_options(cfg, tc.response),
                       progress=None if progress is None else (lambda i, n, rec: progress(i / n, i, n)))
    from wormjax._response.drive import CHANNEL_UNITS, VIBRATION_PREFIX

    unit = CHANNEL_UNITS[VIBRATION_PREFIX + tc.channel]
    keys = ["loss", "peak", "floquet_radius", *tc.parameters]
    header = ["iteration", "loss", "smooth_peak", "floquet_radius", *tc.parameters]
    folder.write_csv("path.csv", header, [[i] + [rec[k] for k in keys] for i, rec in enumerate(result.path)])
    folder.write_json(SUMMARY_JSON, dict(result.to_dict(), peak_is="smooth peak (soft maximum of |vibration|) "
                                                                 f"of {tc.channel}, {unit}, in the "
                                                                 f"{response_text(cfg, tc.response)}"))
    fig = plots.tuning_path(result.path, tc.parameters, peak_label=f"smooth peak of {tc.channel} [{unit}]",
                            units={p: param_label(p) for p in tc.parameters},
                            title=f"tuning of {', '.join(tc.parameters)}: smooth peak of {tc.channel} "
                                  f"({response_text(cfg, tc.response)})")
    folder.write_figure("path.png", fig)
    plots.close(fig)
    shown = {f"smooth peak [{unit}]": "peak", "Floquet radius": "floquet_radius",
             **{param_label(p): p for p in tc.parameters}}
    rows = [{"": "start", **{k: result.path[0][v] for k, v in shown.items()}},
            {"": "best", **{k: result.best[v] for k, v in shown.items()}}]
    text = summary_table(rows, title=f"tuning: smooth peak (soft maximum) of {tc.channel} over "
                                     f"{', '.join(tc.parameters)}")
    folder.write_text(TABLE_TXT, text + "\n")
    _say(args, text)
    _finish(args, folder, cfg, estimate=est)
    return 0


# --- response -----------------------------------------------------------------------------


def parse_speeds(text: str) -> list[float]:
    """``"300:3000:271"`` (first:last:count, rpm) or ``"1200,1500"`` -> worm speeds (rpm)."""
    try:
        if ":" in text:
            first, last, count = text.split(":")
            count = int(count)
            speeds = np.linspace(float(first), float(last), count).tolist() if count >= 1 else []
        else:
            speeds = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"--speed {text}: must be FIRST:LAST:COUNT (rpm, e.g. 300:3000:271) or a "
                         "comma-separated list of speeds") from None
    if not speeds or not all(math.isfinite(x) and x > 0.0 for x in speeds):
        raise UsageError(f"--speed {text}: must give at least one finite speed > 0 (rpm)")
    return speeds


def cmd_response(args) -> int:
    from wormjax._app import plots
    from wormjax._design import speed
    from wormjax._app.output import summary_table
    from wormjax._model.params import RPM

    speeds = parse_speeds(args.speed)
    channels = [c.strip() for c in (args.channels or ",".join(speed.DEFAULT_CHANNELS)).split(",") if c.strip()]
    from wormjax._design import metrics as _metrics

    for c in channels:
        try:
            _metrics.channel_key(c)
        except KeyError as err:
            raise UsageError(f"--channels {args.channels}: {err.args[0]}") from None
    cfg = build_config(args)
    check_response_flags(args, "steady")
    for flag, value, what in (("--sweep-periods", args.sweep_periods, "the brute-force sweep beside the branch"),
                              ("--max-points", args.max_points, "the continued branch"),
                              ("--periods", args.periods, "the continued branch"),
                              ("--accept-residual", args.accept_residual, "the continued branch")):
        if cfg.contact == "linear" and value is not None:
            raise UsageError(f"{flag} {value}: applies to --contact one_sided or backlash ({what})")
    if cfg.contact != "linear":
        periods = speed.SWEEP_PERIODS if args.sweep_periods is None else args.sweep_periods
        if periods < 1:
            raise UsageError(f"--sweep-periods {periods}: must be an integer >= 1")
        if args.max_points is not None and args.max_points < 2:
            raise UsageError(f"--max-points {args.max_points}: must be an integer >= 2")
        if args.periods is not None and args.periods < 1:
            raise UsageError(f"--periods {args.periods}: must be an integer >= 1")
        if args.accept_residual is not None and not (0.0 < args.accept_residual < 1.0):
            raise UsageError(f"--accept-residual {args.accept_residual}: must be in (0, 1)")
        rising = all(b > a for a, b in zip(speeds, speeds[1:]))
        falling = all(b < a for a, b in zip(speeds, speeds[1:]))
        if len(speeds) < 2 or not (rising or falling):
            raise UsageError(f"--speed {args.speed}: with --contact {cfg.contact} the speeds must be at least two, "
                             f"increasing or decreasing (the branch runs from the first to the last)")
        return _contact_response(args, cfg, speeds, channels, periods)
    slowest = dataclasses.replace(cfg, params=cfg.params.replace(worm_speed=min(speeds) * RPM))
    est = check_resources(args, slowest, "response", history=False, points=len(speeds), response="steady")
    folder = _folder(args, "results/response")
    result = speed.speed_response(cfg.params, speeds, channels=tuple(channels), dt=cfg.simulation.dt,
                                  formulation=cfg.formulation,
                                  progress=_progress(args, f"speed response ({len(speeds)} speeds)"))
    rows = result.rows()
    header = list(rows[0])
    folder.write_csv("speed_response.csv", header, [[row[h] for h in header] for row in rows])
    folder.write_csv("resonances.csv", ["mode", "frequency_Hz", "harmonic", "resonant_rpm"],
                     [[r["mode"], r["frequency"], r["harmonic"], r["resonant_rpm"]] for r in result.resonances])
    unstable = [float(x) for x in result.rpm[result.unstable]]
    folder.write_json(SUMMARY_JSON, dict(
        settings=result.settings, static_mesh_force=result.static_mesh_force, rows=rows,
        unstable_speeds_rpm=unstable, resonances=result.resonances,
        dynamic_factor_max=float(np.nanmax(result.dynamic_factor)) if np.any(np.isfinite(result.dynamic_factor))
        else None))
    fig = plots.speed_response(result, title=f"speed response: {cfg.preset} preset, {cfg.wheel} wheel, "
                                             f"{cfg.formulation} mesh, operating state, dt <= "
                                             f"{cfg.simulation.dt:g} s")
    folder.write_figure("speed_response.png", fig)
    plots.close(fig)
    worst = int(np.nanargmax(result.dynamic_factor)) if np.any(np.isfinite(result.dynamic_factor)) else None
    lines = [f"speed response over {len(speeds)} speeds, {result.rpm.min():g} to {result.rpm.max():g} rpm; "
             f"static mesh load {result.static_mesh_force:.4g} N"]
    if worst is not None:
        lines.append(f"largest dynamic factor K_v = {result.dynamic_factor[worst]:.3g} at "
                     f"{result.rpm[worst]:.4g} rpm")
    lines.append(f"{len(unstable)} of {len(speeds)} speeds are Floquet-unstable (no operating state)")
    near = [dict(mode=r["mode"], harmonic=r["harmonic"], rpm=r["resonant_rpm"], frequency_Hz=r["frequency"])
            for r in result.resonances]
    text = "\n".join(lines) + ("\n\n" + summary_table(near, title="Resonances in the range") if near else "")
    folder.write_text(TABLE_TXT, text + "\n")
    _say(args, text)
    _finish(args, folder, cfg, estimate=est)
    return 0


CONTINUATION_PERIODS = 3000


def _contact_response(args, cfg, speeds, channels, periods) -> int:
    """``wormjax response`` with a contact law: the continued branch and the up/down sweeps."""
    from wormjax._app import plots
    from wormjax._design import speed
    from wormjax._model.params import RPM

    slowest = dataclasses.replace(cfg, params=cfg.params.replace(worm_speed=min(speeds) * RPM))
    # mesh periods: those of the two sweeps, and the branch's (about 100 points of 3 Newton
    # steps, each a period with 2n + 1 = 29 tangents, counted as 10 periods)
    est = check_resources(args, slowest, "response", history=False,
                          points=2 * len(speeds) * periods + CONTINUATION_PERIODS, response="steady")
    folder = _folder(args, "results/response")
    # the branch options given on the command line; contact_speed_response's defaults for the rest
    branch = {name: value for name, value in (("max_points", args.max_points), ("periods", args.periods),
                                              ("accept_residual", args.accept_residual)) if value is not None}
    try:
        result = speed.contact_speed_response(
            cfg.params, speeds, contact=cfg.contact, channels=tuple(channels), dt=cfg.simulation.dt,
            formulation=cfg.formulation, sweep_periods=periods, **branch,
            progress=_progress(args, f"continuation and sweeps ({len(speeds)} speeds)"))
    except speed.StartOrbitError as err:
        raise UsageError(f"--periods {args.periods}: {err}") from None
    rows = result.rows()
    header = list(rows[0])
    folder.write_csv("speed_response.csv", header, [[row[h] for h in header] for row in rows])
    sweep_rows = result.sweep_rows()
    header = list(sweep_rows[0])
    folder.write_csv("sweep_up_down.csv", header, [[row[h] for h in header] for row in sweep_rows])
    folder.write_csv("resonances.csv", ["mode", "frequency_Hz", "harmonic", "resonant_rpm"],
                     [[r["mode"], r["frequency"], r["harmonic"], r["resonant_rpm"]] for r in result.resonances])
    summary = result.summary()
    folder.write_json(SUMMARY_JSON, dict(summary, folds=result.folds, resonances=result.resonances))
    fig = plots.contact_speed_response(
        result, title=f"speed response: {cfg.preset} preset, {cfg.wheel} wheel, {cfg.contact} contact, "
                      f"{result.settings['steps_per_period']} steps per mesh period")
    folder.write_figure("speed_response.png", fig)
    plots.close(fig)
    folds = ", ".join(f"{f['rpm']:.6g}" for f in result.folds) or "none"
    orbits = "" if result.settings["periods"] == 1 else f" of {result.settings['periods']}-period orbits"
    lines = [f"branch{orbits} of {len(result.rpm)} points from {speeds[0]:g} to {speeds[-1]:g} rpm "
             f"({result.branch.message}); "
             f"{int(np.count_nonzero(result.unstable))} unstable; largest residual {summary['max_residual']:.2g}",
             f"folds at {folds} rpm",
             f"brute-force sweeps ({periods} mesh periods per speed, {len(speeds)} speeds): jump up at "
             f"{summary['jump_up_rpm']:.6g} rpm, down at {summary['jump_down_rpm']:.6g} rpm; hysteresis band "
             f"{summary['hysteresis_band_rpm'] or 'none on this grid'}"]
    beyond = summary["beyond_clearance"]
    if cfg.contact == "one_sided" and (beyond["branch_points"] or beyond["sweep_up_rpm"] or beyond["sweep_down_rpm"]):
        lines.append(f"warning: the flanks part by more than the backlash ({result.backlash:.4g} m) at "
                     f"{beyond['branch_points']} branch points and, in the sweeps, at "
                     f"{len(beyond['sweep_up_rpm'])} speeds up and {len(beyond['sweep_down_rpm'])} down: a drive "
                     f"with that clearance strikes its back flank there (--contact backlash models it)")
    text = "\n".join(lines)
    folder.write_text(TABLE_TXT, text + "\n")
    _say(args, text)
    _finish(args, folder, cfg, estimate=est)
    return 0


# --- check --------------------------------------------------------------------------------


LOAD_UNITS = {"motor_torque": "N m", "receiver_torque": "N m"}  # every other entry is a ratio (-)


def check_text(cfg) -> tuple[str, dict]:
    from wormjax._model import geometry
    from wormjax._model import assembly as model
    from wormjax._app.output import summary_table
    from wormjax._model.params import field_info

    lines = [f"Geometry check of preset {cfg.preset} ({cfg.wheel} wheel):"]
    found = geometry.check(cfg.params)
    lines += [f"  - {line}" for line in found] or ["  consistent"]
    rows = []
    for info in field_info():
        value = getattr(cfg.params, info["name"])
        if info["check"] == "shape":
            value = type(value).__name__
        else:
            value = float(value)
        rows.append({"parameter": info["name"], "value": value, "unit": info["unit"], "meaning": info["doc"]})
    lines += ["", summary_table(rows, title="Parameters (SI)")]
    load = model.load_report(cfg.params, cfg.formulation)
    lines += ["", summary_table([{"quantity": k, "value": v, "unit": LOAD_UNITS.get(k, "-")}
                                 for k, v in load.items()], title=f"Load report ({cfg.formulation} mesh)")]
    return "\n".join(lines), dict(geometry=found, parameters=rows, load=load)


def cmd_check(args) -> int:
    cfg = build_config(args)
    folder = _folder(args, "") if args.out else None
    text, data = check_text(cfg)
    _say(args, text)
    if folder is not None:
        folder.write_json(SUMMARY_JSON, data)
        folder.write_text(TABLE_TXT, text + "\n")
        _finish(args, folder, cfg)
    return 0


# --- parser -------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad command line is a :class:`UsageError` (one line, exit status 2)."""

    def error(self, message):
        raise UsageError(message)


VALUE_OPTIONS = ("--t-end", "--dt", "--every", "--param", "--set", "--steps", "--learning-rate", "--margin",
                 "--harmonics", "--speed", "--devices", "--memory-limit")


def _attach_negative_values(argv):
    """``--dt -1e-6`` -> ``--dt=-1e-6``: argparse takes a negative number in exponent
    notation for an option and would answer "expected one argument"."""
    out, i = [], 0
    argv = list(argv)
    while i < len(argv):
        token = argv[i]
        # a value that starts like a negative number (also a list, "-5,10", or a range)
        if token in VALUE_OPTIONS and i + 1 < len(argv) and re.fullmatch(r"-\.?[0-9][0-9eE+\-.,:]*", argv[i + 1]):
            out.append(f"{token}={argv[i + 1]}")
            i += 2
            continue
        out.append(token)
        i += 1
    return out


def build_parser() -> argparse.ArgumentParser:
    from wormjax import __version__
    from wormjax._app.config import FORMULATIONS, PRESETS, WHEELS
    from wormjax._model.contact import LAWS as CONTACT_LAWS

    parser = _Parser(prog="wormjax", description="Dynamics of a 14-DOF worm gear drive.")
    parser.add_argument("--version", action="version", version=f"wormjax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    def common(p, default_out):
        p.add_argument("--config", metavar="FILE", help="TOML configuration (default: the paper preset)")
        p.add_argument("--preset", choices=PRESETS, help="parameter preset (overrides the file)")
        p.add_argument("--wheel", choices=WHEELS, help="wheel material of the preset")
        p.add_argument("--formulation", choices=FORMULATIONS, help="mesh formulation")
        p.add_argument("--contact", choices=CONTACT_LAWS,
                       help="contact law of the mesh: linear (the paper's), one_sided, backlash")
        p.add_argument("--param", action="append", metavar="NAME=VALUE", help="override one [params] value (SI)")
        p.add_argument("--out", metavar="DIR", help=f"results folder (default {default_out or 'none'})")
        p.add_argument("--overwrite", action="store_true",
                       help="replace the whole contents of an existing, non-empty results folder")
        p.add_argument("--t-end", type=float, help="simulated time (s)")
        p.add_argument("--dt", type=float, help="time step (s)")
        p.add_argument("--quiet", action="store_true", help="no progress bars, no resource estimate")
        p.add_argument("--force", action="store_true",
                       help=f"run even above the time limit ({TIME_LIMIT:g} s expected) or with a step that "
                            "resolves no mode (a history that would not fit the free disk is refused anyway)")
        p.add_argument("--devices", type=int, metavar="N", help="CPU devices to run on (default: one per core)")

    p = sub.add_parser("simulate", help="one run: time histories, peaks, spectra, Floquet radius")
    common(p, "results/simulate")
    p.add_argument("--print-config", action="store_true", help="write the full resolved TOML to stdout and exit")
    p.add_argument("--every", type=int, metavar="N",
                   help=f"keep every N-th step in the histories (default: one sample per {HISTORY_SAMPLE:g} s)")
    p.add_argument("--history", choices=("on", "off"), default="on",
                   help="off: keep no histories (peaks, extremes and RMS only; memory independent of t_end)")
    p.add_argument("--memory-limit", metavar="BYTES",
                   help=f"memory the histories may hold (default {_bytes(MEMORY_LIMIT)}; e.g. 2e9, 500MB); "
                        "longer histories are streamed to history.npz on disk in segments of the run, "
                        "with the same samples and peaks")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("modes", help="natural frequencies, mode shapes, Floquet radius, interference diagram")
    common(p, "results/modes")
    p.add_argument("--harmonics", type=int, default=4, help="mesh-frequency harmonics in the diagram")
    p.set_defaults(func=cmd_modes)

    p = sub.add_parser("sweep", help="grid or zip sweep of parameters ([sweep] or --set)")
    common(p, "results/sweep")
    p.add_argument("--set", action="append", metavar="NAME=V1,V2,...", help="values of a swept parameter (SI)")
    p.add_argument("--mode", choices=("grid", "zip"))
    p.add_argument("--metrics", help="comma-separated metrics, e.g. peak:theta_gx,efficiency,floquet_radius")
    p.add_argument("--response", choices=("steady", "transient"),
                   help="steady (default): the operating state; transient: --t-end from rest")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("tune", help="gradient-based design tuning (optax) subject to Floquet stability")
    common(p, "results/tune")
    p.add_argument("--channel", help="DOF whose peak amplitude is minimised (default theta_gy)")
    p.add_argument("--parameters", help="comma-separated Params fields (default k_w,k_g)")
    p.add_argument("--iterations", type=int, help="optimiser iterations (default 10)")
    p.add_argument("--learning-rate", type=float)
    p.add_argument("--margin", type=float, default=None, help="required Floquet margin: radius <= 1 - margin")
    p.add_argument("--response", choices=("steady", "transient"),
                   help="steady (default): minimise the operating state's peak; transient: of --t-end from rest")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("response", help="speed response: steady peaks, dynamic factor, Floquet radius "
                                        "against worm speed")
    common(p, "results/response")
    p.add_argument("--speed", default="300:3000:271",
                   help="worm speeds, FIRST:LAST:COUNT or a comma-separated list (rpm; default 300:3000:271)")
    p.add_argument("--channels", help="comma-separated DOFs or channels whose steady peaks are kept "
                                      "(default theta_gy,theta_wy,theta_gx)")
    p.add_argument("--sweep-periods", type=int, metavar="N",
                   help="with --contact one_sided or backlash: mesh periods of time stepping per speed in the "
                        "brute-force up/down sweep beside the continued branch (default 200; the last is recorded)")
    p.add_argument("--max-points", type=int, metavar="N",
                   help="with --contact one_sided or backlash: the most points of the continued branch "
                        "(default 400)")
    p.add_argument("--periods", type=int, metavar="K",
                   help="with --contact one_sided or backlash: follow a branch of orbits of K mesh periods "
                        "(default 1; K > 1 starts where the operating state at the first speed has K periods)")
    p.add_argument("--accept-residual", type=float, metavar="R",
                   help="with --contact one_sided or backlash: the relative residual a branch point is taken at "
                        "once Newton stops improving (default 1e-8; about 1e-6 follows branches of many impacts)")
    p.set_defaults(func=cmd_response)

    p = sub.add_parser("check", help="geometry check, parameter table with units, load report")
    common(p, None)
    p.set_defaults(func=cmd_check)
    return parser


def _command_of(argv) -> str:
    return next((a for a in argv if a in ("simulate", "modes", "sweep", "tune", "response", "check")), "")


def _interrupted(args, command: str) -> int:
    what, status = ("terminated (SIGTERM)", EXIT_TERMINATED) if _terminated else ("interrupted", EXIT_INTERRUPTED)
    folder = getattr(args, "results", None)
    progress = getattr(args, "progress", None)
    start = "\n" if progress is not None and progress.open_line else ""
    if folder is None:
        where = "nothing was written"
    elif folder.committed:
        where = f"{folder.path} was complete before the interrupt"
    else:
        folder.abort()
        where = f"nothing was written to {folder.path}"
    print(f"{start}wormjax {command}: {what}; {where}", file=sys.stderr)
    return status


_terminated: list = []   # the SIGTERM of the current run, once it has arrived


def main(argv=None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); returns the exit status:
    0, 2 for a bad command line, configuration or results folder, 130 for an interrupt
    (SIGINT, Ctrl-C), 143 for SIGTERM. SIGTERM is handled like Ctrl-C while the command
    runs (in the main thread; the previous handler is restored afterwards)."""
    from wormjax._app.output import sigterm_as_interrupt

    _terminated.clear()
    with sigterm_as_interrupt(_terminated):
        try:
            return _main(argv)
        except KeyboardInterrupt:   # a SIGTERM between the command's own handlers and here
            return _interrupted(argparse.Namespace(), _command_of(sys.argv[1:] if argv is None else argv))


def _main(argv=None) -> int:
    from wormjax._app.config import ConfigError
    from wormjax._app.output import ResultsFolderError

    argv = list(sys.argv[1:] if argv is None else argv)
    command = _command_of(argv)
    args = argparse.Namespace(command=command)
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(_attach_negative_values(argv))
        except SystemExit as done:  # --help, --version
            return int(done.code or 0)
        args.argv = argv
        if getattr(args, "func", None) is None:
            parser.print_help(sys.stderr)
            return EXIT_USAGE
        from wormjax._design import devices  # before anything starts JAX's backend

        try:
            devices.use_cpu_devices(args.devices, if_started="keep" if args.devices is None else "raise")
        except (ValueError, RuntimeError) as err:
            raise UsageError(f"{'' if args.devices is None else '--devices: '}{err}") from None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return int(args.func(args) or 0)
    except (ConfigError, ResultsFolderError, UsageError) as err:
        folder = getattr(args, "results", None)
        if folder is not None and not folder.committed:
            folder.abort()
        print(f"wormjax{' ' + command if command else ''}: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return _interrupted(args, command)
    except BaseException as err:  # an interrupt raised inside a JAX callback arrives wrapped
        folder = getattr(args, "results", None)
        if folder is not None and not folder.committed:
            folder.abort()
        if "KeyboardInterrupt" not in f"{type(err).__name__}: {err}":
            raise
        return _interrupted(args, command)


def run() -> None:
    """The ``wormjax`` executable: :func:`main` on ``sys.argv``, then exit with its status.

    After an interrupt or SIGTERM the process leaves at once (``os._exit``, streams flushed): XLA's
    threads may still be running the interrupted computation, and tearing the interpreter
    down under them can crash the process instead of ending it with status 130.
    """
    status = main()
    if status in (EXIT_INTERRUPTED, EXIT_TERMINATED):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)


if __name__ == "__main__":
    run()
