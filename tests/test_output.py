"""Results folder refusal and atomic writes that survive interruption."""

import csv
import json
import math
import os
import stat

import jax.numpy as jnp
import numpy as np
import pytest

from wormjax import _files
from wormjax._app import output as O


def _interrupting_write(exc):
    """A replacement of the low-level write that writes part of the data, then raises."""
    def write(f, data):
        f.write(bytes(data[: max(1, len(data) // 2)]))
        f.flush()
        raise exc
    return write


WRITERS = [
    ("a.txt", lambda p: O.write_text(p, "new text " * 1000)),
    ("a.json", lambda p: O.write_json(p, {"x": list(range(1000))})),
    ("a.csv", lambda p: O.write_csv(p, ["i", "x"], [(i, i / 3) for i in range(1000)])),
]


@pytest.mark.parametrize("name, write", WRITERS)
@pytest.mark.parametrize("exc", [KeyboardInterrupt(), OSError(28, "No space left on device")])
def test_interrupted_write_keeps_the_old_file(tmp_path, monkeypatch, name, write, exc):
    target = tmp_path / name
    target.write_bytes(b"old content")
    monkeypatch.setattr(_files, "_write_all", _interrupting_write(exc))
    with pytest.raises(type(exc)):
        write(target)
    assert target.read_bytes() == b"old content"
    assert os.listdir(tmp_path) == [name]  # no temporary file left


@pytest.mark.parametrize("name, write", WRITERS)
def test_interrupted_write_leaves_no_new_file(tmp_path, monkeypatch, name, write):
    monkeypatch.setattr(_files, "_write_all", _interrupting_write(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        write(tmp_path / name)
    assert os.listdir(tmp_path) == []


def test_the_interrupting_write_really_wrote_partially(tmp_path, monkeypatch):
    # guard for the tests above: the patched write is the one used, and it writes data
    seen = []

    def spy(f, data):
        seen.append(len(data))
        _interrupting_write(KeyboardInterrupt())(f, data)

    monkeypatch.setattr(_files, "_write_all", spy)
    with pytest.raises(KeyboardInterrupt):
        O.write_text(tmp_path / "t.txt", "x" * 100)
    assert seen == [100]


def test_interrupted_npz_keeps_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "h.npz"
    O.write_npz(target, a=np.arange(3.0))

    def savez(f, **arrays):
        f.write(b"PK\x03\x04 partial zip")
        raise KeyboardInterrupt

    monkeypatch.setattr(_files.np, "savez", savez)
    with pytest.raises(KeyboardInterrupt):
        O.write_npz(target, a=np.arange(5.0))
    monkeypatch.undo()
    with np.load(target) as data:
        np.testing.assert_array_equal(data["a"], np.arange(3.0))
    assert os.listdir(tmp_path) == ["h.npz"]


def test_interrupted_figure_keeps_the_old_file(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    fig = Figure()
    fig.add_subplot().plot([0, 1], [1, 0])
    target = tmp_path / "f.png"
    target.write_bytes(b"old png")
    monkeypatch.setattr(_files, "_write_all", _interrupting_write(KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        O.write_figure(target, fig)
    assert target.read_bytes() == b"old png"
    assert os.listdir(tmp_path) == ["f.png"]
    monkeypatch.undo()
    O.write_figure(target, fig)
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_successful_writes_replace_and_leave_nothing_else(tmp_path):
    target = tmp_path / "a.txt"
    O.write_text(target, "one")
    O.write_text(target, "two")
    assert target.read_text() == "two"
    assert os.listdir(tmp_path) == ["a.txt"]


@pytest.mark.skipif(os.name != "posix", reason="POSIX permissions")
def test_new_file_has_ordinary_permissions(tmp_path):
    target = O.write_text(tmp_path / "a.txt", "x")
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~_files._umask()


def test_json_handles_numpy_jax_and_non_finite(tmp_path):
    obj = {
        "f": np.float64(1.5), "i": np.int32(3), "b": np.bool_(True), "arr": np.arange(3),
        "jax": jnp.array([[1.0, 2.0]]), "jax_scalar": jnp.float64(0.25),
        "nan": math.nan, "inf": np.inf, "ninf": -math.inf, "arr_nan": np.array([1.0, np.nan]),
        "c": np.complex128(1 + 2j), "t": (1, 2), 3: "int key",
    }
    path = O.write_json(tmp_path / "r.json", obj)
    text = path.read_text()
    assert "NaN" in text and "Infinity" in text
    data = json.loads(text, parse_constant=lambda s: pytest.fail(f"non-strict JSON token {s}"))
    assert data == {
        "f": 1.5, "i": 3, "b": True, "arr": [0, 1, 2], "jax": [[1.0, 2.0]], "jax_scalar": 0.25,
        "nan": "NaN", "inf": "Infinity", "ninf": "-Infinity", "arr_nan": [1.0, "NaN"],
        "c": {"real": 1.0, "imag": 2.0}, "t": [1, 2], "3": "int key",
    }
    assert math.isinf(float(data["ninf"])) and math.isnan(float(data["nan"]))
    with pytest.raises(TypeError):
        O.write_json(tmp_path / "bad.json", {"x": object()})
    assert not (tmp_path / "bad.json").exists()


def test_json_of_params():
    import wormjax

    data = O.to_jsonable(wormjax.paper_preset())
    assert data["mu"] == 0.05 and data["fluctuation"]["kind"] == "rectangular"


def test_npz_and_csv_read_back(tmp_path):
    O.write_npz(tmp_path / "h.npz", t=jnp.linspace(0, 1, 5), q=np.ones((5, 2)))
    with np.load(tmp_path / "h.npz") as data:
        np.testing.assert_array_equal(data["t"], np.linspace(0, 1, 5))
        assert data["q"].shape == (5, 2)
    with pytest.raises(TypeError):
        O.write_npz(tmp_path / "o.npz", x=np.array([{}], dtype=object))
    O.write_csv(tmp_path / "s.csv", ["mu", "peak", "note"], [(0.1, 1 / 3, None), (np.float64(0.2), math.nan, "x")])
    with open(tmp_path / "s.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["mu", "peak", "note"]
    assert float(rows[1][1]) == 1 / 3 and rows[1][2] == ""
    assert rows[2][0] == "0.2" and rows[2][1] == "nan"
    with pytest.raises(ValueError):
        O.write_csv(tmp_path / "bad.csv", ["a", "b"], [(1,)])


# --- results folder ---------------------------------------------------------------------------


def _snapshot(folder):
    return {name: ((folder / name).read_bytes(), (folder / name).stat().st_mtime_ns)
            for name in sorted(os.listdir(folder))}


def test_non_empty_folder_is_refused_and_untouched(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "summary.json").write_text('{"old": 1}')
    (folder / "notes.txt").write_text("keep me")
    before = _snapshot(folder)
    with pytest.raises(O.ResultsFolderError) as info:
        O.prepare_results_folder(folder)
    assert str(folder) in str(info.value) and "not empty" in str(info.value)
    with pytest.raises(O.ResultsFolderError):
        O.ResultsFolder(folder, overwrite=False)
    assert _snapshot(folder) == before


def test_nothing_appears_at_the_target_until_commit(tmp_path):
    folder = O.prepare_results_folder(tmp_path / "a" / "run")
    assert os.listdir(tmp_path) == []  # the check leaves nothing (its probe is removed)
    staged = folder.write_json("sub/summary.json", {"ok": True})
    folder.write_text("notes.txt", "second write in our own folder is fine")
    assert not (tmp_path / "a" / "run").exists()
    stage = staged.parents[1]
    assert O.STAGE_TAG in stage.name and (stage / O.INCOMPLETE_MARKER).exists()  # clearly marked meanwhile
    assert folder.commit(command=["x"]) == tmp_path / "a" / "run"
    assert os.listdir(tmp_path / "a") == ["run"]
    assert sorted(os.listdir(tmp_path / "a" / "run")) == ["manifest.json", "notes.txt", "sub"]
    assert folder.written == ["sub/summary.json", "notes.txt"]


def test_manifest_lists_every_file_with_size_and_checksum(tmp_path):
    import hashlib

    with O.ResultsFolder(tmp_path / "run") as folder:
        folder.write_text("a.txt", "alpha")
        folder.write_npz("h.npz", t=np.arange(4.0))
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["complete"] is True
    assert [f["name"] for f in manifest["files"]] == ["a.txt", "h.npz"]
    for entry in manifest["files"]:
        data = (tmp_path / "run" / entry["name"]).read_bytes()
        assert entry["size"] == len(data) and entry["sha256"] == hashlib.sha256(data).hexdigest()


@pytest.mark.parametrize("exc", [KeyboardInterrupt, RuntimeError])
def test_exception_inside_the_folder_leaves_nothing(tmp_path, exc):
    with pytest.raises(exc):
        with O.ResultsFolder(tmp_path / "new" / "deeper" / "run") as folder:
            folder.write_text("a.txt", "x")
            raise exc()
    assert os.listdir(tmp_path) == []  # the temporary folder and the parents it made are gone


def test_folder_filled_during_the_run_is_not_merged_into(tmp_path):
    folder = O.ResultsFolder(tmp_path / "run")
    folder.write_text("a.txt", "x")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "other.txt").write_text("someone else")
    with pytest.raises(O.ResultsFolderError) as info:
        folder.commit()
    assert "another program" in str(info.value)
    assert os.listdir(tmp_path / "run") == ["other.txt"]


def test_empty_folder_is_accepted(tmp_path):
    (tmp_path / "run").mkdir()
    with O.ResultsFolder(tmp_path / "run") as folder:
        folder.write_text("a.txt", "x")
    assert (tmp_path / "run" / "a.txt").read_text() == "x"


def test_overwrite_replaces_the_whole_contents(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "a.txt").write_text("old")
    (folder / "b.txt").write_text("other")
    with O.ResultsFolder(folder, overwrite=True) as results:
        results.write_text("a.txt", "new")
        assert (folder / "b.txt").read_text() == "other"  # untouched until the new results are complete
    assert sorted(os.listdir(folder)) == ["a.txt", "manifest.json"]
    assert (folder / "a.txt").read_text() == "new"
    assert os.listdir(tmp_path) == ["run"]  # no old copy or temporary folder left


def test_own_outputs_may_be_replaced_anything_else_is_refused(tmp_path):
    folder = tmp_path / "figures"
    folder.mkdir()
    (folder / "fig.png").write_text("old")
    with O.ResultsFolder(folder, replaces={"fig.png", "manifest.json"}) as results:
        results.write_text("fig.png", "new")
    assert (folder / "fig.png").read_text() == "new"
    (folder / "mine.txt").write_text("a user's notes")
    with pytest.raises(O.ResultsFolderError, match="--overwrite"):
        O.ResultsFolder(folder, replaces={"fig.png", "manifest.json"})


@pytest.mark.parametrize("where", ["under a file", "unwritable"])
def test_unusable_target_is_refused_at_the_check(tmp_path, where):
    if where == "under a file":
        (tmp_path / "f").write_text("a file")
        path, problem = tmp_path / "f" / "run", "not a folder"
    else:
        path, problem = "/proc/wormjax-run", "cannot write"
    with pytest.raises(O.ResultsFolderError) as info:
        O.ResultsFolder(path, option="--out")
    assert str(info.value).startswith(f"--out {path}: ") and problem in str(info.value)


def test_folder_path_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "run").write_text("a file")
    with pytest.raises(O.ResultsFolderError):
        O.ResultsFolder(tmp_path / "run", overwrite=True)
    assert (tmp_path / "run").read_text() == "a file"


@pytest.mark.parametrize("name", ["../escape.txt", "/abs.txt", ""])
def test_names_must_stay_inside(tmp_path, name):
    folder = O.ResultsFolder(tmp_path / "run")
    with pytest.raises(ValueError):
        folder.write_text(name, "x")
    assert not (tmp_path / "escape.txt").exists()


# --- terminal table ---------------------------------------------------------------------------


def test_summary_table_alignment():
    text = O.summary_table([{"case": "a", "mu": 0.05, "peak": 1.23456789e-5},
                            {"case": "long name", "mu": 0.1, "peak": np.float64(2e-5), "n": 3}])
    assert text == (
        "case         mu         peak  n\n"
        "---------  ----  -----------  -\n"
        "a          0.05  1.23457e-05\n"
        "long name   0.1        2e-05  3"
    )
    assert O.summary_table([(1, "x")], columns=["n", "s"], title="T") == "T\nn  s\n-  -\n1  x"
    with pytest.raises(ValueError):
        O.summary_table([(1, 2)])


def test_script_exit_turns_sigterm_into_143_and_removes_the_folder(tmp_path, capsys):
    """A study script terminated by SIGTERM (a scheduler's kill) leaves like an interrupt:
    one line, exit status 143, no results folder; the previous handler is back afterwards."""
    import os
    import signal
    import types

    from wormjax._app import output

    before = signal.getsignal(signal.SIGTERM)
    target = tmp_path / "results"

    def study(args, folder):
        folder.write_text("table.txt", "half\n")
        os.kill(os.getpid(), signal.SIGTERM)
        return 0

    args = types.SimpleNamespace(out=str(target), overwrite=False)
    status = output.script_exit(lambda: output.run_in_results_folder(study, args, [], "studies/x.py"), "study")
    err = capsys.readouterr().err
    assert status == 143
    assert err.strip() == "study: terminated (SIGTERM); nothing was written"
    assert not target.exists() and list(tmp_path.iterdir()) == []
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_signal_inside_a_progress_callback_leaves_without_a_traceback(caplog):
    """SIGTERM arriving while a ``jax.debug.callback`` (the progress report) runs raises
    the interrupt inside JAX's callback: the call fails, the signal is recorded, and JAX's
    log of the failed callback, which it writes for any other exception, stays silent."""
    import logging
    import os
    import signal

    import jax

    def program(callback):
        @jax.jit
        def step(x):
            jax.debug.callback(callback, x)   # as the progress report
            return x + 1.0
        return step

    def terminate(_):
        os.kill(os.getpid(), signal.SIGTERM)

    def fail(_):
        raise KeyboardInterrupt

    caplog.set_level(logging.ERROR)
    with O.sigterm_as_interrupt() as arrived:
        with pytest.raises(BaseException):
            jax.block_until_ready(program(terminate)(jnp.float64(1.0)))
    assert O.terminated(arrived)
    assert not [r for r in caplog.records if r.exc_info]

    # the same interrupt outside the block is logged with its traceback: the filter is what silences it
    with pytest.raises(BaseException):
        jax.block_until_ready(program(fail)(jnp.float64(1.0)))
    assert any(r.exc_info and r.exc_info[0] is KeyboardInterrupt for r in caplog.records)
