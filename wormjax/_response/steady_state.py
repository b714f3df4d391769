"""The operating state: one mesh period of the drive's periodic orbit as a response, and
the Floquet radius of the discretised drive.

The linear mesh's orbit is the fixed point of the period map (:mod:`wormjax._periodic.orbit`),
differentiable in both modes and under jit and vmap; a contact law's is found by Newton
shooting (:mod:`wormjax._periodic.shooting`), searched in Python.
"""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from wormjax import _checks
from wormjax._model import contact as _contact
from wormjax import _defaults
from wormjax._model import assembly as _assembly
from wormjax._integrate import newmark as _newmark
from wormjax._model import params as _params
from wormjax._periodic import shooting as _shooting
from wormjax._periodic import stability as _stability
from wormjax._periodic import orbit as _orbit
from wormjax._response import drive as _drive



@functools.partial(jax.jit, static_argnames=("steps", "formulation", "gamma", "beta", "adjoint"))
def _steady_parts(params, *, steps, formulation, gamma, beta, adjoint):
    """The orbit, its period response with the drive's channels, the static state, closure."""
    assembly = _assembly.assemble(params, formulation=formulation)
    static = _assembly.static_equilibrium(assembly)
    orbit = _orbit.periodic_orbit(assembly.system, gamma=gamma, beta=beta, steps_per_period=steps)
    out = _orbit.orbit_response(assembly.system, orbit, _drive.drive_observables(params, assembly, static),
                                 adjoint=adjoint)
    return orbit, out, static, _orbit.closure(assembly.system, orbit, out.final)


def steady_state(params, *, steps_per_period: int | None = None, dt: float | None = None,
                 formulation: str = "consistent", contact: str = "linear",
                 gamma: float = _defaults.GAMMA, beta: float = _defaults.BETA,
                 warmup_periods: int = _defaults.WARMUP_PERIODS,
                 max_periods: int = _defaults.MAX_ORBIT_PERIODS,
                 adjoint=_newmark.CheckpointAdjoint()) -> _drive.DriveResponse:
    """The operating state: one mesh period of the drive's periodic steady state.

    The T-periodic orbit of the discretised drive under its constant load
    (:func:`wormjax._periodic.orbit.periodic_orbit`, the state the time stepping converges to),
    then one period of the ordinary step from it. The response has the channels and
    methods of :func:`simulate`'s (``peak``, ``rms``, ``extremes``, ``channel``,
    ``summary``) over the N samples of the period, ``closure`` (how well the period
    closes the orbit) and ``floquet`` (the orbit's stability). An unstable drive
    (Floquet radius > 1) has no operating state: its peaks are NaN, with a warning.

    Args:
        params: a :class:`wormjax.Params`.
        steps_per_period: the steps of one mesh period T, each T / steps long (default
            :data:`wormjax._defaults.STEPS_PER_PERIOD`, 8000: T / 5e-6 s at the presets).
        dt: instead of steps_per_period, a requested step (s): the period is then
            round(T / dt) steps of T / steps (the worm speed must not be traced).
        formulation: ``"consistent"`` or ``"paper"``.
        gamma: Newmark parameter.
        beta: Newmark parameter.
        contact: the mesh's contact law (:mod:`wormjax._model.contact`). With ``"one_sided"`` or
            ``"backlash"`` the orbit is found by Newton shooting (:mod:`wormjax._periodic.shooting`),
            first from the linear orbit; where that gives no stable orbit, from the state
            reached after ``warmup_periods`` mesh periods of time stepping started on the
            linear orbit nudged along its most unstable Floquet mode, trying orbits of
            1 .. ``max_periods`` mesh periods (subharmonics) in turn. Where none is stable
            the drive has no periodic operating state within that bound: NaN peaks and a
            warning (``orbit_periods`` 0). That search runs outside jit and vmap.
        warmup_periods: a bound of that search (contact laws only).
        max_periods: a bound of that search (contact laws only).
        adjoint: how the period's steps are differentiated (as :func:`simulate`).

    Returns:
        A :class:`wormjax.DriveResponse` of one period, or of k periods for a subharmonic orbit
        (``settle_time`` 0).

    Example:
        >>> import wormjax
        >>> r = wormjax.steady_state(wormjax.paper_preset(), steps_per_period=4000)
        >>> r.n_steps, bool(r.extremes("F_n")[0] > 0)   # in operation the flanks stay loaded
        (4000, True)
    """
    _assembly.check_formulation(formulation)
    _contact.check_law(contact)
    _params.validate(params)
    gamma, beta = _checks.scheme(gamma, beta)
    concrete = not _checks.is_traced(params)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        steps, dt_used = _orbit.resolve_steps(_assembly.mesh_frequency(params), dt, steps_per_period)
    found = [str(w.message) for w in caught]
    if contact != "linear":
        return _contact_steady_state(params, dt_used, steps=steps, formulation=formulation, contact=contact,
                                     gamma=gamma, beta=beta, warmup_periods=warmup_periods,
                                     max_periods=max_periods, found=found, concrete=concrete)
    with _drive.forward_mode_hint():
        orbit, out, static, closure = _steady_parts(params, steps=steps, formulation=formulation,
                                                    gamma=gamma, beta=beta, adjoint=adjoint)
    report = None
    if concrete:
        lam = np.linalg.eigvals(np.asarray(orbit.elastic))
        report = _stability.report_of(lam[np.argsort(-np.abs(lam))],
                                      period=1.0 / float(_assembly.mesh_frequency(params)),
                                      steps=steps, dt=float(dt_used))
        if not report.stable:
            found.append(f"Floquet: {report.message}; the drive has no operating state, its steady "
                         f"peaks are NaN")
    response = _drive.drive_response(out, static, a=None, closure=closure, formulation=formulation,
                               dt=float(dt_used) if concrete else 0.0, n_steps=steps, settle_time=0.0,
                               floquet=report)
    return (_drive.with_warnings(response, found, " in the operating state", float(params.backlash)) if concrete
            else response)


