"""Global sensitivity of a drive metric over boxes of uncertain parameters: variance-based
Sobol indices, Morris screening and derivative-based measures (DGSM).

Every input is uniform on its range ``[a_i, b_i]`` (SI). The sampling plans and the
Sobol and Morris estimators are SALib's; the metric is evaluated at every point of a plan by
the vmapped, sharded sweep (:func:`wormjax._design.sweep.sweep` in zip mode, or
:func:`wormjax._design.sweep.sweep_gradients` for DGSM):

- ``"sobol"``: Saltelli's plan of ``samples`` = N base points (a power of 2, scrambled
  Sobol sequence), ``N (D + 2)`` evaluations; first-order and total indices by the
  Saltelli and Jansen estimators (``SALib.analyze.sobol``), intervals by bootstrap.
- ``"morris"``: ``samples`` = r trajectories of ``D + 1`` points on a grid of
  ``num_levels``; mu (mean elementary effect, its sign the direction of the effect), mu*
  (mean |elementary effect|) and sigma (their standard deviation) of
  ``SALib.analyze.morris``, in the metric's unit per unit of the scaled input (the range
  mapped to [0, 1]); mu*'s interval is SALib's bootstrap, mu's and sigma's a bootstrap over
  the trajectories.
- ``"dgsm"``: ``samples`` = N Latin-hypercube points with exact gradients (reverse mode
  through the operating state); ``nu_i = E[(df/dx_i)^2]`` and the bound of Sobol and
  Kucherenko (2009) on the total index of a uniform input,

      S_T,i <= (b_i - a_i)^2 nu_i / (pi^2 Var f),

  (``total_order_bound``), intervals by bootstrap over the points. SALib's DGSM takes finite
  differences; the exact derivatives replace them here.

Every interval is ``estimate -/+ z s`` with s the bootstrap standard deviation and z the
normal quantile of ``conf_level`` (SALib's convention).

Unstable designs: where the drive has no operating state (Floquet radius > 1) the metric
is NaN. The rule (:data:`UNSTABLE_RULE`): the estimator's unit that holds such a point is
left out whole (a Saltelli block of D + 2 points, a Morris trajectory, a DGSM point), so
that what is kept is still a complete plan; the result counts the unstable evaluations and
the units left out, and the indices describe the metric on the designs that have an
operating state. With fewer than two units kept every measure is NaN.

Example:
    >>> import wormjax
    >>> r = wormjax.global_sensitivity(wormjax.paper_preset(), {"mu": (0.05, 0.06), "k_g": (4.5e7, 5.5e7)},
    ...                                "peak:theta_gy", samples=8, steps_per_period=500)
    >>> sorted(r.total_order), r.evaluations
    (['k_g', 'mu'], 32)
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from wormjax import _checks
from wormjax._design import metrics as _metrics
from wormjax._design import sweep as _sweep
from wormjax._model import params as _params

METHODS = ("sobol", "morris", "dgsm")
DEFAULT_SAMPLES = {"sobol": 256, "morris": 32, "dgsm": 256}
DEFAULT_NUM_LEVELS = 4
DEFAULT_RESAMPLES = 200
DEFAULT_CONF_LEVEL = 0.95
UNSTABLE_RULE = ("a Saltelli block (sobol), Morris trajectory (morris) or point (dgsm) holding a design "
                 "without an operating state (NaN metric, Floquet radius > 1) is left out whole; the "
                 "indices describe the metric on the designs that have one")


@dataclasses.dataclass(frozen=True)
class SensitivityResult:
    """The global sensitivity of one metric over a box of uniform inputs.

    method, metric: as asked. names: the inputs (Params fields); ranges: name -> (low,
    high) (SI). samples, seed: the plan's size (Saltelli base points, Morris trajectories or
    DGSM points) and seed. points: (E, D) every evaluated design; values: (E,) the metric
    there (NaN where it has no operating state); gradients: (E, D) the metric's derivatives
    (dgsm only, else None).

    Measures (name -> float; each ``*_ci`` name -> (low, high)), empty where the method
    does not estimate them: ``first_order``, ``total_order`` (sobol); ``mu``, ``mu_star``,
    ``sigma`` (morris); ``nu`` and ``total_order_bound`` (dgsm).

    unstable: evaluations with a NaN metric; dropped, kept: the estimator's units left
    out and used (:data:`UNSTABLE_RULE`); variance: of the metric over the kept
    evaluations; settings: the run and estimator settings.
    """

    method: str
    metric: str
    names: tuple
    ranges: dict
    samples: int
    seed: int
    points: np.ndarray
    values: np.ndarray
    gradients: np.ndarray | None = None
    first_order: dict = dataclasses.field(default_factory=dict)
    first_order_ci: dict = dataclasses.field(default_factory=dict)
    total_order: dict = dataclasses.field(default_factory=dict)
    total_order_ci: dict = dataclasses.field(default_factory=dict)
    mu: dict = dataclasses.field(default_factory=dict)
    mu_ci: dict = dataclasses.field(default_factory=dict)
    mu_star: dict = dataclasses.field(default_factory=dict)
    mu_star_ci: dict = dataclasses.field(default_factory=dict)
    sigma: dict = dataclasses.field(default_factory=dict)
    sigma_ci: dict = dataclasses.field(default_factory=dict)
    nu: dict = dataclasses.field(default_factory=dict)
    nu_ci: dict = dataclasses.field(default_factory=dict)
    total_order_bound: dict = dataclasses.field(default_factory=dict)
    total_order_bound_ci: dict = dataclasses.field(default_factory=dict)
    unstable: int = 0
    dropped: int = 0
    kept: int = 0
    variance: float = math.nan
    settings: dict = dataclasses.field(default_factory=dict)

    @property
    def evaluations(self) -> int:
        return int(self.points.shape[0])

    def measures(self) -> dict:
        """The measures the method estimates: name of the measure -> {input: value}."""
        keys = {"sobol": ("first_order", "total_order"), "morris": ("mu", "mu_star", "sigma"),
                "dgsm": ("nu", "total_order_bound")}[self.method]
        return {k: getattr(self, k) for k in keys}

    def to_dict(self) -> dict:
        """Everything but the evaluations, as plain values (summary.json)."""
        out = dict(method=self.method, metric=self.metric, names=list(self.names),
                   ranges={k: list(v) for k, v in self.ranges.items()}, samples=self.samples, seed=self.seed,
                   evaluations=self.evaluations, unstable=self.unstable, dropped=self.dropped, kept=self.kept,
                   unstable_rule=UNSTABLE_RULE, variance=self.variance, settings=dict(self.settings))
        for key in self.measures():
            out[key] = dict(getattr(self, key))
            out[f"{key}_ci"] = {k: list(v) for k, v in getattr(self, f"{key}_ci").items()}
        return out


# ------------------------------------------------------------------------- checks


def check_ranges(ranges) -> dict:
    """Ranges checked: a non-empty dict of Params scalar field -> (low, high), both valid
    values of the field with low < high. Returns name -> (low, high) as floats; raises
    ValueError naming the field and the values."""
    if not isinstance(ranges, dict) or not ranges:
        raise ValueError(f"ranges must be a non-empty dict of field -> (low, high), got {ranges!r}")
    out = {}
    for name, bounds in ranges.items():
        if name not in _params.SCALAR_FIELDS:
            raise ValueError(f"range of {name!r}: not a scalar field of Params; fields: "
                             f"{', '.join(_params.SCALAR_FIELDS)}")
        try:
            low, high = (float(x) for x in bounds)
        except (TypeError, ValueError):
            raise ValueError(f"range of {name!r} must be (low, high), got {bounds!r}") from None
        if not low < high:
            raise ValueError(f"range of {name!r} = ({low!r}, {high!r}): must have low < high")
        for x in (low, high):
            try:
                _params.check_value(name, x)
            except ValueError as err:
                raise ValueError(f"range of {name!r} = ({low!r}, {high!r}): {err}") from None
        out[name] = (low, high)
    return out


def check_plan(method, samples, seed, *, num_levels=DEFAULT_NUM_LEVELS, conf_level=DEFAULT_CONF_LEVEL,
               resamples=DEFAULT_RESAMPLES) -> int:
    """The plan's settings checked (ValueError naming the one that is wrong); returns the
    number of samples (None: :data:`DEFAULT_SAMPLES` of the method)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    samples = DEFAULT_SAMPLES[method] if samples is None else samples
    if not _checks.is_integer(samples) or samples < 2:
        raise ValueError(f"samples must be an integer >= 2, got samples = {samples!r}")
    if method == "sobol" and samples & (samples - 1):
        raise ValueError(f"samples must be a power of 2 for method 'sobol' (Saltelli's plan on a Sobol "
                         f"sequence), got samples = {samples!r}")
    if not _checks.is_integer(seed) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got seed = {seed!r}")
    if not _checks.is_integer(num_levels) or num_levels < 2 or num_levels % 2:
        raise ValueError(f"num_levels must be an even integer >= 2, got num_levels = {num_levels!r}")
    if not 0.0 < float(conf_level) < 1.0:
        raise ValueError(f"conf_level must be in (0, 1), got conf_level = {conf_level!r}")
    if not _checks.is_integer(resamples) or resamples < 2:
        raise ValueError(f"resamples must be an integer >= 2, got resamples = {resamples!r}")
    return int(samples)


