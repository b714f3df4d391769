"""One trajectory of the paper preset: wormjax against the other ways of integrating it.

All cases integrate ``M q'' + C q' + (Kc + f(t) Kt) q = F`` of
``wormjax.assemble(wormjax.paper_preset()).system`` from the static equilibrium at f(0),
at rest, and keep the running peaks of the channels (no history):

- ``wormjax``: ``simulate(params, t_end=2, history=False, floquet=False)`` jitted as a
  function of mu, at the default dt (5e-6 s, 400 000 steps); compile time apart.
- ``numpy``: :func:`benchmarks.baselines.newmark_dense`, a dense solve per step.
- ``numba``: the same loop under ``@njit`` (``np.linalg.solve`` per step inside numba).
- ``ross``: ``ross.utils.newmark`` fed the same matrices through its callback
  ``func(step) -> (M, C, K(t_step), RHS)`` (it takes a time-varying K). It starts from
  rest at zero, so it integrates the deviation ``x = q - q0`` from the static state at
  f(0) with ``RHS = F - K(t) q0`` (exactly the same problem: ``a(0) = 0`` there).
- ``solve_ivp``: the first-order system with a stiff (Radau) and a non-stiff (DOP853)
  method; the tolerance is tightened until the peak amplitudes on the horizon change by
  less than 1e-6 (relative) from one tolerance to the next.
- ``diffrax`` (optional): the same first-order system with Tsit5 at that tolerance.

The slow baselines run on shorter horizons and are normalised to steps/s (for the
adaptive solvers: simulated seconds per wall second divided by the default dt, i.e. the
Newmark steps per second they are equivalent to). Each rate is the best of a few repeats.
"""

from __future__ import annotations

import math
import pathlib
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import wormjax  # noqa: E402
from benchmarks import baselines  # noqa: E402
from wormjax._defaults import DT as DEFAULT_DT  # noqa: E402


# ----------------------------------------------------------------------------- shared helpers


def paper():
    """(params, assembly) of the paper preset."""
    params = wormjax.paper_preset()
    return params, wormjax.assemble(params)


def best_of(fn, k):
    """Best wall time (s) of k calls of fn (fn must block until its result is ready)."""
    best = math.inf
    out = None
    for _ in range(max(1, k)):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def side_by_side(calls: dict, rounds: int) -> dict:
    """Best wall time (s) of each callable (blocking on its result) over ``rounds`` rounds
    that call them in turn, so that all see the same machine (a shared machine's speed
    drifts between blocks of calls)."""
    best = dict.fromkeys(calls, math.inf)
    for _ in range(max(1, rounds)):
        for name, call in calls.items():
            best[name] = min(best[name], best_of(call, 1)[0])
    return best


def peak_function(params, t_end, dt=DEFAULT_DT, *, name="theta_gx", settle_time=None, chunk_steps=None):
    """mu -> peak amplitude of ``name`` from ``simulate(history=False, floquet=False)``."""
    settle = min(0.5, t_end / 2) if settle_time is None else settle_time

    def f(mu):
        r = wormjax.simulate(params.replace(mu=mu), t_end=t_end, dt=dt, history=False,
                             floquet=False, settle_time=settle, chunk_steps=chunk_steps)
        return r.peak(name)
    return f


def compile_and_time(fn, *args, repeats=3):
    """(compiled fn, compile s, best run s, output) of ``jax.jit(fn)`` at args."""
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - start
    run_s, out = best_of(lambda: jax.block_until_ready(compiled(*args)), repeats)
    return compiled, compile_s, run_s, out


