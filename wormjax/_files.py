"""Atomic file writers: text, bytes, JSON, CSV and NPZ (also streamed), read back by
members.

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
    >>> path = write_json(os.path.join(tempfile.mkdtemp(), "summary.json"), {"peak": float("nan")})
    >>> open(path).read()
    '{\\n  "peak": "NaN"\\n}\\n'
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import numbers
import os
import shutil
import stat
import tempfile
import struct
import zipfile
from collections.abc import Mapping
from pathlib import Path, PurePath

import numpy as np

CHUNK_SIZE = 1 << 16  # bytes per write call of the atomic writer
NAN_JSON = "NaN"
INF_JSON = "Infinity"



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


def fsync_dir(directory: str) -> None:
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
    fsync_dir(directory)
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
        path: the ``.npz`` file.
        name: the array's name (without ``.npy``).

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
