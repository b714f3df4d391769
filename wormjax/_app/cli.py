"""The ``wormjax`` command: simulate, modes, sweep, tune, response, calibrate, sensitivity, check.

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
import difflib
import os
import re
import sys
import time
import warnings


from wormjax._app import common
from wormjax._app import drive_commands
from wormjax._app import design_commands
from wormjax._app import sensitivity_command
from wormjax._app import calibrate_command


# --- parser -------------------------------------------------------------------------------


def _close(word: str, known) -> str | None:
    """The known name nearest ``word`` (``--t_end`` -> ``--t-end``), or None."""
    known = list(known)
    if word.replace("_", "-") in known:
        return word.replace("_", "-")
    match = difflib.get_close_matches(word, known, n=1, cutoff=0.7)
    return match[0] if match else None


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad command line is a :class:`wormjax._app.common.UsageError` (one
    line, exit status 2), with the nearest option or choice suggested for a near miss."""

    commands: dict = {}   # the subcommands' parsers, by name (set by build_parser)

    def __init__(self, *args, **kwargs):
        self.option_names = []   # every option string added, for suggestions
        super().__init__(*args, **kwargs)

    def add_argument(self, *args, **kwargs):
        self.option_names += [a for a in args if isinstance(a, str) and a.startswith("-")]
        return super().add_argument(*args, **kwargs)

    def error(self, message):
        match = re.match(r"argument (\S+): invalid choice: '(.*?)' \(choose from (.*)\)$", message)
        if match:
            choices = [c.strip(" '") for c in match.group(3).split(",")]
            near = _close(match.group(2), choices)
            if near:
                message += f"; did you mean {near}?"
        raise common.UsageError(message)

    def parse_args(self, args=None, namespace=None):
        parsed, extra = self.parse_known_args(args, namespace)
        if extra:
            sub = self.commands.get(getattr(parsed, "command", None), self)
            known = sub.option_names
            unknown = [token for token in extra if token.startswith("-")]
            if not unknown:
                self.error(f"unrecognized arguments: {' '.join(extra)}")
            option = unknown[0].split("=", 1)[0]
            near = _close(option, known)
            hint = f"; did you mean {near}?" if near else f" (see wormjax {parsed.command or ''} --help)"
            raise common.UsageError(f"{option}: unknown option{hint}")
        return parsed


