"""Newmark-beta time integration of ``M q'' + C q' + (Kc + f(t) Kt) q = F (+ g(t) F_dir)``.

One time step of the Newmark family (gamma, beta) solves ``(A + f_{n+1} Kt) q_{n+1} = rhs``
with ``A = M / (beta dt^2) + gamma C / (beta dt) + Kc``. Because ``Kt = outer(u, w)`` is
rank one, Sherman-Morrison gives the solution exactly from ``A^-1`` alone, so everything
but two scalars is precomputed once and a step is one small matrix-vector product:

    c     = h . z_n + c0 - f_n kappa p_n                 (p_n = w . q_n)
    z_n+1 = L z_n + b - f_n p_n s - phi_n+1 c S           (phi = f / (1 + f w.A^-1 u))

on the state z = (q, v). The acceleration is not carried: Newmark's a_n satisfies the
equation of motion at t_n exactly, so it is a function of (q_n, v_n, t_n) and is rebuilt
where it is asked for. This is the same scheme as the textbook (q, v, a) recursion, with a
2n instead of a 3n state.

The run is an outer ``lax.scan`` over chunks and an inner ``lax.scan`` over the steps of a
chunk; each chunk is checkpointed, so reverse-mode gradients through two million steps
need memory for about ``n_chunks + chunk_steps`` states. Only what :class:`Save` asks for
is kept: histories (decimated, windowed) and running reductions.

Units: SI throughout (s, m, rad, kg, N, N m); f is dimensionless.

Example:
    >>> import numpy as np, wormjax
    >>> from wormjax import newmark
    >>> sys = wormjax.system.from_matrices(np.eye(1), np.zeros((1, 1)), 4.0 * np.eye(1),
    ...                                    np.zeros((1, 1)), np.zeros(1))
    >>> out = newmark.integrate(sys, t_end=1.0, dt=1e-3, q0=np.ones(1), v0=np.zeros(1))
    >>> round(float(out.q[-1, 0]), 3)   # cos(2 t) at t = 1
    -0.416
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import warnings
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from wormjax import system as _system
from wormjax import linalg as _linalg

__all__ = [
    "Cosine",
    "Load",
    "NonFiniteError",
    "Observables",
    "Response",
    "Save",
    "State",
    "Stats",
    "check_time_step",
    "integrate",
    "observables",
    "static_equilibrium",
]


# ----------------------------------------------------------------------------- value objects


def _register(cls, data: Sequence[str]):
    fields = [f.name for f in dataclasses.fields(cls)]
    return jax.tree_util.register_dataclass(
        cls, data_fields=list(data), meta_fields=[f for f in fields if f not in data]
    )


def _is_traced(*values) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(values))


@dataclasses.dataclass(frozen=True)
class Observables:
    """Linear output channels ``y = (matrix @ q - ref) * (f(t) if scaled else 1)``.

    matrix: (m, n) array; ref: (m,) array (same unit as ``matrix @ q``); both are pytree
    leaves, so they can be traced, vmapped and differentiated.
    names: m channel names; scaled: m booleans (static). Build with :func:`observables`.

    The model uses these for the normal mesh force ``F_n = f(t) k (d . q)`` (scaled, a
    row ``k d``), its components, the mesh deflection, the transmission error, bearing
    reactions, and vibration about the static equilibrium (rows of the identity with
    ``ref = q_static``).
    """

    matrix: jax.Array
    ref: jax.Array
    names: tuple = ()
    scaled: tuple = ()

    @property
    def size(self) -> int:
        return len(self.names)

    def __add__(self, other: "Observables") -> "Observables":
        """Concatenate two channel sets."""
        return Observables(
            matrix=jnp.concatenate([self.matrix, other.matrix]),
            ref=jnp.concatenate([self.ref, other.ref]),
            names=self.names + other.names,
            scaled=self.scaled + other.scaled,
        )


_register(Observables, ["matrix", "ref"])


def observables(names, matrix, ref=None, *, scaled=False) -> Observables:
    """Build :class:`Observables` from names, an (m, n) matrix and optional references.

    names: sequence of m distinct channel names.
    matrix: (m, n), or (n,) for one channel.
    ref: (m,) subtracted from ``matrix @ q`` (default 0).
    scaled: one bool for all channels or m bools: multiply the channel by f(t).

    Example:
        >>> import numpy as np
        >>> obs = observables(["F_n"], np.array([[2.0e8, -2.0e8]]), scaled=True)
        >>> obs.names, obs.matrix.shape
        (('F_n',), (1, 2))
    """
    names = (names,) if isinstance(names, str) else tuple(str(n) for n in names)
    matrix = jnp.asarray(matrix, dtype=jnp.float64)
    if matrix.ndim == 1:
        matrix = matrix[None, :]
    m = len(names)
    if matrix.ndim != 2 or matrix.shape[0] != m:
        raise ValueError(f"observables matrix must have shape ({m}, n) for {m} names, got {matrix.shape}")
    if len(set(names)) != m:
        raise ValueError(f"observables names must be distinct, got {names}")
    ref = jnp.zeros(m) if ref is None else jnp.asarray(ref, dtype=jnp.float64).reshape(-1)
    if ref.shape != (m,):
        raise ValueError(f"observables ref must have shape ({m},), got {ref.shape}")
    if isinstance(scaled, (bool, np.bool_)):
        scaled = (bool(scaled),) * m
    scaled = tuple(bool(s) for s in scaled)
    if len(scaled) != m:
        raise ValueError(f"observables scaled must be one bool or {m} bools, got {len(scaled)}")
    return Observables(matrix=matrix, ref=ref, names=names, scaled=scaled)


@dataclasses.dataclass(frozen=True)
class Save:
    """What :func:`integrate` keeps. Everything but ``observables`` is static configuration.

    dofs: DOF names or indices that are channels (history and reductions); None = all.
    observables: extra linear channels (:class:`Observables`), or None.
    history: keep time histories (False: reductions and final state only, O(n) memory).
    every: keep every k-th step of the history (steps that are multiples of ``every``).
    t_start, t_stop: time window of the history (s); t_stop None = to the end.
    velocities, accelerations: also keep v and a histories of the kept DOFs.
    settle_time: reductions use the samples with t >= settle_time (s), to skip transients.
    power: None, or an order p > 0 of the power mean also reduced (``Stats.smooth_peak``).

    Reductions (always computed, per channel): peak |y|, max y, min y, RMS and mean; with
    ``power`` also the power mean ``(mean |y|^p)^(1/p)`` over the same samples, a smooth
    peak (p = 2 is the RMS; it rises to the peak as p -> infinity). It is kept as a running
    log-sum-exp of ``p log|y|`` shifted by its running maximum (O(1) memory, no overflow).

    Example:
        >>> Save(dofs=("x1", "theta_R"), every=10, settle_time=0.5).every
        10
    """

    dofs: tuple | None = None
    observables: Observables | None = None
    history: bool = True
    every: int = 1
    t_start: float = 0.0
    t_stop: float | None = None
    velocities: bool = False
    accelerations: bool = False
    settle_time: float = 0.0
    power: float | None = None


_register(Save, ["observables"])


@dataclasses.dataclass(frozen=True)
class Cosine:
    """Time shape ``amplitude * cos(2 pi frequency t + phase)`` (frequency in Hz)."""

    frequency: float
    amplitude: float = 1.0
    phase: float = 0.0

    def __call__(self, t):
        return self.amplitude * jnp.cos(2.0 * jnp.pi * self.frequency * t + self.phase)


_register(Cosine, ["frequency", "amplitude", "phase"])


@dataclasses.dataclass(frozen=True)
class Load:
    """Time-dependent load added to the constant F: ``g(t) * direction``.

    direction: (n,) load vector (N, N m); shape: a callable pytree of time (s) returning
    the scalar g(t), e.g. :class:`Cosine`.
    """

    direction: jax.Array
    shape: Callable


_register(Load, ["direction", "shape"])


@dataclasses.dataclass(frozen=True)
class State:
    """Newmark state at one time: displacements q, velocities v, accelerations a, each (n,)."""

    q: jax.Array
    v: jax.Array
    a: jax.Array


_register(State, ["q", "v", "a"])


@dataclasses.dataclass(frozen=True)
class Stats:
    """Running reductions per channel over the samples with t >= settle_time.

    peak: max |y|; max, min: extremes; rms: sqrt(mean y^2); mean: mean y. Arrays (n_channels,)
    in the order of ``names`` (the kept DOFs, then the observables).
    smooth_peak: power mean ``(mean |y|^p)^(1/p)`` of order ``Save.power`` (None without).
    """

    peak: jax.Array
    max: jax.Array
    min: jax.Array
    rms: jax.Array
    mean: jax.Array
    names: tuple = ()
    smooth_peak: jax.Array | None = None

    def of(self, name: str) -> dict:
        """The reductions of one channel as a dict."""
        i = _index_of(self.names, name, "channel")
        out = {k: getattr(self, k)[..., i] for k in ("peak", "max", "min", "rms", "mean")}
        if self.smooth_peak is not None:
            out["smooth_peak"] = self.smooth_peak[..., i]
        return out


_register(Stats, ["peak", "max", "min", "rms", "mean", "smooth_peak"])


@dataclasses.dataclass(frozen=True)
class Response:
    """What :func:`integrate` returns (a pytree; histories are None where not kept).

    t: (k,) sample times (s). q, v, a: (k, n_kept) histories of the kept DOFs.
    y: (k, m) histories of the observables. stats: :class:`Stats` per channel.
    final: :class:`State` at the last step (all DOFs). first_nonfinite: index of the first
    step with a non-finite displacement (or velocity where kept), -1 if none.
    dof_names, observable_names: column names (static). dt (s), n_steps (static).
    """

    t: jax.Array | None
    q: jax.Array | None
    v: jax.Array | None
    a: jax.Array | None
    y: jax.Array | None
    stats: Stats
    final: State
    first_nonfinite: jax.Array
    dof_names: tuple = ()
    observable_names: tuple = ()
    dt: float = 0.0
    n_steps: int = 0

    @property
    def t_end(self) -> float:
        return self.n_steps * self.dt

    def channel(self, name: str):
        """History of one kept DOF or observable, by name."""
        if name in self.dof_names:
            if self.q is None:
                raise ValueError("no history was kept (Save(history=False))")
            return self.q[..., self.dof_names.index(name)]
        if name in self.observable_names:
            if self.y is None:
                raise ValueError("no history was kept (Save(history=False))")
            return self.y[..., self.observable_names.index(name)]
        raise KeyError(f"no channel {name!r}; kept: {self.dof_names + self.observable_names}")

    def peak(self, name: str):
        """Peak |y| of one channel after the settle time."""
        return self.stats.of(name)["peak"]


_register(Response, ["t", "q", "v", "a", "y", "stats", "final", "first_nonfinite"])


class NonFiniteError(FloatingPointError):
    """The integration produced a non-finite value (unstable system or too large a step)."""


def _index_of(names, name, what):
    if name not in names:
        raise KeyError(f"no {what} {name!r}; known: {tuple(names)}")
    return names.index(name)


# ----------------------------------------------------------------------------- step operators


@dataclasses.dataclass(frozen=True)
class _Operators:
    """Everything a step needs, precomputed from the system, dt, gamma and beta."""

    R: jax.Array        # (2n + 2, 2n): rows L, h, (w, 0)
    b: jax.Array        # (2n,)
    s: jax.Array        # (2n,) multiplies f_n p_n
    S: jax.Array        # (2n,) multiplies phi_{n+1} c
    c0: jax.Array
    kappa: jax.Array
    sigma: jax.Array    # w . A^-1 u
    # Full (q, v, a) step (for the monodromy and for checks): z' = Lf z + bf - phi (hf.z + h0) Sf
    Lf: jax.Array
    bf: jax.Array
    Sf: jax.Array
    hf: jax.Array
    h0: jax.Array
    # Accelerations from (q, v, f, g): a = aF + g aG - MiC v - MiK q - f (w.q) Miu
    MiC: jax.Array
    MiK: jax.Array
    Miu: jax.Array
    aF: jax.Array
    # Time-dependent load terms (zeros when there is none)
    aG: jax.Array
    b_now: jax.Array
    b_next: jax.Array
    k_now: jax.Array
    k_next: jax.Array


_register(_Operators, [f.name for f in dataclasses.fields(_Operators)])


def _newmark_constants(dt, gamma, beta):
    return dict(
        a0=1.0 / (beta * dt**2), a1=gamma / (beta * dt), a2=1.0 / (beta * dt),
        a3=1.0 / (2.0 * beta) - 1.0, a4=gamma / beta - 1.0, a5=dt * (gamma / (2.0 * beta) - 1.0),
    )


def _operators(system, dt, gamma, beta, load_direction=None) -> _Operators:
    M, C, Kc = system.M, system.C, system.Kc
    u, w, F = system.kt_force, system.kt_deflection, system.F
    n = M.shape[0]
    k = _newmark_constants(dt, gamma, beta)
    eye = jnp.eye(n)
    zero = jnp.zeros((n, n))
    A = k["a0"] * M + k["a1"] * C + Kc
    B = jnp.concatenate(
        [k["a0"] * M + k["a1"] * C, k["a2"] * M + k["a4"] * C, k["a3"] * M + k["a5"] * C], axis=1
    )
    Fd = jnp.zeros(n) if load_direction is None else load_direction
    # One factorisation of A for all right-hand sides.
    sol = _linalg.solve(A, jnp.concatenate([B, jnp.stack([F, u, Fd], axis=1)], axis=1))
    P, p0, s_A, pd = sol[:, : 3 * n], sol[:, 3 * n], sol[:, 3 * n + 1], sol[:, 3 * n + 2]
    sigma = w @ s_A
    h = w @ P
    h0 = w @ p0
    # z' = G q' + D z with q' the solution of the step.
    G = jnp.concatenate([eye, k["a1"] * eye, k["a0"] * eye], axis=0)
    D = jnp.block([
        [zero, zero, zero],
        [-k["a1"] * eye, (1.0 - gamma / beta) * eye, dt * (1.0 - gamma / (2.0 * beta)) * eye],
        [-k["a0"] * eye, -k["a2"] * eye, -k["a3"] * eye],
    ])
    Lf = G @ P + D
    bf, Sf = G @ p0, G @ s_A
    # a_n from the equation of motion: z_full = E z + e0 + g e_g - f (w.q) e_u.
    Minv_rhs = _linalg.solve(M, jnp.concatenate([C, Kc, jnp.stack([F, u, Fd], axis=1)], axis=1))
    MiC, MiK = Minv_rhs[:, :n], Minv_rhs[:, n: 2 * n]
    aF, Miu, aG = Minv_rhs[:, 2 * n], Minv_rhs[:, 2 * n + 1], Minv_rhs[:, 2 * n + 2]
    E = jnp.block([[eye, zero], [zero, eye], [-MiK, -MiC]])
    pad = jnp.zeros(n)
    e0, e_u, e_g = (jnp.concatenate([pad, pad, x]) for x in (aF, Miu, aG))
    L2 = Lf[: 2 * n] @ E
    R = jnp.concatenate([L2, (h @ E)[None, :], jnp.concatenate([w, pad])[None, :]], axis=0)
    return _Operators(
        R=R, b=Lf[: 2 * n] @ e0 + bf[: 2 * n], s=Lf[: 2 * n] @ e_u, S=Sf[: 2 * n],
        c0=h @ e0 + h0, kappa=h @ e_u, sigma=sigma,
        Lf=Lf, bf=bf, Sf=Sf, hf=h, h0=h0,
        MiC=MiC, MiK=MiK, Miu=Miu, aF=aF, aG=aG,
        b_now=Lf[: 2 * n] @ e_g, b_next=(G @ pd)[: 2 * n], k_now=h @ e_g, k_next=w @ pd,
    )


# dt, gamma and beta are traced: one compilation serves every step size.
_operators_jit = jax.jit(_operators)


def _phi(f, sigma):
    # Sherman-Morrison weight: (A + f u w^T)^-1 = A^-1 - phi A^-1 u w^T A^-1.
    return f / (1.0 + f * sigma)


def _acceleration(ops, q, v, f, g, w):
    """Accelerations from the equation of motion; q, v (..., n), f and g (...)."""
    p = q @ w
    return (ops.aF + g[..., None] * ops.aG - v @ ops.MiC.T - q @ ops.MiK.T
            - (f * p)[..., None] * ops.Miu)


# ----------------------------------------------------------------------------- initial state


def static_equilibrium(system, f_level=None, *, balance_rtol: float = 1e-8):
    """Static deflection q (n,) with ``(Kc + f_level Kt) q = F`` (m, rad).

    f_level: the fluctuation level (default: the mean of f).
    Where the system has a rigid-body mode (``system.rigid_pivot`` not None) the solution
    is fixed by ``l^T M q = 0`` (l the left null vector): the dynamics conserve l^T M q
    when ``C r = alpha M r`` and ``l . F = 0``, so this state carries no rigid-body motion.
    A load with ``|l . F| > balance_rtol |l| |F|`` has no static solution and raises
    ValueError (checked on concrete values only).

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax.system.from_matrices(np.eye(1), np.zeros((1, 1)), 2.0 * np.eye(1),
        ...                                    np.eye(1), np.ones(1))
        >>> float(static_equilibrium(sys, 2.0)[0])   # (2 + 2 * 1) q = 1
        0.25
    """
    level = system.fluctuation.mean() if f_level is None else jnp.asarray(f_level, dtype=jnp.float64)
    return _static_solution(system, level, system.F, balance_rtol)


@jax.jit
def _static_parts(system, level, F):
    """Static solution and the balance l . F, |l| |F| (zeros without a rigid-body mode)."""
    K = system.Kc + level * jnp.outer(system.kt_force, system.kt_deflection)
    if system.rigid_pivot is None:
        return _linalg.solve(K, F), jnp.zeros(()), jnp.zeros(())
    left = _system.null_vector(K.T, system.rigid_pivot)
    q = _system.balanced_static_solution(K, F, system.M, system.rigid_pivot)
    return q, left @ F, jnp.linalg.norm(left) * jnp.linalg.norm(F)


def _static_solution(system, level, F, balance_rtol=1e-8):
    q, imbalance, scale = _static_parts(system, level, F)
    if system.rigid_pivot is not None and not _is_traced(imbalance):
        imbalance, scale = abs(float(imbalance)), float(scale)
        if imbalance > balance_rtol * scale:
            raise ValueError(
                f"the load F is not balanced: the system has a rigid-body mode and "
                f"|l . F| = {imbalance:.3e} > {balance_rtol:g} |l| |F| = {balance_rtol * scale:.3e} "
                f"(l the left null vector of Kc + f Kt); a static solution exists only for l . F = 0"
            )
    return q


# ----------------------------------------------------------------------------- time step check


def check_time_step(system, dt, *, min_steps_per_period: float = 10.0, participation: float = 0.01):
    """Warnings (list of str) about whether dt resolves the modes that carry the response.

    The elastic natural frequencies are those of ``M, Kc + mean(f) Kt``; a mode carries
    the response when its share of the mesh force vector (kt_force) is above
    ``participation`` (1 %) of the total (share: squared modal component of M^-1 kt_force,
    mode shapes of unit mass norm). A warning is returned when none of those modes has at
    least ``min_steps_per_period`` steps per period; it names them. Needs concrete arrays
    (returns [] under tracing).

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1),
        ...                                    np.eye(1), np.zeros(1))
        >>> check_time_step(sys, 1e-3)
        []
    """
    if _is_traced(system):
        return []
    try:  # inside a jit trace even the mean of a concrete shape is abstract
        level = float(system.fluctuation.mean())
    except jax.errors.ConcretizationTypeError:
        return []
    M = np.asarray(system.M)
    K = np.asarray(system.Kc) + level * np.outer(
        np.asarray(system.kt_force), np.asarray(system.kt_deflection))
    u = np.asarray(system.kt_force)
    lam, modes = np.linalg.eig(np.linalg.solve(M, K))
    lam = lam.real
    # Unit mass norm of each mode shape.
    norms = np.sqrt(np.abs(np.einsum("ij,ik,kj->j", modes.conj(), M, modes)))
    modes = modes / norms
    coeff = np.linalg.solve(modes, np.linalg.solve(M, u))
    share = np.abs(coeff) ** 2
    scale = max(np.max(np.abs(lam)), 1e-300)
    elastic = lam > 1e-9 * scale
    if not np.any(elastic) or np.sum(share[elastic]) == 0.0:
        return []
    share = np.where(elastic, share, 0.0) / np.sum(share[elastic])
    freq = np.sqrt(np.maximum(lam, 0.0)) / (2.0 * np.pi)
    carrying = np.flatnonzero(elastic & (share > participation))
    steps = 1.0 / (freq[carrying] * dt)
    if np.any(steps >= min_steps_per_period):
        return []
    order = carrying[np.argsort(freq[carrying])]
    listed = ", ".join(
        f"{freq[i]:.4g} Hz ({1.0 / (freq[i] * dt):.2g} steps/period, {100 * share[i]:.0f} % of the mesh force)"
        for i in order
    )
    return [
        f"dt = {dt:g} s resolves none of the modes that carry the mesh response with "
        f">= {min_steps_per_period:g} steps per period: {listed}; use dt <= "
        f"{1.0 / (min_steps_per_period * np.min(freq[carrying])):.3g} s"
    ]


# ----------------------------------------------------------------------------- integrate


@dataclasses.dataclass(frozen=True)
class _Plan:
    """Static shape of one run (hashable: the key of the compiled computation)."""

    dt: float
    gamma: float
    beta: float
    n_steps: int
    chunk: int
    dofs: tuple
    history: bool
    every: int
    k_first: int      # first kept sample (step index)
    k_last: int       # last kept sample
    k_settle: int     # first step in the reductions
    velocities: bool
    accelerations: bool
    has_load: bool
    unroll: int
    progress: bool
    fit_chunk: bool = False   # the chunk length may move to divide a segment exactly
    power: float | None = None


def _check_number(name, value, *, positive=True):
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


def _check_scheme(gamma, beta):
    gamma = _check_number("gamma", gamma, positive=False)
    beta = _check_number("beta", beta, positive=False)
    if gamma < 0.5:
        raise ValueError(
            f"gamma must be >= 1/2 (below it the Newmark scheme adds energy), got gamma = {gamma!r}")
    if beta <= 0.0:
        raise ValueError(
            f"beta must be > 0 (the displacement form is implicit; explicit beta = 0 is not "
            f"supported), got beta = {beta!r}")
    if beta > 0.5:
        raise ValueError(f"beta must be <= 1/2, got beta = {beta!r}")
    return gamma, beta


def _check_system(system):
    if not isinstance(system, _system.LinearSystem):
        raise TypeError(f"system must be a wormjax.system.LinearSystem, got {type(system).__name__}")
    n = system.M.shape[0] if jnp.ndim(system.M) == 2 else -1
    expected = {"M": (n, n), "C": (n, n), "Kc": (n, n), "kt_force": (n,), "kt_deflection": (n,), "F": (n,)}
    for name, shape in expected.items():
        arr = getattr(system, name)
        if jnp.shape(arr) != shape:
            raise ValueError(f"system.{name} must have shape {shape}, got {jnp.shape(arr)}")
        if jnp.result_type(arr) != jnp.float64:
            raise TypeError(f"system.{name} must be float64, got {jnp.result_type(arr)}")
        if not _is_traced(arr) and not np.all(np.isfinite(np.asarray(arr))):
            raise ValueError(f"system.{name} must be finite, got non-finite entries")
    return n


def _check_vector(name, value, n):
    arr = jnp.asarray(value, dtype=jnp.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if not _is_traced(arr) and not np.all(np.isfinite(np.asarray(arr))):
        raise ValueError(f"{name} must be finite, got {np.asarray(arr)}")
    return arr


def _resolve_dofs(dofs, names, n):
    if dofs is None:
        return tuple(range(n))
    if isinstance(dofs, (str, int, np.integer)):
        dofs = (dofs,)
    out = []
    for d in dofs:
        if isinstance(d, str):
            if d not in names:
                raise ValueError(f"save.dofs: unknown DOF {d!r}; known: {names}")
            out.append(names.index(d))
        elif isinstance(d, (int, np.integer)) and 0 <= int(d) < n:
            out.append(int(d))
        else:
            raise ValueError(f"save.dofs: {d!r} is neither a DOF name nor an index in [0, {n})")
    if len(set(out)) != len(out):
        raise ValueError(f"save.dofs lists a DOF twice: {dofs}")
    return tuple(out)


def _step_index(t, dt, mode):
    # Times given as multiples of dt land on that step despite round-off.
    x = t / dt
    return int(math.ceil(x - 1e-9)) if mode == "ceil" else int(math.floor(x + 1e-9))


def integrate(
    system,
    *,
    t_end,
    dt,
    gamma=0.5,
    beta=0.25,
    q0=None,
    v0=None,
    save: Save | None = None,
    load: Load | None = None,
    progress: Callable | None = None,
    chunk_steps: int | None = None,
    unroll: int = 2,
    check_dt: bool = True,
) -> Response:
    """Integrate the system from t = 0 to t_end with the Newmark (gamma, beta) scheme.

    t_end, dt: end time and step (s), concrete numbers; the run takes
        ``ceil(t_end / dt)`` steps (so it ends at ``n_steps * dt >= t_end``).
    gamma, beta: Newmark parameters; (1/2, 1/4) average acceleration (default,
        unconditionally stable, second order), (1/2, 1/6) linear acceleration.
        gamma >= 1/2 and 0 < beta <= 1/2; beta < (gamma + 1/2)^2 / 4 is only
        conditionally stable (a warning is issued).
    q0, v0: initial displacements and velocities (n,). Default q0: the static equilibrium
        under F(0) at f(0) (see :func:`static_equilibrium`); default v0: zero. The initial
        acceleration always satisfies the equation of motion at t = 0.
    save: :class:`Save` (default: history of every DOF at every step).
    load: optional :class:`Load`, a time-dependent load added to system.F.
    progress: optional ``callable(fraction_done, steps_done, total_steps)`` called
        between chunks (host callback; nothing is added to the computation when None).
        Reported for calls outside jit/vmap/grad; ignored inside them.
    chunk_steps: steps per checkpointed chunk (default ~sqrt(n_steps)); memory of reverse
        mode is about ``n_steps / chunk_steps + chunk_steps`` states.
    unroll: unrolling of the inner step loop (a speed knob; results are identical).
    check_dt: issue the :func:`check_time_step` warnings.

    A non-finite state raises :class:`NonFiniteError` naming the first bad step when the
    result is concrete; under jit/vmap/grad the index is returned in
    ``Response.first_nonfinite`` (-1 when all is finite).

    Example:
        >>> import numpy as np, wormjax
        >>> sys = wormjax.system.from_matrices(np.eye(2), 0.1 * np.eye(2), np.diag([1.0, 4.0]),
        ...                                    np.zeros((2, 2)), np.zeros(2))
        >>> out = integrate(sys, t_end=10.0, dt=1e-2, q0=np.ones(2), v0=np.zeros(2),
        ...                 save=Save(history=False))
        >>> out.stats.peak.shape, out.q is None
        ((2,), True)
    """
    n = _check_system(system)
    t_end = _check_number("t_end", t_end)
    dt = _check_number("dt", dt)
    gamma, beta = _check_scheme(gamma, beta)
    if dt > t_end:
        raise ValueError(f"dt must not exceed t_end, got dt = {dt!r} > t_end = {t_end!r}")
    if beta < (gamma + 0.5) ** 2 / 4.0 - 1e-12:
        warnings.warn(
            f"Newmark (gamma={gamma:g}, beta={beta:g}) is only conditionally stable "
            f"(beta < (gamma + 1/2)^2 / 4); keep dt well below the shortest period / pi",
            stacklevel=2)
    save = Save() if save is None else save
    if not isinstance(save, Save):
        raise TypeError(f"save must be a wormjax.newmark.Save, got {type(save).__name__}")
    if load is not None:
        if not isinstance(load, Load):
            raise TypeError(f"load must be a wormjax.newmark.Load, got {type(load).__name__}")
        load = Load(direction=_check_vector("load.direction", load.direction, n), shape=load.shape)
    n_steps = max(1, _step_index(t_end, dt, "ceil"))
    if not isinstance(save.every, (int, np.integer)) or isinstance(save.every, bool) or save.every < 1:
        raise ValueError(f"save.every must be an integer >= 1, got {save.every!r}")
    every = int(save.every)
    settle = _check_number("save.settle_time", save.settle_time, positive=False)
    if settle < 0.0 or settle > n_steps * dt:
        raise ValueError(f"save.settle_time must be in [0, t_end], got {settle!r} (t_end = {t_end!r})")
    t_start = _check_number("save.t_start", save.t_start, positive=False)
    t_stop = n_steps * dt if save.t_stop is None else _check_number("save.t_stop", save.t_stop, positive=False)
    if not 0.0 <= t_start <= t_stop:
        raise ValueError(f"save needs 0 <= t_start <= t_stop, got t_start = {t_start!r}, t_stop = {t_stop!r}")
    k_first = every * -(-max(0, _step_index(t_start, dt, "ceil")) // every)
    k_last = every * (min(n_steps, _step_index(t_stop, dt, "floor")) // every)
    history = bool(save.history)
    if history and k_first > k_last:
        raise ValueError(
            f"the history window [{t_start!r}, {t_stop!r}] s holds no sample every {every} steps of dt = {dt!r}")
    if save.observables is not None:
        obs = save.observables
        if not isinstance(obs, Observables):
            raise TypeError(f"save.observables must be Observables, got {type(obs).__name__}")
        if jnp.shape(obs.matrix) != (obs.size, n) or jnp.shape(obs.ref) != (obs.size,):
            raise ValueError(
                f"save.observables: matrix must be ({obs.size}, {n}) and ref ({obs.size},), got "
                f"{jnp.shape(obs.matrix)} and {jnp.shape(obs.ref)}")
    dofs = _resolve_dofs(save.dofs, tuple(system.dof_names) or tuple(f"q{i}" for i in range(n)), n)
    if chunk_steps is None:
        chunk = max(64, int(math.ceil(math.sqrt(n_steps))))
    else:
        if not isinstance(chunk_steps, (int, np.integer)) or isinstance(chunk_steps, bool) or chunk_steps < 1:
            raise ValueError(f"chunk_steps must be an integer >= 1, got {chunk_steps!r}")
        chunk = int(chunk_steps)
    chunk = min(chunk, n_steps)
    if progress is not None and not callable(progress):
        raise TypeError(f"progress must be callable(fraction, steps_done, total_steps), got {progress!r}")
    if not isinstance(unroll, (int, np.integer)) or unroll < 1:
        raise ValueError(f"unroll must be an integer >= 1, got {unroll!r}")
    power = None if save.power is None else _check_number("save.power", save.power)

    if q0 is None:
        f0 = system.fluctuation(jnp.asarray(0.0))
        F0 = system.F if load is None else system.F + load.shape(jnp.asarray(0.0)) * load.direction
        q0 = _static_solution(system, f0, F0)
    else:
        q0 = _check_vector("q0", q0, n)
    v0 = jnp.zeros(n) if v0 is None else _check_vector("v0", v0, n)

    if check_dt:
        for message in check_time_step(system, dt):
            warnings.warn(message, stacklevel=2)

    # Under jit/vmap/grad the run happens later, when no progress function is current.
    tracing = isinstance(jnp.asarray(0.0) * 1.0, jax.core.Tracer) or _is_traced(system, q0, v0)
    plan = _Plan(
        dt=dt, gamma=gamma, beta=beta, n_steps=n_steps, chunk=chunk, dofs=dofs, history=history,
        every=every, k_first=k_first, k_last=k_last, k_settle=_step_index(settle, dt, "ceil"),
        velocities=bool(save.velocities), accelerations=bool(save.accelerations),
        has_load=load is not None, unroll=int(unroll), power=power,
        progress=progress is not None and not tracing, fit_chunk=chunk_steps is None,
    )
    ops = _operators_jit(system, dt, gamma, beta, None if load is None else load.direction)
    if not plan.progress:
        out = _run(system, ops, q0, v0, save.observables, load, plan)
    else:
        # The compiled callback calls whatever sink is current, so a new progress
        # function does not cost a new compilation.
        _progress_sink.append(progress)
        try:
            out = _run(system, ops, q0, v0, save.observables, load, plan)
            jax.block_until_ready(out)
            jax.effects_barrier()
        finally:
            _progress_sink.pop()
    if not _is_traced(out.first_nonfinite):
        bad = int(out.first_nonfinite)
        if bad >= 0:
            raise NonFiniteError(
                f"non-finite state at step {bad} (t = {bad * dt:.6g} s) of {n_steps}; the system "
                f"is unstable or the inputs are not finite (check q0, v0 and the system arrays)")
    return out


def _segment_chunk(length: int, target: int, unit: int, fit: bool) -> int:
    """Chunk length for a segment: a multiple of ``unit`` near ``target``; with ``fit``, one
    that divides the segment if there is one within a factor 2 (no remainder chunk to
    compile separately)."""
    base = max(1, round(target / unit))
    if fit and length % unit == 0:
        units = length // unit
        for m in sorted(range(max(1, base // 2), 2 * base + 1), key=lambda m: abs(m - base)):
            if units % m == 0:
                return m * unit
    return base * unit


_progress_sink: list = []   # progress callables of the runs in flight (innermost last)


def _run_impl(system, ops, q0, v0, obs, load, plan: _Plan) -> Response:
    dt, n_steps = plan.dt, plan.n_steps
    n = q0.shape[0]
    w = system.kt_deflection
    # All DOFs kept: plain slicing, no gather.
    dofs = slice(None) if plan.dofs == tuple(range(n)) else np.asarray(plan.dofs)
    n_ch = len(plan.dofs) + (0 if obs is None else obs.size)
    scaled = None if obs is None else jnp.asarray(obs.scaled, dtype=bool)
    keep_full = plan.history and plan.accelerations   # a needs all of q and v
    keep_v = plan.history and (plan.velocities or plan.accelerations)

    def f_at(ks):
        return jax.vmap(system.fluctuation)(ks * (dt * system.mesh_frequency))

    def g_at(ks):
        if load is None:
            return jnp.zeros(ks.shape)
        return jax.vmap(load.shape)(ks * dt)

    def channels(q, f):
        parts = [q[..., dofs]]
        if obs is not None:
            y = q @ obs.matrix.T - obs.ref
            parts.append(jnp.where(scaled, y * f[..., None], y))
        return jnp.concatenate(parts, axis=-1)

    def sample(q, v, f, g):
        """History record of a block of states (k, n)."""
        rec = {"q": q[..., dofs]}
        if plan.velocities:
            rec["v"] = v[..., dofs]
        if plan.accelerations:
            rec["a"] = _acceleration(ops, q, v, f, g, w)[..., dofs]
        if obs is not None:
            rec["y"] = channels(q, f)[..., len(plan.dofs):]
        return rec

    def reduce(red, y, mask):
        peak, hi, lo, sq, total = red[:5]
        m = mask[:, None]
        out = (
            jnp.maximum(peak, jnp.max(jnp.where(m, jnp.abs(y), 0.0), axis=0)),
            jnp.maximum(hi, jnp.max(jnp.where(m, y, -jnp.inf), axis=0)),
            jnp.minimum(lo, jnp.min(jnp.where(m, y, jnp.inf), axis=0)),
            sq + jnp.sum(jnp.where(m, y * y, 0.0), axis=0),
            total + jnp.sum(jnp.where(m, y, 0.0), axis=0),
        )
        if plan.power is None:
            return out
        # Running log-sum-exp of p log|y| with a max shift: (shift, sum of exp(p log|y| - shift)).
        # The shift is a constant of the gradient (the value does not depend on it).
        shift, acc = red[5:]
        y2 = y * y
        live = m & (y2 > 0.0)
        z = jnp.where(live, (0.5 * plan.power) * jnp.log(jnp.where(live, y2, 1.0)), -jnp.inf)
        new = jax.lax.stop_gradient(jnp.maximum(shift, jnp.max(z, axis=0)))
        base = jnp.where(jnp.isfinite(new), new, 0.0)
        acc = acc * jnp.exp(jnp.where(jnp.isfinite(shift), shift - base, -jnp.inf)) \
            + jnp.sum(jnp.exp(z - base), axis=0)
        return out + (new, acc)

    def step(z, x):
        f_now, phi_next, g_now, g_next = x
        y = ops.R @ z
        p = y[2 * n + 1]
        c = y[2 * n] + ops.c0 - f_now * ops.kappa * p
        z_next = y[: 2 * n] + ops.b - (f_now * p) * ops.s - (phi_next * c) * ops.S
        if plan.has_load:
            c_load = g_now * ops.k_now + g_next * ops.k_next
            z_next = z_next + g_now * ops.b_now + g_next * ops.b_next - (phi_next * c_load) * ops.S
        out = z_next if keep_full else (z_next[: 2 * n] if keep_v else z_next[:n])
        return z_next, out

    def make_chunk(length: int, keep: bool):
        def chunk(carry, start):
            z, red, bad = carry
            ks = start + jnp.arange(length + 1)
            f = f_at(ks)
            g = g_at(ks)
            xs = (f[:-1], _phi(f[1:], ops.sigma), g[:-1], g[1:])
            if plan.has_load:
                z, Z = jax.lax.scan(step, z, xs, unroll=plan.unroll)
            else:
                z, Z = _rank_one_steps(plan.unroll, ops.R, ops.b, ops.s, ops.S, ops.c0, ops.kappa,
                                       z, xs[0], xs[1])
                Z = Z if (keep_full or keep_v) else Z[:, :n]
            q = Z[:, :n]
            red = reduce(red, channels(q, f[1:]), ks[1:] >= plan.k_settle)
            row_bad = ~jnp.all(jnp.isfinite(Z), axis=1)
            bad = jnp.where((bad < 0) & jnp.any(row_bad), start + 1 + jnp.argmax(row_bad), bad)
            rec = None
            if keep:
                pick = slice(plan.every - 1, None, plan.every)
                v = Z[pick, n: 2 * n] if keep_v else None
                rec = sample(q[pick], v, f[1:][pick], g[1:][pick])
            return (z, red, bad), rec
        return jax.checkpoint(chunk, prevent_cse=False)

    def report(done):
        d = int(done)
        if _progress_sink:
            _progress_sink[-1](d / n_steps, d, n_steps)

    def segment(carry, k0: int, k1: int, keep: bool):
        """Steps k0 -> k1; with keep, records the samples at k0 + every, ..., k1."""
        length = k1 - k0
        c = _segment_chunk(length, plan.chunk, plan.every if keep else 1, plan.fit_chunk)
        n_full, rest = divmod(length, c)
        records = []
        if n_full:
            body = make_chunk(c, keep)

            def outer(carry, start):
                carry, rec = body(carry, start)
                if plan.progress:
                    jax.debug.callback(report, start + c, ordered=True)
                return carry, rec

            starts = k0 + c * jnp.arange(n_full)
            carry, rec = jax.lax.scan(outer, carry, starts)
            if keep:
                records.append(jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), rec))
        if rest:
            carry, rec = make_chunk(rest, keep)(carry, jnp.asarray(k0 + n_full * c))
            if plan.progress:
                jax.debug.callback(report, jnp.asarray(k1), ordered=True)
            if keep:
                records.append(rec)
        return carry, records

    # f and g at t = 0, at the first kept sample and at the end, in one evaluation (each
    # evaluation of the shape is compiled code of its own).
    special = jnp.asarray([0, plan.k_first, n_steps])
    f_special, g_special = f_at(special), g_at(special)
    f0 = f_special[:1]
    z = jnp.concatenate([q0, v0])
    empty = jnp.zeros(n_ch)
    red = (empty, empty - jnp.inf, empty + jnp.inf, empty, empty)
    if plan.power is not None:
        red = red + (empty - jnp.inf, empty)
    if plan.k_settle == 0:
        red = reduce(red, channels(q0[None], f0), jnp.ones(1, dtype=bool))
    carry = (z, red, jnp.where(jnp.all(jnp.isfinite(z)), -1, 0))

    records = []
    if plan.history:
        carry, _ = segment(carry, 0, plan.k_first, False)
        zk = carry[0]
        records.append(sample(zk[None, :n], zk[None, n:], f_special[1:2], g_special[1:2]))
        carry, recs = segment(carry, plan.k_first, plan.k_last, True)
        records += recs
        carry, _ = segment(carry, plan.k_last, n_steps, False)
    else:
        carry, _ = segment(carry, 0, n_steps, False)

    z, red, bad = carry
    peak, hi, lo, sq, total = red[:5]
    count = n_steps + 1 - plan.k_settle
    smooth = None
    if plan.power is not None:
        shift, acc = red[5:]
        base = jnp.where(jnp.isfinite(shift), shift, 0.0)
        smooth = jnp.exp((base + jnp.log(acc / count)) / plan.power)
    names = tuple(system.dof_names) or tuple(f"q{i}" for i in range(n))
    kept_names = tuple(names[i] for i in plan.dofs)
    obs_names = () if obs is None else obs.names
    stats = Stats(peak=peak, max=hi, min=lo, rms=jnp.sqrt(sq / count), mean=total / count,
                  names=kept_names + obs_names, smooth_peak=smooth)
    q_end, v_end = z[:n], z[n:]
    a_end = _acceleration(ops, q_end[None], v_end[None], f_special[2:], g_special[2:], w)[0]
    hist = {}
    t = None
    if plan.history:
        hist = {k: jnp.concatenate([r[k] for r in records], axis=0) for k in records[0]}
        t = jnp.arange(plan.k_first, plan.k_last + 1, plan.every) * dt
    return Response(
        t=t, q=hist.get("q"), v=hist.get("v"), a=hist.get("a"), y=hist.get("y"),
        stats=stats, final=State(q=q_end, v=v_end, a=a_end), first_nonfinite=bad,
        dof_names=kept_names, observable_names=obs_names, dt=dt, n_steps=n_steps,
    )


_run = jax.jit(_run_impl, static_argnames=("plan",))


# ----------------------------------------------------------------------------- steps and their VJP
#
# A chunk of steps without time-dependent load is its own differentiable primitive. Left
# to autodiff, the transposed scan would add the 30 x 28 outer product ybar z^T into the
# cotangent of R at every step, which costs several forward steps; here the backward pass
# runs only R^T ybar per step, and the cotangents of the step operators are sums over the
# chunk taken afterwards as matrix products.


def _steps_forward(unroll, R, b, s, S, c0, kappa, z0, f_now, phi_next):
    m = b.shape[0]

    def step(z, x):
        f, phi = x
        y = R @ z
        p = y[m + 1]
        c = y[m] + c0 - f * kappa * p
        z_next = y[:m] + b - (f * p) * s - (phi * c) * S
        return z_next, z_next

    return jax.lax.scan(step, z0, (f_now, phi_next), unroll=unroll)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _rank_one_steps(unroll, R, b, s, S, c0, kappa, z0, f_now, phi_next):
    """States z_1..z_c of c steps from z0 (the final state and the stacked states)."""
    return _steps_forward(unroll, R, b, s, S, c0, kappa, z0, f_now, phi_next)


def _rank_one_steps_fwd(unroll, R, b, s, S, c0, kappa, z0, f_now, phi_next):
    z_end, Z = _steps_forward(unroll, R, b, s, S, c0, kappa, z0, f_now, phi_next)
    return (z_end, Z), (R, b, s, S, c0, kappa, z0, f_now, phi_next, Z)


def _rank_one_steps_bwd(unroll, residuals, cotangents):
    R, b, s, S, c0, kappa, z0, f, phi, Z = residuals
    ct_end, ct_Z = cotangents
    m = b.shape[0]
    before = jnp.concatenate([z0[None], Z[:-1]])           # state entering each step
    y = before @ R.T
    p = y[:, m + 1]
    c = y[:, m] + c0 - f * kappa * p

    # One matrix-vector product per step: [S; s; R^T] applied to g gives S.g, s.g and R_top^T g.
    R_top_t, r_c, r_p = R[:m].T, R[m], R[m + 1]
    probe = jnp.concatenate([S[None], s[None], R_top_t])

    def back(z_bar, x):
        ct_out, f_n, phi_n = x
        g = z_bar + ct_out                                   # cotangent of the step's result
        w = probe @ g
        c_bar = -phi_n * w[0]
        p_bar = -f_n * (w[1] + kappa * c_bar)
        return w[2:] + c_bar * r_c + p_bar * r_p, g

    # The loop emits g alone (fewer writes per step); c_bar and p_bar follow from it.
    z0_bar, G = jax.lax.scan(back, ct_end, (ct_Z, f, phi), reverse=True, unroll=unroll)
    G_s, G_S = G @ s, G @ S
    c_bar = -phi * G_S
    p_bar = -f * (G_s + kappa * c_bar)
    Y_bar = jnp.concatenate([G, c_bar[:, None], p_bar[:, None]], axis=1)
    return (
        Y_bar.T @ before,                                    # R
        jnp.sum(G, axis=0),                                  # b
        -(f * p) @ G,                                        # s
        -(phi * c) @ G,                                      # S
        jnp.sum(c_bar),                                      # c0
        -jnp.sum(f * p * c_bar),                             # kappa
        z0_bar,
        -p * G_s - kappa * p * c_bar,                        # f_now
        -c * G_S,                                            # phi_next
    )


_rank_one_steps.defvjp(_rank_one_steps_fwd, _rank_one_steps_bwd)
