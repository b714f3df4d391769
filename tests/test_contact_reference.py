"""Tests of the contact-law references (tests/contact_reference.py) against closed forms:
the damped oscillator (linear law), energy conservation across impacts and separations,
the free flight across the clearance and the Kelvin-Voigt contact of the backlash pair,
the no-tension Kelvin-Voigt impact (loaded exactly while f delta + eta delta' > 0),
Newmark's convergence to the event-located solution, and the Kahraman-Singh jump."""

import math

import numpy as np
import pytest

import contact_reference as ref

# 1-DOF linear oscillator: mass, structural damping and stiffness, mesh level and damping
OSC = dict(m=2.0, c0=0.1, k0=1.0, f=3.0, eta=0.05, F=0.5)


def oscillator(*, m, c0, k0, f, eta, F):
    """(M, C0, Kc, u, w, F) of the 1-DOF oscillator with the mesh between the mass and ground."""
    one = np.ones(1)
    return (np.array([[m]]), np.array([[c0]]), np.array([[k0]]), one, one.copy(),
            np.array([F]))


def damped_closed_form(t, x0, v0, *, m, c0, k0, f, eta, F, amp=0.0, Omega=0.0, phase=0.0):
    """m x'' + (c0 + eta) x' + (k0 + f) x = F + amp cos(Omega t + phase), underdamped."""
    k, c = k0 + f, c0 + eta
    wn = math.sqrt(k / m)
    z = c / (2.0 * m * wn)
    wd = wn * math.sqrt(1.0 - z * z)
    # particular solution: static part plus the steady harmonic response
    H = amp / (k - m * Omega**2 + 1j * c * Omega)
    xp = lambda s: F / k + (H * np.exp(1j * (Omega * s + phase))).real  # noqa: E731
    vp0 = (1j * Omega * H * np.exp(1j * phase)).real
    A = x0 - xp(0.0)
    B = (v0 - vp0 + z * wn * A) / wd
    return xp(t) + np.exp(-z * wn * t) * (A * np.cos(wd * t) + B * np.sin(wd * t))


def test_linear_event_located_matches_damped_oscillator():
    M, C0, Kc, u, w, F = oscillator(**OSC)
    t = np.linspace(0.0, 20.0, 401)
    q, v, events = ref.event_located(M, C0, Kc, u, w, F, law="linear", f=OSC["f"],
                                     eta=OSC["eta"], q0=[1.0], v0=[-0.3], t_eval=t)
    assert events == []
    np.testing.assert_allclose(q[:, 0], damped_closed_form(t, 1.0, -0.3, **OSC), atol=1e-10)
    # the linear law pulls too: the run crosses delta < 0
    assert q[:, 0].min() < -0.1


def test_linear_event_located_harmonic_load():
    M, C0, Kc, u, w, F = oscillator(**OSC)
    t = np.linspace(0.0, 15.0, 301)
    amp, freq, phase = 0.7, 0.3, 0.4
    q, _, _ = ref.event_located(M, C0, Kc, u, w, F, law="linear", f=OSC["f"], eta=OSC["eta"],
                                load_dir=np.ones(1), load_amp=amp, load_freq=freq,
                                load_phase=phase, q0=[0.2], v0=[0.5], t_eval=t)
    exact = damped_closed_form(t, 0.2, 0.5, **OSC, amp=amp, Omega=2 * math.pi * freq,
                               phase=phase)
    np.testing.assert_allclose(q[:, 0], exact, atol=1e-10)


