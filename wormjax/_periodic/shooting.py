"""Periodic orbits of a drive whose mesh has a contact law, by Newton shooting.

With one-sided contact or backlash (:mod:`wormjax._model.contact`) the period map
``z -> P(z)`` of the discretised drive is piecewise affine: one period of the step of
:mod:`wormjax._integrate.step` from z. An orbit of k mesh periods solves, in the coordinates of the
linear orbit (:func:`wormjax._periodic.orbit.orbit_coordinates`: the scaled state (q, dt v), the
basis Q of the states without rigid motion, the rigid motions U) about the static state
z_s (so that Newton's relative tolerance is one of the vibration, not of the deflection),

    R(y, drift) = S P^k(z_s + S^-1 Q y) - S z_s - Q y - U drift = 0,

by Newton's method with the exact Jacobian (forward mode through the k periods: the
product of the steps' Jacobians on their active pieces). Newton on a piecewise-affine map
ends in one step once the pieces visited stop changing; it starts from the linear orbit
or from a state the time stepping has reached. The orbit's Floquet multipliers are those of
that Jacobian with the rigid pair deflated (:func:`wormjax._periodic.stability.elastic_map`), so its
stability is read as the linear orbit's. Derivatives of the orbit go through the implicit
function theorem (``jax.lax.custom_root``: one solve with the Jacobian, never through
Newton's iterations); they hold away from grazing, where a flank touches with zero speed
and the orbit is not differentiable.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from wormjax import _linalg
from wormjax._periodic import stability as _stability
from wormjax._model import statics as _statics
from wormjax._integrate import step as _step
from wormjax._periodic import orbit as _orbit

__all__ = ["ACCEPT_RESIDUAL", "ShootingResult", "advance", "linear_system", "shoot", "warm_up"]

# A shot orbit is taken as converged below this relative residual (Newton on the
# piecewise-affine map reaches round-off, about 1e-13, once its pieces settle).
ACCEPT_RESIDUAL = 1e-8


@dataclasses.dataclass(frozen=True)
class ShootingResult:
    """A k-period orbit found by shooting (a pytree).

    orbit: the :class:`wormjax._periodic.orbit.PeriodicOrbit` (``steps`` = k periods of steps).
    residual: |R| / |Q y| at the solution (relative to the vibration about the static
        state; small when Newton converged).
    iterations: Newton iterations taken. periods: k (static).
    """

    orbit: _orbit.PeriodicOrbit
    residual: jax.Array
    iterations: jax.Array
    periods: int = 1


jax.tree_util.register_dataclass(
    ShootingResult, data_fields=["orbit", "residual", "iterations"], meta_fields=["periods"])


def linear_system(system):
    """The same drive with the linear mesh: the law's damper back in C, no contact law
    (:func:`wormjax._integrate.step.linear_mesh`, the system a law's step is built on)."""
    return _step.linear_mesh(system)


def advance(op, z, xs):
    """The state after the steps xs from z (the final state only)."""
    return jax.lax.scan(lambda zz, x: (_step.apply(op, zz, x), None), z, xs)[0]


@functools.partial(jax.jit, static_argnames=("gamma", "beta", "steps", "periods"))
def warm_up(system, dt, z, *, gamma=0.5, beta=0.25, steps: int, periods: int):
    """The state after ``periods`` mesh periods of time stepping from z (a start for Newton
    where the linear orbit is not the contact law's attractor)."""
    op = _step.build(system, dt, gamma, beta)
    xs = _step.inputs(system, op, dt, 0, steps)
    return jax.lax.fori_loop(0, periods, lambda i, zz: advance(op, zz, xs), z)


@functools.partial(jax.jit, static_argnames=("gamma", "beta", "steps", "periods", "iterations"))
def shoot(system, dt, z_start, *, gamma=0.5, beta=0.25, steps: int, periods: int = 1,
          iterations: int = 30, rtol: float = 1e-12) -> ShootingResult:
    """The orbit of ``periods`` mesh periods nearest to a start, by Newton shooting.

    Args:
        system: a :class:`wormjax._model.system.LinearSystem` (with or without a contact law).
        dt: the step (s), T / steps. z_start: (2n,) the start of Newton's iteration.
        gamma, beta: Newmark parameters. steps: steps per mesh period (static).
        periods: k, the orbit's length in mesh periods (k > 1: a subharmonic orbit).
        iterations: the most Newton steps; rtol: the relative step at which Newton stops.

    Returns:
        A :class:`ShootingResult`; its ``residual`` says whether Newton converged.
        Differentiable through the implicit function theorem, vmappable.
    """
    n = system.M.shape[0]
    op = _step.build(system, dt, gamma, beta)
    xs = _step.inputs(system, op, dt, 0, periods * steps)
    scale, Q, U = _orbit.orbit_coordinates(system, dt)
    U = jnp.zeros((2 * n, 0)) if U is None else U
    k_rigid = U.shape[1]

    # The static state has no rigid component (l^T M q = 0), so it lies in the span of Q.
    z_ref = jnp.concatenate([_statics.static_solution(system), jnp.zeros(n)]) * scale

    def residual(x):
        y, drift = x[: 2 * n - k_rigid], x[2 * n - k_rigid:]
        z0_s = z_ref + Q @ y
        return advance(op, z0_s / scale, xs) * scale - z0_s - U @ drift

    def solve(f, x0):
        def body(carry):
            x, _, i = carry
            J = jax.jacfwd(f)(x)
            dx = _linalg.solve(J, f(x))
            return x - dx, jnp.linalg.norm(dx) / jnp.maximum(jnp.linalg.norm(x), 1e-300), i + 1

        def go_on(carry):
            _, size, i = carry
            return (size > rtol) & (i < iterations)

        x, _, i = jax.lax.while_loop(go_on, body, (x0, jnp.inf, 0))
        return x, i.astype(jnp.float64)   # a float: integer aux outputs break custom_root under grad

    def tangent_solve(g, y):
        return _linalg.solve(jax.jacfwd(g)(y), y)

    x0 = jnp.concatenate([Q.T @ (z_start * scale - z_ref), jnp.zeros(k_rigid)])
    x, taken = jax.lax.custom_root(residual, x0, solve, tangent_solve, has_aux=True)
    y, drift = x[: 2 * n - k_rigid], x[2 * n - k_rigid:]
    z0_s = z_ref + Q @ y
    z_fixed = jax.lax.stop_gradient(z0_s)
    J = jax.jacfwd(lambda z: advance(op, z / scale, xs) * scale)(z_fixed)
    elastic = _stability.elastic_map(system, J)
    vibration = jax.lax.stop_gradient(jnp.linalg.norm(y))
    res = jnp.linalg.norm(jax.lax.stop_gradient(residual(x))) / jnp.maximum(vibration, 1e-300)
    drift_out = jnp.zeros(2) if k_rigid == 0 else drift
    orbit = _orbit.PeriodicOrbit(z0=z0_s / scale, drift=drift_out, elastic=elastic,
                                  radius=_stability.power_radius(elastic), dt=dt, op=op,
                                  steps=periods * steps)
    return ShootingResult(orbit=orbit, residual=res, iterations=taken, periods=periods)
