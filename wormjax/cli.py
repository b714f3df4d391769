"""The ``wormjax`` command: simulate, modes, sweep, tune, check.

Every subcommand reads an optional TOML configuration (``--config``; without one the
built-in ``paper`` preset), applies the command-line overrides to it, and checks the whole
configuration and the results folder before computing anything. A bad configuration
prints one message naming the key and value to stderr and exits with status 2, writing
nothing. Results go to a folder that must not exist or be empty unless ``--overwrite``;
every file is written atomically (a complete file or none).

Examples:
    wormjax simulate                          # paper preset, 2 s, results/simulate
    wormjax simulate --t-end 0.2 --out run1
    wormjax simulate --print-config > my.toml
    wormjax modes --out results/modes
    wormjax sweep --set mu=0.05,0.06,0.07 --metrics peak:theta_gx,floquet_radius
    wormjax tune --steps 5 --t-end 0.2
    wormjax check --wheel cast_iron
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings

import numpy as np

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

SUMMARY_JSON = "summary.json"
HISTORY_NPZ = "history.npz"
TABLE_TXT = "table.txt"
CONFIG_TOML = "config.toml"
HISTORY_SAMPLE = 1e-4  # s between kept samples of the saved histories (unless [simulation] every > 1)
SHORT_SETTLE_FRACTION = 0.25  # settle_time = this * t_end where --t-end is below the default settle time


class TextProgress:
    """A text progress bar on stderr, for simulate's ``progress=`` callback."""

    def __init__(self, label: str, *, stream=None, width: int = 30):
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.start = time.monotonic()
        self._last = -1

    def __call__(self, fraction, done=None, total=None):
        fraction = min(max(float(fraction), 0.0), 1.0)
        filled = int(round(fraction * self.width))
        percent = int(fraction * 100)
        if percent == self._last and fraction < 1.0:
            return
        self._last = percent
        elapsed = time.monotonic() - self.start
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (self.width - filled)}] {percent:3d}% "
                          f"{elapsed:6.1f} s")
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
    """The checked :class:`wormjax.config.Config` of a command line (raises ConfigError)."""
    from wormjax import config as _config

    source = "<command line>"
    data: dict = {}
    if getattr(args, "config", None):
        source = args.config
        data = _config.read_toml(args.config)
    if not isinstance(data, dict):
        data = {"": data}
    for key in ("preset", "wheel", "formulation"):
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
    if simulation:
        table = data.setdefault("simulation", {})
        if isinstance(table, dict):
            table.update(simulation)
            t_end = table.get("t_end", _config.DEFAULT_T_END)
            if ("settle_time" not in table and isinstance(t_end, (int, float))
                    and t_end <= _config.DEFAULT_SETTLE_TIME):
                table["settle_time"] = SHORT_SETTLE_FRACTION * t_end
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
    from wormjax.output import prepare_results_folder

    return prepare_results_folder(args.out or default, overwrite=args.overwrite)


def _say(args, text: str = "") -> None:
    print(text)


def _progress(args, label: str):
    return None if args.quiet else TextProgress(label)


def _every(sim) -> int:
    return sim.every if sim.every > 1 else max(1, int(round(HISTORY_SAMPLE / sim.dt)))


def _header(cfg) -> str:
    return (f"wormjax configuration: preset {cfg.preset}, wheel {cfg.wheel}, formulation {cfg.formulation} "
            f"(from {cfg.source})")


# --- simulate -----------------------------------------------------------------------------


def _natural_frequencies(params, formulation):
    from wormjax import modal

    state = modal.modes(params, formulation).states["mean"]
    return [float(f) for f in state.elastic_frequencies if np.isfinite(f)]


def run_simulation(cfg, *, progress=None):
    """(response, summary dict) of the run a configuration describes."""
    from wormjax import model, simulation

    sim = cfg.simulation
    response = simulation.simulate(
        cfg.params, t_end=sim.t_end, dt=sim.dt, formulation=cfg.formulation, settle_time=sim.settle_time,
        dofs=sim.dofs, every=_every(sim), gamma=sim.gamma, beta=sim.beta, progress=progress)
    summary = response.summary()
    summary["load"] = model.load_report(cfg.params, cfg.formulation)
    summary["mesh_frequency"] = float(model.mesh_frequency(cfg.params))
    summary["natural_frequencies_mean_f"] = _natural_frequencies(cfg.params, cfg.formulation)
    summary["amplitudes_about"] = ("static equilibrium at the mean mesh stiffness (rigid-body rotation "
                                   "removed), after settle_time")
    return response, summary


