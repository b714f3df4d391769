"""Scalar figures of a drive run, differentiable with respect to every leaf of Params.

- :func:`peak_amplitude`: peak |y| of a DOF's vibration about the static equilibrium
  (channel ``vib.<dof>``) or of any other channel (``"F_n"``, ...), exact
  (``smooth=None``) or smooth (``smooth="lse"``).
- :func:`rms_amplitude`: RMS of a channel.
- :func:`metrics`: metrics by name, the names of a configuration file (``"peak:theta_gx"``,
  ``"rms:x1"``, ``"efficiency"``, ``"back_driving_efficiency"``, ``"floquet_radius"``,
  ``"min_mesh_force"``, ``"max_mesh_force"``).

Every metric is taken from one of two responses (``response=``):

- ``"steady"`` (default): the operating state, one mesh period of the periodic orbit of
  the discretised drive (:func:`wormjax.steady_state`). Its gradients go through the
  implicit function theorem. A Floquet-unstable drive has no operating state: its
  metrics are NaN (read ``floquet_radius`` beside them).
- ``"transient"``: a run of ``t_end`` from rest in static equilibrium, reduced after
  ``settle_time`` (the paper's 2 s histories, :func:`wormjax.simulate`). It runs with
  ``history=False``: memory does not grow with the number of steps, and reverse mode
  stores about ``n_steps / chunk_steps + chunk_steps`` states.

Smooth peak
-----------
``smooth="lse"`` returns the power mean of order ``p = sharpness`` of |y| over the ``N``
samples reduced (the period, or ``t >= settle_time``)::

    P_p = (1/N sum_i |y_i|^p)^(1/p) = exp((logsumexp_i(p log|y_i|) - log N) / p)

computed inside the time-stepping scan as a running log-sum-exp of ``p log|y_i|`` shifted
by its running maximum (O(1) memory in the number of steps, no overflow). It is smooth in
the parameters (wherever y_i != 0), scale-free (P_p(c y) = |c| P_p(y)), and bounded by the
exact peak ``max|y|``::

    (n / N)^(1/p) max|y| <= P_p <= max|y|,

n the number of samples within the top of the signal; P_p increases with p, equals the RMS at
p = 2 and converges to ``max|y|`` as p -> infinity. For a sinusoid sampled densely,
``P_p / max|y| ~ (2 / (pi p))^(1 / (2p))``: 0.984 at p = 100, 0.996 at p = 500.
``smooth="pnorm"`` is the same quantity.
"""

from __future__ import annotations

import difflib
import functools

import jax
import jax.numpy as jnp

from wormjax import _defaults
from wormjax._model import mesh as _mesh
from wormjax._model import assembly as _assembly
from wormjax._integrate import newmark as _newmark
from wormjax._periodic import shooting as _shooting
from wormjax._response import drive as _drive
from wormjax._response import steady_state as _steady_state
from wormjax._periodic import orbit as _orbit

DEFAULT_SHARPNESS = 100.0
SMOOTH_KINDS = (None, "lse", "pnorm")
DOF_METRICS = ("peak", "rms")  # used as "<metric>:<dof>"
SCALAR_METRICS = ("efficiency", "back_driving_efficiency", "floquet_radius")
EXTRA_METRICS = ("min_mesh_force", "max_mesh_force")
METRIC_KINDS = DOF_METRICS + ("smooth_peak",)


def channel_key(name: str) -> str:
    """``"theta_gx"`` -> ``"vib.theta_gx"``; other channel names are returned as they are."""
    key = _drive.VIBRATION_PREFIX + name if name in _mesh.DOF_NAMES else name
    known = _drive.channel_names("backlash")   # every channel of every contact law
    if key not in known:
        raise KeyError(f"no channel {name!r}; DOFs: {' '.join(_mesh.DOF_NAMES)}; channels: "
                       f"{' '.join(known[_mesh.N_DOF:])}")
    return key


def _check_smooth(smooth, sharpness):
    if smooth not in SMOOTH_KINDS:
        raise ValueError(f"smooth must be one of {SMOOTH_KINDS}, got {smooth!r}")
    if smooth is not None:
        s = float(sharpness)
        if not (s > 0.0 and s < float("inf")):
            raise ValueError(f"sharpness must be a finite number > 0, got {sharpness!r}")
        return s
    return None


RESPONSES = ("steady", "transient")


