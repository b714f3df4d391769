"""``wormjax calibrate``: fit parameters of the drive to measurement files, with intervals.

    wormjax calibrate --data rig.csv --fit mu,k_g                   # a history from rest
    wormjax calibrate --data op.csv --fit mu,k_g --response steady  # the operating state
    wormjax calibrate --data rig.csv --data modal.csv --fit k_w,k_g --noise F_n=20

Writes ``summary.json`` (``estimate``, ``std``, ``ci95``: parameter -> value(s), with the
correlation matrix, the singular values, the parameters the data cannot determine, the
noise of each channel and every start), ``residuals.csv``, ``fit.png`` (the data against the
fitted model, and the residuals), ``table.txt`` and ``manifest.json``.
"""

from __future__ import annotations

import math
import sys

from wormjax._app import common

# Stated costs of the estimate, from wormjax calibrate on the project's 2 shared CPU cores:
# compiling the solver (a run from rest or an operating state, its forward-mode Jacobian,
# Levenberg-Marquardt), and one step of a run per direction (the value and each fitted
# quantity's tangent) per solver iteration, with the iterations a fit typically takes.
CALIBRATE_START_COST = 60.0    # s
CALIBRATE_STEP_COST = 2e-6     # s per step and direction
ITERATIONS = 30
STEADY_PERIODS = 3             # the orbit's solve and its period, in periods of steps


def register(sub, add_common) -> None:
    """Add ``calibrate`` to the subcommands ``sub`` (``add_common``: the shared options)."""
    from wormjax._app.measurement_files import KINDS

    p = sub.add_parser("calibrate", help="fit parameters to measurements (histories, modal frequencies, "
                                         "speed-response peaks): estimates, standard errors, 95 %% intervals")
    add_common(p, "results/calibrate")
    p.add_argument("--data", action="append", metavar="FILE",
                   help="a .csv or .npz measurement file; its first column says what it holds: "
                        + ", ".join(f"{k} ({v})" for k, v in KINDS.items()) + "; repeat to fit several together")
    p.add_argument("--fit", metavar="NAMES", help="comma-separated Params fields fitted, e.g. mu,k_g")
    p.add_argument("--response", choices=("transient", "steady"), default="transient",
                   help="what a history holds: transient (default): a run from rest, t = 0 its start; "
                        "steady: one or more mesh periods of the operating state (its phase is fitted)")
    p.add_argument("--noise", metavar="CHANNEL=STD,...",
                   help="standard deviations of the measurement noise (the channel's unit; frequency_Hz for "
                        "natural frequencies); channels left out have theirs estimated from the residuals")
    p.add_argument("--starts", type=int, default=1, metavar="N",
                   help="Levenberg-Marquardt starts (default 1: from the configuration's values; more are drawn "
                        "within the bounds, for a fit with several minima)")
    p.set_defaults(func=cmd_calibrate)


def _parse_noise(text) -> dict:
    out = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        name, sep, value = item.partition("=")
        try:
            sigma = float(value)
        except ValueError:
            sigma = math.nan
        if not sep or not name.strip() or not (math.isfinite(sigma) and sigma > 0.0):
            raise common.UsageError(f"--noise {text}: expected CHANNEL=STD,... with each STD a finite number > 0, "
                                    f"e.g. F_n=20,theta_gy=1e-8")
        out[name.strip()] = sigma
    return out


def _read(args):
    """The measurement files of --data, checked (UsageError naming file, column and row)."""
    from wormjax._app.measurement_files import load_measurements, read_columns

    if not args.data:
        raise common.UsageError("--data FILE: give at least one measurement file (.csv or .npz)")
    noise = _parse_noise(args.noise)
    used, measured = set(), []
    for path in args.data:
        try:
            columns = read_columns(path)
            mine = {k: v for k, v in noise.items() if k in columns}
            used.update(mine)
            measured.append(load_measurements(path, response=args.response, noise=mine))
        except ValueError as err:
            raise common.UsageError(str(err)) from None
    unused = [k for k in noise if k not in used]
    if unused:
        raise common.UsageError(f"--noise {args.noise}: {unused[0]!r} is no column of the --data files")
    return measured


def estimate(problem, starts: int) -> dict:
    """Steps of one evaluation of the model and the expected time (s) of the fit."""
    steps = 0
    for s in problem.specs:
        if s.kind == "transient":
            steps += math.ceil(s.t_end / problem.run.dt)
        elif s.kind == "steady":
            steps += STEADY_PERIODS * s.steps
        elif s.kind == "speed":
            steps += STEADY_PERIODS * s.steps * len(s.channels)
    directions = 1 + len(problem.fit) + problem.phases
    solves = starts + 2
    expected = CALIBRATE_START_COST + steps * directions * ITERATIONS * solves * CALIBRATE_STEP_COST
    return dict(steps=steps, directions=directions, solves=solves, expected_seconds=expected,
                time_limit_s=common.TIME_LIMIT)


