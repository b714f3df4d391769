"""Argument checks shared by every entry point that takes a system, a step or a state.

Each check raises in Python, before any work, with the argument's name and value in the
message; the configuration reader calls the same checks, so a value it accepts is one the
integrator accepts. Traced values (under jit, vmap or grad) are checked for shape and type
only: their values are not known until the computation runs.
"""

from __future__ import annotations

import math
import numbers

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["concrete_float", "is_integer", "is_traced", "number", "scheme", "system", "vector"]

# Newmark parameters with gamma >= 1/2 (no energy added) and 0 < beta <= 1/2.
GAMMA_MIN = 0.5
BETA_MAX = 0.5


def is_traced(*values) -> bool:
    """Whether any leaf of the values is a tracer (inside jit, vmap or grad)."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(values))


def is_integer(value) -> bool:
    """A Python or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def concrete_float(x):
    """x as a float where its value is known at trace time (also under eager grad), else None."""
    if not isinstance(x, jax.core.Tracer):
        return float(x)
    try:  # the primal of an eager-mode gradient is concrete; shapes may depend on it
        from jax._src.core import to_concrete_value
    except ImportError:
        return None
    value = to_concrete_value(x)
    return None if value is None else float(value)


def number(name, value, *, positive=True) -> float:
    """A concrete, finite real number (> 0 unless ``positive=False``) as a float.

    Example:
        >>> number("dt", 1e-5)
        1e-05
    """
    if isinstance(value, jax.core.Tracer):
        raise TypeError(f"{name} must be a concrete number (it fixes the number of steps), got a traced value")
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        try:
            value = float(np.asarray(value))
        except (TypeError, ValueError):
            raise TypeError(f"{name} must be a real number, got {value!r}") from None
    value = float(value)
    if not math.isfinite(value) or (positive and value <= 0.0):
        raise ValueError(f"{name} must be a finite number{' > 0' if positive else ''}, got {value!r}")
    return value


def scheme(gamma, beta) -> tuple[float, float]:
    """The Newmark parameters (gamma, beta), checked: gamma >= 1/2 and 0 < beta <= 1/2."""
    gamma = number("gamma", gamma, positive=False)
    beta = number("beta", beta, positive=False)
    if gamma < GAMMA_MIN:
        raise ValueError(
            f"gamma must be >= 1/2 (below it the Newmark scheme adds energy), got gamma = {gamma!r}")
    if beta <= 0.0:
        raise ValueError(
            f"beta must be > 0 (the displacement form is implicit; explicit beta = 0 is not "
            f"supported), got beta = {beta!r}")
    if beta > BETA_MAX:
        raise ValueError(f"beta must be <= 1/2, got beta = {beta!r}")
    return gamma, beta


def system(sys) -> int:
    """Check a :class:`wormjax._model.system.LinearSystem` (shapes, float64, finite); returns n."""
    from wormjax._model.system import LinearSystem  # the system module builds on these checks

    if not isinstance(sys, LinearSystem):
        raise TypeError(f"system must be a wormjax._model.system.LinearSystem, got {type(sys).__name__}")
    n = sys.M.shape[0] if jnp.ndim(sys.M) == 2 else -1
    expected = {"M": (n, n), "C": (n, n), "Kc": (n, n), "kt_force": (n,), "kt_deflection": (n,), "F": (n,)}
    for name, shape in expected.items():
        arr = getattr(sys, name)
        if jnp.shape(arr) != shape:
            raise ValueError(f"system.{name} must have shape {shape}, got {jnp.shape(arr)}")
        if jnp.result_type(arr) != jnp.float64:
            raise TypeError(
                f"system.{name} must be float64, got {jnp.result_type(arr)} (import wormjax before "
                f"making arrays, or build the system with wormjax._model.system.from_matrices)")
        if not is_traced(arr) and not np.all(np.isfinite(np.asarray(arr))):
            raise ValueError(f"system.{name} must be finite, got non-finite entries")
    return n


def vector(name, value, n):
    """An (n,) float64 array, finite where concrete."""
    arr = jnp.asarray(value, dtype=jnp.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if not is_traced(arr) and not np.all(np.isfinite(np.asarray(arr))):
        raise ValueError(f"{name} must be finite, got {np.asarray(arr)}")
    return arr
