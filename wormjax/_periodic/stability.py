"""Floquet stability of the discretised linear time-periodic system.

The Newmark step is an affine map of the state; over one mesh period ``T = 1 / mesh_frequency``
the product of the linear parts is the monodromy matrix Phi. The discrete system is stable
when every multiplier (eigenvalue of Phi) is inside the unit circle; its largest modulus,
the Floquet radius, is the growth per period of the worst free vibration.

Two kinds of multipliers carry no information about the elastic vibration and are removed:

- Newmark's acceleration satisfies the equation of motion after every step, so the
  state is (q, v) (:mod:`wormjax._integrate.step`) and Phi is (2n, 2n): on the textbook (q, v, a)
  state the same period map has these 2n multipliers and n zeros.
- The free rotation of the drive (rigid-body mode r, ``K(t) r = 0``, ``C r = alpha M r``)
  spans the invariant subspace {(a r, b r)}. Its multipliers are 1 and exp(-alpha T); with
  alpha = 0 they form a Jordan block at 1 that round-off splits by ~sqrt(eps). They are
  deflated: with ``U = blockdiag(r, r)``, ``W = blockdiag(l, l) / (l . r)``,
  ``Pi = I - U W^T``, the elastic multipliers are those of Pi Phi restricted to range(Pi)
  (an orthonormal basis from a Householder reflection), which leaves out the two zeros
  of the deflation instead of sorting them away; the result stays differentiable.

All functions are differentiable (``jnp.linalg.eigvals`` has a JVP on CPU) and vmappable.

Example:
    >>> import numpy as np, wormjax
    >>> from wormjax._periodic import stability
    >>> sys = wormjax._model.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1),
    ...                                    np.zeros((1, 1)), np.zeros(1), mesh_frequency=0.5)
    >>> round(float(stability.radius(sys, 1e-2)), 12)   # undamped: on the unit circle
    1.0
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from wormjax import _checks
from wormjax._periodic import period as _period
from wormjax._model import statics as _statics
from wormjax._integrate import step as _step

__all__ = ["FloquetReport", "Monodromy", "elastic_map", "elastic_multipliers", "map_radius", "monodromy",
           "multipliers", "power_radius", "radius", "report", "report_of"]


@dataclasses.dataclass(frozen=True)
class Monodromy:
    """Monodromy of the discretised system over one mesh period.

    matrix: (2n, 2n) linear part of the period map of the state (q, v).
    dt: the step used (s), ``period / steps``; period: T (s); steps: steps per period.
    """

    matrix: jax.Array
    dt: jax.Array
    period: jax.Array
    steps: int = 0


jax.tree_util.register_dataclass(Monodromy, data_fields=["matrix", "dt", "period"], meta_fields=["steps"])


def _check(system, gamma, beta):
    _checks.system(system)
    return _checks.scheme(gamma, beta)


def monodromy(system, dt, *, gamma=0.5, beta=0.25, steps_per_period=None) -> Monodromy:
    """The linear part of the Newmark period map on (q, v): the product of the steps of one
    mesh period (:func:`wormjax._periodic.period.period_map`).

    Args:
        system: a :class:`wormjax._model.system.LinearSystem`.
        dt: requested step (s); the period is ``round(T / dt)`` steps and dt is adjusted
            to T / steps (returned as ``.dt``; a warning when it moves by more than 1e-6).
        gamma, beta: Newmark parameters.
        steps_per_period: the step count, given directly (needed when mesh_frequency is
            traced).

    Returns:
        A :class:`Monodromy`.

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax._model.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1),
        ...                                    np.zeros((1, 1)), np.zeros(1))
        >>> monodromy(sys, 0.01).matrix.shape
        (2, 2)
    """
    gamma, beta = _check(system, gamma, beta)
    steps, dt_used = _step.steps_per_period(system.mesh_frequency, dt, steps_per_period)
    return Monodromy(matrix=_period_map(system, dt_used, gamma, beta, steps)[0], dt=dt_used,
                     period=system.mesh_period, steps=steps)


@functools.partial(jax.jit, static_argnames=("gamma", "beta", "steps"))
def _period_map(system, dt, gamma, beta, steps):
    return _period.period_map(system, _step.build(system, dt, gamma, beta), dt, steps)


def _scaled(system, Phi, dt):
    """A period map on (q, v) as the map on (q, dt v): the same multipliers, entries of one
    order for eig."""
    n = system.M.shape[0]
    scale = jnp.concatenate([jnp.ones(n), jnp.full(n, dt)])
    return Phi * scale[:, None] / scale[None, :]


def _scaled_monodromy(system, dt, gamma, beta, steps):
    return _scaled(system, _period_map(system, dt, gamma, beta, steps)[0], dt)


def elastic_map(system, Psi):
    """The period map Psi (2n, 2n) restricted to the elastic vibration: ``Q^T Pi Psi Q``
    with the rigid pair deflated (module docstring), (2n - 2, 2n - 2); Psi itself without a
    rigid-body mode. Psi may be given in any diagonal scaling of (q, v)."""
    n = system.M.shape[0]
    modes = _statics.rigid_mode(system)
    if modes is None:
        return Psi
    r, l = modes
    zeros = jnp.zeros(n)
    U = jnp.stack([jnp.concatenate([r, zeros]), jnp.concatenate([zeros, r])], axis=1)
    W = jnp.stack([jnp.concatenate([l, zeros]), jnp.concatenate([zeros, l])], axis=1) / (l @ r)
    Pi = jnp.eye(2 * n) - U @ W.T
    Qh = _statics.complement_basis(l, system.rigid_pivot)
    Q = jax.scipy.linalg.block_diag(Qh, Qh)   # basis of range(Pi) = {l.x = l.y = 0}
    return Q.T @ Pi @ Psi @ Q


def elastic_multipliers(system, Psi):
    """The multipliers of a period map Psi (2n, 2n) with the rigid pair deflated, sorted by
    decreasing modulus (Psi may be given in any diagonal scaling of (q, v))."""
    lam = jnp.linalg.eigvals(elastic_map(system, Psi))
    return lam[jnp.argsort(-jnp.abs(lam))]


def map_radius(system, Phi, dt):
    """The Floquet radius of a period map: the largest modulus of its elastic multipliers.

    Args:
        system: the system. Phi: (2n, 2n) the linear part of its period map on (q, v).
        dt: the step of the map's steps (s).

    Returns:
        The radius (a scalar), differentiable in Phi and dt: :func:`radius` of the map.
    """
    return jnp.max(jnp.abs(elastic_multipliers(system, _scaled(system, Phi, dt))))


def power_radius(A, *, squarings: int = 40):
    """The spectral radius of A by Gelfand's formula, ``||A^N||^(1/N)`` with N = 2^squarings
    (repeated squaring, normalised at each step): matrix products only, no eigenvalue
    routine, so it vmaps on any number of devices. Its error is about log(cond) / N
    (1e-11 for N = 2^40). Use it for values: its derivative is not the radius's where the
    dominant multipliers are a complex pair (the phase of A^N enters the norm)."""
    def body(i, carry):
        B, log_norm = carry
        B2 = B @ B
        size = jnp.linalg.norm(B2)
        return B2 / size, log_norm + jnp.log(size) / 2.0 ** (i + 1)

    size = jnp.linalg.norm(A)
    _, log_norm = jax.lax.fori_loop(0, squarings, body, (A / size, jnp.log(size)))
    return jnp.exp(log_norm)


@functools.partial(jax.jit, static_argnames=("gamma", "beta", "steps"))
def _multipliers(system, dt, gamma, beta, steps):
    return elastic_multipliers(system, _scaled_monodromy(system, dt, gamma, beta, steps))


def multipliers(system, dt, *, gamma=0.5, beta=0.25, steps_per_period=None):
    """Elastic Floquet multipliers of the discretised system, sorted by decreasing modulus.

    Complex array of 2n multipliers (2n - 2 where the system has a rigid-body mode, whose
    two multipliers are deflated). See :func:`monodromy` for dt and steps_per_period.

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax._model.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1),
        ...                                    np.zeros((1, 1)), np.zeros(1))
        >>> multipliers(sys, 0.01).shape
        (2,)
    """
    gamma, beta = _check(system, gamma, beta)
    steps, dt_used = _step.steps_per_period(system.mesh_frequency, dt, steps_per_period)
    return _multipliers(system, dt_used, gamma, beta, steps)


def radius(system, dt, *, gamma=0.5, beta=0.25, steps_per_period=None):
    """Largest modulus of the elastic multipliers: the growth per period (> 1 unstable).

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax._model.system.from_matrices(np.eye(1), 0.1 * np.eye(1), np.eye(1),
        ...                                    np.zeros((1, 1)), np.zeros(1))
        >>> float(radius(sys, 0.01)) < 1.0
        True
    """
    return jnp.max(jnp.abs(multipliers(
        system, dt, gamma=gamma, beta=beta, steps_per_period=steps_per_period)))


@dataclasses.dataclass(frozen=True)
class FloquetReport:
    """Result of :func:`report`.

    radius: largest elastic multiplier modulus; multipliers: all elastic ones (sorted);
    period (s), steps (per period), dt (s, adjusted); t_end: run length (s) or None;
    growth: radius ** (t_end / period), the amplitude factor of the worst free vibration
    over the run (None without t_end); stable: radius <= 1 + marginal_tol; message: text.
    """

    radius: float
    multipliers: np.ndarray
    period: float
    steps: int
    dt: float
    t_end: float | None
    growth: float | None
    stable: bool
    message: str


def report(system, dt, *, t_end=None, gamma=0.5, beta=0.25, steps_per_period=None,
                   marginal_tol: float = 1e-9) -> FloquetReport:
    """Floquet radius, multipliers and the growth over a run of length t_end (s), as text.

    A radius within ``marginal_tol`` of 1 counts as stable (marginal: round-off of an
    undamped mode); above that the message says by how much the run grows.

    Concrete values only (it converts to Python numbers); use :func:`radius`
    inside jit, vmap or grad.

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax._model.system.from_matrices(np.eye(1), 0.1 * np.eye(1), np.eye(1),
        ...                                    np.zeros((1, 1)), np.zeros(1))
        >>> report(sys, 0.01, t_end=10.0).stable
        True
    """
    gamma, beta = _check(system, gamma, beta)
    steps, dt_used = _step.steps_per_period(system.mesh_frequency, dt, steps_per_period)
    lam = _multipliers(system, dt_used, gamma, beta, steps)
    return report_of(lam, period=float(system.mesh_period), steps=steps, dt=float(dt_used), t_end=t_end,
                     marginal_tol=marginal_tol)


def report_of(multipliers, *, period: float, steps: int, dt: float, t_end=None,
              marginal_tol: float = 1e-9) -> FloquetReport:
    """The :class:`FloquetReport` of elastic multipliers already computed (concrete).

    Args:
        multipliers: the elastic multipliers. period: T (s); steps: steps per period;
        dt: the step (s). t_end: run length (s) for the growth, or None.
        marginal_tol: a radius within it of 1 counts as marginally stable.

    Returns:
        A :class:`FloquetReport`.
    """
    lam = np.asarray(multipliers)
    radius = float(np.max(np.abs(lam)))
    growth = None
    if t_end is not None:
        t_end = _checks.number("t_end", t_end)
        with np.errstate(over="ignore"):
            growth = float(np.exp(np.log(radius) * t_end / period))
    stable = radius <= 1.0 + marginal_tol
    if abs(radius - 1.0) <= marginal_tol:
        message = (f"marginally stable: Floquet radius {radius:.12g} is 1 within {marginal_tol:g} "
                   f"(a mode the damping does not reach; {steps} steps per period of {period:.6g} s)")
    elif stable:
        message = f"stable: Floquet radius {radius:.9g} < 1 ({steps} steps per period of {period:.6g} s)"
        if growth is not None:
            message += f"; free vibration decays by a factor {growth:.3g} over {t_end:g} s"
    else:
        message = (f"unstable: Floquet radius {radius:.9g} > 1, growth {radius:.6g} per period "
                   f"of {period:.6g} s")
        if growth is not None:
            message += f"; the worst free vibration grows by a factor {growth:.3g} over {t_end:g} s"
    return FloquetReport(
        radius=radius, multipliers=lam, period=period, steps=steps, dt=dt,
        t_end=t_end, growth=growth, stable=stable, message=message,
    )
