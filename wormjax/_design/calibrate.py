"""Calibration: the parameters that make the model match measurements, with their uncertainty.

Weighted least squares in log-parameters: with residuals

    r_i = (model_i(theta) - data_i) / sigma_b(i),    theta = (log p_1, ..., log p_q, phases),

one block b per measured channel (its noise sigma_b given, or estimated from the residuals
as sqrt(RSS_b / (n_b (1 - P / n))), n values and P fitted quantities in all, and the fit
repeated with the new weights until they settle), ``calibrate`` minimises sum r_i^2 / 2
within the bounds by Levenberg-Marquardt (``optimistix.LevenbergMarquardt``: a well-kept
JAX solver, jit-compiled whole, trust region on a QR solve). The bounds enter through the
reparametrisation of :mod:`wormjax._design.tune`, ``log p = log lo + (log hi - log lo)
sigmoid(z)``, so no iterate leaves them. Its Jacobians are forward mode (``jax.linearize``):
a fit has a few parameters and thousands of residuals, so q tangents cost less than n
reverse passes, and nothing of the run is stored for a reverse pass; the runs inside it use
:class:`wormjax.DirectAdjoint`, which supports forward mode. A steady record's time origin
is a nuisance parameter (the phase, in mesh periods), started at the best of a grid.

At the optimum, the Gauss-Newton covariance of theta is ``C = (J^T J)^-1`` with J the
Jacobian of r in theta (by its SVD ``J = U S V^T``: ``C = V S^-2 V^T``). The 95 % interval
of p is ``exp(log p +- q sqrt(C_jj))``, q Student's t quantile with n - P degrees of
freedom where a noise was estimated (else the normal one); the standard error in SI is
``p sqrt(C_jj)`` (first order). A singular value below ``NULL_TOL`` times the largest is a
direction the data do not see: a parameter with more than ``NULL_WEIGHT`` of its weight in
such directions has an infinite standard error, and it, like a parameter whose interval is
wider than its bounds, is named undetermined.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from wormjax import _defaults
from wormjax._design import measurements as _measurements
from wormjax._design import tune as _tune
from wormjax._model import assembly as _assembly
from wormjax._model import contact as _contact
from wormjax._model import params as _params

NULL_TOL = 1e-8          # relative singular value below which a direction is not seen
NULL_WEIGHT = 1e-2       # a parameter's squared weight in unseen directions that makes it undetermined
AT_BOUND = 1e-3          # fraction of the log-bounds from a bound that counts as at it
MAX_REWEIGHTS = 5        # refits with the noise estimated from the residuals
REWEIGHT_TOL = 1e-3      # relative change of every estimated noise that ends them
PHASE_GRID = 64          # phases tried for a steady record's start
LEVEL = 0.95


@dataclasses.dataclass(frozen=True)
class _Problem:
    """What fixes the compiled programs: the fitted names and each measurement's static shape."""

    fit: tuple
    specs: tuple
    run: _measurements.Run

    @property
    def phases(self) -> int:
        return sum(s.phases for s in self.specs)


def _model(theta, params, xs, problem):
    """The model's (blocks, k) values of every measurement at theta = (log p, phases)."""
    q = len(problem.fit)
    p = params.replace(**{name: jnp.exp(theta[i]) for i, name in enumerate(problem.fit)})
    out, j = [], q
    for s, x in zip(problem.specs, xs):
        phase = theta[j] if s.phases else None
        j += s.phases
        out.append(_measurements.predict(s, x, p, problem.run, phase))
    return out


def _theta(z, lo, hi, q):
    return jnp.concatenate([jnp.log(_tune.to_bounded(z[:q], lo, hi)), z[q:]])


