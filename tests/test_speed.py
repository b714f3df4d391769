"""Speed response (wormjax.speed, wormjax response) and modal damping.

References: natural frequencies by numpy's eigenvalues of M^-1 K; the static mesh load of
a numpy static solve; the principal parametric resonance f_mesh = 2 f_1 of a mode with a
fluctuating stiffness; the damping ratios of the first-order state matrix's eigenvalues.
"""

import csv
import warnings

import jax
import numpy as np
import pytest

import numpy_reference
import wormjax
from wormjax._app import cli
from wormjax._design import speed
from wormjax._model.params import RPM

# End-to-end and sweep cases: each compiles its own programs; run with -m slow.
pytestmark = pytest.mark.slow

DT = 4e-5


@pytest.fixture(scope="module")
def paper():
    return wormjax.paper_preset()


def _natural_frequencies(params):
    a = wormjax.assemble(params)
    M, _, Kc, Kt, _ = numpy_reference.arrays(a.system)
    lam = np.linalg.eigvals(np.linalg.solve(M, Kc + float(a.mean_fluctuation) * Kt)).real
    return np.sort(np.sqrt(lam[lam > 1.0])) / (2 * np.pi)   # the rigid rotation's eigenvalue is ~0


def test_speed_response_reads_the_operating_state_at_each_speed(paper):
    rpm = [1000.0, 1250.0, 1500.0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = speed.speed_response(paper, rpm, channels=("theta_gy",), dt=DT)
    steps = r.settings["steps_per_period"]
    assert steps == round(60.0 / 1000.0 / DT)       # fixed by the slowest speed
    a = wormjax.assemble(paper)
    M, _, Kc, Kt, F = numpy_reference.arrays(a.system)
    static = numpy_reference.static_state(Kc + float(a.mean_fluctuation) * Kt, F, M)
    k_wg = float(paper.k_w) * float(paper.k_g) / (float(paper.k_w) + float(paper.k_g))
    static_force = float(a.mean_fluctuation) * k_wg * float(np.asarray(a.deflection_vector) @ static)
    assert r.static_mesh_force == pytest.approx(static_force, rel=1e-9)
    for i, n in enumerate(rpm):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            single = wormjax.steady_state(paper.replace(worm_speed=n * RPM), steps_per_period=steps)
        assert r.peaks["theta_gy"][i] == pytest.approx(float(single.peak("theta_gy")), rel=1e-10)
        assert r.dynamic_factor[i] == pytest.approx(float(single.extremes("F_n")[1]) / static_force, rel=1e-9)
        assert r.floquet_radius[i] == pytest.approx(single.floquet.radius, rel=1e-9)
    # first-harmonic resonance of the first elastic mode: f_1 = f_mesh = n / 60 (one start)
    f1 = _natural_frequencies(paper)[0]
    first = [res for res in r.resonances if res["mode"] == 1 and res["harmonic"] == 1]
    assert len(first) == 1 and first[0]["resonant_rpm"] == pytest.approx(60.0 * f1, rel=1e-7)


def test_principal_parametric_resonance_has_no_operating_state(paper):
    """Where the mesh frequency is twice the first natural frequency the fluctuating mesh
    stiffness pumps the mode: the Floquet radius exceeds 1 and the steady peaks are NaN;
    well away from it the drive has an operating state."""
    f1 = _natural_frequencies(paper)[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = speed.speed_response(paper, [60.0 * 2.0 * f1, 2000.0], channels=("theta_wy",), dt=DT)
    assert r.unstable.tolist() == [True, False]
    assert np.isnan(r.peaks["theta_wy"][0]) and np.isfinite(r.peaks["theta_wy"][1])


def test_response_command_writes_the_curves(tmp_path, capsys):
    out = tmp_path / "resp"
    rc = cli.main(["response", "--speed", "1300:1500:3", "--dt", "2e-5", "--channels", "theta_gy",
                   "--quiet", "--out", str(out)])
    _, err = capsys.readouterr()
    assert rc == 0, err
    rows = list(csv.DictReader(open(out / "speed_response.csv")))
    assert [float(row["rpm"]) for row in rows] == [1300.0, 1400.0, 1500.0]
    assert set(rows[0]) == {"rpm", "peak:theta_gy", "max_mesh_force", "dynamic_factor", "floquet_radius"}
    assert (out / "speed_response.png").exists() and (out / "manifest.json").exists()


def test_response_command_names_its_unstable_speeds(paper, tmp_path, capsys):
    # the principal parametric resonance (mesh frequency twice the first natural frequency)
    # is unstable, 2000 rpm is not: the text names the one and not the other
    resonant = 60.0 * 2.0 * _natural_frequencies(paper)[0]
    out = tmp_path / "resp"
    rc = cli.main(["response", "--speed", f"{resonant:.6f},2000", "--dt", "2e-5", "--channels", "theta_wy",
                   "--quiet", "--out", str(out)])
    printed, err = capsys.readouterr()
    assert rc == 0, err
    text = (out / "table.txt").read_text()
    assert f"Floquet-unstable (no operating state) at {resonant:.6g} rpm: 1 of 2 speeds" in text
    assert "2000" not in text.split("Floquet-unstable")[1].splitlines()[0]
    assert text in printed


@pytest.mark.parametrize("speeds", ["300:3000", "0:100:3", "fast", "-5,10"])
def test_bad_speeds_are_refused_before_any_work(tmp_path, capsys, speeds):
    rc = cli.main(["response", "--speed", speeds, "--quiet", "--out", str(tmp_path / "r")])
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.strip().splitlines()) == 1 and f"--speed {speeds}" in err
    assert not (tmp_path / "r").exists()


def test_modal_damping_gives_every_elastic_mode_its_ratio(paper):
    zeta = 0.03
    p = paper.replace(rayleigh_beta=0.0, mesh_damping_ratio=0.0, modal_damping_ratio=zeta)
    a = wormjax.assemble(p)
    M, C, Kc, Kt, _ = numpy_reference.arrays(a.system)
    K = Kc + float(a.mean_fluctuation) * Kt
    n = M.shape[0]
    state = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    s = np.linalg.eigvals(state)
    elastic = s[np.abs(s) > 1e-3]
    np.testing.assert_allclose(-elastic.real / np.abs(elastic), zeta, rtol=1e-6)
    # the rigid rotation turns freely
    r = np.asarray(a.rigid_mode)
    assert np.abs(C @ r).max() < 1e-12 * np.abs(C).max()
    # and the ratio is a differentiable parameter
    peak = lambda q: wormjax.peak_amplitude(q, "theta_gy", dt=DT)   # noqa: E731
    g = float(jax.grad(peak)(p).modal_damping_ratio)
    h = 1e-4 * zeta
    fd = (peak(p.replace(modal_damping_ratio=zeta + h)) - peak(p.replace(modal_damping_ratio=zeta - h))) / (2 * h)
    assert g == pytest.approx(float(fd), rel=1e-4)