def summary_text(summary: dict) -> str:
    from wormjax.output import summary_table
    from wormjax.simulation import CHANNEL_UNITS, VIBRATION_PREFIX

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
    from wormjax import config as _config, plots

    cfg = build_config(args)
    if args.print_config:
        sys.stdout.write(_config.dumps_toml(_config.resolve(cfg), header=_header(cfg)))
        return 0
    folder = _folder(args, "results/simulate")
    response, summary = run_simulation(cfg, progress=_progress(args, "simulate"))
    names = list(response.dof_names)
    t = np.asarray(response.t)
    vib = np.stack([np.asarray(response.channel(d)) for d in names], axis=1)
    folder.write_json(SUMMARY_JSON, summary)
    folder.write_text(CONFIG_TOML, _config.dumps_toml(_config.resolve(cfg), header=_header(cfg)))
    folder.write_npz(HISTORY_NPZ, t=t, q=np.asarray(response.q), vibration=vib, dof_names=np.array(names),
                     F_n=np.asarray(response.channel("F_n")),
                     transmission_error=np.asarray(response.channel("transmission_error")))
    text = summary_text(summary)
    folder.write_text(TABLE_TXT, text + "\n")
    shown = [d for d in ("theta_wy", "theta_gx", "theta_gy", "y1") if d in names] or names[:4]
    series = {d: vib[:, names.index(d)] for d in shown}
    fig = plots.time_histories(t, series, settle_time=cfg.simulation.settle_time,
                               title=f"{cfg.preset} preset, {cfg.wheel} wheel, {cfg.formulation} mesh: "
                                     "vibration about equilibrium")
    folder.write_figure("time_histories.png", fig)
    plots.close(fig)
    keep = t >= cfg.simulation.settle_time
    if keep.sum() > 8:
        fig = plots.spectra(t[keep], {d: s[keep] for d, s in series.items()}, summary["mesh_frequency"],
                            natural=summary["natural_frequencies_mean_f"], title="amplitude spectra after settling")
        folder.write_figure("spectra.png", fig)
        plots.close(fig)
    _say(args, text)
    _say(args, f"\nwrote {', '.join(folder.written)} to {folder.path}")
    return 0


# --- modes --------------------------------------------------------------------------------


def modes_result(cfg, *, rpm_range=(0.1, 2.0), harmonics: int = 4):
    """Modal analysis, Floquet radius and resonant speeds of a configuration (plain data)."""
    from wormjax import modal, model, simulation
    from wormjax.params import RPM

    m = modal.modes(cfg.params, cfg.formulation)
    f_mesh = float(model.mesh_frequency(cfg.params))
    rpm0 = float(cfg.params.worm_speed) / RPM
    per_rpm = f_mesh / rpm0
    natural = [float(f) for f in m.states["mean"].elastic_frequencies if np.isfinite(f)]
    resonances = [dict(mode=i + 1, frequency=f, harmonic=k, resonant_rpm=f / (k * per_rpm))
                  for i, f in enumerate(natural) for k in range(1, harmonics + 1)]
    radius = float(simulation.floquet_radius(cfg.params, cfg.simulation.dt, formulation=cfg.formulation))
    return dict(modes=m, natural=natural, mesh_frequency=f_mesh, operating_rpm=rpm0, per_rpm=per_rpm,
                rpm=np.linspace(rpm_range[0] * rpm0, rpm_range[1] * rpm0, 200), resonances=resonances,
                floquet_radius=radius, harmonics=harmonics)


