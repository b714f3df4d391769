"""``wormjax sensitivity``: the global sensitivity of a metric of the operating state over
ranges of uncertain parameters (:func:`wormjax._design.sensitivity.global_sensitivity`).

    wormjax sensitivity --range mu=0.05:0.08 --range k_g=3.5e7:6.5e7 --metric peak:theta_gy
    wormjax sensitivity --range mu=0.05:0.08 --range k_w=0.9e8:1.1e8 --method dgsm --samples 128

Writes summary.json (the measures, their intervals, the counts of unstable designs and of
the estimator's units left out), samples.csv (every evaluated design, its metric and, for
dgsm, its gradients), indices.png (the measures with their intervals), table.txt and
manifest.json.
"""

from __future__ import annotations

import math

from wormjax._app import common

MEASURE_LABELS = {"first_order": "first-order index S_i", "total_order": "total index S_T,i",
                  "mu": "Morris mu [metric / range]", "mu_star": "Morris mu* [metric / range]",
                  "sigma": "Morris sigma [metric / range]",
                  "nu": "DGSM nu_i = E[(df/dx_i)^2]", "total_order_bound": "DGSM bound on S_T,i"}


def add_parser(sub, add_common) -> None:
    """Register the command on the subparsers ``sub`` (``add_common``: the shared options)."""
    from wormjax._design import sensitivity

    p = sub.add_parser("sensitivity", help="global sensitivity (Sobol, Morris, DGSM) of an operating-state "
                                           "metric over parameter ranges")
    add_common(p, "results/sensitivity")
    p.add_argument("--range", action="append", metavar="NAME=LOW:HIGH",
                   help="uniform range of an uncertain parameter (SI), e.g. mu=0.05:0.08; repeat for each")
    p.add_argument("--metric", default="peak:theta_gy", help="the metric (default peak:theta_gy)")
    p.add_argument("--method", choices=sensitivity.METHODS, default="sobol",
                   help="sobol (first-order and total indices), morris (screening) or dgsm (exact gradients)")
    p.add_argument("--samples", type=int,
                   help="Saltelli base points (a power of 2), Morris trajectories or DGSM points (default "
                        + ", ".join(f"{k} {v}" for k, v in sensitivity.DEFAULT_SAMPLES.items()) + ")")
    p.add_argument("--seed", type=int, default=0, help="seed of the plan and of the intervals (default 0)")
    p.set_defaults(func=cmd_sensitivity)


def parse_ranges(items, option: str = "--range") -> dict:
    """``["mu=0.05:0.08"]`` -> ``{"mu": (0.05, 0.08)}``, each checked; a :class:`UsageError`
    naming the option and the item otherwise."""
    from wormjax._design import sensitivity

    if not items:
        raise common.UsageError(f"{option}: give at least one, e.g. {option} mu=0.05:0.08")
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        bounds = text.split(":")
        if not sep or not key.strip() or len(bounds) != 2:
            raise common.UsageError(f"{option} {item}: expected NAME=LOW:HIGH, e.g. mu=0.05:0.08")
        key = key.strip()
        if key in out:
            raise common.UsageError(f"{option} {item}: {key} is given twice")
        out[key] = tuple(common.parse_number(b.strip(), f"{option} {key}") for b in bounds)
        try:
            sensitivity.check_ranges({key: out[key]})
        except ValueError as err:
            raise common.UsageError(f"{option} {item}: {err}") from None
    return out


def _rows(result) -> tuple[list, list]:
    """samples.csv: the header and one row per evaluated design."""
    header = [*result.names, result.metric]
    columns = [result.points[:, j] for j in range(len(result.names))] + [result.values]
    if result.gradients is not None:
        header += [f"d({result.metric})/d({n})" for n in result.names]
        columns += [result.gradients[:, j] for j in range(len(result.names))]
    return header, [[float(c[i]) for c in columns] for i in range(result.evaluations)]


