"""Contact laws of the mesh (wormjax._model.contact) against the independent references of
tests/contact_reference.py: a dense numpy Newmark loop of the same law and an
event-located continuous-time solution."""

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wormjax
from wormjax._app import config
from wormjax._app import config_reader
from wormjax._model import contact
from wormjax._model import fluctuation
from wormjax._model import assembly as model
from wormjax._integrate import newmark
from wormjax._periodic import shooting
from wormjax._integrate import step
from wormjax._periodic import orbit as steady
from wormjax._model import system
from wormjax._integrate import plan

import contact_reference as ref


def _contact_system(M, C0, Kc, u, w, F, *, law, eta, u_b=None, w_b=None, clearance=0.0, f=None,
                    mesh_frequency=1.0):
    n = len(F)
    law_obj = contact.Contact(
        damping=jnp.asarray(eta), back_force=jnp.zeros(n) if u_b is None else jnp.asarray(u_b, dtype=float),
        back_deflection=jnp.zeros(n) if w_b is None else jnp.asarray(w_b, dtype=float),
        clearance=jnp.asarray(float(clearance)), law=law)
    return system.from_matrices(M, C0, Kc, np.outer(u, w), F, f, mesh_frequency=mesh_frequency,
                                contact=law_obj)


def _two_dof_case():
    """Two masses on springs, the mesh between them, a clearance small against the motion."""
    M = np.diag([1.0, 2.0])
    Kc = np.array([[3.0, 0.0], [0.0, 1.5]])
    C0 = 0.02 * Kc
    w = np.array([1.0, -1.0])          # the compression closes when mass 1 moves towards 2
    return dict(M=M, C0=C0, Kc=Kc, u=4.0 * w, w=w, F=np.array([0.3, -0.1]), eta=0.05,
                u_b=-4.0 * w, w_b=-w, clearance=0.15)


def _run(sys_, dt, n_steps, q0, v0, load=None):
    out = newmark.integrate(sys_, t_end=n_steps * dt, dt=dt, q0=q0, v0=v0, load=load,
                            save=newmark.Save(velocities=True), check_dt=False)
    return np.asarray(out.q), np.asarray(out.v)