def drive_arrays(params, assembly):
    """numpy arrays of the drive: system matrices, q0 (static at f(0)), observables."""
    system = assembly.system
    arrays = baselines.system_arrays(system)
    f0 = float(system.fluctuation(jnp.asarray(0.0)))
    q0 = np.asarray(wormjax._model.statics.static_solution(system, f0))
    static = np.asarray(wormjax.static_equilibrium(assembly))
    obs = wormjax._response.drive.drive_observables(params, assembly, static)
    return dict(arrays=arrays, q0=q0, static=static,
                obs=(np.asarray(obs.matrix), np.asarray(obs.ref), np.asarray(obs.scaled, dtype=bool)),
                contact_ratio=getattr(system.fluctuation, "contact_ratio", None),
                mesh_frequency=float(system.mesh_frequency), system=system)


def numpy_fluctuation(system):
    """A numpy f(t) (vectorised): closed form for the rectangular shape, else a fine table."""
    shape = system.fluctuation
    fm = float(system.mesh_frequency)
    if isinstance(shape, wormjax._model.fluctuation.Rectangular):
        eps = float(shape.contact_ratio)
        n = math.floor(eps)
        duty = eps - n
        return lambda t: np.where(np.mod(np.asarray(t) * fm, 1.0) < duty, n + 1.0, float(n))
    s = np.linspace(0.0, 1.0, 8193)
    table = np.asarray(jax.vmap(shape)(jnp.asarray(s)))
    return lambda t: np.interp(np.mod(np.asarray(t) * fm, 1.0), s, table)


# ----------------------------------------------------------------------------- cases


def case_wormjax(params, t_end, dt=DEFAULT_DT, repeats=3):
    fn = peak_function(params, t_end, dt)
    _, compile_s, run_s, peak = compile_and_time(fn, jnp.asarray(params.mu), repeats=repeats)
    n = max(1, math.ceil(t_end / dt - 1e-9))
    return dict(steps=n, compile_s=compile_s, run_s=run_s, steps_per_s=n / run_s,
                peak_theta_gx=float(peak))


def case_numpy(d, n_steps, dt=DEFAULT_DT, repeats=2):
    f_values = baselines.fluctuation_values(d["system"], n_steps, dt)

    def go():
        return baselines.newmark_dense(**d["arrays"], f_values=f_values, dt=dt, q0=d["q0"],
                                       v0=np.zeros(len(d["q0"])), history=False,
                                       observables=d["obs"])
    run_s, _ = best_of(go, repeats)
    return dict(steps=n_steps, compile_s=0.0, run_s=run_s, steps_per_s=n_steps / run_s)


_NUMBA = {}


def _numba_loop():
    if "loop" in _NUMBA:
        return _NUMBA["loop"]
    from numba import njit

    @njit(cache=True)
    def loop(M, C, Kc, Kt, F, f_values, dt, gamma, beta, q0, v0, O, ref, scaled, settle):
        n = M.shape[0]
        a0, a1, a2 = 1.0 / (beta * dt**2), gamma / (beta * dt), 1.0 / (beta * dt)
        a3, a4, a5 = 1.0 / (2.0 * beta) - 1.0, gamma / beta - 1.0, dt * (gamma / (2.0 * beta) - 1.0)
        A = a0 * M + a1 * C + Kc
        q = q0.copy()
        v = v0.copy()
        a = np.linalg.solve(M, F - C @ v - (Kc + f_values[0] * Kt) @ q)
        m = n + O.shape[0]
        peak = np.zeros(m)
        hi = np.full(m, -np.inf)
        lo = np.full(m, np.inf)
        sq = np.zeros(m)
        tot = np.zeros(m)
        for k in range(1, len(f_values)):
            f = f_values[k]
            rhs = F + M @ (a0 * q + a2 * v + a3 * a) + C @ (a1 * q + a4 * v + a5 * a)
            q_new = np.linalg.solve(A + f * Kt, rhs)
            a_new = a0 * (q_new - q) - a2 * v - a3 * a
            v = v + dt * ((1.0 - gamma) * a + gamma * a_new)
            q = q_new
            a = a_new
            if k >= settle:
                yo = O @ q - ref
                for i in range(m):
                    if i < n:
                        y = q[i]
                    else:
                        y = yo[i - n] * f if scaled[i - n] else yo[i - n]
                    peak[i] = max(peak[i], abs(y))
                    hi[i] = max(hi[i], y)
                    lo[i] = min(lo[i], y)
                    sq[i] += y * y
                    tot[i] += y
        return q, peak

    _NUMBA["loop"] = loop
    return loop


