"""Each study's --smoke mode runs and writes its report and figures."""

import json
import math
import os
import runpy
import sys
from pathlib import Path

import pytest

# End-to-end and sweep cases: each compiles its own programs; run with -m slow.
pytestmark = pytest.mark.slow

STUDIES = Path(__file__).resolve().parent.parent / "studies"


def number(x):
    """A float from claims.json, where non-finite floats are the strings "NaN", "Infinity"."""
    return float(x)


def run_study(name, args, monkeypatch):
    monkeypatch.setattr(sys, "argv", [name, *args])
    module = runpy.run_path(str(STUDIES / name), run_name="study")
    return module["main"](args)


def test_paper_reproduction_smoke(tmp_path, monkeypatch, capsys):
    out = tmp_path / "paper"
    assert run_study("paper_reproduction.py", ["--smoke", "--quiet", "--out", str(out)], monkeypatch) == 0
    names = set(os.listdir(out))
    assert {"report.md", "claims.json", "fig5_6_worm.png", "fig7_bearing_theta_gy.png", "fig8_9_friction.png"} <= names
    claims = json.loads((out / "claims.json").read_text())["claims"]
    variants = {(c["formulation"], c["damping"]) for c in claims}
    assert variants == {("consistent", "default"), ("consistent", "off"), ("paper", "default"), ("paper", "off")}
    assert {c["claim"] for c in claims} == {"a", "b", "c"}
    assert all("r=" in c["bronze"] or c["claim"] != "a" for c in claims)  # radius beside every (a) number
    report = (out / "report.md").read_text()
    assert "Floquet radius" in report and "| (c) |" in report
    data = json.loads((out / "claims.json").read_text())
    # the operating state: finite for every stable set, NaN (radius beside it) for every unstable one
    rows = [row for wheel in data["friction_sweep_steady"].values() for row in wheel]
    assert any(row["radius"] > 1 for row in rows) and any(row["radius"] < 1 for row in rows)
    for row in rows:
        values = [number(row[d]) for d in ("theta_wy", "theta_gx", "theta_gy", "F_n_min", "F_n_max")]
        if row["radius"] < 1:
            assert all(math.isfinite(v) and v != 0 for v in values[:3]), row
        else:
            assert all(math.isnan(v) for v in values), row
    steady = data["claims_steady"]
    assert {(c["formulation"], c["damping"]) for c in steady} == variants
    for c in steady:
        if c["claim"] == "a":
            text = c["bronze"] + c["cast_iron"]
            assert ("NaN" in text) == (not c["defined"]), c
    # the start-up runs from rest against the orbit; the orbit's own row and its closure
    startup = data["startup"]
    assert [r["t_end"] for r in startup[:-1]] == [t for t, _ in data["settings"]["startup"]]
    orbit = startup[-1]
    assert orbit["theta_gy"] == pytest.approx(data["operating"]["bronze"]["theta_gy"])
    assert data["operating"]["bronze"]["closure"] < 1e-8
    assert orbit["F_n_min"] > 0  # in operation the flanks stay loaded at the preset
    assert "periodic orbit (steady_state)" in report and "### In the operating state" in report
    assert {"fig8_9_friction_steady.png", "operating_period.png"} <= names


def test_sensitivity_smoke(tmp_path, monkeypatch, capsys):
    out = tmp_path / "sens"
    assert run_study("sensitivity.py", ["--smoke", "--out", str(out)], monkeypatch) == 0
    data = json.loads((out / "sensitivity.json").read_text())
    assert set(data) >= {"steady", "transient"}
    # the leading sensitivities agree with finite differences: the operating state's tightly
    # (implicit-function gradients of a smooth fixed point), the start-up's to 2 %
    for response, rel in (("steady", 1e-4), ("transient", 2e-2)):
        ad, fd = data[response]["autodiff"], data[response]["finite_difference"]
        for i in range(len(ad)):
            for j, name in enumerate(data["parameters"]):
                if abs(fd[i][j]) > 1e-2:
                    assert ad[i][j] == pytest.approx(fd[i][j], rel=rel), (response, i, name)
    # the operating state and the start-up are different responses
    assert data["steady"]["peaks"] != pytest.approx(data["transient"]["peaks"], rel=1e-2)
    assert (out / "sensitivity_theta_gx.png").exists() and (out / "sensitivity_transient_theta_gx.png").exists()


def test_design_tuning_smoke(tmp_path, monkeypatch, capsys):
    out = tmp_path / "tune"
    assert run_study("design_tuning.py", ["--smoke", "--out", str(out)], monkeypatch) == 0
    data = json.loads((out / "tuning.json").read_text())
    assert len(data["path"]) == 3
    assert data["settings"]["response"] == "steady"
    assert data["check"]["optimum"]["floquet_radius"] < 1.0
    assert 0 < data["check"]["optimum"]["peak"] < data["check"]["start"]["peak"]
    # the long simulation from rest reaches the orbit the tuning optimised
    check = data["check"]["long_run"]
    assert check["agrees"] and check["periods"] >= check["periods_needed"]
    assert check["remaining_transient"] <= 1e-3
    for name, row in check["rows"].items():
        assert row["long_run"] == pytest.approx(row["orbit"], rel=1e-2), name
    assert {"report.md", "path.csv", "path.png", "before_after.png"} <= set(os.listdir(out))


def test_study_refuses_existing_folder(tmp_path, monkeypatch):
    from wormjax.output import ResultsFolderError

    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep").write_text("k")
    with pytest.raises(ResultsFolderError):
        run_study("sensitivity.py", ["--smoke", "--out", str(tmp_path / "x")], monkeypatch)
    assert os.listdir(tmp_path / "x") == ["keep"]