def check_response(response, *, t_end=None, settle_time=None, chunk_steps=None) -> str:
    """The response kind, checked; the run-length options belong to ``"transient"`` only."""
    if response not in RESPONSES:
        raise ValueError(f"response must be one of {RESPONSES}, got {response!r}")
    if response == "steady":
        for name, value in (("t_end", t_end), ("settle_time", settle_time), ("chunk_steps", chunk_steps)):
            if value is not None:
                raise ValueError(f"{name} applies to response='transient' (a run from rest); the steady "
                                 f"state is one mesh period of the periodic orbit, got {name} = {value!r}")
    return response


def _options(response, dt, steps_per_period, t_end, settle_time, chunk_steps, block_steps):
    """The run options checked against the response they belong to; dt defaults to
    :data:`wormjax._defaults.DT` for a run from rest."""
    check_response(response, t_end=t_end, settle_time=settle_time, chunk_steps=chunk_steps)
    if response == "transient":
        if block_steps is not None and not (isinstance(block_steps, int) and block_steps >= 0):
            raise ValueError(f"block_steps must be an integer >= 0, got {block_steps!r}")
        return _defaults.DT if dt is None else dt
    if block_steps is not None:
        raise ValueError(f"block_steps applies to response='transient', got block_steps = {block_steps!r}")
    return dt


def run_stats(params, *, channels=None, response: str = "steady", dt: float | None = None,
              steps_per_period: int | None = None, t_end: float | None = None,
              settle_time: float | None = None, formulation: str = "consistent",
              contact: str = "linear", gamma: float = _defaults.GAMMA, beta: float = _defaults.BETA,
              power=None, chunk_steps: int | None = None, block_steps: int | None = None,
              adjoint=_newmark.CheckpointAdjoint()) -> _newmark.Stats:
    """The reductions (:class:`wormjax._integrate.newmark.Stats`) of the drive's channels.

    Args:
        params: a :class:`wormjax.Params`.
        channels: names to reduce (default every channel; fewer is cheaper per step).
        response: ``"steady"`` (default): one period of the periodic steady state
            (:func:`wormjax.steady_state`; NaN where the drive is Floquet-unstable, with NaN
            derivatives); ``"transient"``: a run of ``t_end`` from rest in static
            equilibrium, reduced after ``settle_time`` (:func:`wormjax.simulate`).
        dt: the step (s). Transient: default :data:`wormjax._defaults.DT`. Steady: a requested
            step, the period then round(T / dt) steps (instead of steps_per_period).
        steps_per_period: steady only: the steps of one mesh period (default
            :data:`wormjax._defaults.STEPS_PER_PERIOD`; known under jit with Params traced).
        t_end, settle_time, chunk_steps: transient only (s, s, steps per checkpointed chunk).
        block_steps: transient only, as :func:`wormjax._integrate.newmark.integrate` (None: its rule;
            0: every step stepped).
        formulation, contact, gamma, beta: the drive's mesh formulation, its contact law
            (:mod:`wormjax._model.contact`) and the Newmark parameters. With ``"one_sided"`` or
            ``"backlash"`` the steady state is the orbit Newton shooting finds from the
            linear orbit (:func:`wormjax._periodic.shooting.shoot`, one mesh period; NaN where it is
            unstable or Newton does not converge; :func:`wormjax.steady_state` searches
            further, warm-up and subharmonics, outside jit and vmap).
        power: order of the smooth peak, or None.
        adjoint: :class:`wormjax.CheckpointAdjoint` (default, reverse mode) or
            :class:`wormjax.DirectAdjoint` (forward and reverse mode) for the time stepping.

    Returns:
        The :class:`wormjax._integrate.newmark.Stats`, without histories (memory independent of the
        number of steps); for the steady state of the observable channels only
        (:func:`wormjax._periodic.orbit.orbit_stats`), for the transient of the first DOF and the
        observables.
    """
    return _stats_and_radius(params, channels, response, dt, steps_per_period, t_end, settle_time, formulation,
                             contact, gamma, beta, power, chunk_steps, block_steps, adjoint, False)[0]