VALUE_OPTIONS = ("--t-end", "--dt", "--every", "--param", "--set", "--iterations", "--learning-rate", "--margin",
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
    from wormjax._app.config import PRESETS, WHEELS
    from wormjax._model.mesh import FORMULATIONS
    from wormjax._model.contact import LAWS as CONTACT_LAWS

    parser = _Parser(prog="wormjax", description="Dynamics of a 14-DOF worm gear drive.")
    parser.add_argument("--version", action="version", version=f"wormjax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    parser.commands = sub.choices

    def add_common(p, default_out):
        p.add_argument("--config", metavar="FILE", help="TOML configuration (default: the paper preset)")
        p.add_argument("--preset", choices=PRESETS, help="parameter preset (overrides the file)")
        p.add_argument("--wheel", choices=WHEELS, help="wheel material of the preset")
        p.add_argument("--formulation", choices=FORMULATIONS, help="mesh formulation")
        p.add_argument("--contact", choices=CONTACT_LAWS,
                       help="contact law of the mesh: linear (the paper's), one_sided, backlash")
        p.add_argument("--param", action="append", metavar="NAME=VALUE", help="override one [params] value, in SI (angles in degrees as NAME_deg=, speeds in "
                            "rpm as NAME_rpm=, e.g. worm_speed_rpm=1200)")
        p.add_argument("--out", metavar="DIR", help=f"results folder (default {default_out or 'none'})")
        p.add_argument("--overwrite", action="store_true",
                       help="replace the whole contents of an existing, non-empty results folder")
        p.add_argument("--t-end", type=float, help="simulated time (s)")
        p.add_argument("--dt", type=float, help="time step (s)")
        p.add_argument("--quiet", action="store_true", help="no progress bars, no resource estimate")
        p.add_argument("--force", action="store_true",
                       help=f"run even above the time limit ({common.TIME_LIMIT:g} s expected) or with a step that "
                            "resolves no mode (a history that would not fit the free disk is refused anyway)")
        p.add_argument("--devices", type=int, metavar="N", help="CPU devices to run on (default: one per core)")
        p.add_argument("--cache-dir", metavar="DIR",
                       help="folder of the compiled programs kept between calls (default $WORMJAX_CACHE_DIR, "
                            "else ~/.cache/wormjax/jax; WORMJAX_CACHE_DIR empty or 'off' turns it off)")
        p.add_argument("--no-cache", action="store_true", help="compile every program afresh, keep none")

    p = sub.add_parser("simulate", help="one run: time histories, peaks, spectra, Floquet radius")
    add_common(p, "results/simulate")
    p.add_argument("--print-config", action="store_true", help="write the configuration to stdout as a TOML file to edit and exit: the values "
                        "set apart from the preset and wheel, every other resolved value a comment with its unit")
    p.add_argument("--every", type=int, metavar="N",
                   help=f"keep every N-th step in the histories (default: one sample per {common.HISTORY_SAMPLE:g} s)")
    p.add_argument("--history", choices=("on", "off"), default="on",
                   help="off: keep no histories (peaks, extremes and RMS only; memory independent of t_end)")
    p.add_argument("--memory-limit", metavar="BYTES",
                   help=f"memory the histories may hold (default {common.format_bytes(common.MEMORY_LIMIT)}; e.g. 2e9, 500MB); "
                        "longer histories are streamed to history.npz on disk in segments of the run, "
                        "with the same samples and peaks")
    p.set_defaults(func=drive_commands.cmd_simulate)

    p = sub.add_parser("modes", help="natural frequencies, mode shapes, Floquet radius, interference diagram")
    add_common(p, "results/modes")
    p.add_argument("--harmonics", type=int, default=4, help="mesh-frequency harmonics in the diagram")
    p.set_defaults(func=drive_commands.cmd_modes)

    p = sub.add_parser("sweep", help="grid or zip sweep of parameters ([sweep] or --set)")
    add_common(p, "results/sweep")
    p.add_argument("--set", action="append", metavar="NAME=V1,V2,...",
                   help="values of a swept parameter, in SI (speeds in rpm as NAME_rpm=, angles in degrees as "
                        "NAME_deg=; a speed is shown in rpm)")
    p.add_argument("--mode", choices=("grid", "zip"))
    p.add_argument("--metrics", help="comma-separated metrics, e.g. peak:theta_gx,efficiency,floquet_radius")
    p.add_argument("--response", choices=("steady", "transient"),
                   help="steady (default): the operating state; transient: --t-end from rest")
    p.set_defaults(func=design_commands.cmd_sweep)

    p = sub.add_parser("tune", help="gradient-based design tuning (optax) subject to Floquet stability")
    add_common(p, "results/tune")
    p.add_argument("--channel", help="DOF whose peak amplitude is minimised (default theta_gy)")
    p.add_argument("--parameters", help="comma-separated Params fields (default k_w,k_g)")
    p.add_argument("--iterations", type=int, help="optimiser iterations (default 10)")
    p.add_argument("--learning-rate", type=float)
    p.add_argument("--margin", type=float, default=None, help="required Floquet margin: radius <= 1 - margin")
    p.add_argument("--response", choices=("steady", "transient"),
                   help="steady (default): minimise the operating state's peak; transient: of --t-end from rest")
    p.add_argument("--uncertain", action="append", metavar="NAME=LOW:HIGH",
                   help="robust tuning: an uncertain parameter, uniform on its range (SI), e.g. mu=0.05:0.08")
    p.add_argument("--statistic", choices=("mean", "mean_std", "quantile"),
                   help="robust tuning: the peak's mean (default), mean + k std, or quantile over the samples")
    p.add_argument("--k", type=float, help="robust tuning: k of mean_std (default 2)")
    p.add_argument("--quantile", type=float, help="robust tuning: the quantile (default 0.9)")
    p.add_argument("--samples", type=int, help="robust tuning: samples of the uncertain parameters (default 16)")
    p.add_argument("--seed", type=int, help="robust tuning: seed of the samples (default 0)")
    p.set_defaults(func=design_commands.cmd_tune)

    p = sub.add_parser("response", help="speed response: steady peaks, dynamic factor, Floquet radius "
                                        "against worm speed")
    add_common(p, "results/response")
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
    p.set_defaults(func=design_commands.cmd_response)

    sensitivity_command.add_parser(sub, add_common)
    calibrate_command.register(sub, add_common)

    p = sub.add_parser("check", help="geometry check, parameter table with units, load report")
    add_common(p, None)
    p.set_defaults(func=drive_commands.cmd_check)
    return parser


def _command_of(argv) -> str:
    return next((a for a in argv if a in ("simulate", "modes", "sweep", "tune", "response", "calibrate",
                                          "sensitivity", "check")), "")


def _interrupted(args, command: str) -> int:
    what, status = ("terminated (SIGTERM)", common.EXIT_TERMINATED) if _terminated else ("interrupted", common.EXIT_INTERRUPTED)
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


def _cache_warning(command: str):
    """A ``warnings.showwarning`` that says once per run that the compilation cache failed."""
    said = []

    def show(message, category, filename, lineno, file=None, line=None):
        if not said:
            said.append(message)
            first = str(message).splitlines()[0][:300]
            print(f"wormjax {command}: warning: the compilation cache failed ({first}); the run goes on, "
                  "compiling what it cannot load", file=sys.stderr)
    return show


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

    started = time.monotonic()   # the stages' clock
    argv = list(sys.argv[1:] if argv is None else argv)
    command = _command_of(argv)
    args = argparse.Namespace(command=command)
    try:
        parser = build_parser()
        try:
            args = parser.parse_args(_attach_negative_values(argv))
        except SystemExit as done:  # --help, --version
            return int(done.code or 0)
        args.argv, args.started = argv, started
        args.terminated = _terminated   # a SIGTERM that arrived, for the commands' last check
        if getattr(args, "func", None) is None:
            parser.print_help(sys.stderr)
            return common.EXIT_USAGE
        from wormjax._design import devices  # before anything starts JAX's backend

        try:
            devices.use_cpu_devices(args.devices, if_started="keep" if args.devices is None else "raise")
        except (ValueError, RuntimeError) as err:
            raise common.UsageError(f"{'' if args.devices is None else '--devices: '}{err}") from None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # a cache entry that cannot be read or written: one line, then the run goes on
            warnings.filterwarnings("always", message=".*persistent compilation cache")
            warnings.showwarning = _cache_warning(command)
            common.start_cache(args, command)
            return int(args.func(args) or 0)
    except (ConfigError, ResultsFolderError, common.UsageError) as err:
        folder = getattr(args, "results", None)
        if folder is not None and not folder.committed:
            folder.abort()
        print(f"wormjax{' ' + command if command else ''}: {err}", file=sys.stderr)
        return common.EXIT_USAGE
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
    if status in (common.EXIT_INTERRUPTED, common.EXIT_TERMINATED):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)


if __name__ == "__main__":
    run()
