"""The linear time-periodic system that the integrator and the stability analysis take.

    M q'' + C q' + (Kc + f(t) Kt) q = F,      Kt = outer(kt_force, kt_deflection)

Nothing here knows about gears: :func:`wormjax.assemble` builds one from a parameter
set, and :func:`from_matrices` builds one from any arrays, so the integrator can be
tested alone. ``Kt`` is kept as its rank-one factors because the integrator inverts
``A + f Kt`` by Sherman-Morrison; a ``Kt`` of higher rank is refused with a message.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from wormjax._model import fluctuation as _fluctuation


@dataclasses.dataclass(frozen=True)
class LinearSystem:
    """Arrays of ``M q'' + C q' + (Kc + f(t) Kt) q = F``; all float64.

    M, C, Kc: (n, n) mass, damping and constant stiffness.
    kt_force, kt_deflection: (n,) factors of the rank-one stiffness Kt = outer(force, deflection).
    F: (n,) constant load.
    fluctuation: a shape of :mod:`wormjax.fluctuation` (f as a function of the mesh phase).
    mesh_frequency: Hz; the phase is ``t * mesh_frequency``.
    dof_names: names of the n coordinates (static).
    rigid_pivot: index of a coordinate that moves in the system's rigid-body mode, or
        None where Kc + f Kt has no null space (static). The stability analysis uses it
        to find the rigid-body mode by a differentiable bordered solve.
    contact: a :class:`wormjax._model.contact.Contact` law of the mesh, or None for the linear
        mesh. With a law, C holds no mesh damper (the law's ``damping`` acts in contact
        only) and ``f Kt q`` becomes the law's load (see :mod:`wormjax._model.contact`).
    """

    M: jax.Array
    C: jax.Array
    Kc: jax.Array
    kt_force: jax.Array
    kt_deflection: jax.Array
    F: jax.Array
    fluctuation: object
    mesh_frequency: jax.Array
    dof_names: tuple = ()
    rigid_pivot: int | None = None
    contact: object = None

    @property
    def Kt(self) -> jax.Array:
        return jnp.outer(self.kt_force, self.kt_deflection)

    @property
    def n(self) -> int:
        return self.M.shape[0]

    def f(self, t):
        """The fluctuation f(t) at time t (s)."""
        return self.fluctuation(t * self.mesh_frequency)

    def K(self, t):
        """Total stiffness K(t) = Kc + f(t) Kt."""
        return self.Kc + self.f(t) * self.Kt

    @property
    def mesh_period(self):
        return 1.0 / self.mesh_frequency


jax.tree_util.register_dataclass(
    LinearSystem,
    data_fields=["M", "C", "Kc", "kt_force", "kt_deflection", "F", "fluctuation", "mesh_frequency",
                 "contact"],
    meta_fields=["dof_names", "rigid_pivot"],
)


def rank_one_factors(Kt, *, rtol: float = 1e-10):
    """Factor a rank-one matrix as ``outer(u, w)``; refuse a matrix of higher rank.

    Uses the column and row of the largest entry: u = Kt[:, j], w = Kt[i, :] / Kt[i, j].
    """
    Kt = np.asarray(Kt, dtype=np.float64)
    if Kt.ndim != 2 or Kt.shape[0] != Kt.shape[1]:
        raise ValueError(f"Kt must be a square matrix, got shape {Kt.shape}")
    i, j = np.unravel_index(np.argmax(np.abs(Kt)), Kt.shape)
    if Kt[i, j] == 0.0:
        return np.zeros(Kt.shape[0]), np.zeros(Kt.shape[0])
    u = Kt[:, j].copy()
    w = Kt[i, :] / Kt[i, j]
    residual = np.max(np.abs(Kt - np.outer(u, w)))
    if residual > rtol * np.max(np.abs(Kt)):
        raise ValueError(
            f"Kt must be rank one (outer product of two vectors); the best rank-one fit leaves a "
            f"residual of {residual:.3e} against max|Kt| = {np.max(np.abs(Kt)):.3e}"
        )
    return u, w


def from_matrices(
    M,
    C,
    Kc,
    Kt,
    F,
    f: Callable | object = None,
    *,
    mesh_frequency: float = 1.0,
    dof_names: tuple | None = None,
    contact=None,
) -> LinearSystem:
    """Build a :class:`LinearSystem` from plain arrays.

    f: a shape of :mod:`wormjax.fluctuation` (default: constant 1). Any pytree callable of
    the phase works too, e.g. a ``jax.tree_util.Partial``.
    mesh_frequency: Hz, converts time to the phase f takes.
    contact: a :class:`wormjax._model.contact.Contact` (C then excludes the mesh damper), or None.

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax._model.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1),
        ...                                    np.zeros((1, 1)), np.zeros(1))
        >>> sys.n
        1
    """
    M = jnp.asarray(M, dtype=jnp.float64)
    n = M.shape[0]
    C = jnp.asarray(C, dtype=jnp.float64)
    Kc = jnp.asarray(Kc, dtype=jnp.float64)
    F = jnp.asarray(F, dtype=jnp.float64)
    for name, arr, shape in (("M", M, (n, n)), ("C", C, (n, n)), ("Kc", Kc, (n, n)), ("F", F, (n,))):
        if arr.shape != shape:
            raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    u, w = rank_one_factors(Kt)
    if f is None:
        f = _fluctuation.Constant(1.0)
    names = tuple(dof_names) if dof_names is not None else tuple(f"q{i}" for i in range(n))
    if len(names) != n:
        raise ValueError(f"dof_names must have {n} names, got {len(names)}")
    return LinearSystem(
        rigid_pivot=_find_rigid_pivot(Kc, w),
        M=M,
        C=C,
        Kc=Kc,
        kt_force=jnp.asarray(u),
        kt_deflection=jnp.asarray(w),
        F=F,
        fluctuation=f,
        mesh_frequency=jnp.asarray(mesh_frequency, dtype=jnp.float64),
        dof_names=names,
        contact=contact,
    )


def _find_rigid_pivot(Kc, w) -> int | None:
    """Index of the largest entry of the common null vector of Kc and w^T (None if there is none)."""
    stacked = np.vstack([np.asarray(Kc), np.asarray(w)[None, :]])
    _, sv, vt = np.linalg.svd(stacked)
    scale = max(sv[0], 1e-300)
    null = vt[np.sum(sv > 1e-12 * scale):]
    if null.shape[0] == 0:
        return None
    if null.shape[0] > 1:
        raise ValueError(
            f"the system has {null.shape[0]} rigid-body modes (null space of Kc and Kt); "
            f"at most one is supported"
        )
    return int(np.argmax(np.abs(null[0])))