def _stats_and_radius(params, channels, response, dt, steps_per_period, t_end, settle_time, formulation,
                      contact, gamma, beta, power, chunk_steps, block_steps, adjoint, with_radius):
    """:func:`run_stats`'s stats and, with_radius, the Floquet radius of the steady state's
    linear orbit (the period map the orbit is solved with), else None."""
    dt = _options(response, dt, steps_per_period, t_end, settle_time, chunk_steps, block_steps)
    if response == "steady":
        # round(T / dt) needs a concrete T: resolved here, so the program takes the count.
        steps_per_period, _ = _orbit.resolve_steps(_assembly.mesh_frequency(params), dt, steps_per_period)
        dt = None
    keys = None if channels is None else tuple(dict.fromkeys(channel_key(c) for c in channels))
    with _drive.forward_mode_hint():
        return _stats_program(params, keys, response, dt, steps_per_period, t_end, settle_time, formulation,
                              contact, gamma, beta, power, chunk_steps, block_steps, adjoint, with_radius)


# One compiled program per option set, shared by every call (a call outside jit would otherwise
# run op by op and trace its scans and conds anew each time).
@functools.partial(jax.jit, static_argnums=tuple(range(1, 16)))
def _stats_program(params, keys, response, dt, steps_per_period, t_end, settle_time, formulation, contact,
                   gamma, beta, power, chunk_steps, block_steps, adjoint, with_radius):
    """:func:`_stats_and_radius` once its options are checked and the steady steps resolved."""
    assembly = _assembly.assemble(params, formulation=formulation, contact=contact)
    static = _assembly.static_equilibrium(assembly)
    obs = _drive.drive_observables(params, assembly, static)
    if keys is not None:
        missing = [k for k in keys if k not in obs.names]
        if missing:
            raise ValueError(f"channel {missing[0]!r} needs a contact law (contact = one_sided or "
                             f"backlash), got contact = {contact!r}")
        obs = obs.select(keys)
    if response == "steady" and contact != "linear":
        return _shot_stats(assembly.system, obs, None, steps_per_period, gamma, beta, power), None
    if response == "steady":
        orbit = _orbit.periodic_orbit(assembly.system, gamma=gamma, beta=beta, steps_per_period=steps_per_period)
        # Stats of the channels alone: no states of the period are formed.
        stats = _orbit.orbit_stats(assembly.system, orbit, obs, power=power, adjoint=adjoint)
        return stats, (_orbit.orbit_radius(assembly.system, orbit) if with_radius else None)
    t_end = _defaults.T_END if t_end is None else t_end
    save = _newmark.Save(
        dofs=(0,), observables=obs, history=False, power=power,
        settle_time=_defaults.settle_time(t_end, settle_time),
    )
    out = _newmark.integrate(assembly.system, t_end=t_end, dt=dt, gamma=gamma, beta=beta, save=save,
                             chunk_steps=chunk_steps, check_dt=False, block_steps=block_steps,
                             adjoint=adjoint)
    return out.stats, None


def _shot_stats(system, obs, dt, steps_per_period, gamma, beta, power):
    """The stats of the contact law's orbit shot from the linear orbit (NaN unless accepted)."""
    linear = _orbit.periodic_orbit(_shooting.linear_system(system), dt, gamma=gamma, beta=beta,
                                    steps_per_period=steps_per_period)
    shot = _shooting.shoot(system, linear.dt, linear.z0, gamma=gamma, beta=beta, steps=linear.steps)
    stats = _orbit.orbit_stats(system, shot.orbit, obs, power=power)
    return _orbit.nan_unless(shot.residual < _shooting.ACCEPT_RESIDUAL, stats)


def _stat(stats, name, kind):
    return getattr(stats, kind)[..., stats.names.index(channel_key(name))]


