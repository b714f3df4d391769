"""Each study's --smoke mode runs and writes its report and figures."""

import json
import os
import runpy
import sys
from pathlib import Path

import pytest

STUDIES = Path(__file__).resolve().parent.parent / "studies"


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


def test_sensitivity_smoke(tmp_path, monkeypatch, capsys):
    out = tmp_path / "sens"
    assert run_study("sensitivity.py", ["--smoke", "--out", str(out)], monkeypatch) == 0
    data = json.loads((out / "sensitivity.json").read_text())
    ad, fd = data["autodiff"], data["finite_difference"]
    for i in range(len(ad)):
        for j, name in enumerate(data["parameters"]):
            if abs(fd[i][j]) > 1e-2:  # the leading sensitivities agree with finite differences
                assert ad[i][j] == pytest.approx(fd[i][j], rel=2e-2), (i, name)
    assert (out / "sensitivity_theta_gx.png").exists()


def test_design_tuning_smoke(tmp_path, monkeypatch, capsys):
    out = tmp_path / "tune"
    assert run_study("design_tuning.py", ["--smoke", "--out", str(out)], monkeypatch) == 0
    data = json.loads((out / "tuning.json").read_text())
    assert len(data["path"]) == 3
    assert data["check"]["optimum"]["floquet_radius"] < 1.0
    assert data["check"]["optimum"]["peak"] > 0
    assert {"report.md", "path.csv", "path.png", "before_after.png"} <= set(os.listdir(out))


def test_study_refuses_existing_folder(tmp_path, monkeypatch):
    from wormjax.output import ResultsFolderError

    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep").write_text("k")
    with pytest.raises(ResultsFolderError):
        run_study("sensitivity.py", ["--smoke", "--out", str(tmp_path / "x")], monkeypatch)
    assert os.listdir(tmp_path / "x") == ["keep"]
