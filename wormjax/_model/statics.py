"""Statics of a :class:`wormjax._model.system.LinearSystem`: the stiffness at a fluctuation level,
its null vectors (the rigid-body mode), and the static solution that carries no rigid-body
motion.

The drive turns freely: ``K = Kc + level Kt`` has one right null vector r (the rigid
rotation, the same for every level since ``Kc r = 0`` and ``w . r = 0``) and one left null
vector l. A static solution exists only for a balanced load, ``l . F = 0``; of the line of
solutions the one with ``l^T M q = 0`` carries no rigid-body motion (the dynamics conserve
``l^T M q`` when ``l^T C = alpha l^T M``).

Example:
    >>> import numpy as np, wormjax
    >>> from wormjax._model import statics
    >>> sys = wormjax._model.system.from_matrices(np.eye(1), np.zeros((1, 1)), 2.0 * np.eye(1),
    ...                                    np.eye(1), np.ones(1))
    >>> float(statics.static_solution(sys, 2.0)[0])   # (2 + 2 * 1) q = 1
    0.25
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from wormjax import _checks
from wormjax import _linalg

__all__ = [
    "balanced_solution",
    "complement_basis",
    "null_vector",
    "rigid_mode",
    "rigid_projector",
    "static_solution",
    "stiffness",
]


def stiffness(system, level):
    """``Kc + level Kt`` (N/m, N m/rad) for a fluctuation level (number of pairs in mesh)."""
    return system.Kc + level * jnp.outer(system.kt_force, system.kt_deflection)


def null_vector(K, pivot: int):
    """The vector x with K x = 0 and x[pivot] = 1, by the bordered solve
    ``[[K, s e_p], [e_p^T, 0]] [x; y] = [0; 1]`` (differentiable; s only balances the
    scales). Pass K.T for the left null vector."""
    n = K.shape[0]
    e = jnp.zeros(n, dtype=K.dtype).at[pivot].set(1.0)
    scale = jnp.max(jnp.abs(K))
    bordered = jnp.block([[K, scale * e[:, None]], [e[None, :], jnp.zeros((1, 1), dtype=K.dtype)]])
    rhs = jnp.zeros(n + 1, dtype=K.dtype).at[n].set(1.0)
    return _linalg.solve(bordered, rhs)[:n]


def balanced_solution(K, F, M, pivot: int):
    """Solve K q = F for a singular K with a one-dimensional null space, the solution with
    ``l^T M q = 0`` (l the left null vector; requires l . F = 0)."""
    n = K.shape[0]
    left = null_vector(K.T, pivot)
    border_col = left / jnp.linalg.norm(left) * jnp.max(jnp.abs(K))
    border_row = M.T @ left
    border_row = border_row / jnp.linalg.norm(border_row)
    bordered = jnp.block([[K, border_col[:, None]], [border_row[None, :], jnp.zeros((1, 1), dtype=K.dtype)]])
    return _linalg.solve(bordered, jnp.concatenate([F, jnp.zeros(1, dtype=K.dtype)]))[:n]


def rigid_mode(system, level=None):
    """Right and left null vectors (r, l) of ``Kc + level Kt`` (default level: mean of f).

    Found by the differentiable bordered solve with ``p = system.rigid_pivot``, normalised
    ``r[p] = l[p] = 1``. Returns None when the system has no rigid-body mode.

    Example:
        >>> import numpy as np, wormjax
        >>> k = np.array([[1.0, -1.0], [-1.0, 1.0]])
        >>> sys = wormjax._model.system.from_matrices(np.eye(2), np.zeros((2, 2)), np.zeros((2, 2)), k,
        ...                                    np.zeros(2))
        >>> r, l = rigid_mode(sys)
        >>> [float(x) for x in r]
        [1.0, 1.0]
    """
    if system.rigid_pivot is None:
        return None
    K = stiffness(system, system.fluctuation.mean() if level is None else level)
    return null_vector(K, system.rigid_pivot), null_vector(K.T, system.rigid_pivot)


def rigid_projector(system, level=None):
    """``P = I - r (M l)^T / ((M l) . r)``: removes the rigid-body component of a
    displacement (P r = 0) and keeps every vector with ``l^T M x = 0``; None without a
    rigid-body mode. "Vibration about the equilibrium" is ``P (q - q_static)``: a rigid
    rotation picked up by round-off or by the damping's coupling to the rotation is not
    vibration."""
    modes = rigid_mode(system, level)
    if modes is None:
        return None
    r, l = modes
    m = system.M.T @ l
    return jnp.eye(r.shape[0]) - jnp.outer(r, m) / (m @ r)


def complement_basis(vector, pivot: int):
    """(n, n - 1) orthonormal basis of the vectors orthogonal to ``vector`` (a Householder
    reflection; differentiable, no SVD). ``pivot``: an index where ``vector`` is not 0."""
    n = vector.shape[0]
    e = jnp.zeros(n).at[pivot].set(1.0)
    sign = jnp.where(vector[pivot] >= 0.0, 1.0, -1.0)
    v = vector + sign * jnp.linalg.norm(vector) * e
    H = jnp.eye(n) - 2.0 * jnp.outer(v, v) / (v @ v)
    keep = [j for j in range(n) if j != pivot]
    return H[:, jnp.asarray(keep)]


@jax.jit
def _solution_and_balance(system, level, F):
    """Static solution and the balance l . F, |l| |F| (zeros without a rigid-body mode)."""
    K = stiffness(system, level)
    if system.rigid_pivot is None:
        return _linalg.solve(K, F), jnp.zeros(()), jnp.zeros(())
    left = null_vector(K.T, system.rigid_pivot)
    q = balanced_solution(K, F, system.M, system.rigid_pivot)
    return q, left @ F, jnp.linalg.norm(left) * jnp.linalg.norm(F)


def static_solution(system, level=None, F=None, *, balance_rtol: float = 1e-8):
    """Static deflection q (n,) with ``(Kc + level Kt) q = F`` (m, rad).

    Args:
        system: a :class:`wormjax._model.system.LinearSystem`.
        level: the fluctuation level (default: the mean of f).
        F: the load (default ``system.F``).
        balance_rtol: where the system has a rigid-body mode, a load with
            ``|l . F| > balance_rtol |l| |F|`` has no static solution and raises ValueError
            (checked on concrete values only).

    Returns:
        q (n,); with a rigid-body mode, the solution with ``l^T M q = 0``.
    """
    level = system.fluctuation.mean() if level is None else jnp.asarray(level, dtype=jnp.float64)
    F = system.F if F is None else F
    q, imbalance, scale = _solution_and_balance(system, level, F)
    if system.rigid_pivot is not None and not _checks.is_traced(imbalance):
        imbalance, scale = abs(float(imbalance)), float(scale)
        if imbalance > balance_rtol * scale:
            raise ValueError(
                f"the load F is not balanced: the system has a rigid-body mode and "
                f"|l . F| = {imbalance:.3e} > {balance_rtol:g} |l| |F| = {balance_rtol * scale:.3e} "
                f"(l the left null vector of Kc + f Kt); a static solution exists only for l . F = 0"
            )
    return q
