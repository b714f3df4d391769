"""Plain numpy references for the drive tests, written from the equations and not from
wormjax's operators: null vectors by SVD, the static state, Newmark-beta in its
acceleration (effective-mass) form, the monodromy on (q, v) and its elastic radius with
the rigid-body mode deflated through the quotient by its invariant subspace, the power
mean of a smooth peak, and the textbook worm-gear efficiencies."""

from __future__ import annotations

import math

import jax
import numpy as np


def arrays(system):
    """numpy M, C, Kc, Kt, F of a LinearSystem."""
    return (np.asarray(system.M), np.asarray(system.C), np.asarray(system.Kc),
            np.outer(np.asarray(system.kt_force), np.asarray(system.kt_deflection)),
            np.asarray(system.F))


def power_mean(y, p):
    """``(mean |y|^p)^(1/p)``, scaled by max |y| so that |y|^p does not underflow."""
    top = np.abs(np.asarray(y)).max()
    return top * np.mean((np.abs(np.asarray(y)) / top) ** p) ** (1.0 / p)


def fluctuation_values(system, n_steps, dt):
    """f(k dt), k = 0 .. n_steps."""
    phase = np.arange(n_steps + 1, dtype=np.float64) * (dt * float(system.mesh_frequency))
    return np.asarray(jax.vmap(system.fluctuation)(phase))


def null_vectors(K):
    """(r, l): right and left singular vectors of the smallest singular value of K."""
    U, _, Vt = np.linalg.svd(K)
    return Vt[-1], U[:, -1]


def static_state(K, F, M, *, rigid=True):
    """q with K q = F; where K is singular (rigid=True) the one with l^T M q = 0."""
    if not rigid:
        return np.linalg.solve(K, F)
    r, l = null_vectors(K)
    q = np.linalg.lstsq(K, F, rcond=None)[0]
    return q - r * (l @ M @ q) / (l @ M @ r)


def rigid_projector(K, M):
    """I - r (M l)^T / ((M l) . r): removes the rigid-body component of a displacement."""
    r, l = null_vectors(K)
    m = M.T @ l
    return np.eye(K.shape[0]) - np.outer(r, m) / (m @ r)


def newmark(M, C, Kc, Kt, F, f_values, dt, q0, v0, *, gamma=0.5, beta=0.25):
    """Newmark-beta in acceleration form from (q0, v0) (n,) or (n, m); the acceleration is
    rebuilt from the equation of motion at t = 0. Returns the histories q, v (N+1, n[, m])."""
    q, v = np.array(q0, dtype=np.float64), np.array(v0, dtype=np.float64)
    load = F if q.ndim == 1 else F[:, None]
    a = np.linalg.solve(M, load - C @ v - (Kc + f_values[0] * Kt) @ q)
    qs, vs = [q], [v]
    for f in f_values[1:]:
        K = Kc + f * Kt
        q_pred = q + dt * v + (0.5 - beta) * dt**2 * a
        v_pred = v + (1.0 - gamma) * dt * a
        a = np.linalg.solve(M + gamma * dt * C + beta * dt**2 * K, load - C @ v_pred - K @ q_pred)
        q = q_pred + beta * dt**2 * a
        v = v_pred + gamma * dt * a
        qs.append(q)
        vs.append(v)
    return np.asarray(qs), np.asarray(vs)


def steps_per_period(system, dt):
    period = 1.0 / float(system.mesh_frequency)
    steps = max(1, int(round(period / dt)))
    return steps, period / steps


def monodromy_qv(system, dt, *, gamma=0.5, beta=0.25):
    """(2n, 2n) map of (q, v) over one mesh period of the unloaded system, and the dt used."""
    M, C, Kc, Kt, _ = arrays(system)
    n = M.shape[0]
    steps, dt = steps_per_period(system, dt)
    f = fluctuation_values(system, steps, dt)
    eye = np.eye(2 * n)
    q, v = newmark(M, C, Kc, Kt, np.zeros(n), f, dt, eye[:n], eye[n:], gamma=gamma, beta=beta)
    return np.vstack([q[-1], v[-1]]), dt


