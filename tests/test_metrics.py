"""Metrics: peak / RMS amplitude, smooth peak, dispatcher, and gradients vs finite differences."""

import jax
import numpy as np
import pytest

import wormjax
from wormjax._design import metrics as M
from wormjax._model import mesh
from wormjax._integrate import newmark

import numpy_reference

# End-to-end and sweep cases: each compiles its own programs; run with -m slow.
pytestmark = pytest.mark.slow

# Short horizon at dt = 1e-5 (3000 steps): long enough for the vibration to build up.
RUN = dict(t_end=0.03, dt=1e-5, settle_time=0.005)
KW = dict(response="transient", **RUN)


@pytest.fixture(scope="module")
def paper():
    return wormjax.paper_preset()


@pytest.fixture(scope="module")
def reference(paper):
    """The same run in numpy (acceleration-form Newmark of the assembled matrices)."""
    return numpy_reference.drive_run(paper, **RUN)


def _ref_channel(reference, name):
    if name == "F_n":
        return reference["F_n"]
    return reference["vib"][:, mesh.dof_index(name)]


def test_peak_and_rms_match_a_numpy_run(paper, reference):
    r = wormjax.simulate(paper, history=False, floquet=False, **RUN)
    for dof in ("theta_gx", "y2", "F_n"):
        y = _ref_channel(reference, dof)
        assert float(M.peak_amplitude(paper, dof, **KW)) == pytest.approx(np.abs(y).max(), rel=1e-7)
        assert float(r.peak(dof)) == pytest.approx(np.abs(y).max(), rel=1e-7)
    rms = np.sqrt(np.mean(_ref_channel(reference, "y2") ** 2))
    assert float(M.rms_amplitude(paper, "y2", **KW)) == pytest.approx(rms, rel=1e-7)
    assert float(r.rms("y2")) == pytest.approx(rms, rel=1e-7)
    fn = reference["F_n"]
    lo, hi = M.metrics(paper, ("min_mesh_force", "max_mesh_force"), **KW)
    assert (float(lo), float(hi)) == pytest.approx((fn.min(), fn.max()), rel=1e-9)
    assert tuple(float(x) for x in r.extremes("F_n")) == pytest.approx((fn.min(), fn.max()), rel=1e-9)


def test_smooth_peak_is_the_power_mean_and_tends_to_the_peak():
    # A one-DOF oscillator with a history: the streaming power mean equals the direct formula.
    sysm = wormjax._model.system.from_matrices(np.eye(1), 0.0 * np.eye(1), np.eye(1), np.zeros((1, 1)), np.zeros(1))
    kw = dict(t_end=20.0, dt=1e-2, q0=np.ones(1), v0=np.zeros(1), chunk_steps=97)
    y = np.asarray(newmark.integrate(sysm, save=newmark.Save(settle_time=1.0), **kw).q[:, 0])
    y = y[int(np.ceil(1.0 / 1e-2 - 1e-9)):]
    for p in (2.0, 50.0, 400.0):
        out = newmark.integrate(sysm, save=newmark.Save(history=False, settle_time=1.0, power=p), **kw)
        direct = np.mean(np.abs(y) ** p) ** (1.0 / p)
        assert float(out.stats.smooth_peak[0]) == pytest.approx(direct, rel=1e-12)
        assert float(out.stats.smooth_peak[0]) <= float(out.stats.peak[0]) * (1 + 1e-14)
    assert float(out.stats.smooth_peak[0]) == pytest.approx(np.max(np.abs(y)), rel=0.01)
    out2 = newmark.integrate(sysm, save=newmark.Save(history=False, settle_time=1.0, power=2.0), **kw)
    assert float(out2.stats.smooth_peak[0]) == pytest.approx(float(out2.stats.rms[0]), rel=1e-12)