# ------------------------------------------------------------------------- plans and estimators


def _problem(ranges) -> dict:
    return dict(num_vars=len(ranges), names=list(ranges), bounds=[list(b) for b in ranges.values()])


def sample_plan(method: str, ranges: dict, samples: int, seed: int, *, num_levels: int = DEFAULT_NUM_LEVELS):
    """The points a method evaluates.

    Args:
        method: one of :data:`METHODS`. ranges: name -> (low, high) (:func:`check_ranges`).
        samples: N (sobol: a power of 2), r (morris) or N (dgsm). seed: of the plan.
        num_levels: Morris's grid levels.

    Returns:
        (E, D) points, in the order the estimator of :func:`estimate` reads them.
    """
    problem = _problem(ranges)
    if method == "sobol":
        from SALib.sample import sobol

        return sobol.sample(problem, samples, calc_second_order=False, scramble=True, seed=seed)
    if method == "morris":
        from SALib.sample import morris

        return morris.sample(problem, samples, num_levels=num_levels, seed=seed)
    from SALib.sample import latin

    return latin.sample(problem, samples, seed=seed)


def _units(method, n_inputs) -> int:
    """Points per estimator unit: a Saltelli block, a Morris trajectory, a DGSM point."""
    return {"sobol": n_inputs + 2, "morris": n_inputs + 1, "dgsm": 1}[method]