def _fitted(theta, params, xs, ys, sigmas, problem):
    """The weighted residuals at theta, the model's values and the residuals' Jacobian in
    theta, by forward mode (one vmapped jvp of the runs)."""
    def weighted(theta):
        model = _model(theta, params, xs, problem)
        r = jnp.concatenate([((m - y) / s[:, None]).ravel() for m, y, s in zip(model, ys, sigmas)])
        return r, (r, model)

    jac, (r, model) = jax.jacfwd(weighted, has_aux=True)(theta)
    return r, model, jac


@functools.partial(jax.jit, static_argnames=("problem", "max_steps", "rtol", "atol"))
def _solve(z0, params, xs, ys, sigmas, lo, hi, *, problem, max_steps, rtol, atol):
    """Levenberg-Marquardt from z0: the accepted z, the steps taken, whether it converged,
    and there the weighted residuals, their Jacobian in theta = (log p, phases) and the
    model's values."""
    q = len(problem.fit)

    def slope(z):   # d theta / d z: the bounded map's for the parameters, 1 for the phases
        s = jax.nn.sigmoid(z[:q])
        return jnp.concatenate([(jnp.log(hi) - jnp.log(lo)) * s * (1.0 - s), jnp.ones(z.shape[0] - q)])

    # The solver linearises fn once per step; its tangent is the product with the Jacobian
    # made by jacfwd, so that the runs are differentiated once (as a vmapped jvp) per step
    # and the solver's materialisations of the linear map cost a matrix product each.
    @jax.custom_jvp
    def pieces(z):
        r, model, jac = _fitted(_theta(z, lo, hi, q), params, xs, ys, sigmas, problem)
        return r, model, jac * slope(z)[None, :]

    @pieces.defjvp
    def _(primals, tangents):
        out = pieces(*primals)
        # model and Jacobian are read through stop_gradient only: their tangents are not used
        return out, (out[2] @ tangents[0], jax.tree_util.tree_map(jnp.zeros_like, out[1]), jnp.zeros_like(out[2]))

    def fn(z, _):
        r, model, jac = pieces(z)
        return r, jax.lax.stop_gradient((r, model, jac))

    import optimistix as optx   # imported on use: a command that refuses or does not fit starts faster

    sol = optx.least_squares(fn, optx.LevenbergMarquardt(rtol=rtol, atol=atol), z0, has_aux=True,
                             max_steps=max_steps, throw=False)
    z = sol.value
    r, model, jac_z = sol.aux
    return z, sol.stats["num_steps"], sol.result == optx.RESULTS.successful, r, jac_z / slope(z)[None, :], model


@functools.partial(jax.jit, static_argnames=("problem",))
def _start_phases(logp, params, xs, ys, sigmas, problem):
    """Each steady record's phase at the best of ``PHASE_GRID`` phases, the parameters at logp."""
    p = params.replace(**{name: jnp.exp(logp[i]) for i, name in enumerate(problem.fit)})
    grid = jnp.arange(PHASE_GRID) / PHASE_GRID
    best = []
    for s, x, y, sigma in zip(problem.specs, xs, ys, sigmas):
        if s.phases:
            t_period, period = _measurements.steady_period(s, p, problem.run)

            def cost(phase, t_period=t_period, period=period, x=x, y=y, sigma=sigma):
                m = _measurements.sample_period(t_period, period, x, phase)
                return jnp.sum(((m - y) / sigma[:, None]) ** 2)

            best.append(grid[jnp.argmin(jax.vmap(cost)(grid))])
    return jnp.stack(best) if best else jnp.zeros(0)