def test_linear_newmark_second_order():
    M, C0, Kc, u, w, F = oscillator(**OSC)
    errors = []
    for dt in (0.02, 0.01):
        n = int(round(20.0 / dt))
        r = ref.newmark_contact_dense(M, C0, Kc, u, w, F, law="linear",
                                      f_levels=np.full(n + 1, OSC["f"]), dt=dt, q0=[1.0],
                                      v0=[-0.3], eta=OSC["eta"])
        errors.append(np.abs(r["q"][:, 0] - damped_closed_form(r["t"], 1.0, -0.3, **OSC)).max())
        # a_n is the equation of motion at t_n
        res = M @ r["a"].T + C0 @ r["v"].T + Kc @ r["q"].T + np.outer(u, r["s"]) - F[:, None]
        assert np.abs(res).max() < 1e-9
    slope = math.log2(errors[0] / errors[1])
    assert 1.95 < slope < 2.05, (errors, slope)
    assert errors[1] < 3e-4  # the period error (omega dt)^2 / 12 over about 4 periods


def test_time_varying_stiffness_newmark_against_event_located():
    """f(t) = 3 (1 + 0.3 cos 2t): event_located with f a callable, Newmark with the levels
    f(t_k); Newmark converges at second order only if level k enters step k."""
    M, C0, Kc, u, w, F = oscillator(**OSC)
    f_of = lambda t: OSC["f"] * (1.0 + 0.3 * np.cos(2.0 * t))  # noqa: E731
    t = np.linspace(0.0, 10.0, 101)
    q, _, _ = ref.event_located(M, C0, Kc, u, w, F, law="linear", f=f_of, eta=OSC["eta"],
                                q0=[1.0], v0=[-0.3], t_eval=t)
    errors = []
    for dt in (0.02, 0.01):
        n = int(round(10.0 / dt))
        r = ref.newmark_contact_dense(M, C0, Kc, u, w, F, law="linear",
                                      f_levels=f_of(dt * np.arange(n + 1)), dt=dt, q0=[1.0],
                                      v0=[-0.3], eta=OSC["eta"])
        errors.append(np.abs(r["q"][:: int(round(0.1 / dt)), 0] - q[:, 0]).max())
    assert 1.9 < math.log2(errors[0] / errors[1]) < 2.1, errors


# 2-DOF with the mesh between the masses, symmetric (u = w) so that f delta^2 / 2 is its energy
TWO = dict(M=np.diag([1.0, 2.0]), C0=np.zeros((2, 2)), Kc=np.array([[3.0, -0.5], [-0.5, 1.0]]),
           u=np.array([1.0, -1.0]), w=np.array([1.0, -1.0]), F=np.array([0.3, -0.1]))
F_MESH = 20.0


def energy(q, v):
    """Kinetic + springs (the mesh only while compressed) - work potential of F."""
    return (0.5 * v @ TWO["M"] @ v + 0.5 * q @ TWO["Kc"] @ q
            + ref.mesh_energy("one_sided", q, F_MESH, w=TWO["w"]) - TWO["F"] @ q)


def test_one_sided_energy_event_located():
    q0, v0 = np.zeros(2), np.array([1.0, -0.5])
    t = np.linspace(0.0, 30.0, 1501)
    q, v, events = ref.event_located(**TWO, law="one_sided", f=F_MESH, q0=q0, v0=v0, t_eval=t)
    kinds = [k for _, k in events]
    assert kinds.count("drive_contact") >= 8 and kinds.count("drive_separation") >= 8
    e = np.array([energy(a, b) for a, b in zip(q, v)])
    assert np.abs(e - e[0]).max() < 1e-9 * abs(e[0])
    # the separations are real: the mesh spends time open
    assert (q @ TWO["w"] < -1e-3).mean() > 0.3


def test_one_sided_energy_newmark():
    q0, v0 = np.zeros(2), np.array([1.0, -0.5])
    drifts = []
    for dt in (0.01, 0.005):
        n = int(round(30.0 / dt))
        r = ref.newmark_contact_dense(**TWO, law="one_sided", f_levels=np.full(n + 1, F_MESH),
                                      dt=dt, q0=q0, v0=v0)
        e = np.array([energy(a, b) for a, b in zip(r["q"], r["v"])])
        de = np.diff(e)
        same = r["piece"][1:] == r["piece"][:-1]
        # average acceleration conserves the energy of a linear piece exactly: the energy
        # changes only on the steps that cross a contact or separation
        assert np.abs(de[same]).max() < 1e-12
        assert (~same).sum() >= 16
        drifts.append(np.abs(e - e[0]).max() / abs(e[0]))
    assert drifts[0] < 5e-3 and drifts[1] < 0.5 * drifts[0], drifts


