"""Gradient-based design tuning with optax, subject to Floquet stability.

Minimises the smooth peak amplitude (:func:`wormjax._design.metrics.peak_amplitude` with
``smooth="lse"``) of one DOF over chosen parameters, each kept inside its bounds by the
reparametrisation

    p = exp(log lo + (log hi - log lo) * sigmoid(z)),

so the optimiser (Adam on z) can never leave the bounds and steps are relative changes of
p. Stability is a constraint: the loss is

    log(peak) + weight * (max(0, radius - (1 - margin)) / margin)^2,

with radius the Floquet radius of the discretised system (differentiable,
:func:`wormjax._response.steady_state.floquet_radius`). A point whose radius exceeds ``1 - margin`` is
never reported as the optimum. The path (every iterate's parameters, loss, smooth peak and
radius) is kept so that the result can be checked and plotted.

Default bounds (``MATERIAL_BOUNDS``): tooth stiffnesses k_w and k_g between the cast-iron
tooth (0.35e8 N/m, the softest material of the presets) and 1.5e8 N/m (a steel tooth, 1e8
N/m in the presets, with a 50 % wider face). Any other stiffness: a factor 3 either side of
its starting value.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import optax

from wormjax._design import metrics as _metrics
from wormjax._model import contact as _contact
from wormjax import _defaults
from wormjax._model import assembly as _assembly
from wormjax._integrate import newmark as _newmark
from wormjax._response import steady_state as _steady_state
from wormjax._periodic import orbit as _orbit

DEFAULT_CHANNEL = "theta_gy"
DEFAULT_PARAMETERS = ("k_w", "k_g")
DEFAULT_MARGIN = 2e-4
DEFAULT_PENALTY_WEIGHT = 10.0
DEFAULT_LEARNING_RATE = _defaults.TUNE_LEARNING_RATE
DEFAULT_ITERATIONS = _defaults.TUNE_ITERATIONS
DEFAULT_SHARPNESS = 100.0
OTHER_FACTOR = 3.0
MATERIAL_BOUNDS = {"k_w": (0.35e8, 1.5e8), "k_g": (0.35e8, 1.5e8)}


def default_bounds(params, names) -> dict:
    """Bounds (SI) of each tuned parameter: ``MATERIAL_BOUNDS`` or a factor 3 about its value."""
    out = {}
    for name in names:
        if name in MATERIAL_BOUNDS:
            out[name] = MATERIAL_BOUNDS[name]
        else:
            v = float(getattr(params, name))
            out[name] = (v / OTHER_FACTOR, v * OTHER_FACTOR)
    return out


def check_bounds(params, bounds: dict, *, where: str = "tune.bounds") -> None:
    """Raise ValueError unless 0 < low < start < high for every bounded parameter; messages
    start with ``[where]``."""
    for name, (lo, hi) in bounds.items():
        start = float(getattr(params, name))
        if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
            raise ValueError(f"[{where}] {name} = [{lo!r}, {hi!r}]: must be 0 < low < high")
        if not lo < start < hi:
            raise ValueError(f"[{where}] {name} = [{lo!r}, {hi!r}]: the starting value "
                             f"{start!r} must lie strictly inside the bounds")


def check_margin(margin) -> float:
    """The Floquet margin (radius <= 1 - margin) as a float; raises ValueError outside (0, 1).
    None gives :data:`DEFAULT_MARGIN`."""
    value = DEFAULT_MARGIN if margin is None else float(margin)
    if not 0.0 < value < 1.0:
        raise ValueError(f"margin must be in (0, 1), got margin = {margin!r}")
    return value


def to_unbounded(value, lo, hi):
    u = (jnp.log(value) - jnp.log(lo)) / (jnp.log(hi) - jnp.log(lo))
    return jnp.log(u) - jnp.log1p(-u)


def to_bounded(z, lo, hi):
    return jnp.exp(jnp.log(lo) + (jnp.log(hi) - jnp.log(lo)) * jax.nn.sigmoid(z))


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """The tuning's path and optimum.

    parameters: the tuned fields. channel: the channel whose smooth peak is minimised.
    bounds: field -> (lo, hi) (SI). path: one dict per iterate (``loss``, ``peak``
    (smooth), ``floquet_radius``, ``feasible`` and each parameter in SI). best: the
    feasible iterate of lowest loss (the start if none is better). params: the parameter
    set at ``best``. stopped: why the iterations ended before ``iterations`` were done
    (a non-finite loss or gradient), else None. settings: the run and optimiser settings.
    """

    parameters: tuple
    channel: str
    bounds: dict
    path: list
    best: dict
    params: object
    settings: dict
    stopped: str | None = None

    def to_dict(self) -> dict:
        return dict(parameters=list(self.parameters), channel=self.channel,
                    bounds={k: list(v) for k, v in self.bounds.items()}, path=self.path, best=self.best,
                    start=self.path[0], stopped=self.stopped, settings=self.settings)


def tune(params, parameters=DEFAULT_PARAMETERS, *, channel: str = DEFAULT_CHANNEL, bounds=None,
         iterations: int = DEFAULT_ITERATIONS, learning_rate: float = DEFAULT_LEARNING_RATE,
         response: str = "steady", dt: float | None = None, steps_per_period: int | None = None,
         t_end: float | None = None, settle_time: float | None = None,
         formulation: str = "consistent", contact: str = "linear",
         gamma: float = _defaults.GAMMA, beta: float = _defaults.BETA,
         margin: float | None = None, penalty_weight: float = DEFAULT_PENALTY_WEIGHT,
         sharpness: float = DEFAULT_SHARPNESS, adjoint=_newmark.CheckpointAdjoint(),
         progress=None) -> TuneResult:
    """Minimise the smooth peak of ``channel`` over ``parameters`` within ``bounds``.

    Args:
        params: the starting :class:`wormjax.Params`.
        parameters: the fields tuned. channel: a DOF or channel name (its smooth peak).
        bounds: field -> (lo, hi) (SI); default :func:`default_bounds`.
        iterations: optimiser iterations (Adam steps); the path has ``iterations + 1``
            evaluations unless a non-finite loss or gradient stops it first (the result's
            ``stopped`` says so, and no step is taken from it).
        learning_rate: Adam's, on the reparametrised variables.
        response: ``"steady"`` (default: the operating state's smooth peak) or
            ``"transient"`` (a run of t_end from rest, peaks after settle_time).
        dt, steps_per_period, t_end, settle_time, formulation, contact, gamma, beta,
            sharpness, adjoint: as :func:`wormjax.peak_amplitude`. With a contact law the
            Floquet margin, where asked for, is the linear mesh's radius.
        margin, penalty_weight: the stability constraint (module docstring).
        progress: callable(iteration, iterations, record) after each evaluation.

    Returns:
        A :class:`TuneResult`.

    Example:
        >>> import wormjax
        >>> r = wormjax.tune(wormjax.paper_preset(), ["k_g"], iterations=1, steps_per_period=2000)
        >>> len(r.path)
        2
    """
    parameters = tuple(parameters)
    margin = check_margin(margin)
    if not (isinstance(iterations, int) and not isinstance(iterations, bool) and iterations >= 0):
        raise ValueError(f"iterations must be an integer >= 0, got {iterations!r}")
    bounds = dict(default_bounds(params, parameters), **(bounds or {}))
    bounds = {k: tuple(map(float, bounds[k])) for k in parameters}
    check_bounds(params, bounds)
    _metrics.channel_key(channel)
    _metrics.check_response(response, t_end=t_end, settle_time=settle_time)
    run = dict(response=response, formulation=formulation, contact=_contact.check_law(contact),
               gamma=gamma, beta=beta, adjoint=adjoint)
    # The period's steps are fixed before the loss is traced (the mesh frequency may be tuned).
    steps = _orbit.resolve_steps(_assembly.mesh_frequency(params), dt if response == "steady" else None,
                                  steps_per_period)[0]
    if response == "steady":
        run["steps_per_period"] = steps
    if response == "transient":
        t_end = _defaults.T_END if t_end is None else float(t_end)
        settle_time = _defaults.settle_time(t_end, settle_time)
        run.update(dt=_defaults.DT if dt is None else dt, t_end=t_end, settle_time=settle_time)
    lo = jnp.array([bounds[k][0] for k in parameters])
    hi = jnp.array([bounds[k][1] for k in parameters])
    r_max = 1.0 - margin

    def unpack(z):
        values = to_bounded(z, lo, hi)
        return params.replace(**{k: values[i] for i, k in enumerate(parameters)}), values

    def loss_fn(z):
        p, _ = unpack(z)
        peak = _metrics.peak_amplitude(p, channel, smooth="lse", sharpness=sharpness, **run)
        radius = _steady_state.floquet_radius(p, steps_per_period=steps, formulation=formulation,
                                            gamma=gamma, beta=beta)
        excess = jax.nn.relu(radius - r_max) / margin
        return jnp.log(peak) + penalty_weight * excess**2, (peak, radius)

    value_and_grad = jax.jit(jax.value_and_grad(loss_fn, has_aux=True))
    z = to_unbounded(jnp.array([float(getattr(params, k)) for k in parameters]), lo, hi)
    optimiser = optax.adam(learning_rate)
    state = optimiser.init(z)
    path, stopped = [], None
    for i in range(iterations + 1):
        (loss, (peak, radius)), grad = value_and_grad(z)
        _, values = unpack(z)
        record = dict(loss=float(loss), peak=float(peak), floquet_radius=float(radius),
                      feasible=bool(float(radius) <= r_max),
                      **{k: float(values[j]) for j, k in enumerate(parameters)})
        path.append(record)
        if progress is not None:
            progress(i, iterations, record)
        if i == iterations:
            break
        if not (math.isfinite(float(loss)) and np.all(np.isfinite(np.asarray(grad)))):
            stopped = (f"stopped at iteration {i}: the loss is {float(loss):.6g} and its gradient "
                       f"{np.asarray(grad).tolist()} (no operating state or a non-finite run there); "
                       f"no step was taken from it")
            warnings.warn(stopped, stacklevel=2)
            break
        updates, state = optimiser.update(grad, state, z)
        z = optax.apply_updates(z, updates)
    feasible = [r for r in path if r["feasible"] and math.isfinite(r["loss"])]
    best = min(feasible, key=lambda r: r["loss"]) if feasible else path[0]
    best_params = params.replace(**{k: best[k] for k in parameters})
    settings = dict(iterations=iterations, learning_rate=learning_rate, **run, margin=margin,
                    penalty_weight=penalty_weight, sharpness=sharpness,
                    reparametrisation="p = exp(log lo + (log hi - log lo) sigmoid(z)), Adam on z")
    settings["adjoint"] = type(adjoint).__name__
    return TuneResult(parameters=parameters, channel=channel, bounds=bounds, path=path, best=best,
                      params=best_params, settings=settings, stopped=stopped)