@pytest.mark.parametrize("law", ["one_sided", "backlash"])
def test_step_with_a_load_equals_dense_reference(law):
    """The rank-one step with its two pieces per flank is the dense Newmark loop of the same
    law: the flanks separate (with backlash both are hit) under a rectangular f and a
    harmonic load, and every step agrees."""
    case = _two_dof_case()
    dt, n_steps = 0.01, 3000
    f = fluctuation.Rectangular(contact_ratio=1.6)
    sys_ = _contact_system(case["M"], case["C0"], case["Kc"], case["u"], case["w"], case["F"], law=law,
                           eta=case["eta"], u_b=case["u_b"], w_b=case["w_b"], clearance=case["clearance"],
                           f=f, mesh_frequency=0.37)
    load = plan.Load(direction=jnp.array([1.0, 0.0]), shape=plan.Cosine(frequency=0.21, amplitude=1.2))
    q0, v0 = np.array([0.1, 0.0]), np.zeros(2)
    q, v = _run(sys_, dt, n_steps, q0, v0, load)
    t = np.arange(n_steps + 1) * dt
    f_levels = np.asarray(jax.vmap(f)(t * 0.37))
    g_levels = 1.2 * np.cos(2 * np.pi * 0.21 * t)
    out = ref.newmark_contact_dense(case["M"], case["C0"], case["Kc"], case["u"], case["w"], case["F"],
                                    law=law, f_levels=f_levels, dt=dt, q0=q0, v0=v0, eta=case["eta"],
                                    u_b=case["u_b"], w_b=case["w_b"], clearance=case["clearance"],
                                    load_dir=np.array([1.0, 0.0]), g_levels=g_levels)
    pieces = set(np.unique(out["piece"]).tolist())
    assert ({ref.FREE, ref.DRIVE, ref.BACK} if law == "backlash" else {ref.FREE, ref.DRIVE}) <= pieces
    scale = np.max(np.abs(out["q"]))
    np.testing.assert_allclose(q, out["q"], rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(v, out["v"], rtol=0, atol=1e-9 * np.max(np.abs(out["v"])))


@pytest.mark.slow
def test_gear_pair_with_clearance_converges_to_event_located():
    """The Kahraman-Singh pair: wormjax's histories converge to the event-located solution
    as dt falls, at the order stated in docs/model.md (>= 1 across contact changes)."""
    ks = ref.ks_system(**ref.KS_CASE)
    Omega = 0.85
    freq = Omega / (2 * np.pi)
    periods = 6
    T = 2 * np.pi / Omega
    sys_ = _contact_system(ks["M"], ks["C0"], ks["Kc"], ks["u"], ks["w"], ks["F"], law="backlash", eta=ks["eta"],
                           u_b=ks["u_b"], w_b=ks["w_b"], clearance=ks["clearance"])
    load = plan.Load(direction=jnp.ones(1), shape=plan.Cosine(frequency=freq, amplitude=ks["load_amp"]))
    q0, v0 = np.array([0.1]), np.array([-0.8])        # thrown off the drive flank
    t_ref = np.linspace(0.0, periods * T, periods * 8 + 1)
    kwargs = {k: v for k, v in ks.items() if k != "load_amp"}
    q_ref, _, events = ref.event_located(**kwargs, load_amp=ks["load_amp"], load_freq=freq, q0=q0, v0=v0,
                                         t_eval=t_ref)
    assert sum(1 for _, kind in events if kind != "graze") >= 4     # the flanks separate and close
    errors = []
    for per in (400, 800, 1600):
        dt = T / per
        q, _ = _run(sys_, dt, periods * per, q0, v0, load)
        errors.append(np.max(np.abs(q[:: per // 8, 0] - q_ref[:, 0])))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[-1] < 1e-4
    assert np.all(orders > 1.0), (errors, orders)


def test_energy_balance_over_impacts():
    """Undamped one-sided contact with eta = 0: the energy, kinetic plus springs (the mesh
    spring only while loaded) minus the load's work, is kept across impacts up to a drift
    that falls with dt (exactly kept on the steps that stay on one piece)."""
    M, Kc = np.diag([1.0, 0.5]), np.array([[2.0, -0.5], [-0.5, 1.0]])
    w = np.array([1.0, 0.3])
    F = np.array([0.05, 0.0])
    sys_ = _contact_system(M, np.zeros((2, 2)), Kc, 5.0 * w, w, F, law="one_sided", eta=0.0)
    q0, v0 = np.array([0.2, -0.1]), np.array([0.0, 0.3])

    def energy(q, v):
        delta = q @ w
        mesh = 0.5 * 5.0 * np.where(delta > 0, delta, 0.0) ** 2
        return 0.5 * np.einsum("ki,ij,kj->k", v, M, v) + 0.5 * np.einsum("ki,ij,kj->k", q, Kc, q) + mesh - q @ F

    drifts = []
    for dt in (0.01, 0.005):
        q, v = _run(sys_, dt, int(round(40.0 / dt)), q0, v0)
        delta = q @ w
        assert np.sum(np.diff(np.sign(delta)) != 0) >= 10          # many separations and impacts
        e = energy(q, v)
        drifts.append(np.max(np.abs(e - e[0])) / abs(e[0]))
    assert drifts[0] < 1e-2
    assert drifts[1] < 0.6 * drifts[0], drifts


def _linear_orbit_state(p):
    a = model.assemble(p, contact="one_sided")
    orbit = steady.periodic_orbit(shooting.linear_system(a.system), steps_per_period=2000)
    return a, orbit


@pytest.mark.slow
def test_every_law_is_linear_where_the_flanks_never_separate():
    """In the paper preset's operating state the flanks stay loaded (F_n 497 to 4478 N), so
    from that state every contact law steps exactly as the linear mesh, to round-off."""
    p = wormjax.paper_preset()
    _, orbit = _linear_orbit_state(p)
    q0, v0 = orbit.z0[:14], orbit.z0[14:]
    runs = {law: wormjax.simulate(p, t_end=0.04, dt=2e-5, contact=law, q0=q0, v0=v0, floquet=False,
                                  settle_time=0.0)
            for law in contact.LAWS}
    base = np.asarray(runs["linear"].q)
    for law in ("one_sided", "backlash"):
        r = runs[law]
        # Round-off of another order of operations, accumulated in the rigid rotation.
        np.testing.assert_allclose(np.asarray(r.q), base, rtol=1e-9, atol=1e-11 * np.max(np.abs(base)))
        assert float(r.channels.mean[r.channels.names.index("separated")]) == 0.0
        assert float(r.extremes("F_back")[1]) == 0.0


@pytest.mark.slow
def test_drive_start_up_matches_dense_numpy_loop():
    """The 14-DOF one-sided drive from rest, through the start-up where its flanks first
    separate (t = 0.144 s at dt = 2e-5 s), against the dense numpy loop of the same law."""
    p = wormjax.paper_preset()
    dt, t_end = 2e-5, 0.16
    r = wormjax.simulate(p, t_end=t_end, dt=dt, contact="one_sided", floquet=False, velocities=True,
                         settle_time=0.0)
    a = model.assemble(p, contact="one_sided")
    s = a.system
    n_steps = r.n_steps
    f_levels = np.asarray(step.levels(s, dt, jnp.arange(n_steps + 1)))
    out = ref.newmark_contact_dense(np.asarray(s.M), np.asarray(s.C), np.asarray(s.Kc), np.asarray(s.kt_force),
                                    np.asarray(s.kt_deflection), np.asarray(s.F), law="one_sided",
                                    f_levels=f_levels, dt=dt, q0=np.asarray(r.q[0]), v0=np.zeros(14),
                                    eta=float(s.contact.damping))
    assert np.sum(out["piece"] == ref.FREE) > 100             # the flanks really separate
    vib = out["q"] - out["q"][0]
    np.testing.assert_allclose(np.asarray(r.q) - out["q"][0], vib, rtol=0, atol=1e-7 * np.max(np.abs(vib)))
    sep = np.asarray(r.channel("separated"))
    assert np.array_equal(sep[1:] > 0, out["piece"][1:] == ref.FREE)


@pytest.mark.slow
def test_one_sided_warns_where_the_back_flank_would_strike():
    """A one-sided run warns exactly where its flanks part by more than the clearance: the
    same start under the backlash law (the same motion until the back flank first closes)
    then really loads the back flank. From rest the start-up parts the flanks by about
    3.5e-5 m, inside the preset's 1.1e-4 m; a worm thrown back at 60 rad/s goes beyond."""
    p = wormjax.paper_preset()
    w_b = np.asarray(wormjax._model.mesh.back_deflection_vector(p))
    kick = np.zeros(14)
    kick[[wormjax._model.mesh.DOF_INDEX["theta_M"], wormjax._model.mesh.DOF_INDEX["theta_wy"]]] = 60.0
    seen = []
    for v0 in (np.zeros(14), kick):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            runs = {law: wormjax.simulate(p, t_end=0.05, dt=1e-5, contact=law, v0=v0, floquet=False,
                                          settle_time=0.0) for law in ("one_sided", "backlash")}
        reach = float(np.max(np.asarray(runs["one_sided"].q) @ w_b))
        beyond = reach > float(p.backlash)
        warned = [w for w in runs["one_sided"].warnings if "back flank" in w]
        assert bool(warned) == beyond, (reach, warned)
        assert (float(runs["backlash"].extremes("F_back")[1]) > 0.0) == beyond
        assert float(runs["one_sided"].extremes("delta_back")[1]) == pytest.approx(reach, rel=1e-9)
        summary = runs["one_sided"].summary()["channels"]["delta_back"]
        assert summary["unit"] == "m" and summary["max"] == pytest.approx(reach, rel=1e-9)
        seen.append(beyond)
    assert seen == [False, True]


def test_bad_contact_input_names_key_and_value():
    with pytest.raises(config.ConfigError, match='contact = "sticky"'):
        config_reader.from_dict({"contact": "sticky"})
    with pytest.raises(config.ConfigError, match="backlash.*contact = \"backlash\""):
        config_reader.from_dict({"params": {"backlash": 2e-4}})
    with pytest.raises(config.ConfigError, match="backlash.*>= 0"):
        config_reader.from_dict({"contact": "backlash", "params": {"backlash": -1e-4}})
    with pytest.raises(ValueError, match="contact must be one of"):
        wormjax.simulate(wormjax.paper_preset(), t_end=0.01, contact="sticky")
    cfg = config_reader.from_dict({"contact": "backlash", "params": {"backlash": 2e-4}})
    assert cfg.contact == "backlash" and float(cfg.params.backlash) == 2e-4
    assert config_reader.from_dict(config.resolve(cfg)) == cfg


def test_default_backlash_is_iso_minimum():
    """ISO/TR 10064-2: j_bn,min = 2/3 (0.06 + 0.0005 a + 0.03 m_n) mm, a = 33 mm, m_n = 3 cos(lambda) mm."""
    p = wormjax.paper_preset()
    a_mm = (float(p.worm_pitch_radius) + float(p.wheel_pitch_radius)) * 1e3
    m_n = 3.0 * math.cos(float(p.lead_angle))
    assert float(p.backlash) == pytest.approx(2.0 / 3.0 * (0.06 + 0.0005 * a_mm + 0.03 * m_n) * 1e-3, rel=1e-12)


def test_back_flank_normal_is_the_mirrored_profile():
    """The back flank's force along its own normal: tangential and axial components reversed,
    the radial one kept, friction in the same sliding direction; its consistent stiffness is
    symmetric at mu = 0."""
    p = wormjax.paper_preset()
    lam, phi, mu = float(p.lead_angle), float(p.pressure_angle), float(p.mu)
    b = np.asarray(wormjax._model.mesh.back_force_vector(p))
    np.testing.assert_allclose(b[:3], [-math.cos(phi) * math.sin(lam) + mu * math.cos(lam),
                                       -math.cos(phi) * math.cos(lam) - mu * math.sin(lam), math.sin(phi)],
                               rtol=1e-14)
    b0 = np.asarray(wormjax._model.mesh.back_force_vector(p, 0.0))
    np.testing.assert_allclose(np.asarray(wormjax._model.mesh.back_deflection_vector(p)), -b0, rtol=1e-14)


@pytest.mark.slow
def test_bronze_operating_state_with_contact_loss():
    """Bronze at mu = 0.075: the linear drive is parametrically unstable (radius 1.19), the
    one-sided drive has a stable T-periodic orbit with the flanks apart part of the period.
    The orbit closes, and a run of the ordinary step from it stays on it."""
    p = wormjax.paper_preset().replace(mu=0.075)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lin = wormjax.steady_state(p)
        r = wormjax.steady_state(p, contact="one_sided")
    assert lin.floquet.radius > 1.0 and np.isnan(float(lin.peak("theta_gy")))
    assert r.orbit_periods == 1 and r.floquet.stable
    assert float(r.closure) < 1e-9
    apart = float(r.channels.mean[r.channels.names.index("separated")])
    assert 0.05 < apart < 0.5
    assert float(r.extremes("F_n")[0]) == 0.0
    # Ten periods of time stepping from the orbit repeat it.
    z0 = np.concatenate([np.asarray(r.q[-1]), np.asarray(r.v[-1])])
    run = wormjax.simulate(p, t_end=0.4, dt=r.dt, contact="one_sided", q0=z0[:14], v0=z0[14:], floquet=False,
                           settle_time=0.36)
    np.testing.assert_allclose(float(run.peak("theta_gy")), float(r.peak("theta_gy")), rtol=1e-6)


@pytest.mark.slow
def test_contact_steady_gradient_and_vmap():
    """Implicit gradients of a steady peak with contact loss against central differences, and
    vmap equal to a loop."""
    p = wormjax.paper_preset().replace(mu=0.075)
    peak = jax.jit(lambda q: wormjax.peak_amplitude(q, "theta_gy", contact="one_sided", steps_per_period=4000))
    g = jax.jit(jax.grad(lambda q: wormjax.peak_amplitude(q, "theta_gy", contact="one_sided",
                                                          steps_per_period=4000)))(p)
    for name, rel in (("mu", 1e-4), ("k_g", 1e-4)):
        h = rel * float(getattr(p, name))
        fd = (peak(p.replace(**{name: getattr(p, name) + h})) - peak(p.replace(**{name: getattr(p, name) - h}))) / (2 * h)
        assert float(getattr(g, name)) == pytest.approx(float(fd), rel=1e-3)
    mus = jnp.array([0.072, 0.078])
    batch = jax.vmap(lambda m: peak(p.replace(mu=m)))(mus)
    loop = jnp.stack([peak(p.replace(mu=m)) for m in mus])
    np.testing.assert_allclose(np.asarray(batch), np.asarray(loop), rtol=1e-9)


@pytest.mark.slow
def test_gear_pair_jump_frequencies():
    """Up and down sweeps of the Kahraman-Singh pair by wormjax's time stepping jump where the
    event-located reference sweeps jump (tests/contact_reference.py: up between 0.90 and 0.95,
    down between 0.75 and 0.80 on the coarse grid)."""
    ks = ref.ks_system(**ref.KS_CASE)
    Omegas = np.array([0.65, 0.75, 0.80, 0.85, 0.90, 0.95])   # the grid of test_contact_reference
    sys_ = _contact_system(ks["M"], ks["C0"], ks["Kc"], ks["u"], ks["w"], ks["F"], law="backlash", eta=ks["eta"],
                           u_b=ks["u_b"], w_b=ks["w_b"], clearance=ks["clearance"])
    per, settle, measure = 256, 30, 5

    @jax.jit
    def periods(z, Omega):
        T = 2 * jnp.pi / Omega
        dt = T / per
        load = plan.Load(direction=jnp.ones(1), shape=plan.Cosine(frequency=Omega / (2 * jnp.pi),
                                                                         amplitude=ks["load_amp"]))
        op = step.build(sys_, dt, 0.5, 0.25, load.direction)
        xs = step.inputs(sys_, op, dt, 0, per * (settle + measure), load=load)
        z_end, Z = newmark.steps(op, z, xs)
        q = Z[per * settle:, 0]
        return z_end, jnp.max(q) - jnp.min(q)

    def sweep(order):
        z = jnp.array([ks["F"][0], 0.0])
        out = np.empty(len(Omegas))
        for i in order:
            z, out[i] = periods(z, Omegas[i])
        return out

    up = sweep(range(len(Omegas)))
    down = sweep(range(len(Omegas) - 1, -1, -1))
    ours = ref.jump_frequencies(Omegas, up, down)
    theirs = ref.jump_frequencies(Omegas, ref.ks_frequency_response(Omegas, direction="up")["ptp"],
                                  ref.ks_frequency_response(Omegas, direction="down")["ptp"])
    assert ours["up_interval"] == theirs["up_interval"]
    assert ours["down_interval"] == theirs["down_interval"]
    assert ours["up"] > ours["down"]                       # a hysteresis band


@pytest.mark.slow
def test_sweep_with_contact_equals_each_point(tmp_path):
    """A vmapped steady sweep with one-sided contact gives each point's own metric, and the
    command line carries the law through to summary.json."""
    from wormjax._app import cli
    from wormjax._design import metrics
    from wormjax._design import sweep

    p = wormjax.paper_preset()
    mus = [0.05, 0.075]
    result = sweep.sweep(p, {"mu": mus}, metrics=("peak:theta_gy", "peak:F_back"), contact="backlash",
                         shard=False)
    for i, mu in enumerate(mus):
        one = metrics.peak_amplitude(p.replace(mu=mu), "theta_gy", contact="backlash")
        np.testing.assert_allclose(result.metrics["peak:theta_gy"][i], float(one), rtol=1e-9)
    assert np.all(result.metrics["peak:F_back"] == 0.0)      # the ISO backlash is never closed
    out = tmp_path / "run"
    rc = cli.main(["simulate", "--contact", "one_sided", "--t-end", "0.2", "--dt", "2e-5", "--out", str(out),
                   "--quiet"])
    assert rc == 0
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["contact"] == "one_sided"
    assert summary["channels"]["F_n"]["min"] == 0.0
    assert summary["channels"]["separated"]["max"] == 1.0      # the start-up separates at t = 0.144 s


@pytest.mark.slow
def test_subharmonic_orbit_where_the_periodic_one_is_unstable():
    """A one-sided oscillator pumped at twice its natural frequency: the T-periodic orbit is
    parametrically unstable (the linear one, radius 1.21), the flanks separate, and the motion
    settles on a stable orbit of two mesh periods. Shooting over k = 2 periods finds the state
    the time stepping itself reaches, which repeats every two periods and not every one."""
    f_n = 1.0 / (2.0 * np.pi)                       # unit mass, mean mesh stiffness 1
    law = contact.Contact(damping=jnp.asarray(0.02), back_force=jnp.zeros(1), back_deflection=jnp.zeros(1),
                          clearance=jnp.asarray(0.0), law="one_sided")
    shape = fluctuation.Harmonic(mean_level=1.0, cos=jnp.array([0.3]), sin=jnp.array([0.0]))
    sys_ = system.from_matrices(np.eye(1), 0.01 * np.eye(1), np.zeros((1, 1)), np.eye(1), np.array([1.0]), shape,
                                mesh_frequency=2.0 * f_n, contact=law)
    N = 100
    dt = 1.0 / (2.0 * f_n * N)
    linear = steady.periodic_orbit(shooting.linear_system(sys_), steps_per_period=N)
    assert float(linear.radius) > 1.2
    one = shooting.shoot(sys_, dt, linear.z0, steps=N, periods=1)
    assert float(one.residual) < 1e-10 and float(one.orbit.radius) > 1.0     # exists, unstable
    # The time stepping from a nudge off it: 600 periods, then the state it has reached.
    reached = shooting.warm_up(sys_, dt, linear.z0 + jnp.array([0.01, 0.0]), steps=N, periods=600)
    two = shooting.shoot(sys_, dt, reached, steps=N, periods=2)
    assert float(two.residual) < 1e-10 and float(two.orbit.radius) < 1.0     # stable
    z0 = np.asarray(two.orbit.z0)
    np.testing.assert_allclose(np.asarray(reached), z0, rtol=0, atol=1e-6 * np.max(np.abs(z0)))
    half = np.asarray(shooting.warm_up(sys_, dt, two.orbit.z0, steps=N, periods=1))
    full = np.asarray(shooting.warm_up(sys_, dt, two.orbit.z0, steps=N, periods=2))
    assert np.max(np.abs(half - z0)) > 0.5                 # not T-periodic
    np.testing.assert_allclose(full, z0, rtol=0, atol=1e-10 * np.max(np.abs(z0)))
    # Along the orbit the flanks separate (the compression q goes negative).
    op = step.build(sys_, dt)
    xs = step.inputs(sys_, op, dt, 0, 2 * N)
    _, Z = newmark.steps(op, two.orbit.z0, xs)
    assert float(jnp.min(Z[:, 0])) < 0.0
