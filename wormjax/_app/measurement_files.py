"""Measurement files: what a test rig writes, read into the measurement types of
:mod:`wormjax._design.measurements`.

A CSV file (a header row of column names, then one row of numbers per sample; lines that
start with ``#`` are comments) or an NPZ file (one 1-D array per column, in that order).
The first column says what the file holds:

- ``t``: a history, t in s, every other column a channel (:func:`wormjax.channel_names`; a
  DOF name is its vibration about the static equilibrium, ``F_n`` the mesh load in N, ...);
- ``mode``: natural frequencies from a modal test, the columns ``mode`` (1 the lowest
  elastic mode, as ``wormjax modes`` numbers them) and ``frequency_Hz``;
- ``rpm``: peaks of the operating state against worm speed (rpm), every other column a
  channel whose peaks they are.

Bad files raise :class:`wormjax._design.measurements.DataError` (a ValueError), one line
naming the file, the column and the row (rows counted from 1, the first row of values).
"""

from __future__ import annotations

import csv
import os
import zipfile

import numpy as np

from wormjax._design import measurements as _measurements

KINDS = {"t": "a history", "mode": "natural frequencies", "rpm": "speed-response peaks"}


def _fail(path, problem):
    raise _measurements.DataError(f"{path}: {problem}")


def _read_csv(path) -> dict:
    try:
        with open(path, newline="") as f:
            rows = [(i + 1, row) for i, row in enumerate(csv.reader(f))
                    if row and not row[0].lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError) as err:
        _fail(path, f"cannot be read ({getattr(err, 'strerror', None) or err})")
    if not rows:
        _fail(path, "the file is empty (a header row of column names comes first)")
    header = [name.strip() for name in rows[0][1]]
    for name in header:
        if not name:
            _fail(path, "the header has an empty column name")
        if header.count(name) > 1:
            _fail(path, f"column {name!r} appears twice in the header")
    columns = {name: [] for name in header}
    for r, (_, row) in enumerate(rows[1:], start=1):
        if len(row) != len(header):
            _fail(path, f"row {r}: {len(row)} values for the {len(header)} columns of the header")
        for name, cell in zip(header, row):
            try:
                columns[name].append(float(cell))
            except ValueError:
                _fail(path, f"column {name!r}, row {r}: {cell.strip()!r} is not a number")
    return {name: np.array(values, dtype=np.float64) for name, values in columns.items()}


def _read_npz(path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as data:
            columns = {name: np.asarray(data[name]) for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        _fail(path, f"cannot be read as an NPZ file ({err})")
    for name, values in columns.items():
        if values.ndim != 1:
            _fail(path, f"column {name!r}: must be a 1-D array, got shape {values.shape}")
        if not np.issubdtype(values.dtype, np.number):
            _fail(path, f"column {name!r}: must hold numbers, got dtype {values.dtype}")
    return {name: values.astype(np.float64) for name, values in columns.items()}


def read_columns(path) -> dict:
    """The columns of a CSV or NPZ file, name -> float64 array, in the file's order."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".csv", ".npz"):
        _fail(path, f"must be a .csv or .npz file, got {ext or 'no extension'!r}")
    if not os.path.isfile(path):
        _fail(path, "no such file")
    columns = _read_csv(path) if ext == ".csv" else _read_npz(path)
    if not columns:
        _fail(path, "holds no column")
    return columns


def load_measurements(path, *, response: str = "transient", noise=None):
    """Read a measurement file (module docstring), checked.

    Args:
        path: a .csv or .npz file.
        response: for a history, ``"transient"`` (a run from rest, t = 0 its start) or
            ``"steady"`` (the operating state, its phase fitted).
        noise: channel -> standard deviation of its noise (for natural frequencies the key
            ``"frequency_Hz"``); channels left out have their noise estimated by the fit.

    Returns:
        A :class:`wormjax.MeasuredHistory`, :class:`wormjax.MeasuredFrequencies` or
        :class:`wormjax.MeasuredSpeedPeaks`.

    Example:
        >>> import os, tempfile, wormjax
        >>> path = os.path.join(tempfile.mkdtemp(), "rig.csv")
        >>> _ = open(path, "w").write("t,F_n\\n0.0,4000\\n0.001,4010\\n")
        >>> wormjax.load_measurements(path).labels
        ('F_n',)
    """
    columns = read_columns(path)
    source = os.fspath(path)
    first = next(iter(columns))
    noise = dict(noise or {})
    if first not in KINDS:
        known = "; ".join(f"{k} ({v})" for k, v in KINDS.items())
        hint = " (column 't' must come first)" if "t" in columns else ""
        _fail(source, f"the first column is {first!r}{hint}; it must be one of {known}")
    if first == "mode":
        extra = [name for name in columns if name not in ("mode", _measurements.FREQUENCY)]
        if extra or _measurements.FREQUENCY not in columns:
            _fail(source, f"natural frequencies have the columns mode and {_measurements.FREQUENCY}, "
                          f"got {', '.join(columns)}")
        unknown = [k for k in noise if k != _measurements.FREQUENCY]
        if unknown:
            _fail(source, f"noise of {unknown[0]!r}: natural frequencies have one noise, {_measurements.FREQUENCY}")
        return _measurements.MeasuredFrequencies(columns["mode"], columns[_measurements.FREQUENCY],
                                                 noise=noise.get(_measurements.FREQUENCY), source=source)
    channels = {name: values for name, values in columns.items() if name != first}
    if first == "rpm":
        return _measurements.MeasuredSpeedPeaks(columns["rpm"], channels, noise=noise, source=source)
    return _measurements.MeasuredHistory(columns["t"], channels, response=response, noise=noise, source=source)
