"""The design commands of ``wormjax``: ``sweep``, ``tune`` and ``response`` (the speed
response, with a contact law its continued branch)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from wormjax._app import common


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
        raise common.UsageError(f"--t-end {args.t_end:g}: applies to --response transient (a run from rest); "
                                "the steady state is one mesh period of the periodic orbit")


def response_text(cfg, response: str) -> str:
    sim = cfg.simulation
    if response == "steady":
        return f"operating state (one mesh period of the periodic orbit), dt = {sim.dt:g} s"
    return f"t_end = {sim.t_end:g} s from rest, dt = {sim.dt:g} s, peaks after {sim.settle:g} s"


def cmd_sweep(args) -> int:
    from wormjax._app.output import summary_table

    sweep_table = {}
    values = common.parse_set(args.set)
    if values:
        sweep_table["values"] = values
    if args.mode:
        sweep_table["mode"] = args.mode
    if args.metrics:
        sweep_table["metrics"] = [m.strip() for m in args.metrics.split(",") if m.strip()]
    if args.response:
        sweep_table["response"] = args.response
    cfg = common.build_config(args, sweep=sweep_table or None)
    if cfg.sweep is None:
        raise common.UsageError("nothing to sweep: give [sweep] in the configuration or --set NAME=V1,V2,...")
    check_response_flags(args, cfg.sweep.response)
    folder = common.results_folder(args, "results/sweep")
    est = common.check_resources(args, cfg, "sweep", history=False, points=cfg.sweep.size,
                                 response=cfg.sweep.response)
    common.announce(args, cfg)
    from wormjax._app import plots  # matplotlib, imported after every refusal
    stages = common.Stages(args, "sweep", est)
    stages("run")
    rows, metrics = run_sweep(cfg, progress=common.progress_bar(args, f"sweep ({cfg.sweep.size} runs)"))
    stages("files")
    rows = [in_rpm(row) for row in rows]   # a speed said in rpm, as --set and --speed take it
    names = [rpm_name(n) for n in cfg.sweep.names]
    header = names + metrics
    folder.write_csv("sweep.csv", header, [[row[h] for h in header] for row in rows])
    folder.write_json(common.SUMMARY_JSON, dict(sweep=cfg.sweep.to_dict(), rows=rows,
                                         unstable_points=sum(r["floquet_radius"] > 1.0 for r in rows)))
    fig = sweep_figure(cfg, rows, metrics)
    folder.write_figure("sweep.png", fig)
    plots.close(fig)
    labels = [param_label(n) for n in names] + [metric_label(m) for m in metrics]
    text = summary_table([dict(zip(labels, (row[h] for h in header))) for row in rows], labels,
                         title=f"sweep ({cfg.sweep.mode}, {len(rows)} runs)")
    folder.write_text(common.TABLE_TXT, text + "\n")
    common.say(args, text)
    unstable = [r for r in rows if r["floquet_radius"] > 1.0]
    if unstable:
        peaks = [m for m in metrics if m.startswith(("peak", "rms", "smooth_peak"))]
        if not peaks:
            consequence = "the drive is parametrically unstable there"
        elif cfg.sweep.response == "steady":
            consequence = f"they have no operating state: their {', '.join(peaks)} values are NaN"
        else:
            consequence = f"their {', '.join(peaks)} values only show how far a growing vibration got in t_end"
        common.say(args, f"warning: {len(unstable)} of {len(rows)} points are Floquet-unstable (radius > 1); "
                   f"{consequence}")
    common.finish(args, folder, cfg, estimate=est)
    return 0


def sweep_figure(cfg, rows: list[dict], metrics: list[str]):
    """sweep.png: each metric against the first swept parameter, one curve for each value of
    the others (named with its unit), the Floquet-unstable points hollow and apart.

    Args:
        cfg: the configuration (its [sweep]). rows: :func:`run_sweep`'s rows, speeds in rpm
            (:func:`in_rpm`). metrics: their metrics.

    Returns:
        The matplotlib figure.
    """
    from wormjax._app import plots

    names = [rpm_name(n) for n in cfg.sweep.names]
    x_name = names[0]
    groups: dict = {}
    for row in rows:
        label = ", ".join(value_label(n, row[n]) for n in names[1:]) or None   # None: one curve, no legend
        groups.setdefault(label, []).append(row)
    xs = sorted({row[x_name] for row in rows})

    def along(group, key):
        return [next((r[key] for r in group if r[x_name] == x), math.nan) for x in xs]

    curves = {metric_label(m): {label: along(g, m) for label, g in groups.items()} for m in metrics}
    return plots.sweep_curves(xs, curves, xlabel=param_label(x_name),
                              stability={label: along(g, "floquet_radius") for label, g in groups.items()},
                              title=f"sweep of {', '.join(names)}: {common.drive_label(cfg)}, "
                                    f"{response_text(cfg, cfg.sweep.response)}")


def param_unit(name: str) -> str:
    """A parameter's unit (``"-"`` where it has none): SI, or rpm for ``<speed>_rpm``."""
    from wormjax._model.params import field_info

    if name.endswith("_rpm"):
        return "rpm"
    return next((info["unit"] for info in field_info() if info["name"] == name), "") or "-"