@dataclasses.dataclass(frozen=True)
class CalibrationResult:
    """Estimates and their uncertainty (module docstring).

    parameters: the fitted fields. estimate, std: name -> value (SI). ci95: name -> (lo, hi),
    the 95 % interval. std_log: name -> standard error of log p (a relative error).
    correlation: (q, q) correlation of the estimates (NaN for an undetermined one).
    singular_values: of the weighted Jacobian J in (log p, phases), largest first;
    singular_vectors: (P, P) the right singular vectors as columns; columns: the names of
    their rows. undetermined: the parameters the data cannot determine; at_bounds: those at a
    bound. noise: block label -> dict(sigma, estimated). phases: a steady record's source ->
    its time shift (s, in [0, T): its t = 0 lies that far into the model's period).
    residuals: one dict per block (source, channel, x_name, x, data, model, residual =
    data - model). params: the fitted Params. cost: sum r_i^2 / 2 at the
    optimum. n, dof: values fitted and n - P. starts: each start's values, cost and steps.
    bounds: name -> (lo, hi). settings: the run and solver settings.
    """

    parameters: tuple
    estimate: dict
    std: dict
    ci95: dict
    std_log: dict
    correlation: np.ndarray
    singular_values: np.ndarray
    singular_vectors: np.ndarray
    columns: tuple
    undetermined: tuple
    at_bounds: tuple
    noise: dict
    phases: dict
    residuals: list
    params: object
    cost: float
    n: int
    dof: int
    quantile: float
    starts: list
    bounds: dict
    settings: dict

    def to_dict(self) -> dict:
        """The plain-Python summary (``summary.json`` of ``wormjax calibrate``)."""
        return dict(estimate=self.estimate, std=self.std, ci95={k: list(v) for k, v in self.ci95.items()},
                    std_log=self.std_log, correlation=self.correlation.tolist(),
                    singular_values=self.singular_values.tolist(),
                    singular_vectors=dict(columns=list(self.columns), vectors=self.singular_vectors.tolist()),
                    undetermined=list(self.undetermined), at_bounds=list(self.at_bounds), noise=self.noise,
                    phases=self.phases, cost=self.cost, n=self.n, dof=self.dof, quantile=self.quantile,
                    starts=self.starts, bounds={k: list(v) for k, v in self.bounds.items()},
                    settings=self.settings)


def check_fit(params, fit) -> tuple:
    """The fitted names as a tuple: distinct float fields of Params with a value > 0."""
    fit = (fit,) if isinstance(fit, str) else tuple(fit)
    if not fit:
        raise ValueError("fit names no parameter: give at least one field of Params, e.g. fit=('mu', 'k_g')")
    known = [info["name"] for info in _params.field_info()]
    for name in fit:
        if name not in known:
            raise ValueError(f"fit: {name!r} is not a field of Params (fields: {' '.join(known)})")
        value = float(getattr(params, name))
        if not value > 0.0:
            raise ValueError(f"fit: {name} = {value!r}: a fitted parameter must start > 0 (it is fitted in log)")
    if len(set(fit)) != len(fit):
        raise ValueError(f"fit: {list(fit)} names a parameter twice")
    return fit


def prepare(params, data, fit, *, bounds=None, starts=1, dt=None, formulation="consistent", contact="linear",
            gamma=_defaults.GAMMA, beta=_defaults.BETA):
    """Every check of :func:`calibrate`'s arguments, before any work (ValueError, TypeError or
    :class:`wormjax._design.measurements.DataError` naming the value).

    Returns:
        (measurements as a list, the static problem, the bounds name -> (lo, hi)).
    """
    measured = [data] if isinstance(data, _measurements.MEASUREMENTS) else list(data)
    if not measured:
        raise ValueError("data holds no measurement")
    for m in measured:
        if not isinstance(m, _measurements.MEASUREMENTS):
            raise TypeError(f"data: {type(m).__name__} is not a measurement (MeasuredHistory, "
                            f"MeasuredFrequencies or MeasuredSpeedPeaks)")
    fit = check_fit(params, fit)
    bounds = dict(_tune.default_bounds(params, fit), **(bounds or {}))
    bounds = {k: tuple(map(float, bounds[k])) for k in fit}
    _tune.check_bounds(params, bounds, where="calibrate.bounds")
    if not (isinstance(starts, int) and not isinstance(starts, bool) and starts >= 1):
        raise ValueError(f"starts must be an integer >= 1, got {starts!r}")
    run = _measurements.Run(dt=float(_defaults.DT if dt is None else dt), formulation=formulation,
                            contact=_contact.check_law(contact), gamma=gamma, beta=beta)
    if not (math.isfinite(run.dt) and run.dt > 0.0):
        raise ValueError(f"dt must be a finite number > 0 (s), got {dt!r}")
    problem = _Problem(fit, tuple(_measurements.spec(m, params, run) for m in measured), run)
    n, total = sum(m.values.size for m in measured), len(fit) + problem.phases
    if n <= total:
        raise ValueError(f"the data hold {n} values for {total} fitted quantities ({len(fit)} parameters and "
                         f"{problem.phases} phases): give more data or fit fewer parameters")
    return measured, problem, bounds


