"""Floquet stability of the discretised linear time-periodic system.

The Newmark step is an affine map of the state; over one mesh period ``T = 1 / mesh_frequency``
the product of the linear parts is the monodromy matrix Phi. The discrete system is stable
when every multiplier (eigenvalue of Phi) is inside the unit circle; its largest modulus,
the Floquet radius, is the growth per period of the worst free vibration.

Two kinds of multipliers carry no information about the elastic vibration and are removed:

- Newmark's acceleration satisfies the equation of motion after every step, so Phi on
  (q, v, a) has n zero multipliers; the multipliers are computed on (q, v), where the
  step acts with the acceleration rebuilt from the equation of motion (the other 2n
  multipliers are the same).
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
    >>> from wormjax import stability
    >>> sys = wormjax.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1),
    ...                                    np.zeros((1, 1)), np.zeros(1), mesh_frequency=0.5)
    >>> round(float(stability.floquet_radius(sys, 1e-2)), 12)   # undamped: on the unit circle
    1.0
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from wormjax import newmark as _newmark
from wormjax import system as _system

__all__ = [
    "FloquetReport",
    "Monodromy",
    "floquet_multipliers",
    "floquet_radius",
    "floquet_report",
    "monodromy",
    "rigid_mode",
]


def rigid_mode(system, level=None):
    """Right and left null vectors (r, l) of ``Kc + level Kt`` (default level: mean of f).

    Found by the differentiable bordered solve ``[[K, e_p], [e_p^T, 0]]`` with
    ``p = system.rigid_pivot``, normalised ``r[p] = l[p] = 1``. Returns None when the
    system has no rigid-body mode (``rigid_pivot`` None). Because ``Kc r = 0`` and
    ``kt_deflection . r = 0``, r is the same for every level.

    Example:
        >>> import numpy as np, wormjax
        >>> k = np.array([[1.0, -1.0], [-1.0, 1.0]])
        >>> sys = wormjax.system.from_matrices(np.eye(2), np.zeros((2, 2)), np.zeros((2, 2)), k,
        ...                                    np.zeros(2))
        >>> r, l = rigid_mode(sys)
        >>> [float(x) for x in r]
        [1.0, 1.0]
    """
    if system.rigid_pivot is None:
        return None
    level = system.fluctuation.mean() if level is None else level
    K = system.Kc + level * jnp.outer(system.kt_force, system.kt_deflection)
    return _system.null_vector(K, system.rigid_pivot), _system.null_vector(K.T, system.rigid_pivot)


@dataclasses.dataclass(frozen=True)
class Monodromy:
    """Monodromy of the discretised system over one mesh period.

    matrix: (3n, 3n) map of the state (q, v, a) over one period (linear part).
    dt: the step used (s), ``period / steps``; period: T (s); steps: steps per period.
    """

    matrix: jax.Array
    dt: jax.Array
    period: jax.Array
    steps: int = 0


jax.tree_util.register_dataclass(Monodromy, data_fields=["matrix", "dt", "period"], meta_fields=["steps"])


def _concrete_float(x):
    """x as a float where its value is known at trace time (also under eager grad), else None."""
    if not isinstance(x, jax.core.Tracer):
        return float(x)
    try:  # the primal of an eager-mode gradient is concrete; shapes may depend on it
        from jax._src.core import to_concrete_value
    except ImportError:
        return None
    value = to_concrete_value(x)
    return None if value is None else float(value)


def _steps_per_period(system, dt, steps_per_period):
    """Steps per period (static) and the adjusted step T / steps."""
    if steps_per_period is not None:
        if not isinstance(steps_per_period, (int, np.integer)) or steps_per_period < 1:
            raise ValueError(f"steps_per_period must be an integer >= 1, got {steps_per_period!r}")
        return int(steps_per_period), system.mesh_period / steps_per_period
    dt = _newmark._check_number("dt", dt)
    freq = _concrete_float(system.mesh_frequency)
    if freq is None:
        raise TypeError(
            "the number of steps per period depends on mesh_frequency, which is traced here "
            "(jit or vmap); pass steps_per_period= to fix it")
    if not (math.isfinite(freq) and freq > 0.0):
        raise ValueError(f"system.mesh_frequency must be > 0, got {freq!r}")
    period = 1.0 / freq
    steps = max(1, int(round(period / dt)))
    dt_used = period / steps
    if abs(dt_used - dt) > 1e-6 * dt:
        warnings.warn(
            f"dt adjusted from {dt:.6g} s to {dt_used:.6g} s (relative {abs(dt_used - dt) / dt:.2e}) "
            f"so that one mesh period T = {period:.6g} s is {steps} steps", stacklevel=3)
    return steps, jnp.asarray(dt_used)


def _period_inputs(system, steps, dt):
    k = jnp.arange(steps + 1, dtype=jnp.float64)
    f = jax.vmap(system.fluctuation)(k * (dt * system.mesh_frequency))
    return f


def _check(system, gamma, beta):
    _newmark._check_system(system)
    return _newmark._check_scheme(gamma, beta)


def monodromy(system, dt, *, gamma=0.5, beta=0.25, steps_per_period=None) -> Monodromy:
    """Product of the Newmark step maps' linear parts over one mesh period, on (q, v, a).

    dt: requested step (s); the period is ``round(T / dt)`` steps and dt is adjusted to
    T / steps (returned as ``.dt``; a warning when the change is above 1e-6 relative).
    steps_per_period: give the step count directly (needed when mesh_frequency is traced).

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1),
        ...                                    np.zeros((1, 1)), np.zeros(1))
        >>> monodromy(sys, 0.01).matrix.shape
        (3, 3)
    """
    gamma, beta = _check(system, gamma, beta)
    steps, dt_used = _steps_per_period(system, dt, steps_per_period)
    return _monodromy_full(system, dt_used, gamma, beta, steps)


@functools.partial(jax.jit, static_argnames=("gamma", "beta", "steps"))
def _monodromy_full(system, dt, gamma, beta, steps):
    ops = _newmark._operators(system, dt, gamma, beta)
    f = _period_inputs(system, steps, dt)
    phi = _newmark._phi(f[1:], ops.sigma)

    def step(Phi, phi_next):
        S_k = ops.Lf - phi_next * jnp.outer(ops.Sf, ops.hf)
        return S_k @ Phi, None

    Phi, _ = jax.lax.scan(step, jnp.eye(ops.Lf.shape[0]), phi)
    return Monodromy(matrix=Phi, dt=dt, period=system.mesh_period, steps=steps)


def _monodromy_reduced(system, dt, gamma, beta, steps):
    """Monodromy on (q, dt v) (2n x 2n), with a rebuilt from the equation of motion."""
    ops = _newmark._operators(system, dt, gamma, beta)
    n = system.M.shape[0]
    f = _period_inputs(system, steps, dt)
    phi = _newmark._phi(f[1:], ops.sigma)
    L, h, wq = ops.R[: 2 * n], ops.R[2 * n], ops.R[2 * n + 1]

    def step(Psi, x):
        f_now, phi_next = x
        S_k = L - f_now * jnp.outer(ops.s, wq) - phi_next * jnp.outer(ops.S, h - f_now * ops.kappa * wq)
        return S_k @ Psi, None

    Psi, _ = jax.lax.scan(step, jnp.eye(2 * n), (f[:-1], phi))
    # Similarity scaling to (q, dt v): same multipliers, entries of one order for eig.
    scale = jnp.concatenate([jnp.ones(n), jnp.full(n, dt)])
    return Psi * scale[:, None] / scale[None, :]


def _complement_basis(l, pivot):
    """(n, n-1) orthonormal basis of the vectors orthogonal to l (Householder, no SVD)."""
    n = l.shape[0]
    e = jnp.zeros(n).at[pivot].set(1.0)
    sign = jnp.where(l[pivot] >= 0.0, 1.0, -1.0)
    v = l + sign * jnp.linalg.norm(l) * e
    H = jnp.eye(n) - 2.0 * jnp.outer(v, v) / (v @ v)
    keep = np.array([j for j in range(n) if j != pivot])
    return H[:, keep]


def _elastic_multipliers(system, Psi):
    n = system.M.shape[0]
    modes = rigid_mode(system)
    if modes is None:
        lam = jnp.linalg.eigvals(Psi)
    else:
        r, l = modes
        zeros = jnp.zeros(n)
        U = jnp.stack([jnp.concatenate([r, zeros]), jnp.concatenate([zeros, r])], axis=1)
        W = jnp.stack([jnp.concatenate([l, zeros]), jnp.concatenate([zeros, l])], axis=1) / (l @ r)
        Pi = jnp.eye(2 * n) - U @ W.T
        Qh = _complement_basis(l, system.rigid_pivot)
        Q = jax.scipy.linalg.block_diag(Qh, Qh)   # basis of range(Pi) = {l.x = l.y = 0}
        lam = jnp.linalg.eigvals(Q.T @ Pi @ Psi @ Q)
    order = jnp.argsort(-jnp.abs(lam))
    return lam[order]


@functools.partial(jax.jit, static_argnames=("gamma", "beta", "steps"))
def _multipliers(system, dt, gamma, beta, steps):
    return _elastic_multipliers(system, _monodromy_reduced(system, dt, gamma, beta, steps))


def floquet_multipliers(system, dt, *, gamma=0.5, beta=0.25, steps_per_period=None):
    """Elastic Floquet multipliers of the discretised system, sorted by decreasing modulus.

    Complex array of 2n multipliers (2n - 2 where the system has a rigid-body mode, whose
    two multipliers are deflated). See :func:`monodromy` for dt and steps_per_period.

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1),
        ...                                    np.zeros((1, 1)), np.zeros(1))
        >>> floquet_multipliers(sys, 0.01).shape
        (2,)
    """
    gamma, beta = _check(system, gamma, beta)
    steps, dt_used = _steps_per_period(system, dt, steps_per_period)
    return _multipliers(system, dt_used, gamma, beta, steps)


def floquet_radius(system, dt, *, gamma=0.5, beta=0.25, steps_per_period=None):
    """Largest modulus of the elastic multipliers: the growth per period (> 1 unstable).

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax.system.from_matrices(np.eye(1), 0.1 * np.eye(1), np.eye(1),
        ...                                    np.zeros((1, 1)), np.zeros(1))
        >>> float(floquet_radius(sys, 0.01)) < 1.0
        True
    """
    return jnp.max(jnp.abs(floquet_multipliers(
        system, dt, gamma=gamma, beta=beta, steps_per_period=steps_per_period)))


@dataclasses.dataclass(frozen=True)
class FloquetReport:
    """Result of :func:`floquet_report`.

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


