"""Results folders and atomic file writers.

A :class:`ResultsFolder` is filled in a temporary sibling folder and renamed into place
when complete, with a ``manifest.json`` of every file's size and SHA-256.

Every writer builds its content in a temporary file in the target's directory and moves
it over the target with :func:`os.replace`, so a reader (or a later run) sees either the
complete old file or the complete new one; an exception or a KeyboardInterrupt in the
middle removes the temporary file and leaves the target as it was.

JSON: numpy and JAX scalars and arrays become numbers and (nested) lists; non-finite
floats become the strings ``"NaN"``, ``"Infinity"`` and ``"-Infinity"`` (strict JSON has
no such numbers; Python's ``float()`` reads these strings back); complex numbers become
``{"real": x, "imag": y}``.

Example:
    >>> import tempfile, os
    >>> folder = ResultsFolder(os.path.join(tempfile.mkdtemp(), "run"))
    >>> path = folder.write_json("summary.json", {"peak": float("nan")})
    >>> open(path).read()
    '{\\n  "peak": "NaN"\\n}\\n'
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import math
import numbers
import os
import shutil
import signal
import stat
import tempfile
import struct
import threading
import zipfile
from collections.abc import Mapping
from pathlib import Path, PurePath

import numpy as np

CHUNK_SIZE = 1 << 16  # bytes per write call of the atomic writer
NAN_JSON = "NaN"
INF_JSON = "Infinity"


class ResultsFolderError(RuntimeError):
    """The results folder cannot be used (not empty without overwrite, not a folder, not
    writable)."""


# --- atomic writing ------------------------------------------------------------------------

_umask_cache: list[int] = []


def _umask() -> int:
    if not _umask_cache:
        mask = None
        try:  # Linux: read it without changing it
            with open("/proc/self/status") as f:
                for line in f:
                    if line.startswith("Umask:"):
                        mask = int(line.split()[1], 8)
        except (OSError, ValueError):
            pass
        if mask is None:
            mask = os.umask(0o022)
            os.umask(mask)
        _umask_cache.append(mask)
    return _umask_cache[0]


def _write_all(f, data: bytes) -> None:
    """Write ``data`` to the open file in chunks (the low-level write of every writer)."""
    view = memoryview(data)
    for start in range(0, len(view), CHUNK_SIZE):
        f.write(view[start:start + CHUNK_SIZE])


def _fsync_dir(directory: str) -> None:
    if os.name != "posix":
        return
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(path, fill) -> Path:
    """Call ``fill(f)`` on a binary temporary file next to ``path``, then move it onto
    ``path``. On any exception (KeyboardInterrupt included) the temporary file is removed
    and ``path`` is untouched. Returns ``path`` as a :class:`Path`."""
    target = Path(path)
    directory = os.path.dirname(os.path.abspath(target))
    if target.is_dir():
        raise IsADirectoryError(f"cannot write {target}: it is a folder")
    if target.exists():
        mode = stat.S_IMODE(target.stat().st_mode)
    else:
        mode = 0o666 & ~_umask()
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            fill(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(directory)
    return target


def write_bytes(path, data: bytes) -> Path:
    """Atomically write ``data`` to ``path``."""
    data = bytes(data)
    return atomic_write(path, lambda f: _write_all(f, data))


def write_text(path, text: str) -> Path:
    """Atomically write ``text`` (UTF-8) to ``path``."""
    if not isinstance(text, str):
        raise TypeError(f"write_text needs a str, got {type(text).__name__}")
    return write_bytes(path, text.encode("utf-8"))


def _json_float(x: float):
    if math.isnan(x):
        return NAN_JSON
    if math.isinf(x):
        return INF_JSON if x > 0 else "-" + INF_JSON
    return x


def _json_key(key) -> str:
    if isinstance(key, str):
        return str(key)
    if isinstance(key, np.generic):
        key = key.item()
    if isinstance(key, (bool, int, float)):
        return str(key)
    raise TypeError(f"JSON object keys must be strings or numbers, got {type(key).__name__} {key!r}")


def to_jsonable(obj):
    """``obj`` with numpy/JAX values, tuples, paths and dataclasses turned into plain JSON
    values (see the module docstring for non-finite and complex numbers)."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj if not isinstance(obj, str) else str(obj)
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, numbers.Integral):
        return int(obj)
    if isinstance(obj, numbers.Real):
        return _json_float(float(obj))
    if isinstance(obj, numbers.Complex):
        return {"real": _json_float(float(obj.real)), "imag": _json_float(float(obj.imag))}
    if isinstance(obj, Mapping):
        return {_json_key(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, PurePath):
        return str(obj)
    if isinstance(obj, (bytes, bytearray)):
        raise TypeError("cannot write bytes to JSON")
    if hasattr(obj, "__array__"):  # numpy and JAX arrays
        arr = np.asarray(obj)
        if arr.dtype.kind in "OV":
            raise TypeError(f"cannot write an array of dtype {arr.dtype} to JSON")
        return to_jsonable(arr.tolist())
    if hasattr(obj, "to_dict") and callable(obj.to_dict):  # e.g. wormjax.Params
        return to_jsonable(obj.to_dict())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {"kind": obj.kind} if isinstance(getattr(obj, "kind", None), str) else {}
        out.update({f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)})
        return out
    raise TypeError(f"cannot write {type(obj).__name__} {obj!r} to JSON")