def cmd_calibrate(args) -> int:
    from wormjax._app.output import summary_table
    from wormjax._design import calibrate as _calibrate

    if getattr(args, "t_end", None) is not None:
        raise common.UsageError(f"--t-end {args.t_end:g}: a calibration runs over the span of its --data "
                                "(a history from rest to its last time)")
    if not args.fit:
        raise common.UsageError("--fit NAMES: give the Params fields to fit, e.g. --fit mu,k_g")
    if args.starts < 1:
        raise common.UsageError(f"--starts {args.starts}: must be an integer >= 1")
    fit = [name.strip() for name in args.fit.split(",") if name.strip()]
    cfg = common.build_config(args)
    measured = _read(args)
    try:
        _calibrate.check_fit(cfg.params, fit)
    except ValueError as err:
        raise common.UsageError(f"--fit {args.fit}: {err}") from None
    run = dict(dt=cfg.simulation.dt, formulation=cfg.formulation, contact=cfg.contact)
    try:
        measured, problem, _ = _calibrate.prepare(cfg.params, measured, fit, starts=args.starts, **run)
    except ValueError as err:
        raise common.UsageError(str(err)) from None
    folder = common.results_folder(args, "results/calibrate")
    est = estimate(problem, args.starts)
    if not args.force and est["expected_seconds"] > common.TIME_LIMIT:
        raise common.UsageError(
            f"--data: {est['steps']} steps per evaluation with {est['directions']} directions are expected to take "
            f"about {est['expected_seconds']:.0f} s, above the limit of {common.TIME_LIMIT:.0f} s: give a shorter "
            "record, a larger --dt, fewer --fit parameters or --starts, or --force")
    if not args.quiet:
        print(f"wormjax calibrate: {est['steps']} steps per evaluation, {est['directions']} directions, "
              f"expected about {est['expected_seconds']:.0f} s", file=sys.stderr)
    common.announce(args, cfg)
    from wormjax._app import plots  # matplotlib, imported after every refusal

    bar = common.progress_bar(args, f"calibrate ({args.starts} start{'s' if args.starts > 1 else ''})")
    reached = [0.0]

    def progress(done, total, record):
        reached[0] = done / total
        bar(reached[0], done, total)

    result = _calibrate.calibrate(cfg.params, measured, fit, starts=args.starts, **run,
                                  progress=None if bar is None else progress)
    if bar is not None and reached[0] < 1.0:   # the refits stopped early: the noise had settled
        bar(1.0)
    header = ["source", "channel", "x_name", "x", "data", "model", "residual"]
    rows = [[b["source"], b["channel"], b["x_name"], x, d, m, r]
            for b in result.residuals for x, d, m, r in zip(b["x"], b["data"], b["model"], b["residual"])]
    folder.write_csv("residuals.csv", header, rows)
    folder.write_json(common.SUMMARY_JSON, dict(result.to_dict(), data=list(args.data), response=args.response))
    fig = plots.calibration_fit(result.residuals, title=f"calibration of {', '.join(fit)}: {common.drive_label(cfg)}")
    folder.write_figure("fit.png", fig)
    plots.close(fig)
    table = [{"parameter": k, "start": float(getattr(cfg.params, k)), "estimate": result.estimate[k],
              "std": result.std[k], "ci95 low": result.ci95[k][0], "ci95 high": result.ci95[k][1],
              "determined": "no" if k in result.undetermined else ("at a bound" if k in result.at_bounds else "yes")}
             for k in fit]
    lines = [summary_table(table, title=f"calibration to {', '.join(args.data)} ({result.n} values, "
                                        f"{result.dof} degrees of freedom)")]
    noise = ", ".join(f"{k} {v['sigma']:.4g}{' (estimated)' if v['estimated'] else ''}"
                      for k, v in result.noise.items())
    lines.append(f"noise: {noise}")
    lines.append("singular values of the weighted Jacobian: " + ", ".join(f"{s:.4g}" for s in result.singular_values))
    if result.undetermined:
        lines.append(f"not determined by the data: {', '.join(result.undetermined)} (their intervals are wider "
                     f"than their bounds, or they move no measured value)")
    text = "\n".join(lines)
    folder.write_text(common.TABLE_TXT, text + "\n")
    common.say(args, text)
    common.finish(args, folder, cfg, estimate=est)
    return 0