def floquet_report(system, dt, *, t_end=None, gamma=0.5, beta=0.25, steps_per_period=None,
                   marginal_tol: float = 1e-9) -> FloquetReport:
    """Floquet radius, multipliers and the growth over a run of length t_end (s), as text.

    A radius within ``marginal_tol`` of 1 counts as stable (marginal: round-off of an
    undamped mode); above that the message says by how much the run grows.

    Concrete values only (it converts to Python numbers); use :func:`floquet_radius`
    inside jit, vmap or grad.

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax.system.from_matrices(np.eye(1), 0.1 * np.eye(1), np.eye(1),
        ...                                    np.zeros((1, 1)), np.zeros(1))
        >>> floquet_report(sys, 0.01, t_end=10.0).stable
        True
    """
    gamma, beta = _check(system, gamma, beta)
    steps, dt_used = _steps_per_period(system, dt, steps_per_period)
    lam = np.asarray(_multipliers(system, dt_used, gamma, beta, steps))
    radius = float(np.max(np.abs(lam)))
    period = float(system.mesh_period)
    growth = None
    if t_end is not None:
        t_end = _newmark._check_number("t_end", t_end)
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
        radius=radius, multipliers=lam, period=period, steps=steps, dt=float(dt_used),
        t_end=t_end, growth=growth, stable=stable, message=message,
    )