# the backlash pair with no load: free flight from the drive flank to the back flank
KS_FREE = dict(zeta=0.05, zeta_s=0.0, F_m=0.0, F_a=0.0, b=1.0)


def kelvin_voigt_from_touch(V, *, m=1.0, f=1.0, eta=0.0):
    """Mass m at delta = 0 closing at rate V > 0 on the no-tension spring f and damper eta
    (underdamped): the contact time, and the compression and rate at separation.

    In contact m x'' + eta x' + f x = 0, x(0) = 0, x'(0) = V; the force phi = f x + eta x'
    obeys the same equation, with phi(0) = eta V and phi'(0) = f V + eta x''(0)
    = (f - eta^2 / m) V, so phi = e^{-zeta wn t} (P cos wd t + Q sin wd t) with P = eta V,
    Q = (phi'(0) + zeta wn P) / wd, and the contact ends at the first zero of phi,
    wd tc = pi - atan2(P, Q) (in (pi/2, pi] for eta >= 0: the force vanishes while the flank
    is still compressed, before x returns to 0)."""
    wn = math.sqrt(f / m)
    z = eta / (2.0 * math.sqrt(f * m))
    wd = wn * math.sqrt(1.0 - z * z)
    P = eta * V
    Q = ((f - eta * eta / m) * V + z * wn * P) / wd
    tc = (math.pi - math.atan2(P, Q)) / wd
    e = math.exp(-z * wn * tc)
    x = V / wd * e * math.sin(wd * tc)
    xd = V * e * (math.cos(wd * tc) - z * wn / wd * math.sin(wd * tc))
    return tc, x, xd


def kelvin_voigt_from_onset(V, *, m=1.0, f=1.0, eta=0.0):
    """The same flank approached at rate V > 0 with no force on the way: the load starts
    where f delta + eta V = 0, at delta_on = -eta V / f (before the flank closes), with
    phi(0) = 0 and phi'(0) = f V + eta x''(0) = f V (x''(0) = -phi(0) / m = 0), so
    phi = (f V / wd) e^{-zeta wn t} sin(wd t) and the contact lasts exactly pi / wd. Returns
    delta_on, the contact time and the compression and rate at separation (x(t + pi / wd) =
    -e^{-zeta wn pi / wd} x(t) for every solution, so they are -E delta_on and -E V with
    E = e^{-zeta wn pi / wd})."""
    wn = math.sqrt(f / m)
    z = eta / (2.0 * math.sqrt(f * m))
    wd = wn * math.sqrt(1.0 - z * z)
    E = math.exp(-z * wn * math.pi / wd)
    d_on = -eta * V / f
    return d_on, math.pi / wd, -E * d_on, -E * V


@pytest.mark.parametrize("zeta", [0.0, 0.05])
def test_backlash_free_flight_and_contact_times(zeta):
    system = ref.ks_system(**dict(KS_FREE, zeta=zeta))
    V, b = 0.5, KS_FREE["b"]
    t = np.linspace(0.0, 12.0, 121)
    q, v, events = ref.event_located(**system, q0=[0.0], v0=[-V], t_eval=t)
    d_on, tc, x, xd = kelvin_voigt_from_onset(V, eta=2.0 * zeta)
    t1 = (b + d_on) / V            # gap crossed at speed V with no force, up to delta_b = d_on
    t2 = t1 + tc                   # back flank releases, compressed by x, opening at -xd
    # flies back from q = -b - x at speed -xd; the drive flank's load starts at
    # delta = -2 zeta (-xd) = -x: a flight of exactly b
    t3 = t2 + b / (-xd)
    kinds = [k for _, k in events]
    assert kinds[:3] == ["back_contact", "back_separation", "drive_contact"]
    np.testing.assert_allclose([e[0] for e in events[:3]], [t1, t2, t3], rtol=0, atol=1e-9)
    # straight-line flight in the gap
    gap = t < t1
    np.testing.assert_allclose(q[gap, 0], -V * t[gap], atol=1e-11)
    if zeta == 0.0:
        assert abs(x) < 1e-12 and abs(xd + V) < 1e-12  # elastic: back at speed V
    else:
        assert x > 0.0  # released while still compressed