def test_metric_dispatcher(paper, reference):
    names = ("peak:y2", "rms:y2", "smooth_peak:y2", "peak:F_n", "min_mesh_force", "max_mesh_force",
             "efficiency", "back_driving_efficiency", "floquet_radius")
    vals = dict(zip(names, (float(v) for v in M.metrics(paper, names, **KW))))
    y, fn = _ref_channel(reference, "y2"), reference["F_n"]
    p = M.DEFAULT_SHARPNESS
    expected = {
        "peak:y2": np.abs(y).max(), "rms:y2": np.sqrt(np.mean(y**2)),
        "smooth_peak:y2": numpy_reference.power_mean(y, p),
        "peak:F_n": np.abs(fn).max(),
        "min_mesh_force": fn.min(), "max_mesh_force": fn.max(),
        "efficiency": numpy_reference.worm_efficiency(paper),
        "back_driving_efficiency": numpy_reference.wheel_efficiency(paper),
        "floquet_radius": numpy_reference.floquet_radius(wormjax.assemble(paper).system, KW["dt"]),
    }
    for name in names:
        rel = 1e-7 if name.endswith(":y2") else 1e-9
        assert vals[name] == pytest.approx(expected[name], rel=rel), name
    assert float(M.metric(paper, "smooth_peak:y2", **KW)) == pytest.approx(expected["smooth_peak:y2"], rel=1e-7)
    for bad in ("peak:nope", "bogus", "rms"):
        with pytest.raises(ValueError):
            M.parse(bad)
    with pytest.raises(ValueError, match="smooth"):
        M.peak_amplitude(paper, "y2", smooth="softmax", **KW)
    with pytest.raises(KeyError):
        M.peak_amplitude(paper, "nope", **KW)


def _fd(f, p, name, rel_step):
    x = float(getattr(p, name))
    h = rel_step * abs(x)
    return (f(p.replace(**{name: x + h})) - f(p.replace(**{name: x - h}))) / (2 * h)


POINTS = [dict(), dict(mu=0.08, k_g=0.3e8), dict(k_w=0.8e8, mu=0.03)]


@pytest.mark.parametrize("change", POINTS)
def test_smooth_peak_gradient_matches_finite_differences(paper, change):
    p = paper.replace(**change)

    def f(q):
        return M.peak_amplitude(q, "y2", smooth="lse", sharpness=50.0, **KW)

    value, g = jax.jit(jax.value_and_grad(f))(p)
    fj = jax.jit(f)
    assert float(value) == pytest.approx(float(fj(p)), rel=1e-13)
    for name in ("mu", "k_w", "k_g"):
        fd = float(_fd(fj, p, name, 1e-4))
        assert float(getattr(g, name)) == pytest.approx(fd, rel=1e-5), name


@pytest.mark.parametrize("change", POINTS[:2])
def test_exact_peak_gradient_matches_finite_differences(paper, change):
    # y2 has a sharp, isolated peak (no near-tie of samples), so max is smooth nearby.
    p = paper.replace(**change)

    def f(q):
        return M.peak_amplitude(q, "y2", **KW)

    g = jax.jit(jax.grad(f))(p)
    fj = jax.jit(f)
    for name in ("mu", "k_w", "k_g", "I_gx"):
        fd = float(_fd(fj, p, name, 1e-4))
        assert float(getattr(g, name)) == pytest.approx(fd, rel=1e-3), name


def test_efficiency_and_floquet_gradients(paper):
    g = jax.grad(lambda q: wormjax.efficiency(q))(paper)
    fd = _fd(lambda q: float(wormjax.efficiency(q)), paper, "mu", 1e-5)
    assert float(g.mu) == pytest.approx(fd, rel=1e-6)

    def rho(q):
        return M.metric(q, "floquet_radius", dt=1e-5, steps_per_period=None)

    g = jax.grad(rho)(paper)
    # The radius carries ~1e-12 of eigenvalue round-off: a larger FD step.
    for name in ("k_g", "rayleigh_beta", "mu"):
        fd = _fd(lambda q: float(rho(q)), paper, name, 1e-3)
        assert float(getattr(g, name)) == pytest.approx(fd, rel=1e-3), name
    assert all(np.isfinite(np.asarray(x)) for x in jax.tree_util.tree_leaves(g))


def test_gradient_does_not_depend_on_the_checkpoint_chunk(paper):
    def f(q, chunk):
        return M.peak_amplitude(q, "y2", smooth="lse", chunk_steps=chunk, **KW)

    v1, g1 = jax.value_and_grad(f)(paper, None)
    v2, g2 = jax.value_and_grad(f)(paper, 64)
    assert float(v1) == pytest.approx(float(v2), rel=1e-12)
    for name in ("mu", "k_w", "k_g"):
        assert float(getattr(g1, name)) == pytest.approx(float(getattr(g2, name)), rel=1e-10), name
