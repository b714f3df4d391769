"""What every command of ``wormjax`` shares: exit statuses, file names, the configuration
built from a file and the flags, the results folder, progress, and the estimate of a run
that refuses it before any work."""

from __future__ import annotations

import math
import os
import re
import sys
import time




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
# The estimate's costs: 1.4 times the mean wall time of each stage of the documented call of
# each command over three full runs of python benchmarks/run.py (benchmarks/bench_cli.py; 2 CPU
# cores, load 1.3 to 1.9 while it ran). An idle machine then sees about 0.7 of the estimate
# (0.62 to 0.88 for the 14 calls of benchmarks/README.md's table), and a call stays within a
# factor of 2 of it from 0.7 to 2.8 times those runs' wall time (about load 3 on the 2 cores).
# A command's first stage also takes what its start differs from the others' (check and the
# contact response assemble the drive in their first stage).
# A fixed cost is a pair (compiled afresh, programs loaded from the compilation cache); a work
# cost is seconds per unit of the work counted.
# Python, JAX and wormjax imported, JAX started, the drive assembled (the import about 1.2 s of
# it on an idle machine: python -X importtime -c "import wormjax").
STARTUP_COSTS = (5.0, 3.0)
FIXED_COSTS = {
    "simulate:run": (10.9, 3.7),       # the run's compilation and the Floquet radius
    "simulate:report": (2.8, 1.3),     # load report and natural frequencies
    "simulate:files": (2.0, 2.1),      # figures and files
    "modes:modal": (0.8, 0.1),
    "modes:floquet": (3.5, 1.0),
    "modes:files": (0.5, 0.3),
    "sweep:run": (12.8, 3.1),
    "sweep:files": (0.8, 0.7),
    "tune:run": (16.5, 2.4),
    "tune:files": (1.0, 0.7),
    "response:run": (11.7, 0.9),
    "response:files": (1.0, 1.1),
    "contact:branch": (22.1, 0.5),
    "contact:sweeps": (3.4, 0.3),
    "contact:files": (1.0, 1.5),
    "check:report": (2.8, 0.6),
    "check:files": (0.1, 0.1),
}
# A sensitivity plan runs a sweep's vmapped program and writes a sweep's files.
FIXED_COSTS["sensitivity:run"], FIXED_COSTS["sensitivity:files"] = FIXED_COSTS["sweep:run"], FIXED_COSTS["sweep:files"]
SIMULATE_STEP_COST = 5e-7  # s per step of a run from rest with histories kept
# A sweep point's value and gradient (sweep_gradients) in forward points: about 4x
# (benchmarks/bench_sensitivity.py, both measured side by side: 1.01 and 0.27 ms a state).
SWEEP_GRADIENT_COST = 4.0
SWEEP_STEP_COST = 2e-7  # s per step and point of a sweep of runs from rest
STEADY_STEP_COST = 3.5e-7  # s per step of one mesh period and point of a steady sweep or speed response
TUNE_STEP_COST = 4e-5  # s per step of the objective, per iteration (value, gradient and Floquet radius)
# A continued branch: one Newton evaluation (a period with 2n + 1 tangents) costs about
# BRANCH_EVALUATION_STEP_COST per step of the period, and the evaluations grow with the steps
# too (each step's contact state is a piece of the map Newton corrects across): the branch
# costs BRANCH_SQUARE_COST per (step of a period) squared (650:750:5 rpm at 1077 steps a
# period: 12.3 to 15.3 s with its programs cached, in the three runs above; 700:760:13 at
# 17143: not a quarter of the way after 1380 s), at most --max-points points of
# BRANCH_EVALUATIONS evaluations each.
BRANCH_SQUARE_COST = 1.63e-5
BRANCH_EVALUATION_STEP_COST = 3.4e-5
BRANCH_EVALUATIONS = 16
CONTACT_STEP_COST = 1e-6  # s per step of the brute-force sweeps' time stepping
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