def unstable_text(result) -> str:
    """The unstable designs and what the rule did with them."""
    unit = {"sobol": "Saltelli blocks", "morris": "trajectories", "dgsm": "points"}[result.method]
    if not result.unstable:
        return f"every one of the {result.evaluations} designs has an operating state"
    return (f"{result.unstable} of {result.evaluations} designs have no operating state (Floquet radius > 1, "
            f"metric NaN): {result.dropped} of {result.dropped + result.kept} {unit} holding them are left "
            f"out, the measures are those of the {result.kept} kept")


def cmd_sensitivity(args) -> int:
    from wormjax._design import metrics as _metrics
    from wormjax._design import sensitivity
    from wormjax._app.design_commands import check_response_flags
    from wormjax._app.output import summary_table

    ranges = parse_ranges(args.range)
    try:
        _metrics.parse(args.metric)
    except (TypeError, ValueError) as err:
        raise common.UsageError(f"--metric {args.metric}: {err}") from None
    try:
        samples = sensitivity.check_plan(args.method, args.samples, args.seed)
    except ValueError as err:
        option = "--seed" if err.args[0].startswith("seed") else "--samples"
        raise common.UsageError(f"{option}: {err}") from None
    cfg = common.build_config(args)
    check_response_flags(args, "steady")
    folder = common.results_folder(args, "results/sensitivity")
    evaluations = sensitivity.plan_size(args.method, len(ranges), samples)
    est = common.estimate(cfg, "sensitivity", history=False, points=evaluations, response="steady",
                          gradients=args.method == "dgsm")
    if est["expected_seconds"] > common.TIME_LIMIT and not args.force:
        raise common.UsageError(
            f"--samples {samples}: {evaluations} operating states are expected to take about "
            f"{est['expected_seconds']:.0f} s, above the limit of {common.TIME_LIMIT:.0f} s: lower --samples, "
            "raise --dt, or give --force")
    est = common.check_resources(args, cfg, "sensitivity", history=False, points=evaluations, response="steady",
                                 gradients=args.method == "dgsm")
    common.announce(args, cfg)
    from wormjax._app import plots  # matplotlib, imported after every refusal
    result = sensitivity.global_sensitivity(
        cfg.params, ranges, args.metric, method=args.method, samples=samples, seed=args.seed,
        dt=cfg.simulation.dt, formulation=cfg.formulation, contact=cfg.contact,
        progress=common.progress_bar(args, f"sensitivity ({evaluations} operating states)"))
    header, rows = _rows(result)
    folder.write_csv("samples.csv", header, rows)
    note = unstable_text(result)
    folder.write_json(common.SUMMARY_JSON, dict(result.to_dict(), unstable_note=note))
    # nu_i carries the units of its input; the figure shows the dimensionless measures only
    measures = {MEASURE_LABELS[k]: (v, getattr(result, f"{k}_ci")) for k, v in result.measures().items()
                if k != "nu"}
    fig = plots.sensitivity_indices(
        list(result.names), measures, unstable_note=note,
        title=f"{args.method} sensitivity of {args.metric} ({evaluations} operating states, seed {args.seed}): "
              f"{common.drive_label(cfg)}")
    folder.write_figure("indices.png", fig)
    plots.close(fig)
    table = []
    for name in result.names:
        row = {"input": name, "range": f"{ranges[name][0]:.4g} .. {ranges[name][1]:.4g}"}
        for key, values in result.measures().items():
            low, high = getattr(result, f"{key}_ci")[name]
            row[key] = values[name]
            row[f"{key} {100 * result.settings['conf_level']:.0f} %"] = (
                "-" if math.isnan(low) else f"{low:.3g} .. {high:.3g}")
        table.append(row)
    text = summary_table(table, title=f"{args.method} sensitivity of {args.metric} over "
                                      f"{', '.join(result.names)}") + "\n" + note
    folder.write_text(common.TABLE_TXT, text + "\n")
    common.say(args, text)
    common.finish(args, folder, cfg, estimate=est)
    return 0
