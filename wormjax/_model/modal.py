"""Natural frequencies and mode shapes of M q'' + K q = 0 at fixed levels of f.

K = Kc + level Kt is not symmetric once mu > 0 (friction) or with the literal mesh, so
the eigenproblem is solved as a general one on M^-1/2 K M^-1/2 (M is diagonal).
Eigenvalues lambda = omega^2; this module reports, never hides:
- the rigid-body mode: |lambda| below ``RIGID_TOL`` times the largest |lambda|;
- divergence: a real negative lambda beyond that tolerance (exponential growth);
- flutter: a complex pair, |Im lambda| above ``COMPLEX_TOL`` |lambda| (growing oscillation).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from wormjax._model import assembly as _assembly

RIGID_TOL = 1e-9
COMPLEX_TOL = 1e-9


@dataclasses.dataclass(frozen=True)
class ModalState:
    """Eigen-analysis at one level of f (number of pairs in contact).

    eigenvalues: (14,) complex, omega^2 (rad^2/s^2), sorted by real part.
    frequencies: (14,) Hz, sqrt(Re lambda) / 2 pi (0 for the rigid mode, NaN where Re lambda < 0).
    shapes: (14, 14) columns in physical coordinates, each scaled to max |entry| = 1.
    rigid: indices of rigid-body modes; divergent, flutter: indices of the unstable ones.
    """

    level: float
    eigenvalues: np.ndarray
    frequencies: np.ndarray
    shapes: np.ndarray
    rigid: tuple
    divergent: tuple
    flutter: tuple

    @property
    def elastic_frequencies(self) -> np.ndarray:
        keep = [i for i in range(len(self.frequencies)) if i not in self.rigid]
        return self.frequencies[keep]

    def warnings(self) -> list[str]:
        out = []
        if len(self.rigid) != 1:
            out.append(f"f = {self.level:g}: {len(self.rigid)} rigid-body modes (expected exactly 1)")
        for i in self.divergent:
            out.append(f"f = {self.level:g}: negative eigenvalue {self.eigenvalues[i].real:.4g} rad^2/s^2 "
                       f"(divergence, growth rate {np.sqrt(-self.eigenvalues[i].real):.4g} 1/s)")
        for i in self.flutter:
            if self.eigenvalues[i].imag > 0:
                out.append(f"f = {self.level:g}: complex eigenvalue {self.eigenvalues[i]:.4g} (flutter)")
        return out


@dataclasses.dataclass(frozen=True)
class Modes:
    """Modal analysis at the minimum, mean and maximum of f, with the DOF names."""

    states: dict
    dof_names: tuple
    formulation: str

    def warnings(self) -> list[str]:
        return [w for state in self.states.values() for w in state.warnings()]


def eigen(M, K, level: float = float("nan")) -> ModalState:
    """General eigen-analysis of M q'' + K q = 0 (M diagonal positive)."""
    M = np.asarray(M, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    scale = 1.0 / np.sqrt(np.diag(M))
    values, vectors = np.linalg.eig(scale[:, None] * K * scale[None, :])
    order = np.lexsort((values.imag, values.real))
    values, vectors = values[order], vectors[:, order]
    shapes = scale[:, None] * vectors
    shapes = shapes / np.take_along_axis(shapes, np.argmax(np.abs(shapes), axis=0)[None, :], axis=0)
    magnitude = np.abs(values)
    top = magnitude.max()
    rigid = tuple(int(i) for i in np.flatnonzero(magnitude <= RIGID_TOL * top))
    complex_ = tuple(int(i) for i in np.flatnonzero(np.abs(values.imag) > COMPLEX_TOL * magnitude)
                     if i not in rigid)
    divergent = tuple(int(i) for i in np.flatnonzero(values.real < 0) if i not in rigid and i not in complex_)
    with np.errstate(invalid="ignore"):
        freqs = np.sqrt(values.real) / (2 * np.pi)
    freqs[list(rigid)] = 0.0
    return ModalState(level=float(level), eigenvalues=values, frequencies=freqs,
                      shapes=np.real_if_close(shapes, tol=1e6), rigid=rigid, divergent=divergent,
                      flutter=complex_)


def modes(params, *, formulation: str = "consistent", levels=None) -> Modes:
    """Natural frequencies and mode shapes at the extremes and mean of f.

    levels: optional dict name -> level of f, default {"min", "mean", "max"} of the shape.

    Example:
        >>> import wormjax
        >>> m = wormjax.modes(wormjax.paper_preset())
        >>> len(m.states["mean"].rigid)
        1
    """
    a = _assembly.assemble(params, formulation=formulation)
    if levels is None:
        low, high = params.fluctuation.extremes()
        levels = {"min": float(low), "mean": float(a.mean_fluctuation), "max": float(high)}
    states = {name: eigen(a.M, a.K(level), level) for name, level in levels.items()}
    return Modes(states=states, dof_names=a.dof_names, formulation=formulation)
