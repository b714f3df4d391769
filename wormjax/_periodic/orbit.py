"""The periodic steady state of the discretised system: the operating state of the drive.

Under the constant load and the T-periodic mesh stiffness, the Newmark steps of one mesh
period compose into the affine period map ``z -> Phi z + c`` (:mod:`wormjax.period`). Its
fixed point is the T-periodic orbit that the time stepping itself converges to, not an
approximation of it: ``(I - Phi) z0 = c``.

The drive turns freely, so the orbit is fixed only up to a rigid motion: the rigid-body
mode r spans the invariant subspace ``{(a r, b r)}`` of Phi. The orbit is taken with
``l^T M q0 = l^T M v0 = 0`` (l the left null vector of the stiffness), solving the square
system

    [(I - Phi) Q, U] [y; drift] = c,        z0 = Q y,

with U = blockdiag(r, r) and Q an orthonormal basis of {l^T M q = l^T M v = 0}: the orbit
closes up to ``U drift`` (the rigid rotation and velocity it gains per period, round-off
and the mesh damper's coupling to the rotation), which no reported vibration contains
(:func:`wormjax._model.statics.rigid_projector`). The system is solved in the scaled state
(q, dt v), whose entries are of one order.

Derivatives go through the implicit function theorem in forward and reverse mode alike:
the solve is ``jax.lax.custom_linear_solve`` (:func:`wormjax._linalg.solve`), whose tangent
and cotangent are one solve each with the matrix or its transpose, never the solver's
elimination steps. Where the drive has no operating state (Floquet radius > 1) every
statistic is NaN and so is each of its derivatives (:func:`nan_unless`).

Example:
    >>> import numpy as np, wormjax
    >>> from wormjax._periodic import orbit as orbits
    >>> sys = wormjax._model.system.from_matrices(np.eye(1), 0.5 * np.eye(1), 4.0 * np.eye(1),
    ...                                    np.zeros((1, 1)), np.ones(1))
    >>> orbit = orbits.periodic_orbit(sys, steps_per_period=100)
    >>> round(float(orbit.z0[0]), 6)   # a constant load: the static deflection 1 / 4
    0.25
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from wormjax import _checks
from wormjax import _defaults
from wormjax import _linalg
from wormjax._integrate import newmark as _newmark
from wormjax._integrate import response as _response
from wormjax._periodic import period as _period
from wormjax._periodic import stability as _stability
from wormjax._model import statics as _statics
from wormjax._integrate import step as _step

__all__ = ["MARGINAL_TOL", "PeriodicOrbit", "closure", "nan_unless", "orbit_coordinates", "orbit_radius",
           "orbit_response", "orbit_stats", "periodic_orbit", "resolve_steps"]


@dataclasses.dataclass(frozen=True)
class PeriodicOrbit:
    """The T-periodic orbit of the discretised system (a pytree).

    z0: (2n,) the state (q, v) at t = 0 (m, rad; m/s, rad/s). drift: (2,) the rigid
    rotation (times r) and rigid velocity it gains per period (zeros without a
    rigid-body mode). elastic: the period map on the elastic vibration in (q, dt v)
    (:func:`wormjax._periodic.stability.elastic_map`; its eigenvalues are the Floquet multipliers);
    radius: their largest modulus (> 1: no operating state, the orbit is unstable), by
    :func:`wormjax._periodic.stability.power_radius` (no eigenvalue routine inside vmap). dt: the
    step (s), ``T / steps``; steps: steps per period (static). op: the step operator of dt.
    levels: the period's :class:`wormjax._periodic.period.TwoLevel` (step matrices and their
    squarings) where f is piecewise constant, else None; :func:`orbit_stats` reuses it.
    """

    z0: jax.Array
    drift: jax.Array
    elastic: jax.Array
    radius: jax.Array
    dt: jax.Array
    op: _step.StepOperator
    steps: int = 0
    levels: _period.TwoLevel | None = None


jax.tree_util.register_dataclass(
    PeriodicOrbit, data_fields=["z0", "drift", "elastic", "radius", "dt", "op", "levels"],
    meta_fields=["steps"])


def orbit_coordinates(system, dt):
    """The coordinates the orbit is solved in (module docstring).

    Args:
        system: the system. dt: the step (s).

    Returns:
        (scale, Q, U): the state scaling (1 for q, dt for v), the (2n, 2n - 2) basis Q of
        ``{l^T M q = l^T M v = 0}`` and the (2n, 2) rigid motions U of the scaled state;
        Q = I and U = None without a rigid-body mode.
    """
    n = system.M.shape[0]
    scale = jnp.concatenate([jnp.ones(n), jnp.full(n, dt)])
    modes = _statics.rigid_mode(system)
    if modes is None:
        return scale, jnp.eye(2 * n), None
    r, l = modes
    Qh = _statics.complement_basis(system.M.T @ l, system.rigid_pivot)
    zero_q, zero_v = jnp.zeros((n, n - 1)), jnp.zeros(n)
    Q = jnp.block([[Qh, zero_q], [zero_q, Qh]])
    U = jnp.stack([jnp.concatenate([r, zero_v]), jnp.concatenate([zero_v, dt * r])], axis=1)
    return scale, Q, U


@functools.partial(jax.jit, static_argnames=("gamma", "beta", "steps"))
def _orbit(system, dt, gamma, beta, steps):
    n = system.M.shape[0]
    op = _step.build(system, dt, gamma, beta)
    levels = _period.two_level(system, op, dt, steps) if _period.has_two_levels(system) else None
    if levels is not None:
        Phi, c = _period.two_level_map(levels, steps)
    else:
        Phi, c = _period.period_map(system, op, dt, steps)
    scale, Q, U = orbit_coordinates(system, dt)
    Phi_s = Phi * scale[:, None] / scale[None, :]
    c_s = c * scale
    eye = jnp.eye(2 * n)
    if U is None:
        z0_s = _linalg.solve(eye - Phi_s, c_s)
        drift = jnp.zeros(2)
    else:
        x = _linalg.solve(jnp.concatenate([(eye - Phi_s) @ Q, U], axis=1), c_s)
        z0_s, drift = Q @ x[: 2 * n - 2], x[2 * n - 2:]
    elastic = jax.lax.stop_gradient(_stability.elastic_map(system, Phi_s))
    return PeriodicOrbit(z0=z0_s / scale, drift=drift, elastic=elastic,
                         radius=_stability.power_radius(elastic), dt=dt, op=op, steps=steps,
                         levels=levels)


def orbit_radius(system, orbit: PeriodicOrbit) -> jax.Array:
    """The Floquet radius of the orbit's period map, differentiable (``orbit.radius`` is the
    same value without derivatives, found without an eigenvalue routine).

    Args:
        system: the system of the orbit. orbit: a :class:`PeriodicOrbit`.

    Returns:
        The radius :func:`wormjax._periodic.stability.radius` gives at the orbit's step and
        steps per period, from the orbit's own period matrices (no second period map where
        f has two levels).
    """
    if orbit.levels is not None:
        Phi = _period.two_level_map(orbit.levels, orbit.steps)[0]
    else:
        Phi = _period.period_map(system, orbit.op, orbit.dt, orbit.steps)[0]
    return _stability.map_radius(system, Phi, orbit.dt)


def resolve_steps(mesh_frequency, dt=None, steps_per_period=None, *, stacklevel: int = 4):
    """The steps of one mesh period and the step that makes the period exact.

    Args:
        mesh_frequency: 1 / T (Hz); may be traced unless dt is given.
        dt: a requested step (s): the period is then ``round(T / dt)`` steps (T concrete).
        steps_per_period: the steps per period, given directly. With neither,
            :data:`wormjax._defaults.STEPS_PER_PERIOD`; not both.

    Returns:
        (steps, dt_used): an int and ``T / steps`` (s).
    """
    if dt is not None and steps_per_period is not None:
        raise ValueError(f"give dt or steps_per_period, not both (got dt = {dt!r}, "
                         f"steps_per_period = {steps_per_period!r})")
    if dt is None and steps_per_period is None:
        steps_per_period = _defaults.STEPS_PER_PERIOD
    return _step.steps_per_period(mesh_frequency, dt, steps_per_period, stacklevel=stacklevel)


def nan_unless(ok, tree):
    """``tree`` where ``ok``, else NaN, with NaN derivatives there too.

    ``jnp.where(ok, x, nan)`` would give a zero derivative where the value is NaN (an
    optimiser would see a plateau); ``x * where(ok, 1, nan)`` carries the NaN into every
    tangent and cotangent.
    """
    factor = jnp.where(ok, 1.0, jnp.nan)
    return jax.tree_util.tree_map(lambda x: x * factor, tree)


def periodic_orbit(system, dt=None, *, gamma=0.5, beta=0.25, steps_per_period=None) -> PeriodicOrbit:
    """The T-periodic orbit of the Newmark-discretised system under its constant load.

    Args:
        system: a :class:`wormjax._model.system.LinearSystem`.
        dt: a requested step (s): the period is ``round(T / dt)`` steps and the step is
            adjusted to ``T / steps`` (a warning above 1e-6 relative); T must be concrete.
        gamma, beta: Newmark parameters.
        steps_per_period: steps per period, given directly (instead of dt); with neither,
            :data:`wormjax._defaults.STEPS_PER_PERIOD` (see :func:`resolve_steps`).

    Returns:
        A :class:`PeriodicOrbit`. Differentiable in both modes (implicit function theorem)
        and vmappable.
    """
    _checks.system(system)
    gamma, beta = _checks.scheme(gamma, beta)
    steps, dt_used = resolve_steps(system.mesh_frequency, dt, steps_per_period)
    return _orbit(system, dt_used, gamma, beta, steps)


# A radius within this of 1 is marginal (an undamped mode), not unstable: as the Floquet report.
MARGINAL_TOL = 1e-9


def orbit_response(system, orbit: PeriodicOrbit, obs=None, *, power=None, adjoint=None) -> _response.Response:
    """One period of the ordinary time stepping from the orbit's start, as a response.

    Args:
        system: the system of the orbit. orbit: its :class:`PeriodicOrbit`.
        obs: :class:`wormjax._integrate.response.Observables` to record and reduce (with every DOF).
        power: order of the smooth peak (power mean) also reduced, or None.
        adjoint: how the steps are differentiated (default
            :class:`wormjax._integrate.newmark.CheckpointAdjoint`).

    Returns:
        A :class:`wormjax._integrate.response.Response` with the N samples t = dt .. T of one period
        (z_N closes the orbit; N = ``orbit.steps``, k periods for a subharmonic orbit);
        its stats are over these samples and NaN where the orbit is unstable
        (radius > 1 + MARGINAL_TOL): an unstable drive has no operating state.
    """
    n = system.M.shape[0]
    steps = orbit.steps
    xs = _step.inputs(system, orbit.op, orbit.dt, 0, steps)
    adjoint = _newmark.CheckpointAdjoint() if adjoint is None else adjoint
    z_end, Z = _newmark.steps(orbit.op, orbit.z0, xs, adjoint=adjoint)
    q, v = Z[:, :n], Z[:, n:]
    f = _step.levels(system, orbit.dt, jnp.arange(1, steps + 1))
    names = tuple(system.dof_names) or tuple(f"q{i}" for i in range(n))
    y, obs_names = None, ()
    channels = q
    if obs is not None:
        loads = _step.mesh_loads(orbit.op, Z, f) if system.contact is not None else None
        y = obs.values(q, f, loads)
        channels = jnp.concatenate([q, y], axis=1)
        obs_names = obs.names
    red = _response.reduction_update(_response.reduction_init(channels.shape[1], power), channels,
                                     jnp.ones(steps, dtype=bool), power)
    stats = _response.reduction_finalise(red, steps, names + obs_names, power)
    stats = nan_unless(orbit.radius <= 1.0 + MARGINAL_TOL, stats)
    a_end = _step.acceleration(orbit.op, z_end[None, :n], z_end[None, n:], f[-1:], None,
                               system.kt_deflection)[0]
    row_bad = ~jnp.all(jnp.isfinite(Z), axis=1)
    bad = jnp.where(jnp.any(row_bad), 1 + jnp.argmax(row_bad), -1)
    return _response.Response(
        t=jnp.arange(1, steps + 1) * orbit.dt, q=q, v=v, a=None, y=y, stats=stats,
        final=_response.State(q=z_end[:n], v=z_end[n:], a=a_end), first_nonfinite=bad,
        dof_names=names, observable_names=obs_names, dt=_checks.concrete_float(orbit.dt) or 0.0,
        n_steps=steps,
    )


def orbit_stats(system, orbit: PeriodicOrbit, obs, *, power=None, adjoint=None) -> _response.Stats:
    """The reductions of the channels ``obs`` over one period of the orbit, without the
    states of the period: the :class:`~wormjax._integrate.response.Stats` of
    :func:`orbit_response` restricted to the observables.

    Where f is piecewise constant with one switch (:func:`wormjax._periodic.period.has_two_levels`)
    the period is two stretches of one constant affine step each, so every sample is a
    matrix power applied to a stretch's first state; the channel values of a stretch are
    one product of a power table with its block starts (:func:`wormjax._periodic.period.level_samples`),
    not a scan of N steps. The same step matrices as the period map, so the samples are
    those of the time stepping up to round-off. Other shapes of f fall back to
    :func:`orbit_response`.

    Args:
        system: the system of the orbit. orbit: its :class:`PeriodicOrbit`.
        obs: :class:`wormjax._integrate.response.Observables`, the channels to reduce.
        power: order of the smooth peak (power mean) also reduced, or None.
        adjoint: of the fallback's steps (:func:`orbit_response`).

    Returns:
        :class:`wormjax._integrate.response.Stats` over the N samples t = dt .. T, in the order of
        ``obs.names``; NaN where the orbit is unstable (radius > 1 + MARGINAL_TOL).
    """
    if orbit.levels is None:
        stats = orbit_response(system, orbit, obs, power=power, adjoint=adjoint).stats
        n = system.M.shape[0]
        return jax.tree_util.tree_map(lambda x: x[n:], dataclasses.replace(stats, names=obs.names))
    steps, s = orbit.steps, orbit.levels
    block = _period.block_size(steps)
    # Channel rows on the augmented state (q, v, 1): y = matrix q - ref.
    rows = jnp.concatenate([obs.matrix, jnp.zeros_like(obs.matrix), -obs.ref[:, None]], axis=1)
    scaled = jnp.asarray(obs.scaled, dtype=bool)
    x0 = jnp.concatenate([orbit.z0, jnp.ones(1)])
    # z_k = high^k z_0 for k < n_hi; z_{n_hi + j} = low^j z_{n_hi} for n_hi + j < N.
    y_hi = _period.level_samples(s.high_powers, x0, rows, steps, block)
    x_switch = s.switch @ (s.high @ x0)
    y_lo = _period.level_samples(s.low_powers, x_switch, rows, steps, block)
    # Without a switch (n_hi = N) s.high is high^(N - 1) already.
    x_before = jnp.where(s.n_hi < steps, s.low @ x_switch, s.high @ x0)
    y_end = (rows @ (s.last @ x_before))[None]
    scale = lambda y, f: jnp.where(scaled, y * f, y)   # noqa: E731 - channels times f(t)
    k = jnp.arange(y_hi.shape[0])
    red = _response.reduction_init(obs.size, power)
    red = _response.reduction_update(red, scale(y_hi, s.f_hi), (k >= 1) & (k < s.n_hi), power)
    red = _response.reduction_update(red, scale(y_lo, s.f_lo), k < steps - s.n_hi, power)
    red = _response.reduction_update(red, scale(y_end, s.f_end), jnp.ones(1, dtype=bool), power)
    stats = _response.reduction_finalise(red, steps, obs.names, power)
    return nan_unless((orbit.radius <= 1.0 + MARGINAL_TOL) & s.contiguous, stats)


def closure(system, orbit: PeriodicOrbit, final) -> jax.Array:
    """How well one period of stepping closes the orbit: ``|P (z_N - z_0)| / |P z_0|`` per
    half of the state (displacements, velocities; the larger), P the rigid projector."""
    n = system.M.shape[0]
    P = _statics.rigid_projector(system)
    P = jnp.eye(n) if P is None else P
    dq, dv = P @ (final.q - orbit.z0[:n]), P @ (final.v - orbit.z0[n:])
    ref_q, ref_v = jnp.linalg.norm(P @ orbit.z0[:n]), jnp.linalg.norm(P @ orbit.z0[n:])
    tiny = jnp.finfo(jnp.float64).tiny
    return jnp.maximum(jnp.linalg.norm(dq) / jnp.maximum(ref_q, tiny),
                       jnp.linalg.norm(dv) / jnp.maximum(ref_v, tiny))