def dumps_json(obj, *, indent: int | None = 2) -> str:
    """Strict JSON text (no NaN tokens) of ``obj`` via :func:`to_jsonable`, ending in a newline."""
    return json.dumps(to_jsonable(obj), indent=indent, allow_nan=False, ensure_ascii=False) + "\n"


def write_json(path, obj, *, indent: int | None = 2) -> Path:
    """Atomically write ``obj`` as JSON (see :func:`to_jsonable`)."""
    return write_bytes(path, dumps_json(obj, indent=indent).encode("utf-8"))


def write_npz(path, **arrays) -> Path:
    """Atomically write the named arrays to an uncompressed ``.npz`` file at exactly
    ``path`` (no suffix is added). Object arrays are refused (they would need pickle)."""
    converted = {}
    for name, value in arrays.items():
        arr = np.asarray(value)
        if arr.dtype.kind == "O":
            raise TypeError(f"write_npz: array {name!r} has dtype object")
        converted[name] = arr
    return atomic_write(path, lambda f: np.savez(f, **converted))


class NpzStream:
    """An uncompressed ``.npz`` file written in blocks of rows, for arrays too large for memory.

    Each array in ``columns`` grows along its first axis to ``rows`` rows: :meth:`append`
    adds the next rows of every one of them to a part file (an ``.npy`` whose header
    already holds the final shape) in the hidden folder ``.<name>.parts`` beside ``path``;
    :meth:`close` copies the parts, with the ``constants``, into ``path`` (atomically, in
    blocks) in the order of ``columns`` and ``constants`` merged by ``order``, and removes
    the parts. The result is the file :func:`write_npz` writes for the same arrays:
    ``numpy.load`` reads it, and :func:`open_npz_member` maps one array without reading it.
    Memory stays one block; the disk needs the parts and the file at once (twice its size).

    Args:
        path: the ``.npz`` to write.
        columns: name -> (dtype, shape of one row) of the growing arrays.
        rows: the number of rows every growing array ends with.
        constants: name -> array written as they are.
        order: the names in the order the file lists them (default columns, then constants).

    Example:
        >>> import tempfile, os
        >>> path = os.path.join(tempfile.mkdtemp(), "h.npz")
        >>> stream = NpzStream(path, {"t": ("f8", ())}, rows=4, constants={"every": np.array(2)})
        >>> stream.append(t=np.arange(3.0)); stream.append(t=np.array([3.0]))
        >>> _ = stream.close()
        >>> np.load(path)["t"].tolist(), float(open_npz_member(path, "t")[-1]), os.listdir(os.path.dirname(path))
        ([0.0, 1.0, 2.0, 3.0], 3.0, ['h.npz'])
    """

    def __init__(self, path, columns: dict, *, rows: int, constants: dict | None = None, order=None):
        self.path = Path(path)
        self.rows = int(rows)
        self.columns = {name: (np.dtype(dtype), tuple(shape)) for name, (dtype, shape) in columns.items()}
        self.constants = {name: np.asarray(value) for name, value in (constants or {}).items()}
        self.order = list(order or [*self.columns, *self.constants])
        if sorted(self.order) != sorted([*self.columns, *self.constants]):
            raise ValueError("NpzStream: order must list every column and constant once")
        self.written = 0
        self.parts = self.path.parent / f".{self.path.name}.parts"
        self.parts.mkdir()
        self._files = {}
        try:
            for name, (dtype, shape) in self.columns.items():
                f = open(self.parts / f"{name}.npy", "wb")
                self._files[name] = f
                np.lib.format.write_array_header_2_0(
                    f, {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
                        "shape": (self.rows, *shape)})
        except BaseException:
            self.abort()
            raise

    def append(self, **blocks) -> None:
        """Add the next rows of every column (each block (k, *row shape), the same k)."""
        if set(blocks) != set(self.columns):
            raise ValueError(f"NpzStream.append needs every column: {sorted(self.columns)}")
        counts = {np.shape(b)[0] if np.ndim(b) else -1 for b in blocks.values()}
        if len(counts) != 1:
            raise ValueError("NpzStream.append: the blocks have different numbers of rows")
        k = counts.pop()
        if k < 0 or self.written + k > self.rows:
            raise ValueError(f"NpzStream.append: {k} rows after {self.written} exceed the {self.rows} announced")
        for name, block in blocks.items():
            dtype, shape = self.columns[name]
            arr = np.ascontiguousarray(block, dtype=dtype)
            if arr.shape[1:] != shape:
                raise ValueError(f"NpzStream.append: {name} rows have shape {arr.shape[1:]}, expected {shape}")
            _write_all(self._files[name], arr.tobytes())
        self.written += k

    def close(self) -> Path:
        """Write the ``.npz`` from the parts (all rows must be there) and remove them."""
        if self.written != self.rows:
            raise ValueError(f"NpzStream.close: {self.written} of {self.rows} rows were written")
        for f in self._files.values():
            f.close()

        def fill(f):
            with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
                for name in self.order:
                    with zf.open(f"{name}.npy", "w", force_zip64=True) as member:
                        if name in self.columns:
                            with open(self.parts / f"{name}.npy", "rb") as part:
                                shutil.copyfileobj(part, member, CHUNK_SIZE * 16)
                        else:
                            np.lib.format.write_array(member, self.constants[name], allow_pickle=False)

        atomic_write(self.path, fill)
        shutil.rmtree(self.parts, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Remove the parts (idempotent); the ``.npz`` is never written."""
        for f in self._files.values():
            f.close()
        shutil.rmtree(self.parts, ignore_errors=True)


def open_npz_member(path, name: str) -> np.memmap:
    """One array of an uncompressed ``.npz`` (what :func:`write_npz` and :class:`NpzStream`
    write), memory-mapped read-only: a history larger than memory is read in pieces.

    Args:
        path: the ``.npz`` file. name: the array's name (without ``.npy``).

    Returns:
        A read-only :class:`numpy.memmap` of the array.
    """
    with zipfile.ZipFile(path) as zf:
        info = zf.getinfo(f"{name}.npy")
        if info.compress_type != zipfile.ZIP_STORED:
            raise ValueError(f"{path}: {name} is compressed and cannot be mapped; use numpy.load")
    with open(path, "rb") as f:
        f.seek(info.header_offset)
        local = f.read(30)
        name_length, extra_length = struct.unpack("<HH", local[26:30])
        f.seek(info.header_offset + 30 + name_length + extra_length)
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, fortran, dtype = read(f)
        offset = f.tell()
    return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=shape, order="F" if fortran else "C")


def _csv_cell(value):
    if value is None:
        return ""
    if isinstance(value, np.generic) or (hasattr(value, "__array__") and np.ndim(value) == 0):
        value = np.asarray(value).item()
    if isinstance(value, float):
        return repr(value)
    return value


def write_csv(path, header, rows) -> Path:
    """Atomically write a CSV file: one header row, then ``rows`` (each as long as the
    header). Floats are written with ``repr`` (full precision, ``nan``/``inf`` as such),
    ``None`` as an empty cell."""
    header = list(header)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for i, row in enumerate(rows):
        row = list(row)
        if len(row) != len(header):
            raise ValueError(f"write_csv: row {i} has {len(row)} cells, the header {len(header)}")
        writer.writerow([_csv_cell(v) for v in row])
    return write_bytes(path, buffer.getvalue().encode("utf-8"))


def write_figure(path, fig, *, dpi: float | None = None) -> Path:
    """Atomically write a matplotlib figure as PNG (the figure is rendered in memory first,
    so an error while rendering leaves nothing behind)."""
    if not hasattr(fig, "savefig"):
        raise TypeError(f"write_figure needs a matplotlib Figure, got {type(fig).__name__}")
    buffer = io.BytesIO()
    kwargs = {} if dpi is None else {"dpi": dpi}
    fig.savefig(buffer, format="png", **kwargs)
    return write_bytes(path, buffer.getvalue())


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
            _fsync_dir(str(stage))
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
            _fsync_dir(str(real.parent))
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
    one during that clean-up is ignored. Only in the main thread (signals go nowhere else);
    the previous handler is restored afterwards.

    Args:
        arrived: a list the signal number is appended to when SIGTERM arrives (default a new one).

    Yields:
        That list: empty unless the block was terminated.
    """
    import signal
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

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield arrived
    finally:
        signal.signal(signal.SIGTERM, previous)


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
            what, status = ("terminated (SIGTERM)", 143) if arrived else ("interrupted", 130)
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