class Stages:
    """The stages of a run as its estimate counts them, one line each on stderr as it starts
    (``[2/3] load report and natural frequencies (9.1 s of about 14 s)``, the time since the
    command started), and a last line with the whole time; nothing with ``--quiet``.

    Args:
        args: the command line (``quiet``; ``started``, when the command started).
        command: the command's name. est: its :func:`estimate` (``stages``, ``expected_seconds``).
    """

    def __init__(self, args, command: str, est: dict):
        self.on = not getattr(args, "quiet", False)
        self.command, self.plan, self.expected = command, est["stages"], est["expected_seconds"]
        self.start = getattr(args, "started", None) or time.monotonic()
        args.stages = self

    def _say(self, text: str) -> None:
        if self.on:
            print(f"wormjax {self.command}: {text} ({time.monotonic() - self.start:.1f} s of about "
                  f"{_duration(self.expected)})", file=sys.stderr, flush=True)

    def __call__(self, key: str) -> None:
        """Say that the stage ``key`` of the plan starts."""
        index = next(i for i, stage in enumerate(self.plan) if stage["key"] == key)
        self._say(f"[{index + 1}/{len(self.plan)}] {self.plan[index]['text']}")

    def done(self) -> None:
        self._say("done")


class UsageError(Exception):
    """A bad command line (reported like a configuration error, exit status 2)."""


# --- configuration ------------------------------------------------------------------------


