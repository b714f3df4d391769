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
    assert {"fig8_9_friction_steady.png", "operating_period.png", "fig_contact_loss.png"} <= names
    # contact loss: the same sweep with one-sided contact, from rest and in operation
    loss = data["contact_loss"]
    assert loss["contact"] == "one_sided"
    mus = data["settings"]["mus"]
    for wheel in ("bronze", "cast_iron"):
        for kind in ("startup", "steady"):
            rows = loss[kind][wheel]
            assert [r["mu"] for r in rows] == mus
            for row in rows:
                if kind == "steady" and row["orbit_periods"] == 0:
                    assert math.isnan(number(row["theta_gx"])), row
                    continue
                assert 0.0 <= row["separated"] <= 1.0 and row["F_n_min"] >= 0.0, row  # a flank never pulls
                assert row["F_back_max"] == 0.0 and row["F_n_max"] > 0.0, row
        # where the flanks stay closed the one-sided operating state is the linear one
        for row, lin in zip(loss["steady"][wheel], data["friction_sweep_steady"][wheel]):
            if row["orbit_periods"] == 1 and row["separated"] == 0.0 and lin["radius"] < 1:
                assert row["theta_gx"] == pytest.approx(lin["theta_gx"], rel=1e-9), (wheel, row["mu"])
    # the bronze drive at the top of the range: no linear operating state, a bounded one-sided one
    top_linear = data["friction_sweep_steady"]["bronze"][-1]
    top = loss["steady"]["bronze"][-1]
    assert top_linear["radius"] > 1 and math.isnan(number(top_linear["theta_gx"]))
    assert top["orbit_periods"] >= 1 and top["radius"] < 1 and top["separated"] > 0
    assert {(c["response"], c["claim"]) for c in loss["claims"]} == {
        (r, c) for r in ("transient", "steady") for c in ("a", "b", "c")}
    # the back flank is never reached with the default backlash: backlash gives the one-sided results
    back = loss["backlash"]
    for kind in ("startup", "steady"):
        assert back[kind]["F_back_max"] == 0.0
        assert back[kind]["max_rel_diff_to_one_sided"] < 1e-9
    assert "## Contact loss" in report and "### Claims under contact loss" in report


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


def test_contact_rattle_smoke(tmp_path, monkeypatch, capsys):
    out = tmp_path / "rattle"
    assert run_study("contact_rattle.py", ["--smoke", "--out", str(out)], monkeypatch) == 0
    data = json.loads((out / "rattle.json").read_text())
    runs, backlash = data["runs"], data["backlash"]
    assert backlash == pytest.approx(1.1085626784655563e-4, rel=1e-12)
    # until the back flank first closes the backlash drive moves as the one-sided one
    for one, back in zip(runs["one_sided"], runs["backlash"]):
        if back["max_back_force"] > 0.0:
            # loaded only at the clearance (its damper takes load nanometres before it)
            assert back["back_reach"] > 0.99 * backlash
            break
        assert back == pytest.approx(one, rel=1e-9)
    for rows in runs.values():
        assert [r["periods"] for r in rows] == [data["block_periods"] * (i + 1) for i in range(len(rows))]
    assert (out / "report.md").read_text().count("| one_sided |") == len(runs["one_sided"])


def test_calibration_smoke(tmp_path, monkeypatch, capsys):
    out = tmp_path / "calibration"
    assert run_study("calibration.py", ["--smoke", "--out", str(out)], monkeypatch) == 0
    data = json.loads((out / "calibration.json").read_text())
    hidden = data["settings"]["hidden"]
    cases = {c["case"]: c for c in data["cases"]}
    reference, shorter = cases["reference"], cases["shorter record"]
    for name, value in hidden.items():
        lo, hi = reference[name]["ci95"]
        assert lo < value < hi, (name, lo, hi)
        # a shorter record of the same rig determines each parameter less well
        assert shorter[name]["half_width_percent"] > reference[name]["half_width_percent"], name
    assert shorter["n"] < reference["n"]
    assert {"report.md", "calibration.json", "intervals.png", "fit.png"} <= set(os.listdir(out))
    assert (out / "report.md").read_text().count("| reference |") == 1


def test_study_refuses_existing_folder(tmp_path, monkeypatch):
    from wormjax._app.output import ResultsFolderError

    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep").write_text("k")
    with pytest.raises(ResultsFolderError):
        run_study("sensitivity.py", ["--smoke", "--out", str(tmp_path / "x")], monkeypatch)
    assert os.listdir(tmp_path / "x") == ["keep"]


def test_robust_tuning_smoke(tmp_path, monkeypatch, capsys):
    out = tmp_path / "robust"
    assert run_study("robust_tuning.py", ["--smoke", "--out", str(out)], monkeypatch) == 0
    data = json.loads((out / "robust_tuning.json").read_text())
    assert set(data["designs"]) == {"start", "nominal optimum", "robust optimum"}
    assert data["robust"]["settings"]["objective"]["statistic"] == "quantile"
    for design in data["designs"].values():
        assert len(design["peak"]) == len(data["mus"]) == 3 and max(design["radius"]) < 1.0
    assert (out / "over_friction.png").exists() and "| robust optimum |" in (out / "report.md").read_text()


def test_global_sensitivity_smoke(tmp_path, monkeypatch, capsys):
    out = tmp_path / "gsa"
    assert run_study("global_sensitivity.py", ["--smoke", "--out", str(out)], monkeypatch) == 0
    data = json.loads((out / "global_sensitivity.json").read_text())["results"]
    assert set(data) == {"bronze", "cast_iron"}
    for wheel, by_metric in data.items():
        for metric, res in by_metric.items():
            sobol, dgsm = res["sobol"], res["dgsm"]
            assert sobol["evaluations"] == 4 * 5 and dgsm["evaluations"] == 4
            assert sobol["kept"] + sobol["dropped"] == 4
            assert set(sobol["total_order"]) == {"mu", "k_w", "k_g"}
            assert (out / f"indices_{wheel}_{metric.replace(':', '_')}.png").exists()
    # the Floquet radius is defined at every design: nothing is left out
    assert data["bronze"]["floquet_radius"]["sobol"]["unstable"] == 0
    assert "## bronze wheel: peak:theta_gy" in (out / "report.md").read_text()
