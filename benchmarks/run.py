"""The whole benchmark suite in one command.

    python benchmarks/run.py            # full suite
    python benchmarks/run.py --quick    # smaller sizes: 190 to 210 s wall on 2 idle CPUs
    python benchmarks/run.py --from-json benchmarks/results/latest.json   # redraw a saved run

Prints a table, writes every figure with the machine, CPU count, jax version, date and load
to ``benchmarks/results/latest.json`` (atomic write), draws ``benchmarks/results/latest.png``
and writes the table into benchmarks/README.md, between ``TABLE_START`` and ``TABLE_END``
(atomic write; nothing else of the file changes). ``--from-json`` redraws all three from a
saved full run. ``--quick`` writes to ``benchmarks/results/quick/`` instead (git-ignored),
refuses to write over the committed full-suite results and never touches the README.

Cases (paper preset): the operating state, a 10,000-design steady sweep, its gradient and the
default simulate call (bench_steady); one trajectory against numpy, numba, ROSS, solve_ivp and
diffrax (bench_alternatives); cost growth with the horizon, sweeps over B parameter sets,
gradient cost and the 64-point sweep against batched numpy (bench_scaling, and bench_sweep);
the same sweep on 1 and 2 CPU devices and in two processes with jax.distributed
(bench_devices); the estimate of the limit (bench_limit); one trajectory against numpy with
reductions and with a decimated history (bench_trajectory); the contact laws' step cost against
the linear mesh (bench_contact); the values and gradients of a Saltelli plan's operating states
(bench_sensitivity); a calibration of mu and k_g to a 0.3 s history from rest
(bench_calibration); the command line's estimates against its wall time (bench_cli).
Compile time is reported apart everywhere; every ratio is measured side by side in the same
run (best of k).

``--quick`` runs every case at a small size with fewer repeats, and the cases that only wait
for processes of their own (bench_sensitivity, bench_calibration, bench_cli) one after the
other beside the others, two at a time on the machine; it leaves out bench_sweep (its 64-point
sweep is bench_devices', its memory case is about a 2e6-step gradient). The table's "Not run
in this run" lists what a run left out.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import datetime
import os
import pathlib
import platform
import sys
import time
import traceback
import warnings

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

import wormjax  # noqa: E402,F401
import wormjax._app.output  # noqa: E402
from wormjax._design import devices  # noqa: E402
from benchmarks import (bench_alternatives, bench_calibration, bench_cli, bench_contact,  # noqa: E402
                        bench_devices, bench_limit, bench_scaling, bench_sensitivity, bench_steady,
                        bench_sweep, bench_trajectory)

RESULTS = ROOT / "benchmarks" / "results"
QUICK_RESULTS = ROOT / "benchmarks" / "results" / "quick"   # git-ignored scratch: --quick never touches latest.*
README = ROOT / "benchmarks" / "README.md"
# The full run's table goes between these two lines of README (nothing else of it is touched).
TABLE_START = "<!-- table: written by python benchmarks/run.py -->"
TABLE_END = "<!-- end of table -->"
TARGETS = dict(trajectory_vs_numpy=50.0, sweep64_vs_numpy=50.0, gradient_over_forward=4.0,
               grad_2M_peak_gb=2.0)


def _optional(name, quick):
    """run(quick) of a bench module, reported as skipped where it is missing."""
    try:
        module = __import__(f"benchmarks.{name}", fromlist=["run"])
    except ImportError as exc:
        return dict(skipped=f"benchmarks/{name}.py not available: {exc}")
    try:
        return module.run(quick)
    except Exception as exc:  # noqa: BLE001 - report, do not stop the suite
        return dict(error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc()[-1500:])


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return dict(host=platform.node(), cpu=cpu, cpu_count=os.cpu_count(),
                python=platform.python_version(), jax=jax.__version__,
                jax_device=str(jax.devices()[0]), jax_devices=len(jax.devices()), platform=platform.platform(),
                date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                load_average_1min_at_start=os.getloadavg()[0])


def targets(res: dict) -> list[dict]:
    rows = []

    def add(name, value, target, better, unit="x"):
        if value is None:
            rows.append(dict(target=name, value=None, goal=f"{better} {target:g}{unit}", met=None, note=""))
            return
        met = value >= target if better == ">=" else value <= target
        miss = "" if met else (f"missed by {target / value:.2f}x" if better == ">=" else
                               f"missed by {value / target:.2f}x")
        rows.append(dict(target=name, value=value, goal=f"{better} {target:g}{unit}", met=met, note=miss))

    alt = res.get("alternatives", {})
    add("one trajectory vs numpy loop", alt.get("numpy", {}).get("wormjax_ratio"), 50.0, ">=")
    add("one trajectory vs numba loop", alt.get("numba", {}).get("wormjax_ratio"), 1.0, ">=")
    sw = res.get("bench_sweep", {}) or {}
    own = res.get("scaling", {}).get("sweep64_vs_numpy", {}) or {}
    add("64-point sweep vs batched numpy (bench_sweep)", (sw.get("throughput") or {}).get("ratio"), 50.0, ">=")
    add("64-point sweep vs batched numpy (vmap, own loop)", own.get("ratio"), 50.0, ">=")
    add("64-point sweep (bench_sweep): limit of its blocks / achieved", (res.get("limit") or {}).get(
        "block_sweep_limit_over_achieved"), 3.0, "<=")
    dev = (res.get("devices") or {}).get("cases", {})
    for case in ("1 device", "2 devices", "2 processes"):
        if case in dev:
            add(f"64-point sweep vs batched numpy ({case})", dev[case].get("ratio_vs_numpy"), 50.0, ">=")
    add("gradient / forward (largest N)", res.get("scaling", {}).get("gradient", {}).get("ratio"), 4.0, "<=")
    add("gradient / forward (bench_sweep)", (sw.get("gradient_cost") or {}).get("ratio"), 4.0, "<=")
    rows_h = res.get("scaling", {}).get("horizon", {}).get("rows", [])
    g2m = [r for r in rows_h if r.get("mode") == "grad" and r.get("n_steps") == 2_000_000 and "peak_rss_mb" in r]
    add("peak memory of the 2M-step gradient", g2m[0]["peak_rss_mb"] / 1024 if g2m else None, 2.0, "<=", " GB")
    st = res.get("steady", {}) or {}
    add("steady_state / simulate(history=False) 2 s", (st.get("steady_vs_simulate") or {}).get("ratio"), 0.2, "<=")
    sweep10k = st.get("steady_sweep") or {}
    if sweep10k.get("designs", 0) >= 10_000:
        add(f"steady sweep of {sweep10k['designs']} designs, wall s", sweep10k.get("wall_s"), 20.0, "<=", " s")
    add("steady peak gradient / forward", (st.get("steady_gradient") or {}).get("ratio"), 3.0, "<=")
    add("simulate(t_end=0.5, dt=1e-5) vs numpy loop", (st.get("default_simulate") or {}).get("ratio"), 50.0, ">=")
    ct = res.get("contact") or {}
    for law in ("one_sided", "backlash"):
        add(f"{law} run / linear run per step (simulate, history off)",
            ((ct.get("simulate") or {}).get(law) or {}).get("ratio"), 1.5, "<=")
    sens = res.get("sensitivity") or {}
    full = sens.get("target_run") or {}
    if "wall_s" in full:
        add("57,344 states with gradients (bench_sensitivity), wall s", full["wall_s"], 60.0, "<=", " s")
    else:
        plain = (sens.get("cases") or {}).get("sweep_gradients (default batch)") or {}
        add("57,344 states with gradients (bench_sensitivity, scaled), wall s", plain.get("scaled_wall_s"), 60.0,
            "<=", " s")
    cal = res.get("calibration") or {}
    if cal.get("record_s") == 0.3:
        add("calibration of 2 parameters to a 0.3 s history from rest, wall s", cal.get("wall_s"), 60.0, "<=", " s")
    cl = res.get("cli") or {}
    if cl.get("calls"):
        add(f"command-line calls within a factor of {cl['factor']:g} of their estimate (bench_cli)",
            cl["within_factor"] / cl["calls"], 1.0, ">=", "")
    mem = sw.get("gradient_memory") or {}
    if "peak_rss_MB" in mem:
        add(f"peak memory, {mem['steps']}-step gradient (bench_sweep)", mem["peak_rss_MB"] / 1024, 2.0, "<=", " GB")
        if mem.get("earlier_children_rss_MB", 0) >= mem["peak_rss_MB"]:
            rows[-1]["note"] += " (an upper bound: RUSAGE_CHILDREN includes earlier subprocesses)"
    return rows


def skipped(res: dict, prefix: str = "") -> list[tuple[str, str]]:
    """(case, reason) of every case of a run (nested results included) that was skipped or
    stopped by an error."""
    found = []
    for key, r in res.items():
        if not isinstance(r, dict):
            continue
        name = f"{prefix}{key}"
        if "skipped" in r:
            found.append((name, str(r["skipped"])[:120]))
        elif "error" in r:
            found.append((name, "error: " + (str(r["error"]).strip().splitlines() or [""])[-1][:120]))
        else:
            found += skipped(r, name + ": ")
    return found


def _fmt(x, spec=".3g"):
    return "-" if x is None else format(x, spec)


def table(res: dict) -> str:
    lines = []
    alt = res.get("alternatives", {})
    lines.append("One trajectory, paper preset, dt = 5e-6 s (steps/s; slow cases on shorter horizons, normalised)")
    lines.append(f"{'case':34s} {'steps/s':>11s} {'wormjax x':>10s} {'run s':>9s} {'compile s':>10s}  note")
    for key, r in alt.items():
        if not isinstance(r, dict) or key == "sizes":
            continue
        if "skipped" in r:
            lines.append(f"{key:34s} {'skipped':>11s}  {r['skipped'][:90]}")
            continue
        note = ""
        if "rtol" in r:
            note = (f"rtol {r['rtol']:g} ({'peaks settled to 1e-6' if r.get('matched') else 'not settled'}), "
                    f"{r['horizon_s']:g} s horizon, peaks vs wormjax {r.get('max_rel_diff_vs_wormjax_newmark', float('nan')):.2g}")
        elif "steps" in r:
            note = f"{r['steps']} steps"
        lines.append(f"{key:34s} {_fmt(r.get('steps_per_s'), '11.3g')} {_fmt(r.get('wormjax_ratio'), '10.1f')} "
                     f"{_fmt(r.get('run_s'), '9.3g')} {_fmt(r.get('compile_s'), '10.2f')}  {note}")
    sc = res.get("scaling", {})
    lines.append("")
    lines.append("Horizon (fresh process per point; peak RSS includes imports and compilation)")
    lines.append(f"{'mode':8s} {'N steps':>9s} {'run s':>9s} {'us/step':>8s} {'compile s':>10s} {'peak RSS MB':>12s} {'grad/fwd':>9s}")
    for r in sc.get("horizon", {}).get("rows", []):
        if "error" in r:
            lines.append(f"{r['mode']:8s} {r['n_steps']:9d}  error: {r['error'][-80:]}")
            continue
        lines.append(f"{r['mode']:8s} {r['n_steps']:9d} {r['run_s']:9.3g} {r['us_per_step']:8.3f} "
                     f"{r['compile_s']:10.2f} {r['peak_rss_mb']:12.0f} {_fmt(r.get('grad_over_forward'), '9.2f')}")
    for mode, f in sc.get("horizon", {}).get("fits", {}).items():
        lines.append(f"  {mode}: run time ~ N^{f['time_exponent']:.2f}; peak RSS {f['rss_mb_min']:.0f}..{f['rss_mb_max']:.0f} MB")
    lines.append("")
    sw = sc.get("sweep", {})
    lines.append(f"Sweep over mu, jax.vmap, {sw.get('n_steps')} steps each")
    lines.append(f"{'B':>5s} {'param-steps/s':>14s} {'x vs B=1':>9s} {'run s':>9s} {'compile s':>10s}")
    for r in sw.get("rows", []):
        if "param_steps_per_s" not in r:
            lines.append(f"{r['B']:5d}  {r.get('error', '')[-100:]}")
            continue
        lines.append(f"{r['B']:5d} {r['param_steps_per_s']:14.3g} {r.get('speedup_vs_B1', float('nan')):9.2f} {r['run_s']:9.3g} {r['compile_s']:10.2f}")
    nb = sc.get("sweep64_vs_numpy")
    if nb:
        lines.append(f"64-point batched numpy: {nb['param_steps_per_s']:.3g} param-steps/s ({nb['n_steps']} steps); "
                     f"wormjax {_fmt(nb['wormjax_param_steps_per_s'])}: {_fmt(nb['ratio'], '.1f')}x")
    gs = sc.get("gradient_sweep")
    if gs:
        lines.append(f"vmapped sweep of gradients, {gs['designs']} mu x {gs['n_steps']} steps: value_and_grad "
                     f"{gs['value_and_grad_s'] * 1e3:.1f} ms / forward {gs['forward_s'] * 1e3:.1f} ms = {gs['ratio']:.2f}x")
    lim = res.get("limit", {})
    if lim:
        w = lim["work"]
        lines.append("")
        lines.append(f"Limit: {w['total']} flops/step ({w['step']} in the step, {w['total'] - w['step']} channels and reductions); "
                     f"peak batched 14x14 matmul {lim['peak_matmul']['gflops']:.2f} GFLOP/s -> "
                     f"{lim['limit_steps_per_s']:.3g} steps/s")
        lines.append(f"  wormjax {lim['wormjax_steps_per_s']:.3g} steps/s = {100 * lim['fraction_of_peak']:.1f} % of that peak; "
                     f"bare serial chain z = R z + b: {lim['bare_chain']['steps_per_s']:.3g} steps/s "
                     f"(wormjax at {100 * lim['fraction_of_bare_chain']:.0f} % of it)"
                     + (f"; best sweep at {100 * lim['sweep_fraction_of_peak']:.1f} % of peak"
                        if "sweep_fraction_of_peak" in lim else ""))
        bw = lim.get("block_work")
        if bw:
            lines.append(f"  in blocks (b = {bw['block']}, {bw['channels']} channels, {bw['steps_per_period']} steps a period): "
                         f"{bw['total']:.0f} flops/step -> {lim['block_limit_param_steps_per_s']:.3g} param-steps/s"
                         + (f"; the 64-point sweep {lim['block_sweep_param_steps_per_s']:.3g}, "
                            f"{lim['block_sweep_limit_over_achieved']:.1f}x below it"
                            if "block_sweep_limit_over_achieved" in lim else ""))
    dev = res.get("devices")
    if dev and "cases" in dev:
        lines.append("")
        lines.append("Sweeps on 1 and 2 devices and in two processes (bench_devices, fresh processes)")
        lines.extend("  " + line for line in bench_devices.report(dev).splitlines())
    st = res.get("steady")
    if st and "error" not in st:
        lines.append("")
        lines.append("Operating state and the default call (bench_steady)")
        lines.extend("  " + line for line in bench_steady.report(st).splitlines())
    ct = res.get("contact")
    if ct and "simulate" in ct:
        lines.append("")
        lines.append(f"Contact laws, {ct['steps']} steps at dt = {ct['dt']:g} s (bench_contact; us a step, "
                     f"ratio to the linear mesh)")
        for case in ("simulate", "bare_step"):
            lines.append(f"  {case.replace('_', ' '):9s} " + "  ".join(
                f"{law} {r['us_per_step']:.3f} us ({r['ratio']:.2f}x)" for law, r in ct[case].items()))
    sens = res.get("sensitivity")
    if sens and "cases" in sens:
        lines.append("")
        lines.append("Global sensitivity workload (bench_sensitivity, fresh processes)")
        lines.extend("  " + line for line in bench_sensitivity.report(sens).splitlines())
    cal = res.get("calibration")
    if cal:
        lines.append("")
        lines.append("Calibration (bench_calibration, a fresh process)")
        lines.append("  " + bench_calibration.report(cal))
    cl = res.get("cli")
    if cl and "rows" in cl:
        lines.append("")
        lines.append("The command line's estimates against its wall time (bench_cli, fresh processes)")
        lines.extend("  " + line for line in bench_cli.report(cl).splitlines())
    for key, module in (("bench_trajectory", bench_trajectory), ("bench_sweep", bench_sweep)):
        r = res.get(key)
        if r and "skipped" not in r and "error" not in r:
            lines.append("")
            lines.append(f"{key}.py")
            lines.extend("  " + line for line in module.report(r).splitlines())
    not_run = skipped(res)
    if not_run:
        lines.append("")
        lines.append("Not run in this run")
        lines.extend(f"  {case}: {reason}" for case, reason in not_run)
    lines.append("")
    lines.append("Targets")
    width = max([len(t["target"]) for t in res.get("targets", [])] + [0])
    for t in res.get("targets", []):
        state = "not measured" if t["met"] is None else ("met" if t["met"] else "NOT met")
        lines.append(f"  {t['target']:{width}s} {_fmt(t['value'], '.3g'):>8s}  goal {t['goal']:10s} "
                     f"{state} {t['note']}".rstrip())
    return "\n".join(lines)


def readme_section(res: dict) -> str:
    """The generated section of benchmarks/README.md: the run's command, machine, wall time and
    load, then ``table(res)`` as a text block, between ``TABLE_START`` and ``TABLE_END``."""
    m = res.get("machine", {})
    load = [m.get("load_average_1min_at_start"), res.get("load_average_1min_at_end")]
    load_text = ("; 1-minute load average " + " at the start, ".join(f"{x:.1f}" for x in load) + " at the end"
                 if None not in load else "")
    wall = f"; {res['wall_s']:.0f} s wall" if "wall_s" in res else ""
    return (f"{TABLE_START}\n`{res.get('command')}` on {m.get('date')}: {m.get('cpu')}, {m.get('cpu_count')} CPUs, "
            f"jax {m.get('jax')}{wall}{load_text}.\n\n```text\n{table(res)}\n```\n{TABLE_END}")


def with_section(readme: str, res: dict, path=README) -> str:
    """``readme`` with the text between its two table markers replaced by ``readme_section(res)``.

    Raises:
        ValueError: the markers are not there once each, in order.
    """
    if readme.count(TABLE_START) != 1 or readme.count(TABLE_END) != 1 or readme.index(TABLE_START) > readme.index(
            TABLE_END):
        raise ValueError(f"{path}: needs the lines {TABLE_START!r} and {TABLE_END!r} once each, in that order")
    head, rest = readme.split(TABLE_START)
    return head + readme_section(res) + rest.split(TABLE_END, 1)[1]


def save(res: dict, out: pathlib.Path) -> list[pathlib.Path]:
    """Write ``latest.json`` and ``latest.png`` into ``out``; a full run's results in
    ``RESULTS`` also redraw the table of benchmarks/README.md (each file atomically).

    Returns:
        The paths written.
    """
    res["targets"] = targets(res)
    res["table"] = table(res)
    readme = None
    if not res.get("quick") and out.resolve() == RESULTS.resolve():
        readme = with_section(README.read_text(), res)     # before any file is written
    out.mkdir(parents=True, exist_ok=True)
    wormjax._app.output.write_json(out / "latest.json", res)
    figure(res, out / "latest.png")
    written = [out / "latest.json", out / "latest.png"]
    if readme is not None:
        written.append(wormjax._app.output.write_text(README, readme))
    return written


def figure(res: dict, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    alt = res.get("alternatives", {})
    names = [k for k, r in alt.items() if isinstance(r, dict) and "steps_per_s" in r]
    ax[0, 0].barh(names, [alt[k]["steps_per_s"] for k in names])
    ax[0, 0].set_xscale("log")
    ax[0, 0].set_xlabel("steps / s (one trajectory)")
    rows = res.get("scaling", {}).get("horizon", {}).get("rows", [])
    for mode, marker in (("forward", "o-"), ("grad", "s-")):
        ok = [r for r in rows if r.get("mode") == mode and "run_s" in r]
        if ok:
            ax[0, 1].loglog([r["n_steps"] for r in ok], [r["run_s"] for r in ok], marker, label=mode)
            ax[1, 0].semilogx([r["n_steps"] for r in ok], [r["peak_rss_mb"] for r in ok], marker, label=mode)
    ax[0, 1].set_xlabel("N steps")
    ax[0, 1].set_ylabel("run time (s)")
    ax[0, 1].legend()
    ax[1, 0].set_xlabel("N steps")
    ax[1, 0].set_ylabel("peak RSS (MB)")
    ax[1, 0].legend()
    sw = [r for r in res.get("scaling", {}).get("sweep", {}).get("rows", []) if "param_steps_per_s" in r]
    if sw:
        ax[1, 1].loglog([r["B"] for r in sw], [r["param_steps_per_s"] for r in sw], "o-")
    ax[1, 1].set_xlabel("B parameter sets (vmap)")
    ax[1, 1].set_ylabel("parameter-steps / s")
    m = res.get("machine", {})
    fig.suptitle(f"wormjax benchmarks{' (quick)' if res.get('quick') else ''}: {m.get('cpu', '')}, "
                 f"{m.get('cpu_count')} CPUs, jax {m.get('jax')}, {m.get('date')}", fontsize=9)
    fig.tight_layout()
    wormjax._app.output.write_figure(path, fig)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="wormjax benchmark suite")
    parser.add_argument("--quick", action="store_true", help="smaller sizes and fewer repeats")
    parser.add_argument("--out", default=None,
                        help="results folder (default benchmarks/results; with --quick benchmarks/results/quick, "
                             "so that a quick run never overwrites the committed results)")
    parser.add_argument("--from-json", help="redraw the table, targets and figure of a saved run (and, for a full "
                        "run into benchmarks/results, the table of benchmarks/README.md)")
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore")
    # Every core as a CPU device, as the wormjax command does, so that the in-process sweep of
    # bench_sweep shards as a user's does (bench_devices sets its own counts, in fresh processes).
    devices.use_cpu_devices(if_started="keep")
    if args.out is None:
        args.out = str(QUICK_RESULTS if args.quick else RESULTS)
    if args.quick and pathlib.Path(args.out).resolve() == RESULTS.resolve():
        parser.error(f"--quick --out {args.out}: a quick run would overwrite the committed full-suite results; "
                     f"choose another folder")
    if args.from_json:
        import json
        res = json.loads(pathlib.Path(args.from_json).read_text())
        if res.get("quick") and pathlib.Path(args.out).resolve() == RESULTS.resolve():
            parser.error(f"--from-json {args.from_json}: a quick run's results would overwrite the committed "
                         f"full-suite results; choose another folder with --out")
        save(res, pathlib.Path(args.out))
        print(res["table"])
        return 0
    start = time.perf_counter()
    res = dict(quick=args.quick, command="python benchmarks/run.py" + (" --quick" if args.quick else ""),
               machine=machine())
    # --quick: the cases that only wait for processes of their own run one after the other
    # beside the others, two at a time on the machine (as bench_scaling's quick horizon points).
    beside = concurrent.futures.ThreadPoolExecutor(1) if args.quick else None
    walls = {}

    def timed(name, fn, *fn_args, **fn_kwargs):
        begin = time.perf_counter()
        try:
            return fn(*fn_args, **fn_kwargs)
        finally:
            walls[name] = time.perf_counter() - begin

    later = {} if beside is None else {
        "sensitivity": beside.submit(timed, "sensitivity", _optional, "bench_sensitivity", True),
        "calibration": beside.submit(timed, "calibration", bench_calibration.run, True),
        "cli": beside.submit(timed, "cli", bench_cli.run, True)}
    res["alternatives"] = timed("alternatives", bench_alternatives.run, args.quick)
    res["scaling"] = timed("scaling", bench_scaling.run, args.quick)
    res["bench_trajectory"] = timed("bench_trajectory", _optional, "bench_trajectory", args.quick)
    res["bench_sweep"] = (dict(skipped="not run in --quick: its 64-point sweep is bench_devices' and its "
                               "gradient memory is about a 2e6-step run") if args.quick
                          else timed("bench_sweep", _optional, "bench_sweep", args.quick))
    done = [r for r in res["scaling"]["sweep"]["rows"] if "param_steps_per_s" in r]
    blocked = (res["bench_sweep"].get("throughput") or {}).get("wormjax_param_steps_per_s")
    res["limit"] = timed("limit", bench_limit.run, args.quick,
                         wormjax_steps_per_s=res["alternatives"]["wormjax"]["steps_per_s"],
                         sweep_param_steps_per_s=max(r["param_steps_per_s"] for r in done) if done else None,
                         block_sweep_param_steps_per_s=blocked)
    res["devices"] = timed("devices", bench_devices.run, args.quick)
    res["steady"] = timed("steady", bench_steady.run, args.quick)
    res["contact"] = timed("contact", bench_contact.run, args.quick)
    res["sensitivity"] = (later["sensitivity"].result() if later
                          else timed("sensitivity", _optional, "bench_sensitivity", args.quick))
    res["calibration"] = later["calibration"].result() if later else timed("calibration", bench_calibration.run,
                                                                           args.quick)
    res["cli"] = later["cli"].result() if later else timed("cli", bench_cli.run, args.quick)
    res["section_wall_s"] = dict(walls)
    res["wall_s"] = time.perf_counter() - start
    res["load_average_1min_at_end"] = os.getloadavg()[0]
    out = pathlib.Path(args.out)
    written = save(res, out)
    print(res["table"])
    print(f"\n{res['command']}: {res['wall_s']:.0f} s ("
          + ", ".join(f"{k} {v:.0f} s" for k, v in res["section_wall_s"].items())
          + ("; sensitivity, calibration and cli beside the others" if args.quick else "")
          + "); wrote " + ", ".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