def test_shallow_graze_contact_times():
    """A free orbit q = -1 - A cos t that dips 1e-3 into a stiff flank (A = 1.001): the
    entry time, contact duration and exit velocity of each shallow contact in closed form."""
    one = np.ones(1)
    f, A = 5.0, 1.001
    t = np.linspace(0.0, 14.0, 141)
    q, v, events = ref.event_located(np.eye(1), np.zeros((1, 1)), np.eye(1), one, one, [-1.0],
                                     law="one_sided", f=f, q0=[-1.0 - A], v0=[0.0],
                                     t_eval=t)
    kinds = [k for _, k in events]
    assert kinds == ["drive_contact", "drive_separation"] * 2
    t_in = math.acos(-1.0 / A)
    V = math.sqrt(A * A - 1.0)
    # in contact y = q + 1/(1 + f) oscillates at sqrt(1 + f), entering and leaving at q = 0
    wc = math.sqrt(1.0 + f)
    duration = 2.0 * math.atan2(V / wc, 1.0 / (1.0 + f)) / wc
    np.testing.assert_allclose([events[0][0], events[1][0]], [t_in, t_in + duration],
                               rtol=0, atol=1e-9)
    # elastic: the free orbit resumes from the exit, the arc from q = 0 back to q = 0 lasting
    # 2 t_in, so the contacts recur every 2 t_in + duration (not 2 pi)
    np.testing.assert_allclose(events[2][0] - events[0][0], 2.0 * t_in + duration, rtol=0,
                               atol=1e-8)


def test_backlash_free_flight_newmark():
    system = ref.ks_system(**KS_FREE)
    system.pop("load_amp")
    V, dt, b, eta = 0.3, 0.01, KS_FREE["b"], system["eta"]
    n = 600
    r = ref.newmark_contact_dense(**system, f_levels=np.ones(n + 1), dt=dt, q0=[0.0],
                                  v0=[-V])
    # no force in the gap: Newmark moves exactly in a straight line until the free state
    # q = -V t_k gives the back flank a compressive force, (V t_k - b) + eta V > 0
    k_on = int(np.argmax(r["s_b"] > 0.0))
    assert k_on == math.floor((b / V - eta) / dt) + 1
    np.testing.assert_allclose(r["q"][:k_on, 0], -V * r["t"][:k_on], atol=1e-13)
    assert np.all(r["piece"][:k_on] == ref.FREE) and r["piece"][k_on] == ref.BACK
    assert np.all(r["s"] == 0.0)
    # the damper engages before the flank closes: delta_b < 0 at the first loaded step
    assert -r["q"][k_on, 0] - b < 0.0


# the no-tension Kelvin-Voigt impact of a free mass on one flank (no other force)
KV = dict(m=1.5, f=4.0, eta=0.6)


def kv_system():
    one = np.ones(1)
    return dict(M=np.array([[KV["m"]]]), C0=np.zeros((1, 1)), Kc=np.zeros((1, 1)), u=one,
                w=one.copy(), F=np.zeros(1))