def rpm_name(name: str) -> str:
    """The name a parameter is shown by: ``<name>_rpm`` for a speed (rad/s), else its own."""
    return f"{name}_rpm" if param_unit(name) == "rad/s" else name


def in_rpm(row: dict) -> dict:
    """A row of a sweep with every speed (rad/s) in rpm, under its :func:`rpm_name`."""
    from wormjax._model.params import RPM

    return {rpm_name(k): (v / RPM if rpm_name(k) != k else v) for k, v in row.items()}


def value_label(name: str, value: float) -> str:
    """A parameter's value with its unit, for a legend: ``"k_g = 3.5e+07 N/m"``."""
    unit = param_unit(name)
    return f"{name} = {value:.4g}" + ("" if unit == "-" else f" {unit}")


def param_label(name: str) -> str:
    """A parameter's name with its SI unit, for an axis: ``"k_g [N/m]"``."""
    return f"{name} [{param_unit(name)}]"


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
    if args.uncertain:
        from wormjax._app.sensitivity_command import parse_ranges

        tune_table["uncertain"] = {k: list(v) for k, v in parse_ranges(args.uncertain, "--uncertain").items()}
    for key in ("statistic", "k", "quantile", "samples", "seed"):
        if getattr(args, key) is not None:
            tune_table[key] = getattr(args, key)
    cfg = common.build_config(args, tune=tune_table, tune_defaults={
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
        raise common.UsageError(f"--iterations {tc.iterations}: must be >= 1")
    check_response_flags(args, tc.response)
    folder = common.results_folder(args, "results/tune")
    objective = (tune.RobustObjective(dict(tc.uncertain), statistic=tc.statistic, k=tc.k, quantile=tc.quantile,
                                      samples=tc.samples, seed=tc.seed) if tc.uncertain else None)
    est = common.check_resources(args, cfg, "tune", history=False, iterations=tc.iterations, response=tc.response,
                                 points=tc.samples if objective else 1)
    common.announce(args, cfg)
    from wormjax._app import plots  # matplotlib, imported after every refusal
    stages = common.Stages(args, "tune", est)
    stages("run")
    progress = common.progress_bar(args, f"tune ({tc.iterations} iterations)")
    result = tune.tune(cfg.params, tc.parameters, channel=tc.channel, bounds=bounds, iterations=tc.iterations,
                       learning_rate=tc.learning_rate, formulation=cfg.formulation, contact=cfg.contact,
                       margin=args.margin, objective=objective,
                       **response_options(cfg, tc.response),
                       progress=None if progress is None else (lambda i, n, rec: progress(i / n, i, n)))
    stages("files")
    from wormjax._response.drive import CHANNEL_UNITS, VIBRATION_PREFIX

    unit = CHANNEL_UNITS[VIBRATION_PREFIX + tc.channel]
    keys = ["loss", "peak", "floquet_radius", *tc.parameters]
    header = ["iteration", "loss", "smooth_peak", "floquet_radius", *tc.parameters]
    folder.write_csv("path.csv", header, [[i] + [rec[k] for k in keys] for i, rec in enumerate(result.path)])
    over = "" if objective is None else (f"; robust: its {objective.statistic} over {objective.samples} samples of "
                                         f"{', '.join(objective.uncertain)}, Floquet radius the largest of them")
    folder.write_json(common.SUMMARY_JSON, dict(result.to_dict(), peak_is="smooth peak (soft maximum of |vibration|) "
                                                                 f"of {tc.channel}, {unit}, in the "
                                                                 f"{response_text(cfg, tc.response)}{over}"))
    fig = tune_figure(cfg, result)
    folder.write_figure("path.png", fig)
    plots.close(fig)
    shown = {f"smooth peak [{unit}]": "peak", "Floquet radius": "floquet_radius",
             **{param_label(p): p for p in tc.parameters}}
    rows = [{"": "start", **{k: result.path[0][v] for k, v in shown.items()}},
            {"": "best", **{k: result.best[v] for k, v in shown.items()}}]
    text = summary_table(rows, title=f"tuning: smooth peak (soft maximum) of {tc.channel} over "
                                     f"{', '.join(tc.parameters)}{over}")
    folder.write_text(common.TABLE_TXT, text + "\n")
    common.say(args, text)
    common.finish(args, folder, cfg, estimate=est)
    return 0


def tune_figure(cfg, result):
    """path.png: the smooth peak, the Floquet radius and each parameter over the iterations
    of a :class:`wormjax._design.tune.TuneResult`."""
    from wormjax._app import plots
    from wormjax._response.drive import CHANNEL_UNITS, VIBRATION_PREFIX

    tc = cfg.tune
    unit = CHANNEL_UNITS[VIBRATION_PREFIX + result.channel]
    return plots.tuning_path(result.path, result.parameters, peak_label=f"smooth peak of {result.channel} [{unit}]",
                             units={p: param_unit(p) for p in result.parameters},
                             title=f"tuning of {', '.join(result.parameters)}: smooth peak of {result.channel} "
                                   f"({response_text(cfg, tc.response)})")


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
        raise common.UsageError(f"--speed {text}: must be FIRST:LAST:COUNT (rpm, e.g. 300:3000:271) or a "
                         "comma-separated list of speeds") from None
    if not speeds or not all(math.isfinite(x) and x > 0.0 for x in speeds):
        raise common.UsageError(f"--speed {text}: must give at least one finite speed > 0 (rpm)")
    return speeds


def cmd_response(args) -> int:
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
            raise common.UsageError(f"--channels {args.channels}: {err.args[0]}") from None
    cfg = common.build_config(args)
    check_response_flags(args, "steady")
    for flag, value, what in (("--sweep-periods", args.sweep_periods, "the brute-force sweep beside the branch"),
                              ("--max-points", args.max_points, "the continued branch"),
                              ("--periods", args.periods, "the continued branch"),
                              ("--accept-residual", args.accept_residual, "the continued branch")):
        if cfg.contact == "linear" and value is not None:
            raise common.UsageError(f"{flag} {value}: applies to --contact one_sided or backlash ({what})")
    if cfg.contact != "linear":
        periods = speed.SWEEP_PERIODS if args.sweep_periods is None else args.sweep_periods
        if periods < 1:
            raise common.UsageError(f"--sweep-periods {periods}: must be an integer >= 1")
        if args.max_points is not None and args.max_points < 2:
            raise common.UsageError(f"--max-points {args.max_points}: must be an integer >= 2")
        if args.periods is not None and args.periods < 1:
            raise common.UsageError(f"--periods {args.periods}: must be an integer >= 1")
        if args.accept_residual is not None and not (0.0 < args.accept_residual < 1.0):
            raise common.UsageError(f"--accept-residual {args.accept_residual}: must be in (0, 1)")
        rising = all(b > a for a, b in zip(speeds, speeds[1:]))
        falling = all(b < a for a, b in zip(speeds, speeds[1:]))
        if len(speeds) < 2 or not (rising or falling):
            raise common.UsageError(f"--speed {args.speed}: with --contact {cfg.contact} the speeds must be at least two, "
                             f"increasing or decreasing (the branch runs from the first to the last)")
        return _contact_response(args, cfg, speeds, channels, periods)
    slowest = dataclasses.replace(cfg, params=cfg.params.replace(worm_speed=min(speeds) * RPM))
    folder = common.results_folder(args, "results/response")
    est = common.check_resources(args, slowest, "response", history=False, points=len(speeds), response="steady")
    common.announce(args, cfg)
    from wormjax._app import plots  # matplotlib, imported after every refusal
    stages = common.Stages(args, "response", est)
    stages("run")
    result = speed.speed_response(cfg.params, speeds, channels=tuple(channels), dt=cfg.simulation.dt,
                                  formulation=cfg.formulation,
                                  progress=common.progress_bar(args, f"speed response ({len(speeds)} speeds)"))
    stages("files")
    rows = result.rows()
    header = list(rows[0])
    folder.write_csv("speed_response.csv", header, [[row[h] for h in header] for row in rows])
    folder.write_csv("resonances.csv", ["mode", "frequency_Hz", "harmonic", "resonant_rpm"],
                     [[r["mode"], r["frequency"], r["harmonic"], r["resonant_rpm"]] for r in result.resonances])
    unstable = [float(x) for x in result.rpm[result.unstable]]
    folder.write_json(common.SUMMARY_JSON, dict(
        settings=result.settings, static_mesh_force=result.static_mesh_force, rows=rows,
        unstable_speeds_rpm=unstable, unstable_bands_rpm=result.unstable_bands(), resonances=result.resonances,
        dynamic_factor_max=float(np.nanmax(result.dynamic_factor)) if np.any(np.isfinite(result.dynamic_factor))
        else None))
    fig = response_figure(cfg, result)
    folder.write_figure("speed_response.png", fig)
    plots.close(fig)
    worst = int(np.nanargmax(result.dynamic_factor)) if np.any(np.isfinite(result.dynamic_factor)) else None
    lines = [f"speed response over {len(speeds)} speeds, {result.rpm.min():g} to {result.rpm.max():g} rpm; "
             f"static mesh load {result.static_mesh_force:.4g} N"]
    if worst is not None:
        lines.append(f"largest dynamic factor K_v = {result.dynamic_factor[worst]:.3g} at "
                     f"{result.rpm[worst]:.4g} rpm")
    bands = result.unstable_bands()
    if bands:
        named = ", ".join(f"{a:.6g}" if a == b else f"{a:.6g} to {b:.6g}" for a, b in bands)
        lines.append(f"Floquet-unstable (no operating state) at {named} rpm: {len(unstable)} of {len(speeds)} speeds")
    else:
        lines.append(f"no Floquet-unstable speed: an operating state at each of the {len(speeds)} speeds")
    near = [dict(mode=r["mode"], harmonic=r["harmonic"], rpm=r["resonant_rpm"], frequency_Hz=r["frequency"])
            for r in result.resonances]
    text = "\n".join(lines) + ("\n\n" + summary_table(near, title="Resonances in the range") if near else "")
    folder.write_text(common.TABLE_TXT, text + "\n")
    common.say(args, text)
    common.finish(args, folder, cfg, estimate=est)
    return 0


def _contact_response(args, cfg, speeds, channels, periods) -> int:
    """``wormjax response`` with a contact law: the continued branch and the up/down sweeps."""
    from wormjax._design import speed
    from wormjax._model.params import RPM

    slowest = dataclasses.replace(cfg, params=cfg.params.replace(worm_speed=min(speeds) * RPM))
    folder = common.results_folder(args, "results/response")
    # the branch options given on the command line; contact_speed_response's defaults for the rest
    branch = {name: value for name, value in (("max_points", args.max_points), ("periods", args.periods),
                                              ("accept_residual", args.accept_residual)) if value is not None}
    est = common.check_resources(args, slowest, "response", history=False, response="steady", speeds=len(speeds),
                                 sweep_periods=periods, orbit_periods=branch.get("periods", 1),
                                 max_points=branch.get("max_points", speed.MAX_BRANCH_POINTS))
    common.announce(args, cfg)
    from wormjax._app import plots  # matplotlib, imported after every refusal
    stages = common.Stages(args, "response", est)
    stages("branch")
    bar = common.progress_bar(args, f"continuation and sweeps ({len(speeds)} speeds)")
    sweeping = []

    def progress(fraction, done, total):
        # contact_speed_response gives the branch the first half of its progress, the sweeps the second
        if fraction > 0.5 and not sweeping:
            sweeping.append(True)
            stages("sweeps")
        if bar is not None:
            bar(fraction, done, total)

    try:
        result = speed.contact_speed_response(
            cfg.params, speeds, contact=cfg.contact, channels=tuple(channels), dt=cfg.simulation.dt,
            formulation=cfg.formulation, sweep_periods=periods, **branch, progress=progress)
    except speed.StartOrbitError as err:
        raise common.UsageError(f"--periods {args.periods}: {err}") from None
    stages("files")
    rows = result.rows()
    header = list(rows[0])
    folder.write_csv("speed_response.csv", header, [[row[h] for h in header] for row in rows])
    sweep_rows = result.sweep_rows()
    header = list(sweep_rows[0])
    folder.write_csv("sweep_up_down.csv", header, [[row[h] for h in header] for row in sweep_rows])
    folder.write_csv("resonances.csv", ["mode", "frequency_Hz", "harmonic", "resonant_rpm"],
                     [[r["mode"], r["frequency"], r["harmonic"], r["resonant_rpm"]] for r in result.resonances])
    summary = result.summary()
    folder.write_json(common.SUMMARY_JSON, dict(summary, folds=result.folds, resonances=result.resonances))
    fig = contact_figure(cfg, result)
    folder.write_figure("speed_response.png", fig)
    plots.close(fig)
    orbits = "" if result.settings["periods"] == 1 else f" of {result.settings['periods']}-period orbits"
    lines = [f"branch{orbits} of {len(result.rpm)} points from {speeds[0]:g} to {speeds[-1]:g} rpm "
             f"({result.branch.message}); "
             f"{int(np.count_nonzero(result.unstable))} unstable; largest residual {summary['max_residual']:.2g}",
             fold_text(result.folds), sweep_text(summary, periods, len(speeds))]
    beyond = summary["beyond_clearance"]
    if cfg.contact == "one_sided" and (beyond["branch_points"] or beyond["sweep_up_rpm"] or beyond["sweep_down_rpm"]):
        lines.append(f"warning: the flanks part by more than the backlash ({result.backlash:.4g} m) at "
                     f"{beyond['branch_points']} branch points and, in the sweeps, at "
                     f"{len(beyond['sweep_up_rpm'])} speeds up and {len(beyond['sweep_down_rpm'])} down: a drive "
                     f"with that clearance strikes its back flank there (--contact backlash models it)")
    text = "\n".join(lines)
    folder.write_text(common.TABLE_TXT, text + "\n")
    common.say(args, text)
    common.finish(args, folder, cfg, estimate=est)
    return 0


def response_figure(cfg, result):
    """speed_response.png of a :class:`wormjax._design.speed.SpeedResponse`."""
    from wormjax._app import plots

    return plots.speed_response(result, title=f"speed response: {common.drive_label(cfg)}, operating state, "
                                              f"dt <= {cfg.simulation.dt:g} s")


def contact_figure(cfg, result):
    """speed_response.png of a :class:`wormjax._design.speed.ContactSpeedResponse`."""
    from wormjax._app import plots

    return plots.contact_speed_response(
        result, title=f"speed response: {common.drive_label(cfg)}, {cfg.contact} contact, "
                      f"{result.settings['steps_per_period']} steps per mesh period")


def fold_text(folds) -> str:
    """The folds of a continued branch, or that it has none."""
    if not folds:
        return "no fold on the branch"
    speeds = ", ".join(f"{fold['rpm']:.6g}" for fold in folds)
    return f"fold{'s' if len(folds) > 1 else ''} at {speeds} rpm"


def sweep_text(summary: dict, periods: int, count: int) -> str:
    """What the up and down sweeps show: their jumps and hysteresis band where they part by
    more than their scatter, else that they agree."""
    what = f"brute-force sweeps ({periods} mesh periods per speed, {count} speeds)"
    scatter = summary.get("sweep_scatter") or 0.0
    if summary["jump_up_rpm"] is None:
        limit = max(0.1, 3.0 * scatter)
        return (f"{what}: no jump (the up and down sweeps nowhere differ by more than {limit * 100:.3g} %, the larger "
                f"of 10 % and three times their scatter of {scatter * 100:.2g} %)")
    band = summary["hysteresis_band_rpm"]
    return (f"{what}: jump up at {summary['jump_up_rpm']:.6g} rpm, down at {summary['jump_down_rpm']:.6g} rpm; "
            f"hysteresis band {band[0]:.6g} to {band[-1]:.6g} rpm ({len(band)} speeds; scatter {scatter * 100:.2g} %)")