@functools.partial(jax.jit, static_argnames=("steps", "formulation", "contact", "gamma", "beta"))
def _linear_start(params, *, steps, formulation, contact, gamma, beta):
    """The drive with its contact law, its channels, and the linear orbit that starts the search."""
    assembly, static, obs = _drive.drive_parts(params, formulation=formulation, contact=contact)
    linear = _orbit.periodic_orbit(_shooting.linear_system(assembly.system), gamma=gamma, beta=beta,
                                    steps_per_period=steps)
    return assembly, static, obs, linear


@jax.jit
def _orbit_outputs(system, orbit, obs):
    out = _orbit.orbit_response(system, orbit, obs)
    return out, _orbit.closure(system, orbit, out.final)


def _accepted(result) -> bool:
    return bool(float(result.residual) < _shooting.ACCEPT_RESIDUAL
                and float(result.orbit.radius) <= 1.0 + _orbit.MARGINAL_TOL)


def _unstable_direction(system, linear, dt):
    """The linear orbit's most unstable Floquet mode as a state (real part), scaled so
    that it moves the mesh deflection by 1 % of the orbit's mean deflection."""
    scale, Q, _ = _orbit.orbit_coordinates(system, dt)
    lam, vecs = np.linalg.eig(np.asarray(linear.elastic))
    mode = np.real(vecs[:, np.argmax(np.abs(lam))])
    z = np.asarray(Q) @ mode / np.asarray(scale)
    n = system.M.shape[0]
    w = np.asarray(system.kt_deflection)
    size = abs(w @ z[:n])
    reference = abs(w @ np.asarray(linear.z0[:n]))
    return z * (0.01 * reference / size if size > 0 else 0.0)