def _initial_sigma(values: np.ndarray) -> float:
    """A block's weight before its noise is estimated: the spread of its data."""
    scale = float(np.std(values)) or float(np.mean(np.abs(values)))
    return scale or 1.0


def calibrate(params, data, fit=("mu", "k_g"), *, bounds=None, starts: int = 1, seed: int = 0,
              dt: float | None = None, formulation: str = "consistent", contact: str = "linear",
              gamma: float = _defaults.GAMMA, beta: float = _defaults.BETA, max_steps: int = 100,
              rtol: float = 1e-6, atol: float = 1e-9, progress=None) -> CalibrationResult:
    """Fit parameters of the drive to measurements, with standard errors and 95 % intervals.

    Args:
        params: the :class:`wormjax.Params` the fit starts from; the fields not fitted keep
            their values.
        data: a measurement or a sequence of them (:class:`wormjax.MeasuredHistory`,
            :class:`wormjax.MeasuredFrequencies`, :class:`wormjax.MeasuredSpeedPeaks`,
            e.g. from :func:`wormjax.load_measurements`), fitted together.
        fit: the Params fields fitted (each > 0; fitted in log).
        bounds: field -> (lo, hi) (SI); default :func:`wormjax._design.tune.default_bounds`
            (the materials' bounds of the tooth stiffnesses, else a factor 3 about the start).
        starts: Levenberg-Marquardt starts: the first at params, the others drawn uniformly in
            log within the bounds (from ``seed``); the lowest cost is kept. More than one
            where the fit is multimodal.
        dt: the time step (s) of the runs (default :data:`wormjax._defaults.DT`); a steady
            record's period is round(T / dt) steps, a speed response's at its slowest speed.
        formulation: the mesh formulation, as :func:`wormjax.simulate`.
        contact: the contact law, as :func:`wormjax.simulate` (for histories from rest only).
        gamma: Newmark's gamma, as :func:`wormjax.simulate`.
        beta: Newmark's beta, as :func:`wormjax.simulate`.
        max_steps: Levenberg-Marquardt's step limit.
        rtol: its relative tolerance (on z and on the cost).
        atol: its absolute tolerance (on z and on the cost).
        progress: callable(done, total, record) after each solve.

    Returns:
        A :class:`CalibrationResult`.

    Example:
        >>> import wormjax
        >>> p = wormjax.paper_preset()
        >>> f = wormjax.modes(p.replace(k_g=4e7)).states["mean"].frequencies
        >>> data = wormjax.MeasuredFrequencies([2, 3, 4], f[2:5], noise=0.01)
        >>> r = wormjax.calibrate(p, data, fit=["k_g"])
        >>> round(r.estimate["k_g"] / 4e7, 6)
        1.0
    """
    measured, problem, bounds = prepare(params, data, fit, bounds=bounds, starts=starts, dt=dt,
                                        formulation=formulation, contact=contact, gamma=gamma, beta=beta)
    fit, run = problem.fit, problem.run
    q, total = len(fit), len(fit) + problem.phases
    n = sum(m.values.size for m in measured)
    xs = tuple(jnp.asarray(m.x) for m in measured)
    ys = tuple(jnp.asarray(m.values) for m in measured)
    given = [np.array([m.noise.get(label, np.nan) for label in m.labels]) for m in measured]
    sigma = [np.where(np.isnan(g), [_initial_sigma(v) for v in m.values], g) for g, m in zip(given, measured)]
    estimated = [np.isnan(g) for g in given]
    lo = jnp.array([bounds[k][0] for k in fit])
    hi = jnp.array([bounds[k][1] for k in fit])
    options = dict(problem=problem, max_steps=int(max_steps), rtol=float(rtol), atol=float(atol))

    rng = np.random.default_rng(seed)
    start_values = [np.array([float(getattr(params, k)) for k in fit])]
    for _ in range(starts - 1):
        u = rng.uniform(0.05, 0.95, size=q)
        start_values.append(np.exp(np.log(lo) + (np.log(hi) - np.log(lo)) * u))
    reweights = MAX_REWEIGHTS if sum(int(e.sum()) for e in estimated) > 1 else 0
    total_solves = starts + reweights
    records, done = [], 0

    def solve(z0, sig):
        nonlocal done
        z, steps, ok, r, jac, model = _solve(z0, params, xs, ys, tuple(map(jnp.asarray, sig)), lo, hi, **options)
        fitted = dict(z=z, r=np.asarray(r), jac=np.asarray(jac), model=[np.asarray(m) for m in model])
        record = dict(cost=float(0.5 * np.sum(fitted["r"] ** 2)), steps=int(steps), converged=bool(ok))
        done += 1
        if progress is not None:
            progress(done, total_solves, record)
        return fitted, record

    best = None
    for values in start_values:
        z_params = _tune.to_unbounded(jnp.asarray(values), lo, hi)
        phases = _start_phases(jnp.log(jnp.asarray(values)), params, xs, ys, tuple(map(jnp.asarray, sigma)),
                               problem=problem)
        fitted, record = solve(jnp.concatenate([z_params, phases]), sigma)
        record["start"] = dict(zip(fit, values.tolist()))
        record["end"] = dict(zip(fit, np.exp(np.asarray(_theta(fitted["z"], lo, hi, q)[:q])).tolist()))
        records.append(record)
        if best is None or record["cost"] < best[1]["cost"]:
            best = (fitted, record)
    fitted = best[0]
    for _ in range(reweights):
        new = _noise_from_residuals(fitted["model"], ys, sigma, estimated, n, total)
        change = max(float(np.max(np.abs(a / b - 1.0))) for a, b in zip(new, sigma))
        sigma = new
        if change < REWEIGHT_TOL:
            break
        fitted, _ = solve(fitted["z"], sigma)
    new = _noise_from_residuals(fitted["model"], ys, sigma, estimated, n, total)
    # the weights of the last solve -> the noise estimated there: each row scales by old / new
    ratio = np.concatenate([np.repeat(old / now, y.shape[1]) for old, now, y in zip(sigma, new, ys)])
    sigma = new
    theta = _theta(fitted["z"], lo, hi, q)
    any_estimated = any(e.any() for e in estimated)
    import scipy.stats

    quantile = float(scipy.stats.t.ppf(0.5 + LEVEL / 2, n - total) if any_estimated
                     else scipy.stats.norm.ppf(0.5 + LEVEL / 2))
    return _result(fit, np.asarray(theta), fitted["jac"] * ratio[:, None], fitted["r"] * ratio, fitted["model"],
                   measured, sigma, estimated, problem, params, bounds, quantile, records,
                   dict(dt=run.dt, formulation=formulation, contact=run.contact, gamma=gamma, beta=beta,
                        starts=starts, seed=seed, max_steps=int(max_steps), rtol=rtol, atol=atol,
                        solver="optimistix.LevenbergMarquardt, forward-mode Jacobians",
                        weights="1 / noise of each channel", parameters="log p within the bounds"))