def peak_amplitude(params, channel: str, *, response: str = "steady", smooth=None,
                   sharpness: float = DEFAULT_SHARPNESS, dt: float | None = None,
                   steps_per_period: int | None = None, t_end: float | None = None,
                   settle_time: float | None = None, formulation: str = "consistent",
                   contact: str = "linear", gamma: float = _defaults.GAMMA, beta: float = _defaults.BETA,
                   chunk_steps: int | None = None, adjoint=_newmark.CheckpointAdjoint()):
    """Peak |vibration| of a DOF about the static equilibrium (or of a channel such as
    ``"F_n"``), a scalar differentiable in every leaf of params.

    Args:
        params: a :class:`wormjax.Params`.
        channel: a DOF name (its vibration) or a channel
            name (``"F_n"``, ``"transmission_error"``, ...).
        response: ``"steady"`` (default, the operating state: one period of the periodic
            orbit, NaN for a Floquet-unstable drive) or ``"transient"`` (a run of t_end
            from rest, peaks after settle_time; :func:`run_stats`).
        smooth: None for the exact max (its gradient is that of the sample attaining it);
            ``"lse"`` for the power mean of order ``sharpness`` (see the module
            docstring), smooth and <= the exact peak, converging to it as sharpness grows.
        sharpness: the order of that power mean.
        dt: see :func:`run_stats`.
        steps_per_period: see :func:`run_stats`.
        t_end: see :func:`run_stats`.
        settle_time: see :func:`run_stats`.
        formulation: see :func:`run_stats`.
        contact: see :func:`run_stats`.
        gamma: see :func:`run_stats`.
        beta: see :func:`run_stats`.
        chunk_steps: see :func:`run_stats`.
        adjoint: see :func:`run_stats`.

    Returns:
        The peak (unit of the channel).

    Example:
        >>> import jax, wormjax
        >>> p = wormjax.paper_preset()
        >>> g = jax.grad(lambda q: wormjax.peak_amplitude(q, "theta_gx", steps_per_period=2000))(p)
        >>> bool(jax.numpy.isfinite(g.mu))
        True
    """
    channel_key(channel)
    power = _check_smooth(smooth, sharpness)
    stats = run_stats(params, channels=(channel,), response=response, dt=dt, steps_per_period=steps_per_period,
                      t_end=t_end, settle_time=settle_time, formulation=formulation, contact=contact,
                      gamma=gamma, beta=beta, power=power, chunk_steps=chunk_steps, adjoint=adjoint)
    return _stat(stats, channel, "peak" if power is None else "smooth_peak")


def rms_amplitude(params, channel: str, *, response: str = "steady", dt: float | None = None,
                  steps_per_period: int | None = None, t_end: float | None = None,
                  settle_time: float | None = None, formulation: str = "consistent",
                  contact: str = "linear", gamma: float = _defaults.GAMMA, beta: float = _defaults.BETA,
                  chunk_steps: int | None = None, adjoint=_newmark.CheckpointAdjoint()):
    """RMS of a DOF's vibration about equilibrium (or of a channel).

    Args:
        params: as :func:`peak_amplitude`.
        channel: as :func:`peak_amplitude`.
        response: see :func:`run_stats`.
        dt: see :func:`run_stats`.
        steps_per_period: see :func:`run_stats`.
        t_end: see :func:`run_stats`.
        settle_time: see :func:`run_stats`.
        formulation: see :func:`run_stats`.
        contact: see :func:`run_stats`.
        gamma: see :func:`run_stats`.
        beta: see :func:`run_stats`.
        chunk_steps: see :func:`run_stats`.
        adjoint: see :func:`run_stats`.

    Returns:
        The RMS over the period (steady) or after the settling time (transient).
    """
    channel_key(channel)
    stats = run_stats(params, channels=(channel,), response=response, dt=dt, steps_per_period=steps_per_period,
                      t_end=t_end, settle_time=settle_time, formulation=formulation, contact=contact,
                      gamma=gamma, beta=beta, chunk_steps=chunk_steps, adjoint=adjoint)
    return _stat(stats, channel, "rms")


def parse(name: str) -> tuple[str, str | None]:
    """A metric name -> (kind, channel or None). Config names (``"peak:theta_gx"``,
    ``"efficiency"``, ...) plus ``"min_mesh_force"``, ``"max_mesh_force"``, ``"smooth_peak:<dof>"``
    and ``"peak:<channel>"`` for a non-DOF channel (``"peak:F_n"``)."""
    if not isinstance(name, str):
        raise TypeError(f"a metric name must be a string, got {name!r}")
    if name in EXTRA_METRICS:
        return name, None
    kind, sep, ch = name.partition(":")
    if sep and kind in METRIC_KINDS:
        try:
            channel_key(ch)
        except KeyError as err:
            raise ValueError(f"unknown DOF or channel {ch!r} in metric {name!r}") from err
        return kind, ch
    if name in SCALAR_METRICS:
        return name, None
    known = list(SCALAR_METRICS + EXTRA_METRICS) + [f"{m}:<dof or channel>" for m in METRIC_KINDS]
    match = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    hint = f"; did you mean {match[0]!r}?" if match else ""
    raise ValueError(f"unknown metric {name!r}{hint} (known: {', '.join(known)})")