def plan_size(method: str, n_inputs: int, samples: int) -> int:
    """The evaluations of a plan: N (D + 2) (sobol), r (D + 1) (morris) or N (dgsm)."""
    return samples * _units(method, n_inputs)


def _interval(value, half):
    return (float(value - half), float(value + half))


def estimate(method: str, ranges: dict, points, values, gradients=None, *, seed: int = 0,
             num_levels: int = DEFAULT_NUM_LEVELS, conf_level: float = DEFAULT_CONF_LEVEL,
             resamples: int = DEFAULT_RESAMPLES) -> dict:
    """The measures of a method from the evaluations of its plan, with the unstable rule.

    Args:
        method, ranges, num_levels: as :func:`sample_plan`. points: (E, D) the plan.
        values: (E,) the metric (NaN: no operating state). gradients: (E, D) its
            derivatives (dgsm). seed: of the bootstrap. conf_level, resamples: the
            intervals' level and bootstrap size.

    Returns:
        A dict of the :class:`SensitivityResult` fields that are estimated (the measures,
        their ``*_ci``, unstable, dropped, kept, variance).
    """
    names = list(ranges)
    points, values = np.asarray(points, dtype=np.float64), np.asarray(values, dtype=np.float64)
    per = _units(method, len(names))
    bad = ~np.isfinite(values)
    if gradients is not None:
        gradients = np.asarray(gradients, dtype=np.float64)
        bad |= ~np.all(np.isfinite(gradients), axis=1)
    unit_bad = bad.reshape(-1, per).any(axis=1)
    keep = np.repeat(~unit_bad, per)
    out = dict(unstable=int(np.count_nonzero(~np.isfinite(values))), dropped=int(np.count_nonzero(unit_bad)),
               kept=int(np.count_nonzero(~unit_bad)))
    X, Y = points[keep], values[keep]
    out["variance"] = float(np.var(Y, ddof=1)) if Y.size > 1 else math.nan
    rng = np.random.default_rng(seed)
    z = float(_normal_quantile(0.5 + conf_level / 2.0))
    keys = {"sobol": ("first_order", "total_order"), "morris": ("mu", "mu_star", "sigma"),
            "dgsm": ("nu", "total_order_bound")}[method]
    if out["kept"] < 2:
        for key in keys:
            out[key] = {n: math.nan for n in names}
            out[f"{key}_ci"] = {n: (math.nan, math.nan) for n in names}
        return out
    problem = _problem(ranges)
    if method == "sobol":
        from SALib.analyze import sobol

        s = sobol.analyze(problem, Y, calc_second_order=False, num_resamples=resamples, conf_level=conf_level,
                          seed=rng)
        measures = dict(first_order=(s["S1"], s["S1_conf"]), total_order=(s["ST"], s["ST_conf"]))
    elif method == "morris":
        from SALib.analyze import morris

        def analyse(Xs, Ys):
            return morris.analyze(problem, Xs, Ys, num_resamples=resamples, conf_level=conf_level,
                                  num_levels=num_levels, seed=rng)

        s = analyse(X, Y)
        # mu's and sigma's intervals: the trajectories resampled with replacement
        r = out["kept"]
        Xt, Yt = X.reshape(r, per, -1), Y.reshape(r, per)
        boot = []
        for _ in range(resamples):
            pick = rng.integers(r, size=r)
            again = analyse(Xt[pick].reshape(-1, len(names)), Yt[pick].ravel())
            boot.append((again["mu"], again["sigma"]))
        spread = np.std(np.asarray(boot), axis=0, ddof=1)
        measures = dict(mu=(s["mu"], z * spread[0]), mu_star=(s["mu_star"], s["mu_star_conf"]),
                        sigma=(s["sigma"], z * spread[1]))
    else:
        G = gradients[keep]
        widths = np.array([b - a for a, b in ranges.values()])

        def dgsm(Ys, Gs):
            nu = np.mean(Gs**2, axis=0)
            return nu, widths**2 * nu / (math.pi**2 * np.var(Ys, ddof=1))

        nu, bound = dgsm(Y, G)
        boot = [dgsm(Y[pick], G[pick]) for pick in rng.integers(Y.size, size=(resamples, Y.size))]
        spread = np.std(np.asarray(boot), axis=0, ddof=1)
        measures = dict(nu=(nu, z * spread[0]), total_order_bound=(bound, z * spread[1]))
    for key, (value, half) in measures.items():
        out[key] = {n: float(v) for n, v in zip(names, value)}
        out[f"{key}_ci"] = {n: _interval(v, h) for n, v, h in zip(names, value, half)}
    return out


