"""Mesh stiffness fluctuation f(t): the periodic factor of K(t) = Kc + f(t) Kt.

f is a function of the mesh phase s = (t * mesh_frequency) mod 1 and counts the
tooth pairs in contact (so ``Kt`` is the stiffness of one pair and the mean of f is
the contact ratio for the rectangular shape). Each shape is a small frozen pytree
whose float leaves can be vmapped and differentiated; its ``kind`` is static.

Shapes:
- :class:`Rectangular`: ``n + 1`` pairs for a fraction ``eps - n`` of the mesh period,
  ``n`` pairs for the rest, ``n = floor(eps)`` (``eps`` the contact ratio).
- :class:`Smoothed`: the same pulse with tanh edges of width ``width`` (a fraction of
  the period); smooth in ``contact_ratio`` and ``width``.
- :class:`Harmonic`: ``mean + sum_k cos_k cos(2 pi k s) + sin_k sin(2 pi k s)``.
- :class:`Table`: periodic linear interpolation of samples at ``s = j / n``.
- :class:`Constant`: a fixed level (constant mesh stiffness).
"""

from __future__ import annotations

import dataclasses
import jax
import jax.numpy as jnp
import numpy as np

# Number of phase samples used to find the extremes of shapes that have no closed form.
_EXTREME_SAMPLES = 4096
# A phase within this many periods per unit of |phase| of an edge of a discontinuous shape
# counts as on the edge: 64 ulps, far above the rounding of t f_mesh = k dt f_mesh (a few ulps) and
# far below a step (1e-10 periods at a phase of 1e4 periods).
PHASE_TOLERANCE = 64 * float(np.finfo(np.float64).eps)


