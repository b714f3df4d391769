"""Results folders: filled in a temporary sibling folder and renamed into place when
complete, with a ``manifest.json`` of every file's size and SHA-256; the files themselves
are written atomically (:mod:`wormjax._files`).

Example:
    >>> import tempfile, os
    >>> folder = ResultsFolder(os.path.join(tempfile.mkdtemp(), "run"))
    >>> path = folder.write_json("summary.json", {"peak": float("nan")})
    >>> open(path).read()
    '{\\n  "peak": "NaN"\\n}\\n'
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import numbers
import os
import shutil
import signal
import tempfile
import threading
from collections.abc import Mapping
from pathlib import Path, PurePath

import numpy as np

from wormjax._files import (  # noqa: F401 - the writers, also for the folder's users
    fsync_dir,
    atomic_write,
    write_bytes,
    write_text,
    to_jsonable,
    dumps_json,
    write_json,
    write_npz,
    NpzStream,
    open_npz_member,
    write_csv,
    CHUNK_SIZE,
    NAN_JSON,
    INF_JSON,
)


def write_figure(path, fig, *, dpi: float | None = None) -> Path:
    """Atomically write a matplotlib figure as PNG (the figure is rendered in memory first,
    so an error while rendering leaves nothing behind)."""
    if not hasattr(fig, "savefig"):
        raise TypeError(f"write_figure needs a matplotlib Figure, got {type(fig).__name__}")
    buffer = io.BytesIO()
    kwargs = {} if dpi is None else {"dpi": dpi}
    fig.savefig(buffer, format="png", **kwargs)
    return write_bytes(path, buffer.getvalue())


class ResultsFolderError(RuntimeError):
    """The results folder cannot be used (not empty without overwrite, not a folder, not
    writable)."""


# --- results folder --------------------------------------------------------------------------

MANIFEST_JSON = "manifest.json"
INCOMPLETE_MARKER = "INCOMPLETE.txt"
STAGE_TAG = ".incomplete-"  # the temporary sibling folder is named "<name>.incomplete-<random>"


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(CHUNK_SIZE), b""):
            digest.update(block)
    return digest.hexdigest()


def _reason(err: OSError) -> str:
    return err.strerror or type(err).__name__


class _DeferInterrupt:
    """Block SIGINT and SIGTERM for a few renames, so that Ctrl-C or a scheduler's kill
    arrives before or after them."""

    SIGNALS = {signal.SIGINT, signal.SIGTERM}

    def __enter__(self):
        self._blocked = False
        if os.name == "posix" and threading.current_thread() is threading.main_thread():
            signal.pthread_sigmask(signal.SIG_BLOCK, self.SIGNALS)
            self._blocked = True
        return self

    def __exit__(self, *exc):
        if self._blocked:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, self.SIGNALS)
        return False


class ResultsFolder:
    """A folder for the results of one run, which appears complete or not at all.

    Constructing it checks the target before any computation, creating nothing that
    stays: ``path`` must not exist, or be an empty folder, or ``overwrite`` must be true
    (then its whole contents are replaced, never merged), or it may hold only files named
    in ``replaces`` (a program's own outputs, which it may regenerate). Writability is
    proven by creating and removing a probe file in the nearest existing parent (and in
    the target when it exists).

    The files are written into a temporary sibling folder ``<name>.incomplete-<random>``
    (which holds ``INCOMPLETE.txt`` while it is being filled); :meth:`commit` writes
    ``manifest.json`` (every file with its size and SHA-256, and the ``info`` given) and
    renames the folder into place. :meth:`abort` (or an exception inside a ``with``
    block) removes it, and any parent folder it created. ``option`` is how messages name
    the folder (e.g. ``"--out"``).

    Example:
        >>> import tempfile, os
        >>> target = os.path.join(tempfile.mkdtemp(), "run")
        >>> with ResultsFolder(target) as folder:   # checks only
        ...     _ = folder.write_text("notes.txt", "ok")
        ...     os.path.exists(target)
        False
        >>> sorted(os.listdir(target))
        ['manifest.json', 'notes.txt']
    """

    def __init__(self, path, *, overwrite: bool = False, replaces=(), option: str = "results folder"):
        self.path = Path(path)
        self.overwrite = bool(overwrite)
        self.replaces = frozenset(replaces)
        self.option = option
        self.written: list[str] = []
        self.committed = False
        self.manifest: dict | None = None
        self._stage: Path | None = None
        self._made: list[Path] = []
        self.check()

    def __repr__(self) -> str:
        return f"ResultsFolder({str(self.path)!r}, overwrite={self.overwrite})"

    def __enter__(self) -> "ResultsFolder":
        return self

    def __exit__(self, kind, value, traceback) -> bool:
        if kind is not None:
            self.abort()
        elif not self.committed:
            self.commit()
        return False

    # -- checks ---------------------------------------------------------------------------

    def _fail(self, problem: str):
        raise ResultsFolderError(f"{self.option} {self.path}: {problem}")

    @property
    def real(self) -> Path:
        """The target's absolute path, symbolic links resolved."""
        return Path(os.path.realpath(os.path.abspath(self.path)))

    def _replaceable(self, entries) -> bool:
        return self.overwrite or (bool(self.replaces) and set(entries) <= self.replaces)

    def _probe(self, directory: Path) -> None:
        try:
            fd, probe = tempfile.mkstemp(prefix=".wormjax-probe-", dir=directory)
        except OSError as err:
            self._fail(f"cannot write in {directory} ({_reason(err)})")
        os.close(fd)
        os.unlink(probe)

    def check(self) -> "ResultsFolder":
        """Raise :class:`ResultsFolderError` if the folder cannot be used; leaves nothing behind."""
        real = self.real
        if real.exists():
            if not real.is_dir():
                self._fail("exists and is not a folder")
            try:
                entries = sorted(os.listdir(real))
            except OSError as err:
                self._fail(f"cannot read the folder ({_reason(err)})")
            if entries and not self._replaceable(entries):
                shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
                self._fail(f"is not empty ({len(entries)} entries: {shown}); give --overwrite to replace "
                           "its contents, or choose another folder")
            if entries:
                self._probe(real)
        ancestor = real.parent
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            self._fail(f"{ancestor} is a file, not a folder")
        self._probe(ancestor)
        return self

    # -- writing --------------------------------------------------------------------------

    @property
    def stage(self) -> Path | None:
        """The temporary folder being filled (None before the first write and after commit)."""
        return self._stage

    def start(self) -> Path:
        """Create the temporary folder (done by the first write); returns it."""
        if self._stage is None:
            if self.committed:
                raise ResultsFolderError(f"{self.option} {self.path}: already complete")
            real = self.real
            missing = []
            parent = real.parent
            while not parent.exists():
                missing.append(parent)
                parent = parent.parent
            try:
                for folder in reversed(missing):
                    folder.mkdir()
                    self._made.append(folder)
                self._stage = Path(tempfile.mkdtemp(prefix=real.name + STAGE_TAG, dir=real.parent))
                write_text(self._stage / INCOMPLETE_MARKER,
                           f"An unfinished run: it becomes {real} when complete. Safe to delete.\n")
            except OSError as err:
                self.abort()
                self._fail(f"cannot create the results ({_reason(err)})")
        return self._stage

    def file(self, name) -> Path:
        """The final path of ``name`` inside the folder (no absolute paths, no ``..``)."""
        return self.path / self._relative(name)

    @staticmethod
    def _relative(name) -> PurePath:
        rel = PurePath(name)
        if rel.is_absolute() or ".." in rel.parts or not rel.parts:
            raise ValueError(f"results file name must be a relative path inside the folder, got {name!r}")
        if str(rel) in (MANIFEST_JSON, INCOMPLETE_MARKER):
            raise ValueError(f"{name!r} is written by the results folder itself")
        return rel

    def _target(self, name) -> Path:
        rel = self._relative(name)
        target = self.start() / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        return target

    def _done(self, name, target: Path) -> Path:
        key = str(PurePath(name))
        if key not in self.written:
            self.written.append(key)
        return target

    def write_json(self, name, obj, **kwargs) -> Path:
        """Write into the temporary folder; returns where the file is until :meth:`commit`."""
        return self._done(name, write_json(self._target(name), obj, **kwargs))

    def write_npz(self, name, **arrays) -> Path:
        return self._done(name, write_npz(self._target(name), **arrays))

    def write_csv(self, name, header, rows) -> Path:
        return self._done(name, write_csv(self._target(name), header, rows))

    def write_text(self, name, text: str) -> Path:
        return self._done(name, write_text(self._target(name), text))

    def write_figure(self, name, fig, **kwargs) -> Path:
        return self._done(name, write_figure(self._target(name), fig, **kwargs))

    def stream_npz(self, name, columns: dict, *, rows: int, constants: dict | None = None, order=None):
        """An :class:`NpzStream` into the temporary folder; the file counts as written (and
        enters the manifest) when the stream is closed. Its parts live in the temporary
        folder, so an interrupt or :meth:`abort` removes them with it."""
        stream = NpzStream(self._target(name), columns, rows=rows, constants=constants, order=order)
        close = stream.close

        def closed():
            return self._done(name, close())
        stream.close = closed
        return stream

    # -- completion -----------------------------------------------------------------------

    def commit(self, **info) -> Path:
        """Write ``manifest.json`` (``files``: name, size in bytes and SHA-256 of every file
        written, then ``info``) and move the folder into place, replacing the target's
        contents where that is allowed. Returns the target path."""
        stage = self.start()
        files = [dict(name=name, size=(stage / name).stat().st_size, sha256=_sha256(stage / name))
                 for name in self.written]
        self.manifest = dict(complete=True, files=files, **to_jsonable(info))
        write_json(stage / MANIFEST_JSON, self.manifest)
        real = self.real
        with _DeferInterrupt():
            os.unlink(stage / INCOMPLETE_MARKER)
            fsync_dir(str(stage))
            old = None
            if real.exists():
                entries = os.listdir(real) if real.is_dir() else None
                if entries is None or (entries and not self._replaceable(entries)):
                    write_text(stage / INCOMPLETE_MARKER, f"{real} was filled by someone else during the run; "
                                                          "these results were not moved there.\n")
                    self._fail(f"was filled by another program during the run; the results are in {stage}")
                if entries:
                    old = Path(tempfile.mkdtemp(prefix=f".{real.name}.old-", dir=real.parent))
                    os.rename(real, old / real.name)
            os.rename(stage, real)
            fsync_dir(str(real.parent))
            self._stage = None
            self.committed = True
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Remove the temporary folder and the parent folders it created (idempotent)."""
        if self._stage is not None:
            shutil.rmtree(self._stage, ignore_errors=True)
            self._stage = None
        while self._made:
            folder = self._made.pop()
            try:
                folder.rmdir()
            except OSError:
                break


def prepare_results_folder(path, overwrite: bool = False, *, replaces=(), option: str = "results folder"
                           ) -> ResultsFolder:
    """Check a results folder before any computation (raises :class:`ResultsFolderError`);
    nothing is created until the first write, and nothing appears at ``path`` until
    :meth:`ResultsFolder.commit`."""
    return ResultsFolder(path, overwrite=overwrite, replaces=replaces, option=option)


@contextlib.contextmanager
def sigterm_as_interrupt(arrived: list | None = None):
    """While the block runs, SIGTERM (a scheduler's or ``kill``'s) raises KeyboardInterrupt,
    so that it takes the interrupt's way out (the temporary results folder removed); a second
    one during that clean-up is ignored. SIGINT (Ctrl-C) raises it as Python's own handler
    does, and is recorded too: an interrupt raised where Python ignores exceptions (inside
    JAX's garbage-collection callback) is still seen by the commands' last check, and one
    raised inside a ``jax.debug.callback`` (the progress report) is not logged with a
    traceback by JAX on its way out. Only in the main thread (signals go nowhere else); the
    previous handlers are restored afterwards.

    Args:
        arrived: a list the signal number is appended to when SIGTERM or SIGINT arrives
            (default a new one).

    Yields:
        That list: empty unless the block was interrupted or terminated.
    """
    import logging
    import signal
    import sys
    import threading

    arrived = [] if arrived is None else arrived
    if threading.current_thread() is not threading.main_thread():
        yield arrived
        return

    def handler(signum, frame):
        if arrived:
            return
        arrived.append(signum)
        raise KeyboardInterrupt

    def unraisable(info):
        # the interrupt raised where Python ignores it is recorded in ``arrived``: no traceback
        if not (arrived and info.exc_type is KeyboardInterrupt):
            previous_hook(info)

    def quiet_callback_interrupt(record):
        # JAX logs every exception leaving a debug callback before it re-raises it
        exc = record.exc_info[0] if record.exc_info else None
        return not (arrived and exc is not None and issubclass(exc, KeyboardInterrupt))

    callback_log = logging.getLogger("jax._src.debugging")
    callback_log.addFilter(quiet_callback_interrupt)
    previous = signal.signal(signal.SIGTERM, handler)
    previous_int = signal.getsignal(signal.SIGINT)
    if previous_int is signal.default_int_handler:   # a handler of the caller's own is kept
        signal.signal(signal.SIGINT, handler)
    previous_hook, sys.unraisablehook = sys.unraisablehook, unraisable
    try:
        yield arrived
    finally:
        callback_log.removeFilter(quiet_callback_interrupt)
        sys.unraisablehook = previous_hook
        signal.signal(signal.SIGTERM, previous)
        if previous_int is signal.default_int_handler:
            signal.signal(signal.SIGINT, previous_int)


def terminated(arrived: list) -> bool:
    """Whether the signal that interrupted a :func:`sigterm_as_interrupt` block was SIGTERM."""
    import signal

    return bool(arrived) and arrived[0] == signal.SIGTERM


def script_exit(main, name: str) -> int:
    """Run a script's ``main()`` and turn an unusable results folder into one line on
    stderr with exit status 2, an interrupt into exit status 130 and SIGTERM into 143 (the
    folder is removed by then: see :class:`ResultsFolder`)."""
    import sys

    with sigterm_as_interrupt() as arrived:
        try:
            return int(main() or 0)
        except ResultsFolderError as err:
            print(f"{name}: {err}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            what, status = ("terminated (SIGTERM)", 143) if terminated(arrived) else ("interrupted", 130)
            print(f"{name}: {what}; nothing was written", file=sys.stderr)
            return status


# --- terminal table ----------------------------------------------------------------------------


def _cell_text(value, precision: int) -> tuple[str, bool]:
    """(text, is_number) of a table cell."""
    if value is None:
        return "", False
    if isinstance(value, np.generic) or (hasattr(value, "__array__") and np.ndim(value) == 0):
        value = np.asarray(value).item()
    if isinstance(value, bool):
        return str(value), False
    if isinstance(value, numbers.Integral):
        return str(int(value)), True
    if isinstance(value, numbers.Real):
        return f"{float(value):.{precision}g}", True
    if isinstance(value, numbers.Complex):
        return f"{complex(value):.{precision}g}", True
    return str(value), False


def summary_table(rows, columns=None, *, precision: int = 6, title: str | None = None) -> str:
    """An aligned plain-text table for the terminal.

    rows: dicts (``columns`` defaults to their keys in first-seen order; missing cells are
    blank) or sequences (then ``columns`` is required). Numbers are right-aligned and
    written with ``precision`` significant digits, everything else left-aligned.

    Example:
        >>> print(summary_table([{"mu": 0.05, "peak": 1.23456789e-5}, {"mu": 0.1, "peak": 2e-5}]))
          mu         peak
        ----  -----------
        0.05  1.23457e-05
         0.1        2e-05
    """
    rows = list(rows)
    if columns is None:
        columns = []
        for row in rows:
            if not isinstance(row, Mapping):
                raise ValueError("summary_table: rows that are not dicts need columns")
            for key in row:
                if key not in columns:
                    columns.append(key)
    columns = list(columns)
    cells = []
    for i, row in enumerate(rows):
        if isinstance(row, Mapping):
            values = [row.get(c) for c in columns]
        else:
            values = list(row)
            if len(values) != len(columns):
                raise ValueError(f"summary_table: row {i} has {len(values)} cells, columns {len(columns)}")
        cells.append([_cell_text(v, precision) for v in values])
    headers = [str(c) for c in columns]
    widths = [len(h) for h in headers]
    for row in cells:
        for j, (text, _) in enumerate(row):
            widths[j] = max(widths[j], len(text))
    numeric = [bool(cells) and all(row[j][1] or row[j][0] == "" for row in cells) for j in range(len(columns))]

    def line(texts, right):
        parts = [t.rjust(w) if r else t.ljust(w) for t, w, r in zip(texts, widths, right)]
        return "  ".join(parts).rstrip()

    out = [] if title is None else [title]
    out.append(line(headers, numeric))
    out.append("  ".join("-" * w for w in widths))
    for row in cells:
        out.append(line([t for t, _ in row], [is_num for _, is_num in row]))
    return "\n".join(out)


def run_in_results_folder(study, args, argv, script: str, *, replaces=()) -> int:
    """Run ``study(args, folder)`` in the checked results folder ``args.out`` of a study
    script and commit the folder with the script's command line; returns the study's status.

    Args:
        study: callable(args, folder) -> int. args: parsed arguments with ``out`` and
            ``overwrite``. argv: the argument list given to the script's main (None: sys.argv).
        script: the script's path in the repository, for the manifest.
        replaces: file names of the study's own outputs that may be replaced.
    """
    import sys

    import wormjax

    folder = prepare_results_folder(args.out, overwrite=args.overwrite, replaces=replaces, option="--out")
    with folder:
        status = study(args, folder)
        folder.commit(command=["python", script, *(sys.argv[1:] if argv is None else argv)],
                      wormjax_version=wormjax.__version__)
    return status