def _normal_quantile(p):
    from scipy.stats import norm

    return norm.ppf(p)


# ------------------------------------------------------------------------- entry point


def global_sensitivity(params, ranges: dict, metric: str = "peak:theta_gy", *, method: str = "sobol",
                       samples: int | None = None, seed: int = 0, num_levels: int = DEFAULT_NUM_LEVELS,
                       conf_level: float = DEFAULT_CONF_LEVEL, resamples: int = DEFAULT_RESAMPLES,
                       dt: float | None = None, steps_per_period: int | None = None,
                       formulation: str = "consistent", contact: str = "linear",
                       batch_size: int | None = None, shard: bool = True, progress=None) -> SensitivityResult:
    """Global sensitivity of a metric of the operating state over uniform input ranges.

    Args:
        params: the base :class:`wormjax.Params` (the inputs not ranged keep its values).
        ranges: Params field -> (low, high) (SI), each input uniform on its range.
        metric: a metric name (:func:`wormjax.metrics`), e.g. ``"peak:theta_gy"``.
        method: ``"sobol"``, ``"morris"`` or ``"dgsm"`` (module docstring).
        samples: Saltelli base points N (a power of 2; N (D + 2) evaluations), Morris
            trajectories r (r (D + 1) evaluations) or DGSM points N (N gradients);
            default :data:`DEFAULT_SAMPLES`.
        seed: seed of the plan and of the bootstrap: the same seed gives the same result.
        num_levels: Morris's grid levels (even).
        conf_level: the level of the intervals.
        resamples: the bootstrap's resamples for the intervals.
        dt: the operating state's step, as :func:`wormjax.metrics`.
        steps_per_period: the operating state's steps per period, as :func:`wormjax.metrics`.
        formulation: the mesh formulation, as :func:`wormjax.metrics`.
        contact: the contact law, as :func:`wormjax.metrics`.
        batch_size: as :func:`wormjax.sweep`.
        shard: as :func:`wormjax.sweep`.
        progress: as :func:`wormjax.sweep`.

    Returns:
        A :class:`SensitivityResult`. Bad input raises ValueError naming it before any
        evaluation.

    Example:
        >>> import wormjax
        >>> r = wormjax.global_sensitivity(wormjax.paper_preset(), {"mu": (0.05, 0.06)}, "efficiency",
        ...                                method="morris", samples=4)
        >>> r.mu_star["mu"] > 0
        True
    """
    ranges = check_ranges(ranges)
    samples = check_plan(method, samples, seed, num_levels=num_levels, conf_level=conf_level,
                         resamples=resamples)
    _metrics.parse(metric)
    points = sample_plan(method, ranges, samples, seed, num_levels=num_levels)
    values = {n: points[:, j].tolist() for j, n in enumerate(ranges)}
    run = dict(mode="zip", dt=dt, steps_per_period=steps_per_period, formulation=formulation, contact=contact,
               batch_size=batch_size, shard=shard, progress=progress)
    if method == "dgsm":
        swept = _sweep.sweep_gradients(params, values, metric, wrt=tuple(ranges), **run)
        gradients = np.stack([np.asarray(g) for g in swept.gradients[metric].values()], axis=1)
    else:
        swept = _sweep.sweep(params, values, metrics=(metric,), **run)
        gradients = None
    found = estimate(method, ranges, points, swept.metrics[metric], gradients, seed=seed, num_levels=num_levels,
                     conf_level=conf_level, resamples=resamples)
    settings = dict(swept.settings, num_levels=num_levels, conf_level=conf_level, resamples=resamples)
    return SensitivityResult(method=method, metric=metric, names=tuple(ranges), ranges=ranges, samples=samples,
                             seed=seed, points=points, values=np.asarray(swept.metrics[metric]),
                             gradients=gradients, settings=settings, **found)
