"""Every class of bad input against every command: exit status 2, one line on stderr naming
the key and the value, no traceback, and the results folder absent or unchanged; an
interrupt anywhere (Ctrl-C, SIGINT: exit status 130; SIGTERM, a scheduler's kill: 143):
one line, nothing left behind.

The bad inputs are refused before any computation, so the table runs in-process and fast;
the computations are replaced by a function that fails the test if it is reached.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from wormjax._app import cli
from wormjax._app import common

# End-to-end and sweep cases: each compiles its own programs; run with -m slow.
pytestmark = pytest.mark.slow

COMMANDS = ("simulate", "modes", "sweep", "tune", "check")
EXTRA = {"sweep": ["--set", "mu=0.05,0.06", "--response", "transient"], "tune": ["--iterations", "1", "--response", "transient"]}
INTEGRATING = ("simulate", "sweep", "tune")  # the commands a horizon applies to
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def no_work(monkeypatch):
    """Make every computation fail the test: a refusal must come before it."""
    from wormjax._design import sweep, tune
    from wormjax._model import modal
    from wormjax._response import steady_state
    from wormjax._response import simulation

    def reached(*args, **kwargs):
        raise AssertionError("the command started computing before refusing")

    monkeypatch.setattr(simulation, "simulate", reached)
    monkeypatch.setattr(steady_state, "floquet_radius", reached)
    monkeypatch.setattr(sweep, "sweep", reached)
    monkeypatch.setattr(tune, "tune", reached)
    monkeypatch.setattr(modal, "modes", reached)


def _snapshot(root: Path) -> dict:
    """Every path under root with its bytes and modification time (files) or None (folders,
    whose time the writability probe changes)."""
    return {str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns) if p.is_file() else None
            for p in sorted(root.rglob("*"))}


def _files(tmp_path, case):
    """Write the configuration file a case needs; returns its path (or None)."""
    if case.get("file") is None:
        return None
    path = tmp_path / "bad.toml"
    path.write_bytes(case["file"].encode("utf-8"))
    return path


# (class, command-line options, configuration file text, pieces the message must hold)
BAD = [
    ("negative t_end", ["--t-end", "-1"], None, ["t_end", "-1"]),
    ("negative dt, exponent", ["--dt", "-1e-6"], None, ["dt", "-1e-06"]),
    ("negative param", ["--param", "mu=-0.01"], None, ["mu", "-0.01"]),
    ("zero dt", ["--dt", "0"], None, ["dt", "0"]),
    ("zero stiffness", ["--param", "k_g=0"], None, ["k_g", "0"]),
    ("NaN t_end", ["--t-end", "nan"], None, ["t_end", "nan"]),
    ("NaN param", ["--param", "k_w=nan"], None, ["k_w", "nan"]),
    ("inf t_end", ["--t-end", "inf"], None, ["t_end", "inf"]),
    ("inf param", ["--param", "k_g=inf"], None, ["k_g", "inf"]),
    ("wrong type, command line", ["--dt", "abc"], None, ["--dt", "abc"]),
    ("wrong type, param", ["--param", "mu=abc"], None, ["mu", "abc"]),
    ("wrong type, file", [], '[params]\nmu = "a"\n', ["mu", '"a"']),
    ("unknown key, file", [], "[params]\nk_gg = 1e8\n", ["k_gg", "unknown"]),
    ("unknown key, command line", ["--param", "k_gg=1e8"], None, ["k_gg", "unknown"]),
    ("unknown section", [], "[simulaton]\nt_end = 1.0\n", ["simulaton"]),
    ("empty file", [], "", ["--config", "bad.toml", "empty"]),
    ("comments only", [], "# nothing here\n", ["--config", "bad.toml", "empty"]),
    ("invalid TOML", [], "[params\nmu = 0.05\n", ["bad.toml", "TOML"]),
    ("not UTF-8", [], "\udcff", ["bad.toml", "UTF-8"]),
    ("missing file", ["--config", "{tmp}/missing.toml"], None, ["missing.toml", "cannot read"]),
    ("unknown option", ["--colour", "red"], None, ["--colour"]),
    ("bad choice", ["--wheel", "steel"], None, ["--wheel", "steel"]),
    ("unknown contact law", ["--contact", "sticky"], None, ["--contact", "sticky"]),
    ("unknown contact law, file", [], 'contact = "sticky"\n', ["contact", '"sticky"']),
    ("negative backlash", ["--contact", "backlash", "--param", "backlash=-1e-4"], None, ["backlash", "-0.0001"]),
    ("backlash without its law", ["--param", "backlash=2e-4"], None, ["backlash", "0.0002", "contact"]),
    ("backlash without its law, file", [], 'contact = "one_sided"\n[params]\nbacklash = 2e-4\n',
     ["backlash", "0.0002", "one_sided"]),
]


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("kind,options,text,pieces", BAD, ids=[b[0] for b in BAD])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, no_work, command, kind, options,
                                                        text, pieces):
    if kind == "not UTF-8":
        path = tmp_path / "bad.toml"
        path.write_bytes(b"mu = \xff\n")
    else:
        path = _files(tmp_path, dict(file=text))
    args = [command, *(a.format(tmp=tmp_path) for a in options), *EXTRA.get(command, []),
            "--out", str(tmp_path / "out"), "--quiet"]
    if path is not None:
        args += ["--config", str(path)]
    before = _snapshot(tmp_path)
    rc = cli.main(args)
    out, err = capsys.readouterr()
    assert rc == 2, (rc, err)
    assert len(err.strip().splitlines()) == 1, err
    assert "Traceback" not in err and err.startswith(f"wormjax {command}: ")
    for piece in pieces:
        assert piece in err, (piece, err)
    assert _snapshot(tmp_path) == before  # nothing created, nothing changed


@pytest.mark.parametrize("command", INTEGRATING)
@pytest.mark.parametrize("t_end, option", [("1e6", "--t-end"), ("1e6", "--history off")])
def test_huge_horizon_is_refused_before_starting(tmp_path, capsys, no_work, command, t_end, option):
    # simulate: its history would not fit the disk (streaming solves memory, not disk);
    # sweep and tune: the expected time, which --force overrides
    if command != "simulate" and option == "--history off":
        pytest.skip("only simulate keeps histories")
    rc = cli.main([command, "--t-end", t_end, *EXTRA.get(command, []), "--out", str(tmp_path / "o"), "--quiet"])
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert f"--t-end {float(t_end):g}" in err and option in err
    assert ("on disk" in err) if command == "simulate" else ("--force" in err)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("kind", ["under a file", "unwritable", "is a file", "not empty"])
def test_unusable_results_folder_is_refused_before_any_work(tmp_path, capsys, no_work, command, kind):
    (tmp_path / "a_file").write_text("x")
    out = {"under a file": tmp_path / "a_file" / "run", "unwritable": Path("/proc/wormjax-results"),
           "is a file": tmp_path / "a_file", "not empty": tmp_path / "full"}[kind]
    if kind == "not empty":
        out.mkdir()
        (out / "keep.txt").write_text("keep")
    before = _snapshot(tmp_path)
    rc = cli.main([command, *EXTRA.get(command, []), "--t-end", "0.01", "--dt", "1e-5", "--out", str(out),
                   "--quiet"])
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert f"--out {out}" in err and "Traceback" not in err
    if kind == "not empty":
        assert "--overwrite" in err
    assert _snapshot(tmp_path) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_parent_is_refused(tmp_path, capsys, no_work):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        rc = cli.main(["simulate", "--out", str(locked / "run"), "--quiet"])
    finally:
        locked.chmod(0o755)
    _, err = capsys.readouterr()
    assert rc == 2 and "cannot write" in err and os.listdir(locked) == []


# --- interrupts ---------------------------------------------------------------------------

SHORT = ["--t-end", "0.01", "--dt", "1e-5"]


def _interrupt_at(monkeypatch, point, signum=None):
    """Raise KeyboardInterrupt at one point of a simulate run, or with ``signum`` send that
    signal to this process there (the command's handlers turn it into the interrupt)."""
    import wormjax._app.output as output

    def interrupt():
        if signum is None:
            raise KeyboardInterrupt
        os.kill(os.getpid(), signum)
        time.sleep(5.0)   # the handler raises before this ends
        raise AssertionError(f"signal {signum} did not interrupt the run")

    if point == "integrating":
        sent = []

        def progress(self, fraction, done=None, total=None):
            if signum is None:
                raise KeyboardInterrupt
            # from XLA's callback thread: the main thread takes the signal when the
            # compiled segment returns to Python, as with a real one. Once only: a later
            # report of this run, still queued, would signal the next test.
            if not sent:
                sent.append(signum)
                os.kill(os.getpid(), signum)
        monkeypatch.setattr(common.TextProgress, "__call__", progress)
        return
    if point == "appending a streamed segment":
        original_append = output.NpzStream.append

        def append(self, **blocks):
            if self.written:          # the second segment: the parts hold the first
                interrupt()
            return original_append(self, **blocks)
        monkeypatch.setattr(output.NpzStream, "append", append)
        return
    writer = {"writing history.npz": "write_npz", "writing a figure": "write_figure",
              "writing the manifest": "write_json"}[point]
    original = getattr(output, writer)

    def interrupted(path, *args, **kwargs):
        if point != "writing the manifest" or Path(path).name == output.MANIFEST_JSON:
            interrupt()
        return original(path, *args, **kwargs)
    monkeypatch.setattr(output, writer, interrupted)


@pytest.mark.parametrize("point", ["integrating", "writing history.npz", "writing a figure",
                                   "writing the manifest"])
@pytest.mark.parametrize("existing", [False, True], ids=["new folder", "--overwrite"])
def test_interrupt_leaves_nothing_or_the_old_folder(tmp_path, capsys, monkeypatch, point, existing):
    out = tmp_path / "run"
    extra = []
    if existing:
        out.mkdir()
        (out / "old.txt").write_text("previous results")
        extra = ["--overwrite"]
    before = _snapshot(tmp_path)
    _interrupt_at(monkeypatch, point)
    rc = cli.main(["simulate", *SHORT, "--out", str(out), *extra,
                   *([] if point == "integrating" else ["--quiet"])])
    _, err = capsys.readouterr()
    assert rc == common.EXIT_INTERRUPTED
    lines = [line for line in err.strip().splitlines() if not line.startswith("wormjax simulate: ") or
             "interrupted" in line]
    assert len(lines) == 1 and "interrupted" in lines[0] and "Traceback" not in err, err
    assert _snapshot(tmp_path) == before  # no partial folder, no temporary sibling, old results intact


SIGNALS = [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated (SIGTERM)")]
STREAMED = [*SHORT, "--memory-limit", "100kB"]   # three segments of 1000 steps


@pytest.mark.parametrize("signum, status, word", SIGNALS, ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("point", ["integrating", "appending a streamed segment", "writing a figure",
                                   "writing the manifest"])
def test_signal_at_any_point_leaves_nothing(tmp_path, capsys, monkeypatch, point, signum, status, word):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("previous results")
    before, handler = _snapshot(tmp_path), signal.getsignal(signal.SIGTERM)
    _interrupt_at(monkeypatch, point, signum)
    rc = cli.main(["simulate", *STREAMED, "--out", str(out), "--overwrite",
                   *([] if point == "integrating" else ["--quiet"])])
    _, err = capsys.readouterr()
    assert rc == status, err
    assert err.strip().splitlines()[-1].startswith(f"wormjax simulate: {word}; nothing was written"), err
    assert "Traceback" not in err
    assert _snapshot(tmp_path) == before  # no temporary sibling, no parts, the old results intact
    assert signal.getsignal(signal.SIGTERM) is handler   # the command's handler does not outlive it


def _start(tmp_path, *options):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "wormjax", "simulate", *options, "--out",
                             str(tmp_path / "run")], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for(proc, marker: str, lines: list, timeout: float = 180.0) -> None:
    """Read stderr until a line holds ``marker`` (the point the signal is sent at)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        lines.append(line)
        if marker in line or not line:
            return


# (where, options, the stderr line the signal waits for, seconds after it)
POINTS = [
    ("compiling", ["--t-end", "40", "--history", "off"], "expected about", 1.0),
    ("integrating, streamed", ["--t-end", "10", "--memory-limit", "20MB"], "simulate:  25%", 0.0),
]


@pytest.mark.parametrize("signum, status, word", SIGNALS, ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("where, options, marker, delay", POINTS, ids=[p[0] for p in POINTS])
def test_signal_to_the_command_leaves_nothing(tmp_path, signum, status, word, where, options, marker, delay):
    proc = _start(tmp_path, *options)
    lines = []
    _wait_for(proc, marker, lines)
    assert marker in lines[-1], "".join(lines)
    time.sleep(delay)
    proc.send_signal(signum)
    _, rest = proc.communicate(timeout=120)
    err = "".join(lines) + rest
    assert proc.returncode == status, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith(f"wormjax simulate: {word}"), err
    assert os.listdir(tmp_path) == []   # no folder, no temporary sibling, no parts


def test_a_sigterm_whose_interrupt_was_swallowed_still_stops_the_run(tmp_path, capsys, monkeypatch):
    # The handler's KeyboardInterrupt can be raised where Python ignores exceptions (JAX's
    # garbage-collection callback): the run goes on, and must still end as terminated.
    from wormjax._app import drive_commands

    original = drive_commands.run_simulation

    def swallowed(*args, **kwargs):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5.0)   # the handler raises before this ends
        except KeyboardInterrupt:
            pass
        return original(*args, **kwargs)

    monkeypatch.setattr(drive_commands, "run_simulation", swallowed)
    out = tmp_path / "run"
    rc = cli.main(["simulate", *SHORT, "--quiet", "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == common.EXIT_TERMINATED, err
    assert err.strip().splitlines()[-1].startswith("wormjax simulate: terminated (SIGTERM); nothing was written"), err
    assert os.listdir(tmp_path) == []


def test_interrupt_after_the_folder_is_complete_keeps_it(tmp_path, capsys, monkeypatch):
    calls = []

    def say(args, text=""):
        calls.append(text)
        if text.startswith("\nwrote"):
            raise KeyboardInterrupt

    monkeypatch.setattr(common, "say", say)
    rc = cli.main(["simulate", *SHORT, "--out", str(tmp_path / "run"), "--quiet"])
    _, err = capsys.readouterr()
    assert rc == common.EXIT_INTERRUPTED and "complete" in err
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert {f["name"] for f in manifest["files"]} == set(os.listdir(tmp_path / "run")) - {"manifest.json"}


_COMPILED: list = []   # the JAX compilation events while a refusal is watched (None: not watching)


def _listener(event, duration, **kwargs):
    if event.startswith("/jax/core/compile/") and _COMPILED and _COMPILED[0] is not None:
        _COMPILED.append(event)


@pytest.fixture
def nothing_compiled(monkeypatch, no_work):
    """Besides ``no_work``: assembling the drive fails the test, and every JAX trace,
    lowering or compilation during the test is recorded (the list must stay empty)."""
    import jax

    from wormjax._model import assembly

    def reached(*args, **kwargs):
        raise AssertionError("the command assembled the drive before refusing")

    monkeypatch.setattr(assembly, "assemble", reached)
    if not hasattr(_listener, "registered"):
        jax.monitoring.register_event_duration_secs_listener(_listener)
        _listener.registered = True
    _COMPILED[:] = ["watching"]
    yield _COMPILED
    _COMPILED[:] = [None]


# (case, options): a refusal of each kind that must come before any work
EARLY = [
    ("non-empty --out", ["--out", "{tmp}/full"]),
    ("--out under a file", ["--out", "{tmp}/a_file/run"]),
    ("bad value", ["--param", "mu=-0.01", "--out", "{tmp}/o"]),
    ("bad key, file", ["--config", "{tmp}/bad.toml", "--out", "{tmp}/o"]),
    ("contradictory options", ["--no-cache", "--cache-dir", "{tmp}/c", "--out", "{tmp}/o"]),
    ("above the time limit", ["--t-end", "1e5", "--dt", "1e-5", "--out", "{tmp}/o"]),
]


@pytest.mark.parametrize("command", COMMANDS)
@pytest.mark.parametrize("case, options", EARLY, ids=[e[0] for e in EARLY])
def test_refusals_come_before_the_drive_is_assembled_or_compiled(tmp_path, capsys, nothing_compiled, command,
                                                                 case, options):
    if case == "above the time limit" and command not in INTEGRATING:
        pytest.skip("no horizon")
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("keep")
    (tmp_path / "bad.toml").write_text("[params]\nk_gg = 1e8\n")
    before = _snapshot(tmp_path)
    rc = cli.main([command, *EXTRA.get(command, []), *(o.format(tmp=tmp_path) for o in options), "--quiet"])
    out, err = capsys.readouterr()
    assert rc == common.EXIT_USAGE and len(err.strip().splitlines()) == 1, err
    assert out == ""
    assert nothing_compiled == ["watching"], nothing_compiled[1:6]
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("options", [["simulate", "--out", "{tmp}/full"], ["sweep", "--set", "mu=0.05,0.06",
                                     "--out", "{tmp}/full"], ["simulate", "--t_end", "1"]],
                         ids=["non-empty --out", "sweep, non-empty --out", "unknown option"])
def test_a_refusal_in_a_fresh_process_is_one_line(tmp_path, options):
    # the process as a user starts it: Python, the import of JAX and wormjax, the refusal
    # (its wall time is measured by benchmarks/bench_cli.py, beside the commands' estimates)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("keep")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-m", "wormjax", *(o.format(tmp=tmp_path) for o in options)],
                          env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == common.EXIT_USAGE and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert os.listdir(tmp_path / "full") == ["keep.txt"]