def case_numba(d, n_steps, dt=DEFAULT_DT, repeats=2):
    loop = _numba_loop()
    x = d["arrays"]
    f_values = baselines.fluctuation_values(d["system"], n_steps, dt)
    Kt = np.outer(x["u"], x["w"])
    O, ref, scaled = d["obs"]
    args = (x["M"], x["C"], x["Kc"], Kt, x["F"])
    rest = (dt, 0.5, 0.25, d["q0"], np.zeros(len(d["q0"])), O, ref, scaled, 0)
    start = time.perf_counter()
    loop(*args, f_values[:3], *rest)
    compile_s = time.perf_counter() - start
    run_s, out = best_of(lambda: loop(*args, f_values, *rest), repeats)
    return dict(steps=n_steps, compile_s=compile_s, run_s=run_s, steps_per_s=n_steps / run_s)


def case_ross(d, n_steps, dt=DEFAULT_DT, repeats=2):
    try:
        from ross.utils import newmark as ross_newmark
    except Exception as exc:  # pragma: no cover - optional dependency
        return dict(skipped=f"ross not importable: {exc!r}")
    x = d["arrays"]
    M, C, Kc, F = x["M"], x["C"], x["Kc"], x["F"]
    Kt = np.outer(x["u"], x["w"])
    t = np.arange(n_steps + 1) * dt
    f = numpy_fluctuation(d["system"])(t)
    q0 = d["q0"]
    Ktq0 = Kt @ q0
    rhs0 = F - Kc @ q0

    def func(step, **state):
        return M, C, Kc + f[step] * Kt, rhs0 - f[step] * Ktq0

    ross_newmark(func, t[:3], M.shape[0])   # numba compile of its helper
    start = time.perf_counter()
    ross_newmark(func, t[:3], M.shape[0])
    tiny = time.perf_counter() - start
    run_s, y = best_of(lambda: ross_newmark(func, t, M.shape[0]), repeats)
    return dict(steps=n_steps, compile_s=0.0, run_s=run_s, steps_per_s=n_steps / run_s,
                note="ross.utils.newmark takes K(t) per step through its callback; it starts "
                     "at rest at zero, so the deviation from the static state at f(0) is "
                     "integrated (RHS = F - K(t) q0); its per-step Newton loop with "
                     "tol=1e-6 on the force residual converges in one solve (linear system)",
                q_final=(y[-1] + q0).tolist(), first_call_s=tiny)


class _TimeLimit(Exception):
    pass


def _first_order(d):
    x = d["arrays"]
    M, C, Kc = x["M"], x["C"], x["Kc"]
    Minv = np.linalg.inv(M)
    MiC, MiK, MiKt, MiF = Minv @ C, Minv @ Kc, Minv @ np.outer(x["u"], x["w"]), Minv @ x["F"]
    return MiC, MiK, MiKt, MiF


def relative_difference(peaks, ref):
    """max over DOFs of |peaks - ref| / ref, over the DOFs whose peak is above 1e-6 of the
    largest (the others do not move on the horizon)."""
    peaks, ref = np.asarray(peaks), np.asarray(ref)
    moving = np.abs(ref) > 1e-6 * np.max(np.abs(ref))
    return float(np.max(np.abs(peaks[moving] - ref[moving]) / np.abs(ref[moving])))


def _peaks(q, static):
    return np.max(np.abs(q - static[None, :]), axis=0)