def kv_closed_form(t, V):
    """delta(t) of the impact from delta = 0 at rate V: the damped oscillation up to the
    release at tc, then flight at the release rate (no force: the flank stays free while
    f delta + eta delta' <= 0 although delta > 0)."""
    m, f, eta = KV["m"], KV["f"], KV["eta"]
    wn = math.sqrt(f / m)
    z = eta / (2.0 * math.sqrt(f * m))
    wd = wn * math.sqrt(1.0 - z * z)
    tc, x, xd = kelvin_voigt_from_touch(V, **KV)
    inside = V / wd * np.exp(-z * wn * t) * np.sin(wd * t)
    return np.where(t <= tc, inside, x + xd * (t - tc))


def test_kelvin_voigt_impact_force_based_release():
    """The damper engages only where f delta + eta delta' > 0: from delta = 0 at rate V the
    flank is loaded at once (force eta V), and the contact ends where the force reaches 0,
    at the closed-form tc, while delta > 0; after it the mass flies off with no load although
    still compressed. Approached from the open side, the load starts at delta = -eta V / f
    and lasts pi / wd. event_located to 1e-9, Newmark converging to it at second order."""
    V = 0.8
    tc, x, xd = kelvin_voigt_from_touch(V, **KV)
    assert x > 0.0 and xd < 0.0 and KV["f"] * x + KV["eta"] * xd == pytest.approx(0, abs=1e-14)
    T = 1.5 * tc
    t = np.linspace(0.0, T, 301)
    q, v, events = ref.event_located(**kv_system(), law="one_sided", f=KV["f"], eta=KV["eta"],
                                     q0=[0.0], v0=[V], t_eval=t)
    assert [k for _, k in events] == ["drive_separation"]
    assert abs(events[0][0] - tc) < 1e-9
    np.testing.assert_allclose(q[:, 0], kv_closed_form(t, V), rtol=0, atol=1e-10)
    after = t > tc
    # compressed for x / (-xd) after the release, yet free: the law gives 0 there
    still = after & (t < tc + x / (-xd))
    assert still.sum() > 10 and np.all(q[still, 0] > 0.0)
    loads = np.array([ref.law_loads("one_sided", a, b, KV["f"], w=np.ones(1), eta=KV["eta"])[0]
                      for a, b in zip(q, v)])
    assert np.all(loads[after] == 0.0) and np.all(loads[t < tc - 1e-6] > 0.0)

    # approached from the open side: the load starts before the flank closes
    d_on, tc_on, x_on, xd_on = kelvin_voigt_from_onset(V, **KV)
    L = 0.2
    q2, _, ev2 = ref.event_located(**kv_system(), law="one_sided", f=KV["f"], eta=KV["eta"],
                                   q0=[-L], v0=[V], t_eval=np.linspace(0.0, 1.0 + tc_on, 11))
    assert [k for _, k in ev2] == ["drive_contact", "drive_separation"]
    t_on = (L + d_on) / V
    np.testing.assert_allclose([e for e, _ in ev2], [t_on, t_on + tc_on], rtol=0, atol=1e-9)
    np.testing.assert_allclose(q2[-1, 0], x_on + xd_on * (1.0 + tc_on - t_on - tc_on),
                               rtol=0, atol=1e-10)

    # Newmark: the release step and the trajectory converge at second order
    t_errors, q_errors = [], []
    for dt in (0.004, 0.002, 0.001):
        n = int(round(T / dt))
        r = ref.newmark_contact_dense(**kv_system(), law="one_sided",
                                      f_levels=np.full(n + 1, KV["f"]), dt=dt, q0=[0.0],
                                      v0=[V], eta=KV["eta"])
        phi = KV["f"] * r["q"][:, 0] + KV["eta"] * r["v"][:, 0]
        np.testing.assert_array_equal(r["piece"] == ref.DRIVE, phi > 0.0)
        np.testing.assert_array_equal(r["s"], np.maximum(phi, 0.0))
        k = int(np.argmax(phi <= 0.0))  # first free step; phi changes sign once
        assert np.all(phi[:k] > 0.0) and np.all(phi[k:] <= 0.0)
        t_sep = r["t"][k - 1] + dt * phi[k - 1] / (phi[k - 1] - phi[k])
        t_errors.append(abs(t_sep - tc))
        q_errors.append(np.abs(r["q"][:, 0] - kv_closed_form(r["t"], V)).max())
    for e in (t_errors, q_errors):
        orders = [math.log2(e[i] / e[i + 1]) for i in range(2)]
        assert min(orders) > 1.8, (t_errors, q_errors)
    assert t_errors[-1] < 1e-5 and q_errors[-1] < 1e-6, (t_errors, q_errors)


