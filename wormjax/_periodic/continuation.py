"""The periodic orbit of a drive with a contact law followed over its speed: pseudo-arclength
continuation, folds, stability, and the brute-force up/down sweep that checks it.

The parameter lambda sets the mesh frequency, ``f_mesh = frequency_per_unit * lambda``
(for the 14-DOF drive lambda is the worm speed in rpm and ``frequency_per_unit`` =
worm_starts / 60; for a generic :class:`wormjax._model.system.LinearSystem` lambda is the mesh
frequency itself, factor 1). Every point takes the same N steps per mesh period, so the
step is ``dt = 1 / (f_mesh N)`` and the period map of :mod:`wormjax._periodic.shooting` is a function
of lambda through dt and the phase of f(t). The unknowns are the orbit's start in the
shooting coordinates (y, drift) and lambda, X = (y, drift, lambda), with

    R(y, drift; lambda) = S P(z_s + S^-1 Q y) - S z_s - Q y - U drift = 0

(:func:`wormjax._periodic.shooting.shoot`: S the scaling (q, dt v), Q, U the elastic basis and rigid
motions of :func:`wormjax._periodic.orbit.orbit_coordinates`, z_s the static state). P is the map
over one mesh period, or over k for a branch of subharmonic orbits (``periods=k``).

- **Tangent**: the null vector of the (2n, 2n + 1) Jacobian [dR/dx, dR/dlambda] (forward
  mode through the period: the product of the steps' Jacobians on their active pieces;
  through dt and the mesh phase for lambda), from the bordered system with the previous
  tangent, oriented so that det [J; t] keeps the sign it has at the first point (tangent
  towards ``stop``): the orientation a regular branch keeps through its folds and across
  the corners of the piecewise-affine map, where the next tangent can turn by more than
  90 degrees. Where no step down to ``ds_min`` converges, the tangent of the piece just past
  the last point is tried once. Lengths are measured in ``xi = (y / y_ref, lambda / l_ref)``
  (the drift left out): y_ref the vibration of the first orbit, l_ref the parameter range,
  so a step ds is a fraction of the range or of the first vibration.
- **Predictor** X + ds t; **corrector** Newton on R = 0 with the arclength condition
  ``t . W (X - X_prev) = ds``. The map is piecewise affine, so Newton ends in one step once
  the pieces visited settle; where it does not converge in ``newton_iterations`` the step
  is halved (down to ``ds_min``), and after an easy step (at most 3 iterations) it grows by
  1.5 up to ``ds_max``. The last point lands on ``stop`` (lambda fixed in place of the
  arclength condition).
- **Folds**: a sign change of the tangent's lambda component between neighbouring points;
  the fold's lambda is the vertex of the parabola lambda(s) through the three points about it.
- **Stability**: the Floquet multipliers of dP/dz at each point with the rigid pair
  deflated (:func:`wormjax._periodic.stability.elastic_map`), by numpy's eigvals; stable where the
  radius is at most 1 + MARGINAL_TOL.

The residual, its Jacobian and the elastic map come from one compiled function with lambda
traced: the continuation's steps never recompile. The brute-force check
(:func:`sweep_up_down`) runs ordinary time stepping: at each lambda of a grid, up and then
down, ``periods`` mesh periods from the previous lambda's final state.

Example:
    >>> import numpy as np, jax.numpy as jnp, wormjax
    >>> from wormjax._model import contact
    >>> from wormjax._periodic import continuation
    >>> from wormjax._model import fluctuation
    >>> law = contact.Contact(damping=jnp.asarray(0.0), back_force=jnp.zeros(1),
    ...                       back_deflection=jnp.zeros(1), clearance=jnp.asarray(0.0))
    >>> f = fluctuation.Harmonic(1.0, jnp.array([0.1]), jnp.array([0.0]))
    >>> sys = wormjax._model.system.from_matrices(np.eye(1), 0.1 * np.eye(1), np.zeros((1, 1)),
    ...                                    np.eye(1), np.ones(1), f, contact=law)
    >>> b = continuation.follow(sys, 0.05, 0.06, steps=64)
    >>> bool(np.all(b.residual < 1e-8)), bool(b.values[-1] == 0.06)
    (True, True)
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from wormjax import _checks
from wormjax._periodic import shooting as _shooting
from wormjax._periodic import stability as _stability
from wormjax._model import statics as _statics
from wormjax._periodic import orbit as _orbit
from wormjax._integrate import step as _step

__all__ = ["Branch", "UpDownSweep", "check_branch_options", "follow", "jumps", "period_stats", "sweep_up_down"]

# A corrected point is accepted below this relative residual |R| / |y| (as shooting's).
ACCEPT_RESIDUAL = _shooting.ACCEPT_RESIDUAL
# Newton stops below this: on the piecewise-affine map it reaches round-off (about 1e-13)
# in one step once the pieces visited settle.
NEWTON_RESIDUAL = 1e-11


@dataclasses.dataclass(frozen=True)
class Branch:
    """A branch of periodic orbits over the parameter (numpy arrays, one entry per point).

    values: lambda at each point, in the order of the branch (not monotone past a fold).
    mesh_frequency: f_mesh (Hz) at each point. states: (k, 2n) the orbit's start z0 = (q, v).
    drift: (k, r) the rigid motion gained per period (r = 2, or 0 without a rigid mode).
    residual: |R| / |y| at each point. radius: Floquet radius (rigid pair deflated).
    stable: radius <= 1 + MARGINAL_TOL. tangent: the lambda component of the unit tangent
    (in the scaled coordinates; its sign changes at a fold). iterations: Newton iterations
    of each point's corrector. folds: list of dicts (index: the point before the sign
    change, value: the fold's lambda, between: the two points' lambdas, kind "fold").
    steps: steps per mesh period N. periods: the orbits' length in mesh periods.
    complete: the branch reached ``stop``; message: why it ended. settings: how it was
    computed.
    """

    values: np.ndarray
    mesh_frequency: np.ndarray
    states: np.ndarray
    drift: np.ndarray
    residual: np.ndarray
    radius: np.ndarray
    stable: np.ndarray
    tangent: np.ndarray
    iterations: np.ndarray
    folds: list
    steps: int
    periods: int
    complete: bool
    message: str
    settings: dict

    @property
    def dt(self) -> np.ndarray:
        """The step (s) at each point, 1 / (f_mesh N)."""
        return 1.0 / (self.mesh_frequency * self.steps)


@dataclasses.dataclass(frozen=True)
class UpDownSweep:
    """The brute-force sweep of :func:`sweep_up_down` (numpy arrays).

    values: the increasing grid of lambda. up, down: (k, 2n) the state at the start of the
    last period recorded at each lambda, going up and going down. up_final, down_final:
    the state after that period (the next lambda's start). periods: mesh periods per lambda.
    """

    values: np.ndarray
    up: np.ndarray
    down: np.ndarray
    up_final: np.ndarray
    down_final: np.ndarray
    periods: int


def _system_at(system, lam, frequency_per_unit):
    return dataclasses.replace(system, mesh_frequency=frequency_per_unit * lam)


def _coordinates(system, lam, frequency_per_unit, steps):
    """(system at lambda, dt, scale, Q, U, scaled static state) of the residual."""
    sys_l = _system_at(system, lam, frequency_per_unit)
    dt = 1.0 / (sys_l.mesh_frequency * steps)
    scale, Q, U = _orbit.orbit_coordinates(sys_l, dt)
    n = system.M.shape[0]
    U = jnp.zeros((2 * n, 0)) if U is None else U
    z_ref = jnp.concatenate([_statics.static_solution(sys_l), jnp.zeros(n)]) * scale
    return sys_l, dt, scale, Q, U, z_ref


def _period_map(system, lam, z_s, *, frequency_per_unit, steps, periods, gamma, beta):
    """S P(z_s / S) at lambda: ``periods`` mesh periods of N steps from the scaled state z_s."""
    sys_l = _system_at(system, lam, frequency_per_unit)
    dt = 1.0 / (sys_l.mesh_frequency * steps)
    op = _step.build(sys_l, dt, gamma, beta)
    xs = _step.inputs(sys_l, op, dt, 0, periods * steps)
    n = system.M.shape[0]
    scale = jnp.concatenate([jnp.ones(n), jnp.full(n, dt)])
    return _shooting.advance(op, z_s / scale, xs) * scale


@functools.partial(jax.jit, static_argnames=("frequency_per_unit", "steps", "periods", "gamma", "beta"))
def _residual_parts(system, X, *, frequency_per_unit, steps, periods, gamma, beta):
    """At X = (y, drift, lambda): the residual R (2n,), its Jacobian (2n, 2n + 1), the
    elastic period map (for the multipliers) and the orbit's start z0 (unscaled)."""
    n = system.M.shape[0]
    lam = X[-1]
    sys_l, dt, scale, Q, U, z_ref = _coordinates(system, lam, frequency_per_unit, steps)
    k = U.shape[1]
    y, drift = X[: 2 * n - k], X[2 * n - k: 2 * n]

    def start(lam_):
        _, _, _, Q_, U_, z_ref_ = _coordinates(system, lam_, frequency_per_unit, steps)
        return z_ref_ + Q_ @ y, U_ @ drift

    (z_s, rigid), (dz_s, drigid) = jax.jvp(start, (lam,), (jnp.ones_like(lam),))
    G = functools.partial(_period_map, system, frequency_per_unit=frequency_per_unit, steps=steps,
                          periods=periods, gamma=gamma, beta=beta)
    image = G(lam, z_s)
    # One forward pass with 2n + 1 tangents: the period map's Jacobian and its lambda-derivative.
    Psi, G_lam = jax.jacfwd(lambda zz, ll: G(ll, zz), argnums=(0, 1))(z_s, lam)
    R = image - z_s - rigid
    R_lam = G_lam + Psi @ dz_s - dz_s - drigid
    J = jnp.concatenate([(Psi - jnp.eye(2 * n)) @ Q, -U, R_lam[:, None]], axis=1)
    return R, J, _stability.elastic_map(sys_l, Psi), z_s / scale


@functools.partial(jax.jit, static_argnames=("frequency_per_unit", "steps"))
def _start_coordinates(system, z, lam, *, frequency_per_unit, steps):
    """(y, drift = 0) of a state z at lambda."""
    _, _, scale, Q, U, z_ref = _coordinates(system, lam, frequency_per_unit, steps)
    return jnp.concatenate([Q.T @ (z * scale - z_ref), jnp.zeros(U.shape[1])])


def _checked_range(start, stop):
    start, stop = _checks.number("start", start), _checks.number("stop", stop)
    if not (np.isfinite(start) and np.isfinite(stop) and start > 0.0 and stop > 0.0 and stop != start):
        raise ValueError(f"the branch needs start, stop > 0 and apart, got start = {start!r}, stop = {stop!r}")
    return float(start), float(stop)


def check_branch_options(periods, accept_residual) -> None:
    """Raise ValueError, naming the argument and its value, unless ``periods`` is an integer
    >= 1 and ``accept_residual`` lies in (0, 1) (the options of :func:`follow`)."""
    if not _checks.is_integer(periods) or periods < 1:
        raise ValueError(f"periods must be an integer >= 1, got {periods!r}")
    if not (np.isfinite(accept_residual) and 0.0 < accept_residual < 1.0):
        raise ValueError(f"accept_residual must be in (0, 1), got {accept_residual!r}")


def follow(system, start: float, stop: float, *, steps: int, frequency_per_unit: float = 1.0,
           z_start=None, gamma: float = 0.5, beta: float = 0.25, ds: float = 0.02, ds_min: float = 1e-5,
           ds_max: float = 0.1, max_points: int = 400, newton_iterations: int = 8, periods: int = 1,
           accept_residual: float = ACCEPT_RESIDUAL, progress=None) -> Branch:
    """The branch of periodic orbits of a system with a contact law from ``start`` to ``stop``.

    Args:
        system: a :class:`wormjax._model.system.LinearSystem` with a contact law (its own mesh
            frequency is ignored; lambda sets it).
        start, stop: the parameter range (> 0); the branch sets out from ``start`` towards
            ``stop``, downwards where stop < start.
        steps: N, steps per mesh period at every point (dt = 1 / (f_mesh N)).
        periods: k, the orbits' length in mesh periods (k > 1: a subharmonic branch).
        frequency_per_unit: f_mesh / lambda (Hz per unit of lambda; 1 when lambda is f_mesh).
        z_start: (2n,) the start of Newton's iteration at ``start`` (default the linear
            mesh's orbit there); the first point is the orbit Newton reaches from it.
        gamma, beta: Newmark parameters.
        ds, ds_min, ds_max: first, smallest and largest arclength step in the scaled
            coordinates of the module docstring (fractions of the range / first vibration).
        max_points: the most points on the branch. newton_iterations: per corrector.
        accept_residual: the relative residual |R| / |y| below which a corrected point is
            taken once Newton's steps stop shrinking or run out. Where the orbit has many
            impacts the map's pieces are finer than Newton's last steps and it cycles between
            them a little above round-off (1e-7 to 1e-6 on the backlash drive's two-period
            branch below 448 rpm, docs/model.md section 10); a larger value follows such a
            branch, each point's residual reported in the :class:`Branch`.
        progress: callable(fraction of the way from start to stop, points, max_points) or None.

    Returns:
        A :class:`Branch`.
    """
    start, stop = _checked_range(start, stop)
    if not _checks.is_integer(steps) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    check_branch_options(periods, accept_residual)
    if system.contact is None:
        raise ValueError("follow needs a system with a contact law (contact = one_sided or backlash); the "
                         "linear mesh's orbit is one linear solve per speed (wormjax._design.speed.speed_response)")
    if not (0.0 < ds_min <= ds <= ds_max):
        raise ValueError(f"need 0 < ds_min <= ds <= ds_max, got ds_min = {ds_min!r}, ds = {ds!r}, "
                         f"ds_max = {ds_max!r}")
    opts = dict(frequency_per_unit=float(frequency_per_unit), steps=int(steps), gamma=float(gamma),
                beta=float(beta))
    parts = functools.partial(_residual_parts, system, periods=int(periods), **opts)
    n2 = 2 * system.M.shape[0]
    if z_start is None:
        linear = _orbit.periodic_orbit(_shooting.linear_system(_system_at(system, jnp.asarray(start),
                                                                           frequency_per_unit)),
                                        gamma=gamma, beta=beta, steps_per_period=int(steps))
        z_start = linear.z0
    x0 = _start_coordinates(system, jnp.asarray(z_start, dtype=jnp.float64), jnp.asarray(start),
                            frequency_per_unit=opts["frequency_per_unit"], steps=opts["steps"])
    X = np.concatenate([np.asarray(x0), [start]])

    k = _rigid_count(system)

    def evaluate(X):
        R, J, E, z0 = parts(jnp.asarray(X))
        return np.asarray(R), np.asarray(J), E, np.asarray(z0)

    def relative(R, X, y_size):
        # relative to the vibration about the static state, as shooting's residual
        return float(np.linalg.norm(R) / max(np.linalg.norm(X[:n2 - k]), y_size * 1e-6, 1e-300))

    def correct(X, extra_row, extra_value, y_size):
        """Newton on [R; extra_row . X - extra_value] = 0; (X, parts, iterations) or None."""
        last = None   # (X, dX, |b|, cut) of the previous Newton step
        best = None   # (relative residual, X, parts) of the best point evaluated
        evaluations = 0
        while evaluations < 2 * newton_iterations:
            R, J, E, z0 = evaluate(X)
            evaluations += 1
            if not (np.all(np.isfinite(R)) and np.all(np.isfinite(J))):
                return None
            b = np.concatenate([R, [extra_row @ X - extra_value]])
            rel = relative(R, X, y_size)
            if best is None or rel < best[0]:
                best = (rel, X, (R, J, E, z0))
            if rel < NEWTON_RESIDUAL or (rel < accept_residual and last is not None
                                         and np.linalg.norm(last[1][:n2 - k]) < 1e-10 * np.linalg.norm(X[:n2 - k])):
                return X, (R, J, E, z0), evaluations - 1
            size = np.linalg.norm(b)
            # Backtracking: near a corner of the piecewise-affine map a full Newton step can
            # cycle between pieces; a step that does not lower |R| is cut to 1/2, then 1/4.
            if last is not None and size >= last[2] and last[3] > 0.25:
                X_prev, dX, size_prev, cut = last
                last = (X_prev, dX, size_prev, 0.5 * cut)
                X = X_prev - 0.5 * cut * dX
                continue
            dX = np.linalg.solve(np.vstack([J, extra_row[None, :]]), b)
            last = (X, dX, size, 1.0)
            X = X - dX
        # out of iterations: the best point evaluated (every iterate meets the linear
        # arclength condition), if its residual is small enough
        if best[0] < accept_residual:
            return best[1], best[2], evaluations
        return None

    # The first point: Newton at lambda = start.
    e_lam = np.zeros(n2 + 1)
    e_lam[-1] = 1.0
    first = correct(X, e_lam, start, 1.0)
    if first is None:   # far from the start: shooting's longer Newton iteration
        sys0 = _system_at(system, jnp.asarray(start), frequency_per_unit)
        shot = _shooting.shoot(sys0, 1.0 / (sys0.mesh_frequency * steps), jnp.asarray(z_start, dtype=jnp.float64),
                               gamma=gamma, beta=beta, steps=int(steps), periods=int(periods), iterations=60)
        X = np.concatenate([np.asarray(_start_coordinates(system, shot.orbit.z0, jnp.asarray(start),
                                                          frequency_per_unit=opts["frequency_per_unit"],
                                                          steps=opts["steps"]))[: n2 - k],
                            np.asarray(shot.orbit.drift)[:k], [start]])
        first = correct(X, e_lam, start, 1.0)
    if first is None:
        raise RuntimeError(f"Newton shooting found no periodic orbit at the start {start:g} from z_start "
                           f"(pass the state of a run that has settled there)")
    X, here, its = first
    y_ref = max(float(np.linalg.norm(X[: n2 - k])), 1e-300)
    sense = 1.0 if stop > start else -1.0
    span = abs(stop - start)
    weights = np.concatenate([np.full(n2 - k, 1.0 / y_ref), np.zeros(k), [1.0 / span]])
    W2 = weights**2

    def null_direction(J, previous):
        A = np.vstack([J, (W2 * previous)[None, :]])
        t = np.linalg.solve(A, np.concatenate([np.zeros(n2), [1.0]]))
        return t / np.sqrt(np.sum(W2 * t * t))

    def orientation(J, t):
        return np.linalg.slogdet(np.vstack([J, t[None, :]]))[0]

    def tangent(J, previous):
        # Oriented so that det [J; t] keeps its sign: along a regular branch it does, through
        # its folds and across the corners of the piecewise-affine map alike, where the
        # previous tangent can be more than 90 degrees from the next one.
        t = null_direction(J, previous)
        return t if orientation(J, t) == sign else -t

    t = null_direction(here[1], e_lam / weights[-1])
    t = t if sense * t[-1] >= 0.0 else -t
    sign = orientation(here[1], t)
    points = [(X, here, its, t)]
    message, complete, past_corner = "", False, False
    step = float(ds)
    while True:
        if len(points) >= max_points:
            message = f"stopped after max_points = {max_points} points at {X[-1]:.6g}"
            break
        if progress is not None:
            progress(min(1.0, max(0.0, (X[-1] - start) / (stop - start))), len(points), max_points)
        X_pred = X + step * t
        landing = sense * t[-1] > 0.0 and sense * (X_pred[-1] - stop) >= 0.0
        if landing:   # the last point: on stop, from the predictor scaled to reach it
            X_pred = X + (stop - X[-1]) / t[-1] * t
            result = correct(X_pred, e_lam, stop, y_ref)
        else:
            result = correct(X_pred, W2 * t, W2 @ (t * X) + step, y_ref)
        if result is None:
            step *= 0.5
            if step < ds_min and not past_corner and len(points) > 1:
                # At a corner the tangent of the last point's piece can miss the branch
                # ahead; the tangent of the piece just past it is tried once instead.
                probe = evaluate(X + 8.0 * ds_min * t)[1]
                t = tangent(probe, t)
                past_corner, step = True, float(ds)
                continue
            if step < ds_min:
                message = f"no converged point within ds_min = {ds_min:g} after {X[-1]:.6g}"
                break
            continue
        X_new, here, its = result
        t_new = tangent(here[1], X_new - X)
        # A tangent that turns sharply may mean a jump to another part of the branch: retry
        # with a shorter step (not below 8 ds_min: at a corner of the piecewise-affine branch
        # the turn is real).
        if np.sum(W2 * t_new * t) < 0.5 and step > 8.0 * ds_min:
            step *= 0.5
            continue
        X, t, past_corner = X_new, t_new, False
        points.append((X, here, its, t))
        if landing:
            complete, message = True, f"reached stop = {stop:g}"
            break
        if sense * (X[-1] - start) < -0.5 * span * step:
            message = f"the branch turned back {'below' if sense > 0 else 'above'} start = {start:g}"
            break
        if its <= 2:
            step = min(ds_max, 1.5 * step)
    return _branch(system, points, k, opts, complete, message,
                   dict(start=start, stop=stop, ds=ds, ds_min=ds_min, ds_max=ds_max, max_points=max_points,
                        newton_iterations=newton_iterations, y_ref=y_ref, periods=int(periods),
                        accept_residual=float(accept_residual), **opts))


def _rigid_count(system) -> int:
    return 0 if system.rigid_pivot is None else 2


def _branch(system, points, k, opts, complete, message, settings) -> Branch:
    values = np.array([p[0][-1] for p in points])
    n2 = 2 * system.M.shape[0]
    residual, radius = [], []
    for X, (R, _, E, _), _, _ in points:
        residual.append(np.linalg.norm(R) / max(np.linalg.norm(X[: n2 - k]), 1e-300))
        radius.append(float(np.max(np.abs(np.linalg.eigvals(np.asarray(E))))))
    radius = np.array(radius)
    tangent = np.array([p[3][-1] for p in points])
    # the tangent's lambda component in the scaled coordinates
    tangent = tangent / abs(settings["stop"] - settings["start"])
    folds = []
    for i in range(len(points) - 1):
        if np.sign(tangent[i]) != np.sign(tangent[i + 1]) and tangent[i] != 0.0:
            folds.append(dict(index=i, value=_fold_value(points, values, i), between=(values[i], values[i + 1]),
                              kind="fold"))
    return Branch(
        values=values, mesh_frequency=values * opts["frequency_per_unit"],
        states=np.stack([p[1][3] for p in points]), drift=np.stack([p[0][n2 - k: n2] for p in points]),
        residual=np.array(residual), radius=radius, stable=radius <= 1.0 + _orbit.MARGINAL_TOL,
        tangent=tangent, iterations=np.array([p[2] for p in points]), folds=folds, steps=opts["steps"],
        periods=settings["periods"], complete=complete, message=message, settings=settings)


def _fold_value(points, values, i) -> float:
    """The vertex of the parabola lambda(s) through the points about the sign change."""
    lo = max(0, i - 1) if i + 2 >= len(points) else i
    idx = [lo, lo + 1, lo + 2] if lo + 2 < len(points) else [i, i + 1]
    if len(idx) < 3:
        return float(0.5 * (values[i] + values[i + 1]))
    # arclength along the chord in the scaled coordinates of the states (plus lambda)
    xs = [points[j][0] for j in idx]
    s = np.concatenate([[0.0], np.cumsum([np.linalg.norm(xs[j + 1][:-1] - xs[j][:-1]) for j in range(2)])])
    s = s / max(s[-1], 1e-300)
    a, b, c = np.polyfit(s, values[idx], 2)
    if a == 0.0:
        return float(values[i])
    vertex = -b / (2 * a)
    inside = min(s) <= vertex <= max(s)
    lam = c - b * b / (4 * a) if inside else (values[i] if abs(values[i]) > 0 else values[i + 1])
    extreme = max(values[idx]) if a < 0 else min(values[idx])
    return float(lam if inside else extreme)


@functools.partial(jax.jit, static_argnames=("frequency_per_unit", "steps", "periods", "gamma", "beta"))
def _period_response(system, lam, z, obs, *, frequency_per_unit, steps, periods, gamma, beta):
    sys_l = _system_at(system, lam, frequency_per_unit)
    dt = 1.0 / (sys_l.mesh_frequency * steps)
    op = _step.build(sys_l, dt, gamma, beta)
    n2 = 2 * system.M.shape[0]
    # Ordinary steps from z (a stable "orbit" so that no stat is masked).
    orbit = _orbit.PeriodicOrbit(z0=z, drift=jnp.zeros(2), elastic=jnp.zeros((1, 1)), radius=jnp.asarray(0.0),
                                  dt=dt, op=op, steps=periods * steps)
    out = _orbit.orbit_response(sys_l, orbit, obs)
    return out.stats, jnp.concatenate([out.final.q, out.final.v])[:n2]


def period_stats(system, value, z, *, steps: int, frequency_per_unit: float = 1.0, obs=None,
                 gamma: float = 0.5, beta: float = 0.25, periods: int = 1):
    """The reductions of ``periods`` mesh periods of ordinary time stepping from a state.

    Args:
        system: the system (with its contact law). value: lambda. z: (2n,) the state at the
            period's start. steps: N. frequency_per_unit: f_mesh / lambda.
        obs: :class:`wormjax._integrate.response.Observables` reduced beside the DOFs, or None.
        gamma, beta: Newmark parameters. periods: k mesh periods (a subharmonic orbit's).

    Returns:
        (stats, z_end): the :class:`wormjax._integrate.newmark.Stats` of the k N samples and the state
        after them.
    """
    return _period_response(system, jnp.asarray(float(value)), jnp.asarray(z, dtype=jnp.float64), obs,
                            frequency_per_unit=float(frequency_per_unit), steps=int(steps), periods=int(periods),
                            gamma=float(gamma), beta=float(beta))


@functools.partial(jax.jit, static_argnames=("frequency_per_unit", "steps", "periods", "gamma", "beta"))
def _stepped(system, lam, z, *, frequency_per_unit, steps, periods, gamma, beta):
    sys_l = _system_at(system, lam, frequency_per_unit)
    dt = 1.0 / (sys_l.mesh_frequency * steps)
    return _shooting.warm_up(sys_l, dt, z, gamma=gamma, beta=beta, steps=steps, periods=periods)


def sweep_up_down(system, values, *, steps: int, periods: int, frequency_per_unit: float = 1.0, z_start=None,
                  gamma: float = 0.5, beta: float = 0.25, progress=None) -> UpDownSweep:
    """The brute-force check of a branch: ordinary time stepping up and then down the grid.

    At each lambda of the increasing grid ``values`` the drive runs ``periods`` mesh periods
    (N steps each, as the branch) from the previous lambda's final state; the sweep up starts
    from ``z_start`` (default the linear mesh's orbit at the first lambda), the sweep down
    from the sweep up's final state.

    Args:
        system: the system with its contact law. values: increasing lambdas (> 0).
        steps: N. periods: mesh periods per lambda (>= 1); the last is the one recorded.
        frequency_per_unit, gamma, beta: as :func:`follow`.
        progress: callable(fraction, done, total) or None.

    Returns:
        An :class:`UpDownSweep` (read its periods with :func:`period_stats`).
    """
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.size == 0 or not np.all(np.isfinite(values)) or np.any(values <= 0.0) or np.any(np.diff(values) <= 0.0):
        raise ValueError(f"values must be increasing and > 0, got {values.tolist()}")
    if not _checks.is_integer(periods) or periods < 1:
        raise ValueError(f"periods must be an integer >= 1, got {periods!r}")
    opts = dict(frequency_per_unit=float(frequency_per_unit), steps=int(steps), gamma=float(gamma),
                beta=float(beta))
    if z_start is None:
        z_start = _orbit.periodic_orbit(
            _shooting.linear_system(_system_at(system, jnp.asarray(values[0]), frequency_per_unit)),
            gamma=gamma, beta=beta, steps_per_period=int(steps)).z0
    z = jnp.asarray(z_start, dtype=jnp.float64)
    n2 = z.shape[0]
    out = {d: (np.empty((values.size, n2)), np.empty((values.size, n2))) for d in ("up", "down")}
    total, done = 2 * values.size, 0
    for direction, order in (("up", range(values.size)), ("down", range(values.size - 1, -1, -1))):
        for i in order:
            lam = jnp.asarray(values[i])
            if periods > 1:
                z = _stepped(system, lam, z, periods=int(periods) - 1, **opts)
            out[direction][0][i] = np.asarray(z)
            z = _stepped(system, lam, z, periods=1, **opts)
            out[direction][1][i] = np.asarray(z)
            done += 1
            if progress is not None:
                progress(done / total, done, total)
    return UpDownSweep(values=values, up=out["up"][0], down=out["down"][0], up_final=out["up"][1],
                       down_final=out["down"][1], periods=int(periods))


def jumps(values, up, down, *, band_tol: float = 0.1, scatter_factor: float = 3.0) -> dict:
    """Where the brute-force sweeps jump, and their hysteresis band.

    Each sweep records the last period at each value, so where the two sweeps follow the
    same branch they still differ a little (their scatter: the median of
    |up - down| / max(|up|, |down|) where that is at most band_tol). They part where they differ by more
    than band_tol and by more than scatter_factor times that scatter; a jump is reported
    only where they part.

    Args:
        values: (k,) increasing lambdas. up, down: (k,) a response (e.g. a peak) of the
            sweep up and the sweep down at them.
        band_tol: the least relative difference |up - down| / max(|up|, |down|) of the band.
        scatter_factor: how many times their scatter the sweeps must part by.

    Returns:
        dict: up, down: the midpoints of each sweep's largest change between neighbours
        (its jump), None where the sweeps part nowhere; up_interval, down_interval: those
        grid intervals (or None); band: the lambdas where the sweeps part (empty: no
        hysteresis on this grid); scatter: the relative scatter.
    """
    values, up, down = (np.asarray(a, dtype=np.float64) for a in (values, up, down))
    scale = np.maximum(np.abs(up), np.abs(down))
    with np.errstate(invalid="ignore", divide="ignore"):
        relative = np.abs(up - down) / scale
    # the scatter from the values where the sweeps agree within band_tol, so that a wide
    # hysteresis band does not count as scatter
    agree = relative[np.isfinite(relative) & (relative <= band_tol)]
    scatter = float(np.median(agree)) if agree.size else 0.0
    parted = relative > max(band_tol, scatter_factor * scatter)
    result = {"band": [float(v) for v in values[parted]], "scatter": scatter}
    for name, r in (("up", up), ("down", down)):
        if r.size < 2 or not np.any(parted):
            result[name], result[name + "_interval"] = None, None
            continue
        i = int(np.nanargmax(np.abs(np.diff(r))))
        result[name] = float(0.5 * (values[i] + values[i + 1]))
        result[name + "_interval"] = (float(values[i]), float(values[i + 1]))
    return result
