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

Robust tuning (``objective=RobustObjective(...)``): where some parameters are uncertain
(friction anywhere in 0.05-0.08 over the drive's life), the peak minimised is a statistic of
the smooth peaks over S fixed samples of them (a Latin hypercube, uniform on their ranges,
drawn once from the seed so that the objective is deterministic and smooth): their mean,
their mean + k standard deviations, or their q-quantile (linear interpolation); the samples
run vmapped in one program. The stability constraint holds at every sample: the penalty
is the sum of every sample's term above. A sample without an operating state makes the
loss non-finite, so the start must have one at every sample (the iterations stop at such
a point, as they do without samples).

Default bounds (``MATERIAL_BOUNDS``): tooth stiffnesses k_w and k_g between the cast-iron
tooth (0.35e8 N/m, the softest material of the presets) and 1.5e8 N/m (a steel tooth, 1e8
N/m in the presets, with a 50 % wider face). Any other stiffness: a factor 3 either side of
its starting value.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from wormjax._design import metrics as _metrics
from wormjax._design import sensitivity as _sensitivity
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


STATISTICS = ("mean", "mean_std", "quantile")


@dataclasses.dataclass(frozen=True)
class RobustObjective:
    """The statistic of the peak over uncertain parameters that :func:`tune` minimises.

    uncertain: Params field -> (low, high) (SI), each uniform on its range. statistic:
    ``"mean"``, ``"mean_std"`` (mean + k standard deviations, ddof 0) or ``"quantile"``
    (the q-quantile). k, quantile: their parameters. samples: S, the fixed samples of the
    uncertain parameters (a Latin hypercube from ``seed``).

    Example:
        >>> import wormjax
        >>> obj = wormjax.RobustObjective({"mu": (0.05, 0.06)}, statistic="quantile", quantile=0.9, samples=4)
        >>> obj.points().shape
        (4, 1)
    """

    uncertain: dict
    statistic: str = "mean"
    k: float = 2.0
    quantile: float = 0.9
    samples: int = 16
    seed: int = 0

    def check(self) -> "RobustObjective":
        """Raises ValueError naming the setting that is wrong; returns self."""
        _sensitivity.check_ranges(self.uncertain)
        if self.statistic not in STATISTICS:
            raise ValueError(f"statistic must be one of {STATISTICS}, got statistic = {self.statistic!r}")
        if not (math.isfinite(float(self.k)) and float(self.k) >= 0.0):
            raise ValueError(f"k must be a finite number >= 0, got k = {self.k!r}")
        if not 0.0 < float(self.quantile) < 1.0:
            raise ValueError(f"quantile must be in (0, 1), got quantile = {self.quantile!r}")
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) or self.samples < 2:
            raise ValueError(f"samples must be an integer >= 2, got samples = {self.samples!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got seed = {self.seed!r}")
        return self

    def points(self) -> np.ndarray:
        """(S, U) the samples of the uncertain parameters (SI), in the order of ``uncertain``."""
        ranges = _sensitivity.check_ranges(self.uncertain)
        return _sensitivity.sample_plan("dgsm", ranges, self.samples, self.seed)

    def reduce(self, peaks):
        """The statistic of (S,) peaks (differentiable)."""
        if self.statistic == "mean":
            return jnp.mean(peaks)
        if self.statistic == "mean_std":
            return jnp.mean(peaks) + self.k * jnp.std(peaks)
        return jnp.quantile(peaks, self.quantile)

    # A static setting of the compiled tuning loss: hashed and compared by its fields, the
    # uncertain ranges in their order (the order of the samples' columns).
    def _key(self) -> tuple:
        return (tuple((k, tuple(v)) for k, v in self.uncertain.items()), self.statistic, self.k,
                self.quantile, self.samples, self.seed)

    def __hash__(self):
        return hash(self._key())

    def __eq__(self, other):
        return isinstance(other, RobustObjective) and self._key() == other._key()

    def to_dict(self) -> dict:
        return dict(uncertain={k: list(v) for k, v in self.uncertain.items()}, statistic=self.statistic,
                    k=self.k, quantile=self.quantile, samples=self.samples, seed=self.seed)


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """The tuning's path and optimum.

    parameters: the tuned fields. channel: the channel whose smooth peak is minimised.
    bounds: field -> (lo, hi) (SI). path: one dict per iterate (``loss``, ``peak``
    (smooth; with a :class:`RobustObjective` its statistic over the samples),
    ``floquet_radius`` (the largest over the samples), ``feasible`` and each parameter in SI). best: the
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
         objective: RobustObjective | None = None, progress=None) -> TuneResult:
    """Minimise the smooth peak of ``channel`` over ``parameters`` within ``bounds``.

    Args:
        params: the starting :class:`wormjax.Params`.
        parameters: the fields tuned.
        channel: a DOF or channel name (its smooth peak).
        bounds: field -> (lo, hi) (SI); default :func:`default_bounds`.
        iterations: optimiser iterations (Adam steps); the path has ``iterations + 1``
            evaluations unless a non-finite loss or gradient stops it first (the result's
            ``stopped`` says so, and no step is taken from it).
        learning_rate: Adam's, on the reparametrised variables.
        response: ``"steady"`` (default: the operating state's smooth peak) or
            ``"transient"`` (a run of t_end from rest, peaks after settle_time).
        dt: as :func:`wormjax.peak_amplitude`.
        steps_per_period: as :func:`wormjax.peak_amplitude`.
        t_end: as :func:`wormjax.peak_amplitude`.
        settle_time: as :func:`wormjax.peak_amplitude`.
        formulation: as :func:`wormjax.peak_amplitude`.
        contact: as :func:`wormjax.peak_amplitude`.
        gamma: as :func:`wormjax.peak_amplitude`.
        beta: as :func:`wormjax.peak_amplitude`.
        sharpness: as :func:`wormjax.peak_amplitude`.
        adjoint: as :func:`wormjax.peak_amplitude`.
        margin: of the stability constraint (module docstring). With a contact law the
            Floquet margin, where asked for, is the linear mesh's radius.
        penalty_weight: of the stability constraint (module docstring).
        objective: None (the smooth peak of ``params``) or a :class:`RobustObjective`:
            its statistic of the smooth peak over samples of uncertain parameters, stable
            at every sample (module docstring).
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
    if objective is not None:
        objective.check()
        both = [k for k in objective.uncertain if k in parameters]
        if both:
            raise ValueError(f"objective: {both[0]} is both tuned and uncertain")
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
    loss_fn = tuning_loss(params, parameters, lo, hi, channel=channel, objective=objective, run=run, steps=steps,
                          margin=margin, penalty_weight=penalty_weight, sharpness=sharpness)
    value_and_grad = functools.partial(_loss_and_gradient, **loss_fn.keywords)
    z = to_unbounded(jnp.array([float(getattr(params, k)) for k in parameters]), lo, hi)
    import optax   # imported on use: every process imports wormjax, few of them tune

    optimiser = optax.adam(learning_rate)
    state = optimiser.init(z)
    path, stopped = [], None
    for i in range(iterations + 1):
        (loss, (peak, radius)), grad = value_and_grad(z)
        values = to_bounded(z, lo, hi)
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
    if objective is not None:
        settings["objective"] = objective.to_dict()
    return TuneResult(parameters=parameters, channel=channel, bounds=bounds, path=path, best=best,
                      params=best_params, settings=settings, stopped=stopped)


def tuning_loss(params, parameters, lo, hi, *, channel, objective, run, steps, margin, penalty_weight,
                sharpness):
    """The loss :func:`tune` minimises, as a function of the unbounded variables z.

    Args:
        params: the base parameters. parameters: the tuned fields; lo, hi: their bounds
            ((P,) arrays, SI). channel, sharpness: the smooth peak's. objective: None or a
            :class:`RobustObjective`. run: the keyword arguments of the peak (response,
            steps, ...). steps: the period's steps of the Floquet radius. margin,
            penalty_weight: the stability constraint.

    Returns:
        loss_fn(z) -> (loss, (peak, radius)): peak the smooth peak (or the objective's
        statistic over its samples), radius the Floquet radius (the largest over them). Its
        keywords are the arguments of the compiled loss and gradient :func:`tune` runs.
    """
    # every setting but params, lo and hi hashable: they are the compiled program's static arguments
    return functools.partial(_loss, params=params, lo=lo, hi=hi, parameters=tuple(parameters), channel=channel,
                             objective=objective, run=tuple(run.items()), steps=steps, margin=margin,
                             penalty_weight=float(penalty_weight), sharpness=float(sharpness))


_SETTINGS = ("parameters", "channel", "objective", "run", "steps", "margin", "penalty_weight", "sharpness")


def _loss(z, *, params, lo, hi, parameters, channel, objective, run, steps, margin, penalty_weight, sharpness):
    """:func:`tuning_loss`'s loss_fn at z (run: the peak's keyword arguments as items)."""
    run = dict(run)
    formulation, gamma, beta = run["formulation"], run["gamma"], run["beta"]
    r_max = 1.0 - margin

    def peak_and_radius(p):
        if run["response"] == "steady":   # both from the operating state's orbit
            return _metrics.metrics(p, (f"smooth_peak:{channel}", "floquet_radius"), sharpness=sharpness, **run)
        peak = _metrics.peak_amplitude(p, channel, smooth="lse", sharpness=sharpness, **run)
        radius = _steady_state.floquet_radius(p, steps_per_period=steps, formulation=formulation,
                                            gamma=gamma, beta=beta)
        return peak, radius

    values = to_bounded(z, lo, hi)
    p = params.replace(**{k: values[i] for i, k in enumerate(parameters)})
    if objective is None:
        peak, radius = peak_and_radius(p)
        excess = jax.nn.relu(radius - r_max) / margin
        return jnp.log(peak) + penalty_weight * excess**2, (peak, radius)
    # every sample of the uncertain parameters, one vmapped program
    names = tuple(objective.uncertain)
    peaks, radii = jax.vmap(lambda x: peak_and_radius(dataclasses.replace(
        p, **{n: x[j] for j, n in enumerate(names)})))(jnp.asarray(objective.points()))
    excess = jax.nn.relu(radii - r_max) / margin
    return jnp.log(objective.reduce(peaks)) + penalty_weight * jnp.sum(excess**2), (
        objective.reduce(peaks), jnp.max(radii))


# One compiled program per tuning setting, shared by every tune call with it: the base
# parameters and the bounds are its arguments.
@functools.partial(jax.jit, static_argnames=_SETTINGS)
def _loss_and_gradient(z, *, params, lo, hi, **settings):
    return jax.value_and_grad(functools.partial(_loss, params=params, lo=lo, hi=hi, **settings), has_aux=True)(z)