def test_newmark_converges_to_event_located():
    """A forced 2-DOF run with 7 contact events. Observed: order 1.87 with eta = 0 and 2.00
    with eta = 0.05 (the law is continuous in the state for both: with eta > 0 the load
    starts and ends where f delta + eta delta' = 0, with no jump)."""
    sys2 = dict(TWO, C0=0.02 * TWO["Kc"], F=np.array([0.1, -0.1]))
    load = dict(load_dir=np.array([1.0, 0.0]))
    T, freq = 10.0, 0.4
    t = np.linspace(0.0, T, 1001)
    for eta, min_order in ((0.0, 1.8), (0.05, 1.8)):
        q, _, events = ref.event_located(**sys2, law="one_sided", f=F_MESH, eta=eta, **load,
                                         load_amp=1.0, load_freq=freq, q0=np.zeros(2),
                                         v0=np.zeros(2), t_eval=t)
        assert sum(k == "drive_separation" for _, k in events) >= 3
        errors = []
        for dt in (0.01, 0.0025):
            n = int(round(T / dt))
            g = np.cos(2 * math.pi * freq * dt * np.arange(n + 1))
            r = ref.newmark_contact_dense(**sys2, law="one_sided",
                                          f_levels=np.full(n + 1, F_MESH), dt=dt,
                                          q0=np.zeros(2), v0=np.zeros(2), eta=eta,
                                          g_levels=g, **load)
            errors.append(np.abs(r["q"][:: int(round(0.01 / dt))] - q).max())
        order = math.log(errors[0] / errors[1]) / math.log(4.0)
        assert order > min_order, (eta, errors, order)
        assert errors[1] < 1e-4


def test_law_loads():
    w = np.array([1.0, -1.0])
    wb = -w
    q, v = np.array([0.3, 0.1]), np.array([-1.0, 0.0])  # delta 0.2, delta' -1
    assert ref.law_loads("linear", q, v, 2.0, w=w, eta=0.1) == pytest.approx((0.3, 0.0))
    assert ref.law_loads("one_sided", q, v, 2.0, w=w, eta=0.1) == pytest.approx((0.3, 0.0))
    # the damping would pull: clipped to 0 while still compressed
    assert ref.law_loads("one_sided", q, v, 2.0, w=w, eta=1.0) == (0.0, 0.0)
    # closing fast while still open (delta -0.2, delta' 1): the damper force is compressive,
    # so the flank is loaded, s = 2 (-0.2) + 1 * 1 = 0.6; slower, it is free
    assert ref.law_loads("one_sided", -q, -v, 2.0, w=w, eta=1.0) == pytest.approx((0.6, 0.0))
    assert ref.law_loads("one_sided", -q, -v, 2.0, w=w, eta=0.3) == (0.0, 0.0)
    # the back flank likewise: delta_b = 0.2 - 0.25 < 0, delta_b' = 1, s_b = 2 (-0.05) + 0.5
    assert ref.law_loads("backlash", -q, v, 2.0, w=w, eta=0.5, w_b=wb,
                         clearance=0.25) == pytest.approx((0.0, 0.4))
    # back flank: delta_b = -0.2 - c, open; with q reversed it is compressed by 0.2 - c
    kw = dict(w=w, eta=0.0, w_b=wb, clearance=0.05)
    assert ref.law_loads("backlash", q, v, 2.0, **kw) == pytest.approx((0.4, 0.0))
    assert ref.law_loads("backlash", -q, v, 2.0, **kw) == pytest.approx((0.0, 0.3))