def cmd_modes(args) -> int:
    from wormjax import plots
    from wormjax.output import summary_table

    cfg = build_config(args)
    folder = _folder(args, "results/modes")
    res = modes_result(cfg, harmonics=args.harmonics)
    m = res["modes"]
    rows = []
    for level_name, state in m.states.items():
        for i, f in enumerate(state.frequencies):
            rows.append([level_name, state.level, i + 1, float(f), i in state.rigid, i in state.divergent,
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
                   mesh_frequency=res["mesh_frequency"], operating_rpm=res["operating_rpm"],
                   floquet_radius=res["floquet_radius"], nearest_resonances=near, warnings=m.warnings())
    folder.write_json(SUMMARY_JSON, summary)
    table = summary_table([{"mode": i + 1, **{f"{k} f [Hz]": float(s.frequencies[i]) for k, s in m.states.items()}}
                           for i in range(len(m.dof_names))], title="Natural frequencies at min/mean/max of f")
    text = [table, "", f"mesh frequency {res['mesh_frequency']:.5g} Hz at {res['operating_rpm']:.5g} rpm; "
                       f"Floquet radius {res['floquet_radius']:.6g}",
            summary_table(near, title="Resonant speeds nearest the operating speed")]
    text += [f"warning: {w}" for w in m.warnings()]
    folder.write_text(TABLE_TXT, "\n".join(text) + "\n")
    _say(args, "\n".join(text))
    _say(args, f"\nwrote {', '.join(folder.written)} to {folder.path}")
    return 0


# --- sweep --------------------------------------------------------------------------------


def run_sweep(cfg, *, progress=None):
    """Rows (dicts of the swept values and metric values) of a configuration's [sweep],
    vmapped in batches by :func:`wormjax.sweep.sweep`; every row carries its Floquet radius."""
    from wormjax import sweep as _sweep

    metrics = list(cfg.sweep.metrics)
    if "floquet_radius" not in metrics:
        metrics.append("floquet_radius")
    sim = cfg.simulation
    result = _sweep.sweep(cfg.params, {name: list(values) for name, values in cfg.sweep.values},
                          mode=cfg.sweep.mode, metrics=tuple(metrics), t_end=sim.t_end, dt=sim.dt,
                          settle_time=sim.settle_time, formulation=cfg.formulation, progress=progress)
    header = result.header
    rows = [dict(zip(header, row)) for row in result.to_rows()]
    return rows, metrics


def cmd_sweep(args) -> int:
    from wormjax import plots
    from wormjax.output import summary_table

    sweep_table = {}
    values = _parse_set(args.set)
    if values:
        sweep_table["values"] = values
    if args.mode:
        sweep_table["mode"] = args.mode
    if args.metrics:
        sweep_table["metrics"] = [m.strip() for m in args.metrics.split(",") if m.strip()]
    cfg = build_config(args, sweep=sweep_table or None)
    if cfg.sweep is None:
        raise UsageError("nothing to sweep: give [sweep] in the configuration or --set NAME=V1,V2,...")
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
    fig = plots.sweep_curves(xs, curves, xlabel=x_name, stability=stability, title=f"sweep of {', '.join(names)}")
    folder.write_figure("sweep.png", fig)
    plots.close(fig)
    text = summary_table(rows, header, title=f"sweep ({cfg.sweep.mode}, {len(rows)} runs)")
    folder.write_text(TABLE_TXT, text + "\n")
    _say(args, text)
    unstable = [r for r in rows if r["floquet_radius"] > 1.0]
    if unstable:
        _say(args, f"warning: {len(unstable)} of {len(rows)} points are Floquet-unstable (radius > 1); "
                   "their peak amplitudes are not meaningful")
    _say(args, f"\nwrote {', '.join(folder.written)} to {folder.path}")
    return 0


# --- tune ---------------------------------------------------------------------------------


def cmd_tune(args) -> int:
    from wormjax import plots, tune
    from wormjax.output import summary_table

    tune_table = {}
    if args.objective:
        tune_table["objective"] = args.objective
    if args.parameters:
        tune_table["parameters"] = [p.strip() for p in args.parameters.split(",") if p.strip()]
    if args.steps is not None:
        tune_table["steps"] = args.steps
    if args.learning_rate is not None:
        tune_table["learning_rate"] = args.learning_rate
    cfg = build_config(args, tune=tune_table, tune_defaults={
        "objective": tune.DEFAULT_OBJECTIVE, "parameters": list(tune.DEFAULT_PARAMETERS),
        "learning_rate": tune.DEFAULT_LEARNING_RATE, "steps": tune.DEFAULT_STEPS})
    tc = cfg.tune
    bounds = tune.default_bounds(cfg.params, tc.parameters)
    bounds.update(tc.bounds_dict())
    tune.check_bounds(cfg.params, bounds)
    folder = _folder(args, "results/tune")
    sim = cfg.simulation
    progress = _progress(args, f"tune ({tc.steps} steps)")
    result = tune.tune(cfg.params, tc.parameters, objective=tc.objective, bounds=bounds, steps=tc.steps,
                       learning_rate=tc.learning_rate, t_end=sim.t_end, dt=sim.dt, settle_time=sim.settle_time,
                       formulation=cfg.formulation, margin=args.margin,
                       progress=None if progress is None else (lambda i, n, rec: progress(i / n, i, n)))
    header = ["iteration", "loss", "peak", "floquet_radius", *tc.parameters]
    folder.write_csv("path.csv", header, [[i] + [rec[h] for h in header[1:]] for i, rec in enumerate(result.path)])
    folder.write_json(SUMMARY_JSON, result.to_dict())
    fig = plots.tuning_path(result.path, tc.parameters, title=f"tuning of {', '.join(tc.parameters)}: "
                                                                 f"peak of {tc.objective}")
    folder.write_figure("path.png", fig)
    plots.close(fig)
    rows = [{"": "start", **{k: result.path[0][k] for k in header[2:]}},
            {"": "best", **{k: result.best[k] for k in header[2:]}}]
    text = summary_table(rows, title=f"tuning: peak of {tc.objective} over {', '.join(tc.parameters)}")
    folder.write_text(TABLE_TXT, text + "\n")
    _say(args, text)
    _say(args, f"\nwrote {', '.join(folder.written)} to {folder.path}")
    return 0


# --- check --------------------------------------------------------------------------------


def check_text(cfg) -> tuple[str, dict]:
    from wormjax import geometry, model
    from wormjax.output import summary_table
    from wormjax.params import field_info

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
    lines += ["", summary_table([{"quantity": k, "value": v} for k, v in load.items()],
                                title=f"Load report ({cfg.formulation} mesh)")]
    return "\n".join(lines), dict(geometry=found, parameters=rows, load=load)


def cmd_check(args) -> int:
    cfg = build_config(args)
    folder = _folder(args, "") if args.out else None
    text, data = check_text(cfg)
    if folder is not None:
        folder.write_json(SUMMARY_JSON, data)
        folder.write_text(TABLE_TXT, text + "\n")
    _say(args, text)
    return 0


# --- parser -------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    from wormjax.config import FORMULATIONS, PRESETS, WHEELS

    parser = argparse.ArgumentParser(prog="wormjax", description="Dynamics of a 14-DOF worm gear drive.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    def common(p, default_out):
        p.add_argument("--config", metavar="FILE", help="TOML configuration (default: the paper preset)")
        p.add_argument("--preset", choices=PRESETS, help="parameter preset (overrides the file)")
        p.add_argument("--wheel", choices=WHEELS, help="wheel material of the preset")
        p.add_argument("--formulation", choices=FORMULATIONS, help="mesh formulation")
        p.add_argument("--param", action="append", metavar="NAME=VALUE", help="override one [params] value (SI)")
        p.add_argument("--out", metavar="DIR", help=f"results folder (default {default_out or 'none'})")
        p.add_argument("--overwrite", action="store_true", help="write into an existing, non-empty results folder")
        p.add_argument("--t-end", type=float, help="simulated time (s)")
        p.add_argument("--dt", type=float, help="time step (s)")
        p.add_argument("--quiet", action="store_true", help="no progress bars")
        p.add_argument("--devices", type=int, metavar="N", help="CPU devices to run on (default: one per core)")

    p = sub.add_parser("simulate", help="one run: time histories, peaks, spectra, Floquet radius")
    common(p, "results/simulate")
    p.add_argument("--print-config", action="store_true", help="write the full resolved TOML to stdout and exit")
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
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("tune", help="gradient-based design tuning (optax) subject to Floquet stability")
    common(p, "results/tune")
    p.add_argument("--objective", help="DOF whose peak amplitude is minimised (default theta_gy)")
    p.add_argument("--parameters", help="comma-separated Params fields (default k_w,k_g)")
    p.add_argument("--steps", type=int, help="optimiser iterations")
    p.add_argument("--learning-rate", type=float)
    p.add_argument("--margin", type=float, default=None, help="required Floquet margin: radius <= 1 - margin")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser("check", help="geometry check, parameter table with units, load report")
    common(p, None)
    p.set_defaults(func=cmd_check)
    return parser


def main(argv=None) -> int:
    from wormjax.config import ConfigError
    from wormjax.output import ResultsFolderError

    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    try:
        from wormjax import devices  # before anything starts JAX's backend
        devices.use_cpu_devices(args.devices, if_started="keep" if args.devices is None else "raise")
    except (ValueError, RuntimeError) as err:
        print(f"wormjax {args.command}: {'' if args.devices is None else '--devices: '}{err}", file=sys.stderr)
        return EXIT_USAGE
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return int(args.func(args) or 0)
    except (ConfigError, ResultsFolderError, UsageError) as err:
        print(f"wormjax {args.command}: {err}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as err:  # an interrupt raised inside a JAX callback arrives wrapped
        if "KeyboardInterrupt" not in f"{type(err).__name__}: {err}":
            raise
        print(f"\nwormjax {args.command}: interrupted; files already written are complete, none is partial",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print(f"\nwormjax {args.command}: interrupted; files already written are complete, none is partial",
              file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
