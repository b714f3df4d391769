"""Contact laws where the flanks stay loaded against the linear mesh: a separate route (the
linear mesh's own assembly, time stepping and period map), which a law must equal there,
the mesh's damper included."""

import numpy as np
import pytest

import wormjax
from wormjax._model import assembly as model

FORCES = ("F_n", "F_x", "F_y", "F_z")
# simulate: the law's step is the linear mesh's to round-off while the flanks push.
SIMULATE_RTOL = 1e-12
# steady_state: the linear orbit solves the period map composed by repeated squaring, the
# law's orbit is Newton's on the stepped period; the two float64 evaluations of one period
# of the drive differ by a few 1e-12 (the sequential product of the steps lies between them).
STEADY_RTOL = 2e-11


def _mesh_damper_load(params, linear):
    """The mesh damper's normal load eta k_wg (d . v) along a run (N): the law's F_n counts
    it, the linear mesh's (a damper in C) does not."""
    a = model.assemble(params, contact="one_sided")
    d = np.asarray(a.deflection_vector)
    return float(a.system.contact.damping) * float(a.pair_stiffness) * (np.asarray(linear.v) @ d)


@pytest.mark.slow
@pytest.mark.parametrize("law", ["one_sided", "backlash"])
def test_a_law_with_loaded_flanks_simulates_the_linear_mesh(law):
    """The paper preset from rest over 1.5 mesh periods (the first switch of f at 0.03 s, F_n
    >= 1300 N): the law's run equals the linear run state by state and channel by channel to
    1e-12 of each one's range; F_n is the linear spring load plus the damper's."""
    p = wormjax.paper_preset()
    kw = dict(t_end=0.06, dt=1e-5, settle_time=0.0, velocities=True, floquet=False)
    linear = wormjax.simulate(p, **kw)
    run = wormjax.simulate(p, contact=law, **kw)
    assert float(run.extremes("F_n")[0]) > 1000.0          # the flanks stay loaded
    assert float(run.peak("F_back")) == 0.0
    for a, b in ((linear.q, run.q), (linear.v, run.v)):
        a, b = np.asarray(a), np.asarray(b)
        span = np.max(np.abs(a - a[0]), axis=0)
        assert np.all(np.max(np.abs(a - b), axis=0) <= SIMULATE_RTOL * span)
    for name in linear.channel_names:
        ref = linear.channel(name)
        if name in FORCES:
            continue
        scale = float(np.max(np.abs(ref)))
        assert float(np.max(np.abs(run.channel(name) - ref))) <= SIMULATE_RTOL * scale, name
        assert float(run.peak(name)) == pytest.approx(float(linear.peak(name)), rel=SIMULATE_RTOL, abs=0.0)
    f_n = np.asarray(linear.channel("F_n")) + _mesh_damper_load(p, linear)
    np.testing.assert_allclose(run.channel("F_n"), f_n, rtol=0.0, atol=SIMULATE_RTOL * np.max(np.abs(f_n)))


def _assert_same_operating_state(params, laws, dt):
    linear = wormjax.steady_state(params, dt=dt)
    for law in laws:
        r = wormjax.steady_state(params, dt=dt, contact=law)
        assert r.orbit_periods == 1 and float(r.extremes("F_n")[0]) > 0.0
        assert float(r.peak("separated")) == 0.0
        # The orbit's start, every DOF relative to its size.
        q_lin, q = np.asarray(linear.q), np.asarray(r.q)
        assert np.all(np.abs(q[0] - q_lin[0]) <= STEADY_RTOL * np.max(np.abs(q_lin), axis=0)), law
        # Every channel over the period (the vibrations without the rigid rotation) and its peak.
        for name in linear.channel_names:
            if name in FORCES:
                continue
            ref = np.asarray(linear.channel(name))
            assert np.max(np.abs(np.asarray(r.channel(name)) - ref)) <= STEADY_RTOL * np.max(np.abs(ref)), (law, name)
            assert float(r.peak(name)) == pytest.approx(float(linear.peak(name)), rel=STEADY_RTOL, abs=0.0), \
                (law, name)


@pytest.mark.slow
def test_a_law_with_loaded_flanks_has_the_linear_operating_state():
    """The paper preset's operating state keeps the flanks loaded (F_n >= 497 N): the one-sided
    orbit is the linear one on every DOF and every channel's peak."""
    _assert_same_operating_state(wormjax.paper_preset(), ["one_sided"], dt=2e-5)


@pytest.mark.slow
def test_backlash_and_the_cast_iron_wheel_have_the_linear_operating_state():
    """As above for backlash (the back flank never reached) and the cast-iron wheel, at the
    default step."""
    _assert_same_operating_state(wormjax.paper_preset(), ["backlash"], dt=5e-6)
    _assert_same_operating_state(wormjax.paper_preset(wheel="cast_iron"), ["one_sided", "backlash"], dt=5e-6)