def _noise_from_residuals(model, ys, sigma, estimated, n, total):
    """Each estimated block's noise sqrt(RSS_b / (n_b (1 - P / n))); given ones unchanged."""
    out = []
    for m, y, s, e in zip(model, ys, sigma, estimated):
        rss = np.sum((m - np.asarray(y)) ** 2, axis=1)
        fitted = np.sqrt(rss / (y.shape[1] * (1.0 - total / n)))
        out.append(np.where(e, np.maximum(fitted, 1e-300), s))
    return out


def _result(fit, theta, J, r, model, measured, sigma, estimated, problem, params, bounds, quantile,
            records, settings) -> CalibrationResult:
    q = len(fit)
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    V = Vt.T
    seen = s > NULL_TOL * s[0] if s[0] > 0 else np.zeros_like(s, bool)
    cov = (V[:, seen] / s[seen] ** 2) @ V[:, seen].T
    unseen = np.sum(V[:, ~seen] ** 2, axis=1)
    var = np.where(unseen > NULL_WEIGHT, np.inf, np.diag(cov))
    std_log = np.sqrt(var[:q])
    logp = np.asarray(theta[:q])
    est = np.exp(logp)
    width = np.array([math.log(bounds[k][1] / bounds[k][0]) for k in fit])
    undetermined = tuple(k for j, k in enumerate(fit) if not 2.0 * quantile * std_log[j] <= width[j])
    u = (logp - np.log([bounds[k][0] for k in fit])) / width
    at_bounds = tuple(k for j, k in enumerate(fit) if u[j] < AT_BOUND or u[j] > 1.0 - AT_BOUND)
    finite = np.isfinite(var[:q])
    corr = np.full((q, q), np.nan)
    sub = cov[:q, :q][np.ix_(finite, finite)]
    d = np.sqrt(np.diag(sub))
    corr[np.ix_(finite, finite)] = sub / np.outer(d, d)
    noise, phases, residuals = {}, {}, []
    j = q
    for m, spec, pred, sig, est_b in zip(measured, problem.specs, model, sigma, estimated):
        if spec.phases:
            phases[m.source] = float(theta[j]) % 1.0 * _period(params.replace(**dict(zip(fit, est))))
            j += 1
        x_name = {"frequencies": "mode", "speed": "rpm"}.get(spec.kind, "t")
        for b, label in enumerate(m.labels):
            key = label if len(measured) == 1 else f"{m.source}:{label}"
            noise[key] = dict(sigma=float(sig[b]), estimated=bool(est_b[b]))
            residuals.append(dict(source=m.source, channel=label, x_name=x_name, x=np.asarray(m.x),
                                  data=m.values[b], model=pred[b], residual=m.values[b] - pred[b]))
    return CalibrationResult(
        parameters=fit, estimate=dict(zip(fit, est.tolist())),
        std=dict(zip(fit, (est * std_log).tolist())),
        ci95={k: (float(np.exp(logp[j] - quantile * std_log[j])), float(np.exp(logp[j] + quantile * std_log[j])))
              for j, k in enumerate(fit)},
        std_log=dict(zip(fit, std_log.tolist())), correlation=corr, singular_values=s, singular_vectors=V,
        columns=fit + tuple(f"phase:{m.source}" for m, sp in zip(measured, problem.specs) if sp.phases),
        undetermined=undetermined, at_bounds=at_bounds, noise=noise, phases=phases, residuals=residuals,
        params=params.replace(**dict(zip(fit, est.tolist()))), cost=float(0.5 * np.sum(r ** 2)), n=int(r.size),
        dof=int(r.size - J.shape[1]), quantile=quantile, starts=records, bounds=bounds, settings=settings)


def _period(params) -> float:
    return 1.0 / float(_assembly.mesh_frequency(params))