def case_solve_ivp(d, horizon, *, method, rtols=(1e-5, 1e-7, 1e-9, 1e-11), dt=DEFAULT_DT,
                   limit_s=40.0, match=1e-6):
    """Tighten rtol until the peaks change by < match; returns the figures of the last run."""
    from scipy.integrate import solve_ivp

    MiC, MiK, MiKt, MiF = _first_order(d)
    fnp = numpy_fluctuation(d["system"])
    n = MiK.shape[0]
    n_steps = max(1, round(horizon / dt))
    t_eval = np.arange(n_steps + 1) * dt
    z0 = np.concatenate([d["q0"], np.zeros(n)])
    qscale = max(float(np.max(np.abs(d["q0"]))), 1e-12)
    tries = []
    prev = None
    deadline = time.perf_counter() + limit_s
    for rtol in rtols:
        def rhs(t, z):
            if time.perf_counter() > deadline:
                raise _TimeLimit
            q, v = z[:n], z[n:]
            f = float(fnp(t))
            return np.concatenate([v, MiF - MiC @ v - MiK @ q - f * (MiKt @ q)])

        jac_c = np.block([[np.zeros((n, n)), np.eye(n)], [-MiK, -MiC]])

        def jac(t, z):
            J = jac_c.copy()
            J[n:, :n] -= float(fnp(t)) * MiKt
            return J

        kw = dict(jac=jac) if method in ("Radau", "BDF", "LSODA") else {}
        start = time.perf_counter()
        try:
            sol = solve_ivp(rhs, (0.0, t_eval[-1]), z0, method=method, t_eval=t_eval, rtol=rtol,
                            atol=rtol * qscale * 1e-2, **kw)
        except _TimeLimit:
            tries.append(dict(rtol=rtol, timed_out=True))
            break
        wall = time.perf_counter() - start
        peaks = _peaks(sol.y[:n].T, d["static"])
        change = None if prev is None else relative_difference(peaks, prev)
        tries.append(dict(rtol=rtol, run_s=wall, nfev=int(sol.nfev),
                          change_from_previous=change))
        tries[-1]["peaks"] = peaks
        prev = peaks
        if change is not None and change < match:
            break
    done = [t for t in tries if "run_s" in t]
    result = dict(method=method, horizon_s=t_eval[-1], equivalent_newmark_steps=n_steps,
                  tries=[{k: v for k, v in t.items() if k != "peaks"} for t in tries])
    if not done:
        result["skipped"] = f"no tolerance finished within {limit_s:g} s"
        return result
    last = done[-1]
    matched = last.get("change_from_previous") is not None and last["change_from_previous"] < match
    result.update(rtol=last["rtol"], matched=matched, run_s=last["run_s"], compile_s=0.0,
                  steps_per_s=n_steps / last["run_s"], peaks=last["peaks"].tolist(),
                  note=f"horizon {t_eval[-1]:g} s, normalised to Newmark steps of dt={dt:g} s per second"
                       + ("" if matched else f"; peaks did not settle to {match:g} within the time limit"))
    return result


