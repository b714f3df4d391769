"""Plain numpy reference integrators for the benchmarks and the tests.

:func:`newmark_dense` is the textbook Newmark-beta recursion on the (q, v, a) state with a
dense ``np.linalg.solve`` of ``(A + f_{n+1} Kt) q_{n+1} = rhs`` at every step: the same
equations and the same outputs as :func:`wormjax._integrate.newmark.integrate` (history of the kept
DOFs and observables every k-th step, running peak / max / min / RMS / mean after a settle
time, final state), written the way one would without JAX. The fluctuation is evaluated
once for all steps up front, so the loop measures the integrator, not the f(t) calls.
"""

from __future__ import annotations

import numpy as np


def system_arrays(system):
    """numpy copies of a :class:`wormjax._model.system.LinearSystem`'s arrays."""
    return {
        "M": np.asarray(system.M), "C": np.asarray(system.C), "Kc": np.asarray(system.Kc),
        "u": np.asarray(system.kt_force), "w": np.asarray(system.kt_deflection),
        "F": np.asarray(system.F),
    }


def fluctuation_values(system, n_steps: int, dt: float):
    """f(k dt) for k = 0..n_steps (one vectorised call)."""
    import jax

    k = np.arange(n_steps + 1, dtype=np.float64)
    phase = k * (dt * float(system.mesh_frequency))
    return np.asarray(jax.vmap(system.fluctuation)(phase))


def newmark_dense(
    M, C, Kc, u, w, F, f_values, *, dt, q0, v0, gamma=0.5, beta=0.25,
    dofs=None, observables=None, every=1, settle_step=0, history=True,
    load_direction=None, load_values=None, velocities=False, accelerations=False,
):
    """Newmark (gamma, beta) with a dense solve per step; returns a dict of numpy arrays.

    f_values: (n_steps + 1,) f at t_k = k dt. observables: None or (matrix (m, n), ref (m,),
    scaled (m,) bools). load_values: (n_steps + 1,) g(t_k) for the optional load g(t) F_dir.
    Keys: t, q, v, a (histories of the kept DOFs; v, a where asked), y (observables), peak, max, min, rms, mean
    (over samples k >= settle_step, channels = kept DOFs then observables), q_end, v_end,
    a_end.
    """
    n = M.shape[0]
    n_steps = len(f_values) - 1
    dofs = np.arange(n) if dofs is None else np.asarray(dofs)
    if observables is None:
        O, ref, scaled = np.zeros((0, n)), np.zeros(0), np.zeros(0, dtype=bool)
    else:
        O, ref, scaled = (np.asarray(x) for x in observables)
        scaled = scaled.astype(bool)
    Fd = np.zeros(n) if load_direction is None else np.asarray(load_direction)
    g = np.zeros(n_steps + 1) if load_values is None else np.asarray(load_values)
    a0, a1, a2 = 1.0 / (beta * dt**2), gamma / (beta * dt), 1.0 / (beta * dt)
    a3, a4, a5 = 1.0 / (2.0 * beta) - 1.0, gamma / beta - 1.0, dt * (gamma / (2.0 * beta) - 1.0)
    A = a0 * M + a1 * C + Kc
    Kt = np.outer(u, w)

    q = np.array(q0, dtype=np.float64)
    v = np.array(v0, dtype=np.float64)
    a = np.linalg.solve(M, F + g[0] * Fd - C @ v - (Kc + f_values[0] * Kt) @ q)

    def channels(q, f):
        y = O @ q - ref
        return np.concatenate([q[dofs], np.where(scaled, y * f, y)])

    m = len(dofs) + O.shape[0]
    peak, hi, lo = np.zeros(m), np.full(m, -np.inf), np.full(m, np.inf)
    sq, total = np.zeros(m), np.zeros(m)
    t_hist, q_hist, v_hist, a_hist, y_hist = [], [], [], [], []

    def record(k, q, v, a, f):
        nonlocal peak, hi, lo, sq, total
        y = channels(q, f)
        if k >= settle_step:
            peak = np.maximum(peak, np.abs(y))
            hi = np.maximum(hi, y)
            lo = np.minimum(lo, y)
            sq += y * y
            total += y
        if history and k % every == 0:
            t_hist.append(k * dt)
            q_hist.append(q[dofs].copy())
            if velocities:
                v_hist.append(v[dofs].copy())
            if accelerations:
                a_hist.append(a[dofs].copy())
            y_hist.append(y[len(dofs):].copy())

    record(0, q, v, a, f_values[0])
    for k in range(1, n_steps + 1):
        f = f_values[k]
        rhs = F + g[k] * Fd + M @ (a0 * q + a2 * v + a3 * a) + C @ (a1 * q + a4 * v + a5 * a)
        q_new = np.linalg.solve(A + f * Kt, rhs)
        a_new = a0 * (q_new - q) - a2 * v - a3 * a
        v = v + dt * ((1.0 - gamma) * a + gamma * a_new)
        q, a = q_new, a_new
        record(k, q, v, a, f)
    count = n_steps + 1 - settle_step
    return {
        "t": np.asarray(t_hist), "q": np.asarray(q_hist), "v": np.asarray(v_hist),
        "a": np.asarray(a_hist), "y": np.asarray(y_hist),
        "peak": peak, "max": hi, "min": lo, "rms": np.sqrt(sq / count), "mean": total / count,
        "q_end": q, "v_end": v, "a_end": a,
    }