def _contact_steady_state(params, dt, *, steps, formulation, contact, gamma, beta, warmup_periods,
                          max_periods, found, concrete) -> _drive.DriveResponse:
    """:func:`steady_state` with a contact law (the search of its docstring)."""
    if not concrete:
        raise TypeError("steady_state with a contact law searches for its orbit in Python; under "
                        "jit or vmap use wormjax._periodic.shooting.shoot with a fixed start")
    for name, value in (("warmup_periods", warmup_periods), ("max_periods", max_periods)):
        if not _checks.is_integer(value) or value < (0 if name == "warmup_periods" else 1):
            raise ValueError(f"{name} must be an integer >= {0 if name == 'warmup_periods' else 1}, got {value!r}")
    assembly, static, obs, linear = _linear_start(params, steps=steps, formulation=formulation,
                                                  contact=contact, gamma=gamma, beta=beta)
    system = assembly.system
    shoot = functools.partial(_shooting.shoot, system, dt, gamma=gamma, beta=beta, steps=steps)
    result = shoot(linear.z0, periods=1)
    tried = ["1 period from the linear orbit"]
    if not _accepted(result):
        start = linear.z0 + _unstable_direction(system, linear, dt)
        warm = _shooting.warm_up(system, dt, start, gamma=gamma, beta=beta, steps=steps,
                                 periods=int(warmup_periods))
        for k in range(1, int(max_periods) + 1):
            result = shoot(warm, periods=k)
            tried.append(f"{k} period{'s' if k > 1 else ''} after {warmup_periods} periods of stepping")
            if _accepted(result):
                break
    accepted = _accepted(result)
    orbit = result.orbit
    out, closure = _orbit_outputs(system, orbit, obs)
    lam = np.linalg.eigvals(np.asarray(orbit.elastic))
    period = 1.0 / float(_assembly.mesh_frequency(params))
    report = _stability.report_of(lam[np.argsort(-np.abs(lam))], period=result.periods * period,
                                  steps=orbit.steps, dt=float(dt))
    channels = out.stats
    if not accepted:
        channels = jax.tree_util.tree_map(lambda x: jnp.full_like(x, jnp.nan), channels)
        found = found + [
            f"no stable periodic orbit of 1 to {max_periods} mesh periods with contact={contact} "
            f"(tried {'; '.join(tried)}; the last: residual {float(result.residual):.2g}, Floquet "
            f"radius {float(orbit.radius):.6g}): the drive has no periodic operating state within "
            f"this bound, its steady peaks are NaN"]
    elif result.periods > 1:
        found = found + [f"the operating state is a subharmonic orbit of {result.periods} mesh periods "
                         f"(the {result.periods - 1} shorter ones are unstable or were not found)"]
    response = _drive.drive_response(out, static, a=None, channels=channels, closure=closure, formulation=formulation,
                               contact=contact, orbit_periods=result.periods if accepted else 0, dt=float(dt),
                               n_steps=orbit.steps, settle_time=0.0, floquet=report)
    return _drive.with_warnings(response, found, " in the operating state", float(params.backlash))


def floquet_radius(params, *, steps_per_period: int | None = None, dt: float | None = None,
                   formulation: str = "consistent", gamma: float = _defaults.GAMMA,
                   beta: float = _defaults.BETA):
    """Floquet radius of the discretised drive over one mesh period (differentiable,
    vmappable); > 1 means a free vibration grows by that factor every period.

    Args:
        params: a :class:`wormjax.Params`.
        steps_per_period: the period's steps, as :func:`steady_state`.
        dt: the period's steps, as :func:`steady_state`.
        formulation: as :func:`steady_state`.
        gamma: as :func:`steady_state`.
        beta: as :func:`steady_state`.

    Returns:
        The largest modulus of the elastic Floquet multipliers (a scalar).

    Example:
        >>> import wormjax
        >>> bool(wormjax.floquet_radius(wormjax.paper_preset()) < 1.0)
        True
    """
    assembly = _assembly.assemble(params, formulation=formulation)
    steps, dt_used = _orbit.resolve_steps(_assembly.mesh_frequency(params), dt, steps_per_period)
    return _stability.radius(assembly.system, dt_used, gamma=gamma, beta=beta, steps_per_period=steps)