def needs_run(name: str) -> bool:
    """True when the metric needs a time integration."""
    kind, _ = parse(name)
    return kind in METRIC_KINDS or kind in EXTRA_METRICS


def metric(params, name: str, **kwargs):
    """One metric by name (see :func:`parse`), a differentiable scalar; keyword arguments as
    :func:`metrics`."""
    return metrics(params, (name,), **kwargs)[0]


def metrics(params, names, *, response: str = "steady", dt: float | None = None,
            steps_per_period: int | None = None, t_end: float | None = None,
            settle_time: float | None = None, formulation: str = "consistent", contact: str = "linear",
            gamma: float = _defaults.GAMMA, beta: float = _defaults.BETA,
            sharpness: float = DEFAULT_SHARPNESS, chunk_steps: int | None = None,
            block_steps: int | None = None, adjoint=_newmark.CheckpointAdjoint()) -> tuple:
    """Several metrics by name from at most one response.

    Args:
        params: a :class:`wormjax.Params`.
        names: metric names (:func:`parse`): ``"peak:<channel>"``, ``"rms:<channel>"``,
            ``"smooth_peak:<channel>"`` (power mean of order ``sharpness``),
            ``"min_mesh_force"``, ``"max_mesh_force"``, ``"efficiency"``,
            ``"back_driving_efficiency"``, ``"floquet_radius"``.
        response: see :func:`run_stats`.
        dt: see :func:`run_stats`.
        steps_per_period: see :func:`run_stats`.
        t_end: see :func:`run_stats`.
        settle_time: see :func:`run_stats`.
        formulation: see :func:`run_stats`.
        contact: see :func:`run_stats`.
        gamma: see :func:`run_stats`.
        beta: see :func:`run_stats`.
        sharpness: see :func:`run_stats`.
        chunk_steps: see :func:`run_stats`.
        block_steps: see :func:`run_stats`.
        adjoint: see :func:`run_stats`.

    The Floquet radius takes the steady state's steps per period (from dt or
    steps_per_period, as the steady state).

    Returns:
        A tuple of scalars, in the order of ``names``.

    Example:
        >>> import wormjax
        >>> eff, peak = wormjax.metrics(wormjax.paper_preset(), ["efficiency", "peak:theta_gy"],
        ...                             steps_per_period=2000)
        >>> bool(0 < eff < 1 and peak > 0)
        True
    """
    _options(response, dt, steps_per_period, t_end, settle_time, chunk_steps, block_steps)
    parsed = [parse(n) for n in names]
    stats = radius = None
    if any(k in METRIC_KINDS or k in EXTRA_METRICS for k, _ in parsed):
        smooth = any(k == "smooth_peak" for k, _ in parsed)
        power = _check_smooth("lse", sharpness) if smooth else None
        needed = [ch if k in METRIC_KINDS else "F_n" for k, ch in parsed
                  if k in METRIC_KINDS or k in EXTRA_METRICS]
        # The linear steady state's orbit is solved with the period map the radius needs.
        with_radius = (response == "steady" and contact == "linear"
                       and any(k == "floquet_radius" for k, _ in parsed))
        stats, radius = _stats_and_radius(params, needed, response, dt, steps_per_period, t_end, settle_time,
                                          formulation, contact, gamma, beta, power, chunk_steps, block_steps,
                                          adjoint, with_radius)
    out = []
    for kind, ch in parsed:
        if kind in METRIC_KINDS:
            out.append(_stat(stats, ch, kind))
        elif kind == "min_mesh_force":
            out.append(_stat(stats, "F_n", "min"))
        elif kind == "max_mesh_force":
            out.append(_stat(stats, "F_n", "max"))
        elif kind == "efficiency":
            out.append(jnp.asarray(_assembly.efficiency(params, formulation=formulation)))
        elif kind == "back_driving_efficiency":
            out.append(jnp.asarray(_assembly.back_driving_efficiency(params, formulation=formulation)))
        elif kind == "floquet_radius" and radius is not None:
            out.append(radius)
        elif kind == "floquet_radius":
            out.append(_steady_state.floquet_radius(params, dt=dt, steps_per_period=steps_per_period,
                                                  formulation=formulation, gamma=gamma, beta=beta))
        else:  # pragma: no cover - parse() only returns the kinds above
            raise ValueError(f"unknown metric {kind!r}")
    return tuple(out)