def separation_onset():
    """The lowest Omega where the always-in-contact mesh force of the KS case reaches 0: its
    amplitude F_a |1 + 2 i zeta Omega| |H(Omega)| (the force q + 2 zeta q' of the response
    F_a |H|, damping ratio zeta + zeta_s in contact) reaches its mean F_m (0.91192; the
    compression q alone, F_a |H| = F_m, would give 0.91249)."""
    from scipy.optimize import brentq
    c = ref.KS_CASE
    z = c["zeta"] + c["zeta_s"]
    gap = lambda W: (c["F_a"] * abs(1.0 + 2j * c["zeta"] * W)  # noqa: E731
                     / abs(1.0 - W * W + 2j * z * W) - c["F_m"])
    return brentq(gap, 0.5, 1.0)


KS_GRID = np.array([0.65, 0.75, 0.80, 0.85, 0.90, 0.95])


@pytest.mark.slow
def test_ks_sweep_hysteresis_and_jumps():
    """Coarse sweeps of the Kahraman-Singh case: the upward sweep stays on the
    always-in-contact branch up to 0.90 and jumps to the separating branch at 0.95, the
    downward sweep stays on the separating branch down to 0.80 and drops at 0.75 (the
    separating branch's basin shrinks towards its end: with 0.01 steps the downward sweep
    holds it down to 0.74, with these 0.05 steps it drops from 0.80 to 0.75)."""
    kw = dict(periods_settle=25, periods_measure=3, samples_per_period=32, rtol=1e-8,
              atol=1e-10)
    up = ref.ks_frequency_response(KS_GRID, direction="up", **kw)
    down = ref.ks_frequency_response(KS_GRID, direction="down", **kw)
    # in contact all along (q > 0, no events) on the linear branch
    assert np.all(up["min"][:5] > 0) and np.all(up["events"][:5] == 0)
    # and separating (two events a period) on the upper branch
    assert np.all(down["events"][2:] == 6) and np.all(down["min"][2:] < 0)
    assert np.all(down["events"][:2] == 0) and np.all(down["min"][:2] > 0)
    jumps = ref.jump_frequencies(KS_GRID, up["ptp"], down["ptp"])
    assert jumps["up_interval"] == (0.90, 0.95) and jumps["up_size"] > 0.1
    assert jumps["down_interval"] == (0.75, 0.80) and jumps["down_size"] > 0.4
    np.testing.assert_array_equal(jumps["band"], [0.80, 0.85, 0.90])
    assert 0.90 < separation_onset() < 0.95
    # outside the band both sweeps settle on the same orbit
    for i in (0, 5):
        assert abs(up["ptp"][i] - down["ptp"][i]) < 1e-3 * up["ptp"][i]


@pytest.mark.slow
def test_ks_sweep_fine_grid():
    """The jumps on a 0.01 grid: up between 0.91 and 0.92, where the always-in-contact mesh
    force first reaches 0 (separation onset), down between 0.73 and 0.74; the band holds
    every point between them. About 35 s."""
    grid = np.round(np.arange(0.68, 0.9601, 0.01), 2)
    kw = dict(rtol=1e-8, atol=1e-10)
    up = ref.ks_frequency_response(grid, direction="up", **kw)
    down = ref.ks_frequency_response(grid, direction="down", **kw)
    jumps = ref.jump_frequencies(grid, up["ptp"], down["ptp"])
    assert jumps["up_interval"] == (0.91, 0.92)
    assert jumps["down_interval"] == (0.73, 0.74)
    np.testing.assert_allclose(jumps["band"], np.round(np.arange(0.74, 0.9101, 0.01), 2))
    lo, hi = jumps["up_interval"]
    assert lo < separation_onset() < hi