def parse_number(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise UsageError(f"{what}: {text!r} is not a number") from None


def parse_set(items) -> dict:
    """``["mu=0.05,0.06", "k_g=3.5e7"]`` -> ``{"mu": [0.05, 0.06], "k_g": [3.5e7]}``."""
    out = {}
    for item in items or ():
        key, sep, values = item.partition("=")
        key = key.strip()
        if not sep or not key or not values.strip():
            raise UsageError(f"--set {item!r}: expected NAME=V1,V2,... e.g. mu=0.05,0.06,0.07")
        out[key] = [parse_number(v.strip(), f"--set {key}") for v in values.split(",")]
    return out


def _parse_param(items) -> dict:
    """``["mu=0.06"]`` -> ``{"mu": 0.06}`` (overrides of [params])."""
    out = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--param {item!r}: expected NAME=VALUE, e.g. mu=0.06")
        out[key.strip()] = parse_number(value.strip(), f"--param {key.strip()}")
    return out


def build_config(args, *, sweep: dict | None = None, tune: dict | None = None, tune_defaults: dict | None = None):
    """The checked :class:`wormjax._app.config.Config` of a command line (raises ConfigError)."""
    from wormjax._app import config_reader as _config_reader

    source = "<command line>"
    data: dict = {}
    if getattr(args, "config", None):
        source = args.config
        data = _config_reader.read_toml(args.config)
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
    return _config_reader.from_dict(data, source=source)


def start_cache(args, command: str) -> str | None:
    """Turn JAX's persistent compilation cache on in the folder of ``--cache-dir``, else of
    ``WORMJAX_CACHE_DIR``, else the user's cache folder; off with ``--no-cache`` or
    WORMJAX_CACHE_DIR empty or ``off``. A folder that cannot be written is one warning on
    stderr, and the run goes on without the cache.

    Returns:
        The folder in use, or None.
    """
    from wormjax import _cache

    given = getattr(args, "cache_dir", None)
    if getattr(args, "no_cache", False) and given is not None:
        raise UsageError(f"--no-cache and --cache-dir {given}: give one of them")
    if getattr(args, "no_cache", False):
        path = None
    elif given is not None:
        path = None if given.strip().lower() in _cache.OFF_WORDS else given
    else:
        path = _cache.cache_dir_from_environment()
    args.cache_warm, args.cache_mark = False, None
    if path is None:
        return _cache.use_compilation_cache(enable=False)
    try:
        folder = _cache.use_compilation_cache(path)
        # the same run finished before with this cache: the estimate counts its programs loaded
        args.cache_mark = os.path.join(folder, RUN_MARKS, _run_key(args))
        args.cache_warm = os.path.exists(args.cache_mark)
        return folder
    except OSError as err:
        print(f"wormjax {command}: warning: compilation cache {path}: {err.strerror or err}; the run goes on "
              "without it (give --cache-dir DIR or --no-cache)", file=sys.stderr)
        return None


RUN_MARKS = "wormjax-runs"   # in the cache folder: one empty file per run that finished with it


def _run_key(args) -> str:
    """A name for the programs a command line compiles: its words, but for those that say
    where the results and the cache go and how the run is reported, and the text of its
    configuration file."""
    import hashlib

    ignored_values, ignored = ("--out", "--cache-dir"), ("--overwrite", "--quiet", "--force")
    words, skip = [], False
    for word in getattr(args, "argv", ()):
        if skip or word in ignored or word.split("=", 1)[0] in ignored_values and "=" in word:
            skip = False
            continue
        if word in ignored_values:
            skip = True
            continue
        words.append(word)
    digest = hashlib.sha256("\0".join(words).encode())
    if getattr(args, "config", None):
        try:
            digest.update(open(args.config, "rb").read())
        except OSError:   # the configuration's own check names the problem
            pass
    return digest.hexdigest()[:32]


def results_folder(args, default: str):
    """The checked results folder of a command (kept on ``args`` so that an interrupt or an
    error removes what it holds)."""
    from wormjax._app.output import prepare_results_folder

    folder = prepare_results_folder(args.out or default, overwrite=args.overwrite, option="--out")
    args.results = folder
    return folder


def announce(args, cfg) -> None:
    """Say which drive runs (:func:`describe`) before the work starts."""
    say(args, describe(cfg))


def finish(args, folder, cfg, **extra):
    """Complete the results folder: manifest.json with the command line, the version and
    the resolved configuration, then the rename into place. A SIGTERM or SIGINT that arrived but whose
    interrupt was lost (raised where Python ignores exceptions, e.g. inside a garbage-collection
    callback) still stops the command here, before anything is committed."""
    from wormjax import __version__
    from wormjax._app import config as _config

    if getattr(args, "terminated", None):
        raise KeyboardInterrupt

    folder.commit(command=["wormjax", *args.argv], wormjax_version=__version__,
                  configuration=_config.resolve(cfg), **extra)
    say(args, f"\nwrote {', '.join([*folder.written, 'manifest.json'])} to {folder.path}")
    done(args)


def done(args) -> None:
    """The command's last line on stderr, its whole time beside its estimate; and the mark
    that the compilation cache now holds this run's programs (:func:`start_cache`)."""
    stages = getattr(args, "stages", None)
    if stages is not None:
        stages.done()
    mark = getattr(args, "cache_mark", None)
    if mark:
        try:
            os.makedirs(os.path.dirname(mark), exist_ok=True)
            open(mark, "a").close()
        except OSError:   # the cache folder went away: the next estimate counts a compilation
            pass


def say(args, text: str = "") -> None:
    print(text)


def progress_bar(args, label: str):
    if args.quiet:
        return None
    args.progress = TextProgress(label)
    return args.progress


def history_every(sim, args=None) -> int:
    if sim.every > 1 or getattr(args, "every", None) is not None:
        return sim.every
    return max(1, int(round(HISTORY_SAMPLE / sim.dt)))


def format_bytes(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}"
    return f"{n:.0f} B"


def _duration(s: float) -> str:
    return f"{s:.2g} s" if s < 10 else f"{s:.0f} s" if s < 3600 else f"{s / 3600:.3g} h"


def _stage_plan(cfg, command: str, steps: int, *, points: int, iterations: int, response: str,
                speeds: int, sweep_periods: int, max_points: int, orbit_periods: int,
                cached: bool, gradients: bool = False) -> list[dict]:
    """The stages of a command after its start, each with its text and expected seconds."""
    def fixed(key):
        return FIXED_COSTS[key][1 if cached else 0]

    def stage(key, text, seconds):
        return dict(key=key, text=text, seconds=seconds)

    each = "one mesh period of" if response == "steady" else "from rest,"
    if command == "simulate":
        return [stage("run", f"compiling and integrating {steps} steps, then the Floquet radius",
                      fixed("simulate:run") + steps * SIMULATE_STEP_COST),
                stage("report", "load report and natural frequencies", fixed("simulate:report")),
                stage("files", "figures and files", fixed("simulate:files"))]
    if command == "modes":
        return [stage("modal", "natural frequencies, mode shapes and resonant speeds", fixed("modes:modal")),
                stage("floquet", f"compiling the period map ({steps} steps) and the Floquet radius",
                      fixed("modes:floquet")),
                stage("files", "figure and files", fixed("modes:files"))]
    if command == "sweep":
        cost = STEADY_STEP_COST if response == "steady" else SWEEP_STEP_COST
        return [stage("run", f"compiling and sweeping {points} points, each {each} {steps} steps",
                      fixed("sweep:run") + points * steps * cost),
                stage("files", "figure and files", fixed("sweep:files"))]
    if command == "sensitivity":
        cost = STEADY_STEP_COST * (SWEEP_GRADIENT_COST if gradients else 1.0)
        what = "values and gradients" if gradients else "values"
        return [stage("run", f"compiling and evaluating {points} operating states ({what}), each {steps} steps",
                      fixed("sensitivity:run") + points * steps * cost),
                stage("files", "figure and files", fixed("sensitivity:files"))]
    if command == "tune":
        samples = f" at {points} samples" if points > 1 else ""   # a robust objective's
        return [stage("run", f"compiling the objective and its gradient, then {iterations} iterations, each "
                             f"{each} {steps} steps{samples}",
                      fixed("tune:run") + (iterations + 1) * steps * points * TUNE_STEP_COST),
                stage("files", "figure and files", fixed("tune:files"))]
    if command == "response" and cfg.contact == "linear":
        return [stage("run", f"compiling and solving the operating state at {points} speeds ({steps} steps a "
                             "period)", fixed("response:run") + points * steps * STEADY_STEP_COST),
                stage("files", "resonances, figure and files", fixed("response:files"))]
    if command == "response":
        period = orbit_periods * steps
        branch = min(BRANCH_SQUARE_COST * period**2,
                     max_points * BRANCH_EVALUATIONS * BRANCH_EVALUATION_STEP_COST * period)
        return [stage("branch", f"the operating state at the first speed and the continued branch ({period} steps "
                                "an orbit; its work grows with their square)", fixed("contact:branch") + branch),
                stage("sweeps", f"up and down sweeps: {2 * speeds} speeds x {sweep_periods} mesh periods",
                      fixed("contact:sweeps") + 2 * speeds * sweep_periods * steps * CONTACT_STEP_COST),
                stage("files", "resonances, figure and files", fixed("contact:files"))]
    if command == "check":
        return [stage("report", "geometry check, parameter table and load report", fixed("check:report")),
                stage("files", "files", fixed("check:files"))]
    raise ValueError(f"no estimate for the command {command!r}")


def estimate(cfg, command: str, *, every: int = 1, history: bool = True, points: int = 1,
             iterations: int = 0, response: str = "transient", memory_limit: float = MEMORY_LIMIT,
             cached: bool = False, speeds: int = 0, sweep_periods: int = 0, max_points: int = 400,
             orbit_periods: int = 1, gradients: bool = False) -> dict:
    """Steps, bytes of the histories held in memory and written, and the expected time of a
    command: ``STARTUP_COSTS`` and then its stages (``stages``: key, text, seconds), each a
    fixed cost of ``FIXED_COSTS`` (``cached``: the compilation cache holds this run's
    programs) and the work it counts (steps, points, iterations, speeds, periods) at the
    costs beside them.

    Args:
        cfg: the configuration (of the slowest speed, for a speed response).
        command: simulate, modes, sweep, tune, response (a contact law's where ``cfg.contact``
            is one), sensitivity or check.
        every, history: steps per history sample and whether histories are kept (simulate).
        points: parameter sets of a sweep or a sensitivity plan, speeds of a linear speed
            response, samples of a robust tuning objective.
        gradients: a sensitivity plan's values come with their gradients (dgsm).
        iterations: of a tuning. response: "steady" (one mesh period a point) or "transient".
        speeds, sweep_periods, max_points, orbit_periods: of a contact speed response (its
            speeds, the sweeps' mesh periods per speed, the branch's most points and its
            orbits' length in mesh periods).
        memory_limit: bytes the histories may hold.

    Returns:
        A dict: ``steps`` (of one run, or one mesh period), ``stages``, ``expected_seconds``
        and the histories' sizes. Histories that need more than ``memory_limit`` bytes are
        streamed: ``streamed`` is then True, ``segment_steps`` the steps of each segment (a
        multiple of ``every``), ``segments`` their number and ``history_memory_bytes`` what
        one segment holds; ``history_disk_bytes`` is the disk the files need while they are
        written (a streamed history is written in parts, then assembled: twice its size).
    """
    from wormjax._model import assembly as model
    from wormjax._response.drive import channel_names

    sim = cfg.simulation
    if response == "steady" or command in ("modes", "check", "response", "sensitivity"):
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
    startup = STARTUP_COSTS[1 if cached else 0]
    stages = _stage_plan(cfg, command, steps, points=points, iterations=iterations, response=response,
                         speeds=speeds, sweep_periods=sweep_periods, max_points=max_points,
                         orbit_periods=orbit_periods, cached=cached, gradients=gradients)
    return dict(steps=steps, points=points, history_samples=samples, history_memory_bytes=memory,
                history_file_bytes=file_bytes, history_disk_bytes=file_bytes * (2 if streamed else 1),
                streamed=streamed, segment_steps=segment_steps, segments=segments,
                expected_seconds=startup + sum(s["seconds"] for s in stages), start_seconds=startup,
                stages=stages, cached=cached, response=response, sweep_periods=sweep_periods,
                memory_limit_bytes=memory_limit, time_limit_s=TIME_LIMIT)


def _what_to_change(args, cfg, command: str, est: dict) -> tuple[str, str]:
    """The option (with its value) that shortens a run refused for its expected time, and
    what to change."""
    sim = cfg.simulation
    if command == "simulate" or (command in ("sweep", "tune") and est["response"] == "transient"):
        return f"--t-end {sim.t_end:g}", "shorten --t-end, raise --dt, or give --force"
    if command == "sweep":
        return f"--set ({est['points']} points)", "sweep fewer values, raise --dt, or give --force"
    if command == "tune":
        return f"--iterations {cfg.tune.iterations}", "give fewer --iterations, raise --dt, or give --force"
    if command == "response" and cfg.contact != "linear":
        sweeps = next(s for s in est["stages"] if s["key"] == "sweeps")
        if sweeps["seconds"] > 0.5 * est["expected_seconds"]:
            return (f"--sweep-periods {est['sweep_periods']}",
                    "give fewer --sweep-periods or speeds (--speed), raise --dt, or give --force")
        return (f"--dt {sim.dt:g} ({est['steps']} steps a mesh period at the lowest speed)",
                "raise --dt (the continued branch's work grows with the square of the steps a period), "
                "lower --max-points, or give --force")
    return f"--speed {getattr(args, 'speed', '')}", "give fewer speeds, raise --dt, or give --force"


def check_resources(args, cfg, command: str, **kwargs) -> dict:
    """The run's :func:`estimate`, said on stderr (unless --quiet); above a limit (or where
    the step resolves no mode that carries the response) a :class:`UsageError` naming the
    option to change, unless --force."""
    from wormjax._model import assembly as model
    from wormjax._integrate import newmark

    limit = memory_limit(args)
    est = estimate(cfg, command, memory_limit=limit, cached=getattr(args, "cache_warm", False), **kwargs)
    sim = cfg.simulation
    force = getattr(args, "force", False)
    check_disk(args, cfg, est, every=kwargs.get("every", 1))   # not solved by --force
    if not force:
        if est["expected_seconds"] > TIME_LIMIT:
            option, change = _what_to_change(args, cfg, command, est)
            largest = max(est["stages"], key=lambda s: s["seconds"])
            raise UsageError(
                f"{option}: expected to take about {_duration(est['expected_seconds'])}, above the limit of "
                f"{_duration(TIME_LIMIT)} ({largest['text']}: about {_duration(largest['seconds'])} at --dt "
                f"{sim.dt:g}): {change}")
        # the one check that needs the drive's matrices, last
        if command != "check":
            for warning in newmark.check_time_step(model.assemble(cfg.params, formulation=cfg.formulation).system,
                                                   sim.dt):
                raise UsageError(f"--dt {sim.dt:g}: {warning.replace(f'dt = {sim.dt:g} s ', '')} "
                                 "(or give --force to run anyway)")
    if not args.quiet:
        memory = (f", histories {format_bytes(est['history_memory_bytes'])} in memory and "
                  f"{format_bytes(est['history_file_bytes'])} on disk" if est["history_samples"] else "")
        parts = "; ".join(f"{s['text']} {_duration(s['seconds'])}" for s in est["stages"])
        cache = "the compilation cache holding its programs" if est["cached"] else "compiled afresh"
        print(f"wormjax {command}: expected about {_duration(est['expected_seconds'])} ({cache}): starting and "
              f"assembling the drive {_duration(est['start_seconds'])}; {parts}{memory}", file=sys.stderr)
        if est["streamed"]:
            print(f"wormjax {command}: the histories ({est['history_samples']} samples) do not fit the memory "
                  f"limit of {format_bytes(limit)} (--memory-limit): streamed to {HISTORY_NPZ} in {est['segments']} "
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
            f"steps) needs about {format_bytes(need)} on disk{how}, but {where} has {format_bytes(free)} free: raise --every "
            f"(now {every}), give --history off, shorten --t-end, or choose another --out")


def config_header(cfg) -> str:
    """The first comment lines of a configuration file written by wormjax: what runs."""
    return f"wormjax configuration (from {cfg.source})\n{describe(cfg)}"


def describe(cfg) -> str:
    """One line naming the drive that runs: the preset, the wheel, the mesh, the contact law
    and, by the rule that a [params] value replaces the preset's and the wheel's, every
    value set apart from them with the value it replaces."""
    from wormjax._app import config as _config

    text = (f"drive: {cfg.preset} preset, {cfg.wheel} wheel, {cfg.formulation} mesh, {cfg.contact} contact")
    changed = _config.changes(cfg)
    if changed:
        parts = []
        for name, (value, default) in changed.items():
            unit = _config.unit_note(name, value)
            unit = "" if unit == "-" else f" {unit}"
            whose = f"the {cfg.wheel} wheel's" if name == "k_g" else "the preset's"
            parts.append(f"{name} = {value:.6g}{unit} (replaces {whose} {default:.6g})")
        text += "; set in [params]: " + ", ".join(parts)
    return text


def drive_label(cfg) -> str:
    """The drive in a figure's title: ``"paper preset, bronze wheel, consistent mesh"``,
    with the names of the parameters set apart from the preset."""
    from wormjax._app import config as _config

    changed = list(_config.changes(cfg))
    shown = ", ".join(changed[:3]) + (f" and {len(changed) - 3} more" if len(changed) > 3 else "")
    label = f"{cfg.preset} preset, {cfg.wheel} wheel"
    if changed:
        label += f" ({shown} set)"
    return f"{label}, {cfg.formulation} mesh"


def config_text(cfg) -> str:
    """The configuration file of a run (``--print-config``, the results folder's config.toml)."""
    from wormjax._app import config as _config

    return _config.dumps_config(cfg, header=config_header(cfg))