def case_diffrax(d, horizon, rtol, *, dt=DEFAULT_DT, repeats=2):
    try:
        import diffrax
    except Exception as exc:  # pragma: no cover - optional dependency
        return dict(skipped=f"diffrax not importable: {exc!r}")
    MiC, MiK, MiKt, MiF = (jnp.asarray(a) for a in _first_order(d))
    system = d["system"]
    n = MiK.shape[0]
    n_steps = max(1, round(horizon / dt))
    ts = jnp.arange(n_steps + 1) * dt
    qscale = max(float(np.max(np.abs(d["q0"]))), 1e-12)

    def vf(t, z, args):
        q, v = z[:n], z[n:]
        f = system.fluctuation(t * system.mesh_frequency)
        return jnp.concatenate([v, MiF - MiC @ v - MiK @ q - f * (MiKt @ q)])

    def solve(z0):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(vf), diffrax.Tsit5(), t0=0.0, t1=ts[-1], dt0=1e-7, y0=z0,
            saveat=diffrax.SaveAt(ts=ts),
            stepsize_controller=diffrax.PIDController(rtol=rtol, atol=rtol * qscale * 1e-2),
            max_steps=2_000_000)
        return sol.ys[:, :n], sol.stats["num_steps"]

    z0 = jnp.concatenate([jnp.asarray(d["q0"]), jnp.zeros(n)])
    try:
        _, compile_s, run_s, (q, steps) = compile_and_time(solve, z0, repeats=repeats)
    except Exception as exc:  # pragma: no cover
        return dict(skipped=f"diffrax failed: {exc!r}"[:300])
    peaks = _peaks(np.asarray(q), d["static"])
    return dict(method="Tsit5", rtol=rtol, horizon_s=float(ts[-1]), compile_s=compile_s, run_s=run_s,
                steps_per_s=n_steps / run_s, solver_steps=int(steps), peaks=peaks.tolist(),
                note=f"horizon {float(ts[-1]):g} s, normalised to Newmark steps of dt={dt:g} s per second")


def wormjax_peaks(params, horizon, dt=DEFAULT_DT):
    """Peaks of every DOF's vibration on a short horizon (settle 0), for accuracy checks."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = wormjax.simulate(params, t_end=horizon, dt=dt, history=False, floquet=False, settle_time=0.0)
    return np.array([float(r.peak(n)) for n in wormjax.DOF_NAMES])


def run(quick: bool = False, sizes: dict | None = None) -> dict:
    """All cases side by side; ``sizes`` overrides the horizons (used by the smoke test)."""
    s = dict(t_end=0.2 if quick else 2.0, numpy_steps=1_000 if quick else 10_000,
             numba_steps=20_000 if quick else 200_000, ross_steps=1_000 if quick else 10_000,
             ivp_horizon=0.035 if quick else 0.045, ivp_limit=5.0 if quick else 40.0,
             repeats=2 if quick else 3)
    s.update(sizes or {})
    params, assembly = paper()
    d = drive_arrays(params, assembly)
    out = {"sizes": s, "dt": DEFAULT_DT}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out["wormjax"] = case_wormjax(params, s["t_end"], repeats=s["repeats"])
        out["numpy"] = case_numpy(d, s["numpy_steps"], repeats=2)
        try:
            out["numba"] = case_numba(d, s["numba_steps"], repeats=2)
        except ImportError as exc:
            out["numba"] = dict(skipped=f"numba not importable: {exc!r}")
        out["ross"] = case_ross(d, s["ross_steps"], repeats=2)
        ref = wormjax_peaks(params, s["ivp_horizon"])
        for method in (("DOP853",) if quick else ("DOP853", "Radau")):
            r = case_solve_ivp(d, s["ivp_horizon"], method=method, limit_s=s["ivp_limit"])
            if "peaks" in r:
                r["max_rel_diff_vs_wormjax_newmark"] = relative_difference(r["peaks"], ref)
            out[f"solve_ivp_{method}"] = r
        if quick:
            out["solve_ivp_Radau"] = dict(skipped="not run in --quick (time budget)")
        rtol = out["solve_ivp_DOP853"].get("rtol", 1e-9)
        r = (dict(skipped="not run in --quick (time budget)") if quick
             else case_diffrax(d, s["ivp_horizon"], rtol))
        if "peaks" in r:
            r["max_rel_diff_vs_wormjax_newmark"] = relative_difference(r["peaks"], ref)
        out["diffrax_Tsit5"] = r
    w = out["wormjax"]["steps_per_s"]
    for key, r in out.items():
        if isinstance(r, dict) and "steps_per_s" in r and key != "wormjax":
            r["wormjax_ratio"] = w / r["steps_per_s"]
    return out


if __name__ == "__main__":
    import json
    import wormjax._app.output
    print(json.dumps(wormjax._app.output.to_jsonable(run(quick="--quick" in sys.argv)), indent=1))