def elastic_radius(Phi, dt, rigid_mode=None):
    """Largest |multiplier| of the (q, v) monodromy; with a rigid mode r, of the map induced
    on the quotient by its invariant subspace span{(r, 0), (0, r)} (coordinates of an
    orthonormal basis of the orthogonal complement)."""
    n = Phi.shape[0] // 2
    scale = np.concatenate([np.ones(n), np.full(n, dt)])
    P = Phi * scale[:, None] / scale[None, :]   # (q, dt v): entries of one order
    if rigid_mode is None:
        return float(np.max(np.abs(np.linalg.eigvals(P))))
    U = np.zeros((2 * n, 2))
    U[:n, 0] = rigid_mode
    U[n:, 1] = rigid_mode
    Q, _ = np.linalg.qr(U, mode="complete")
    U, V = Q[:, :2], Q[:, 2:]
    leak = np.abs(V.T @ P @ U).max() / np.abs(P).max()
    assert leak < 1e-9, f"span{{(r, 0), (0, r)}} is not invariant (leak {leak:.2e})"
    return float(np.max(np.abs(np.linalg.eigvals(V.T @ P @ V))))


def floquet_radius(system, dt, *, gamma=0.5, beta=0.25):
    """Elastic Floquet radius of a system (rigid mode from the SVD of K at the mean of f)."""
    Phi, dt_used = monodromy_qv(system, dt, gamma=gamma, beta=beta)
    rigid = None
    if system.rigid_pivot is not None:
        M, C, Kc, Kt, _ = arrays(system)
        rigid, _ = null_vectors(Kc + float(system.fluctuation.mean()) * Kt)
    return elastic_radius(Phi, dt_used, rigid)


def drive_run(params, *, t_end, dt, settle_time, gamma=0.5, beta=0.25):
    """A run of the drive from rest in the static state at f(0): the vibration about the
    static state at the mean of f (rigid-body component removed) and the normal load f k_wg d . q over the samples
    k >= ceil(settle_time / dt). Returns a dict of numpy arrays."""
    import wormjax

    a = wormjax.assemble(params)
    M, C, Kc, Kt, F = arrays(a.system)
    n_steps = max(1, math.ceil(t_end / dt - 1e-9))
    f = fluctuation_values(a.system, n_steps, dt)
    static = static_state(Kc + float(a.mean_fluctuation) * Kt, F, M)
    q0 = static_state(Kc + f[0] * Kt, F, M)
    q, _ = newmark(M, C, Kc, Kt, F, f, dt, q0, np.zeros_like(q0), gamma=gamma, beta=beta)
    k = math.ceil(settle_time / dt - 1e-9)
    k_wg = float(params.k_w) * float(params.k_g) / (float(params.k_w) + float(params.k_g))
    d = np.asarray(a.deflection_vector)
    P = rigid_projector(Kc + float(a.mean_fluctuation) * Kt, M)
    return dict(vib=(q[k:] - static) @ P.T, F_n=f[k:] * k_wg * (q[k:] @ d), static=static, q=q)


def worm_efficiency(params):
    """(cos phi - mu tan lambda) / (cos phi + mu cot lambda): worm driving."""
    c, t, mu = math.cos(float(params.pressure_angle)), math.tan(float(params.lead_angle)), float(params.mu)
    return (c - mu * t) / (c + mu / t)


def wheel_efficiency(params):
    """(cos phi - mu cot lambda) / (cos phi + mu tan lambda): wheel driving (<= 0: self-locking)."""
    c, t, mu = math.cos(float(params.pressure_angle)), math.tan(float(params.lead_angle)), float(params.mu)
    return (c - mu / t) / (c + mu * t)