def _pytree(cls):
    """Register a frozen dataclass as a pytree; fields with metadata static=True are aux data."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    static = [f.name for f in dataclasses.fields(cls) if f.metadata.get("static")]
    data = [n for n in fields if n not in static]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=static)


def _check_finite(kind: str, name: str, value) -> None:
    if isinstance(value, jax.core.Tracer):
        return
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"fluctuation.{name} must be finite, got {value!r} ({kind})")


class _Shape:
    """Shared interface: ``__call__(phase)``, ``mean()``, ``extremes()``."""

    kind: str = ""

    def __call__(self, phase):
        raise NotImplementedError

    def mean(self):
        raise NotImplementedError

    def extremes(self):
        """(min, max) of f over one period (sampled where there is no closed form)."""
        s = jnp.arange(_EXTREME_SAMPLES, dtype=jnp.float64) / _EXTREME_SAMPLES
        values = jax.vmap(self.__call__)(s)
        return jnp.min(values), jnp.max(values)

    def validate(self) -> None:
        for field in dataclasses.fields(self):
            if not field.metadata.get("static"):
                _check_finite(self.kind, field.name, getattr(self, field.name))


@_pytree
class Rectangular(_Shape):
    """Pairs in contact switching between floor(eps) and floor(eps) + 1.

    contact_ratio: eps >= 1, dimensionless. The count is piecewise constant, so
    derivatives with respect to ``contact_ratio`` are zero almost everywhere; use
    :class:`Smoothed` to differentiate through the shape. An edge belongs to the interval
    after it (n + 1 at phase 0, n at phase eps - n), a phase within
    :data:`PHASE_TOLERANCE` of an edge included.
    """

    contact_ratio: float = 1.6
    kind = "rectangular"

    def _split(self):
        n = jnp.floor(self.contact_ratio)
        return n, self.contact_ratio - n

    def __call__(self, phase):
        n, duty = self._split()
        phase = jnp.asarray(phase, dtype=jnp.float64)
        # A sample on an edge (a step count that divides the period, t = k dt) lands a few
        # ulps either side of it, by how k dt f_mesh was rounded. Shifted by the tolerance,
        # every phase within it of an edge lands at or just after the edge, so all such
        # samples take the same side: the interval after the edge.
        s = jnp.mod(phase + PHASE_TOLERANCE * jnp.maximum(1.0, jnp.abs(phase)), 1.0)
        return jnp.where(s < duty, n + 1.0, n)

    def mean(self):
        return jnp.asarray(self.contact_ratio, dtype=jnp.float64)

    def extremes(self):
        n, duty = self._split()
        return n, jnp.where(duty > 0.0, n + 1.0, n)

    def validate(self) -> None:
        super().validate()
        _check_contact_ratio(self.contact_ratio)


@_pytree
class Smoothed(_Shape):
    """Rectangular pulse with tanh edges.

    contact_ratio: eps >= 1, dimensionless.
    width: edge width as a fraction of the mesh period (> 0); width -> 0 gives
        :class:`Rectangular`.
    """

    contact_ratio: float = 1.6
    width: float = 0.02
    kind = "smoothed"

    def __call__(self, phase):
        n = jnp.floor(jax.lax.stop_gradient(self.contact_ratio))
        duty = self.contact_ratio - n
        s = jnp.mod(phase, 1.0)
        # Sum over the neighbouring periods keeps the pulse periodic and smooth at s = 0.
        pulse = sum(
            0.5 * (jnp.tanh((s + k) / self.width) - jnp.tanh((s + k - duty) / self.width))
            for k in (-1.0, 0.0, 1.0)
        )
        return n + pulse

    def mean(self):
        # Exact for the periodic sum of tanh pulses: the integral of each pulse is its duty.
        return jnp.asarray(self.contact_ratio, dtype=jnp.float64)

    def validate(self) -> None:
        super().validate()
        _check_contact_ratio(self.contact_ratio)
        if not isinstance(self.width, jax.core.Tracer) and not float(self.width) > 0.0:
            raise ValueError(f"fluctuation.width must be > 0, got {self.width!r}")


@_pytree
class Harmonic(_Shape):
    """Fourier series in the mesh phase.

    mean: the constant term (mean number of pairs), dimensionless.
    cos, sin: arrays (n_harmonics,) of coefficients of cos(2 pi k s), sin(2 pi k s), k = 1..
    """

    mean_level: float = 1.6
    cos: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(1))
    sin: jax.Array = dataclasses.field(default_factory=lambda: jnp.zeros(1))
    kind = "harmonic"

    def __call__(self, phase):
        k = jnp.arange(1, jnp.shape(self.cos)[0] + 1, dtype=jnp.float64)
        angle = 2.0 * jnp.pi * k * phase
        return self.mean_level + jnp.sum(self.cos * jnp.cos(angle)) + jnp.sum(self.sin * jnp.sin(angle))

    def mean(self):
        return jnp.asarray(self.mean_level, dtype=jnp.float64)

    def validate(self) -> None:
        super().validate()
        if jnp.shape(self.cos) != jnp.shape(self.sin) or jnp.ndim(self.cos) != 1:
            raise ValueError(
                f"fluctuation.cos and fluctuation.sin must be 1-D of equal length, "
                f"got shapes {jnp.shape(self.cos)} and {jnp.shape(self.sin)}"
            )


@_pytree
class Table(_Shape):
    """User-sampled periodic table, values at phases j / n (j = 0..n-1), linear between."""

    values: jax.Array = dataclasses.field(default_factory=lambda: jnp.ones(2))
    kind = "table"

    def __call__(self, phase):
        n = jnp.shape(self.values)[0]
        x = jnp.mod(phase, 1.0) * n
        j = jnp.floor(x)
        frac = x - j
        j = j.astype(jnp.int32) % n
        return (1.0 - frac) * self.values[j] + frac * self.values[(j + 1) % n]

    def mean(self):
        # The periodic trapezoid rule of a piecewise-linear function is its exact mean.
        return jnp.mean(self.values)

    def extremes(self):
        return jnp.min(self.values), jnp.max(self.values)

    def validate(self) -> None:
        super().validate()
        if jnp.ndim(self.values) != 1 or jnp.shape(self.values)[0] < 2:
            raise ValueError(
                f"fluctuation.values must be a 1-D table of at least 2 samples, "
                f"got shape {jnp.shape(self.values)}"
            )


@_pytree
class Constant(_Shape):
    """Constant number of pairs in contact (constant mesh stiffness)."""

    level: float = 1.0
    kind = "constant"

    def __call__(self, phase):
        return jnp.asarray(self.level, dtype=jnp.float64) + 0.0 * phase

    def mean(self):
        return jnp.asarray(self.level, dtype=jnp.float64)

    def extremes(self):
        level = jnp.asarray(self.level, dtype=jnp.float64)
        return level, level


SHAPES = {cls.kind: cls for cls in (Rectangular, Smoothed, Harmonic, Table, Constant)}


def has_two_levels(shape) -> bool:
    """Whether the shape is piecewise constant with at most one switch per period (static):
    the runs in blocks and the two-level period maps rest on it."""
    return isinstance(shape, (Rectangular, Constant))


def _check_contact_ratio(value) -> None:
    if isinstance(value, jax.core.Tracer):
        return
    if not float(value) >= 1.0:
        raise ValueError(
            f"fluctuation.contact_ratio must be >= 1 (at least one pair always in contact), got {value!r}"
        )


def from_config(kind: str, **values) -> _Shape:
    """Build a shape by name, e.g. ``from_config("smoothed", contact_ratio=1.7, width=0.02)``."""
    if kind not in SHAPES:
        raise ValueError(f"fluctuation.kind must be one of {sorted(SHAPES)}, got {kind!r}")
    cls = SHAPES[kind]
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"fluctuation ({kind}) has no field {unknown[0]!r}; fields: {sorted(names)}")
    converted = {
        k: (jnp.asarray(v, dtype=jnp.float64) if isinstance(v, (list, tuple, np.ndarray)) else float(v))
        for k, v in values.items()
    }
    shape = cls(**converted)
    shape.validate()
    return shape


def to_config(shape: _Shape) -> dict:
    """Plain-Python description of a shape (inverse of :func:`from_config`)."""
    out: dict = {"kind": shape.kind}
    for field in dataclasses.fields(shape):
        value = np.asarray(getattr(shape, field.name))
        out[field.name] = value.tolist() if value.ndim else float(value)
    return out

