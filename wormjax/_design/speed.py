"""Speed response: the operating state of the drive against worm speed.

At each worm speed: the steady peak of chosen channels, the dynamic factor
``K_v = max F_n / F_static`` (the largest normal mesh load of the operating state over
the static one, under the same motor torque) and the Floquet radius, with the speeds where
a mode's natural frequency meets a harmonic of the mesh frequency (the resonances of
``wormjax modes``). Speeds where the radius exceeds 1 have no operating state (NaN peaks):
the drive is parametrically unstable there.

Every speed takes the same number of steps per mesh period, set at the lowest speed by
``dt``, so all points run vmapped in one compiled program (:func:`wormjax._design.sweep.sweep`)
and every speed's step is at most dt.

With a contact law (:func:`contact_speed_response`, ``"one_sided"`` or ``"backlash"``) the
operating state can have several orbits at one speed: the T-periodic orbit is followed over
the speed range by pseudo-arclength continuation (:func:`wormjax._periodic.continuation.follow`),
through its folds, with the stability of every point (:class:`ContactSpeedResponse`); beside it a brute-force
up and down sweep by time stepping over the speeds asked for checks it (the jump between
the two sweeps, the hysteresis, lies between the folds).

Example:
    >>> import wormjax
    >>> r = wormjax.speed_response(wormjax.paper_preset(), [1200.0, 1500.0], dt=4e-5)
    >>> r.rpm.shape, bool(r.dynamic_factor[1] > 1.0)
    ((2,), True)
"""

from __future__ import annotations

import dataclasses

import numpy as np

from wormjax._model import contact as _contact
from wormjax._periodic import continuation as _continuation
from wormjax import _defaults
from wormjax._model import modal as _modal
from wormjax._model import assembly as _assembly
from wormjax._design import sweep as _sweep
from wormjax._model.params import RPM

__all__ = ["ContactSpeedResponse", "SpeedResponse", "StartOrbitError", "contact_speed_response", "resonances",
           "speed_response"]

DEFAULT_CHANNELS = ("theta_gy", "theta_wy", "theta_gx")
# Mesh periods of time stepping per speed in the brute-force sweep of a contact law: the
# sweep moves in small speed steps from the previous speed's state, so most of the transient
# is the small change between neighbouring orbits.
SWEEP_PERIODS = 200
# The most points of a continued branch (each a Newton solve of one period with 2n + 1 tangents).
MAX_BRANCH_POINTS = 400


class StartOrbitError(ValueError):
    """The operating state at a branch's first speed does not have the branch's period."""


@dataclasses.dataclass(frozen=True)
class SpeedResponse:
    """The result of :func:`speed_response` (numpy arrays, one entry per speed).

    rpm: worm speeds (rpm). peaks: channel -> steady peak (unit of the channel; NaN where
    unstable). max_mesh_force: largest normal load F_n of the period (N).
    static_mesh_force: F_n of the static equilibrium (N). dynamic_factor: K_v.
    floquet_radius: per speed. resonances: list of dicts (mode, frequency Hz, harmonic,
    resonant_rpm) inside the speed range. settings: how it was computed.
    """

    rpm: np.ndarray
    peaks: dict
    max_mesh_force: np.ndarray
    static_mesh_force: float
    dynamic_factor: np.ndarray
    floquet_radius: np.ndarray
    resonances: list
    settings: dict

    @property
    def unstable(self) -> np.ndarray:
        """True at the speeds with no operating state (Floquet radius > 1)."""
        return self.floquet_radius > 1.0

    def unstable_bands(self) -> list[tuple[float, float]]:
        """The runs of neighbouring unstable speeds, in increasing speed.

        Returns:
            A list of (first, last) speeds (rpm) of each run; first == last for a lone speed.
        """
        order = np.argsort(self.rpm)
        rpm, unstable = self.rpm[order], self.unstable[order]
        bands, start = [], None
        for i, flag in enumerate(unstable):
            if flag and start is None:
                start = i
            if start is not None and (not flag or i == len(unstable) - 1):
                last = i if flag else i - 1
                bands.append((float(rpm[start]), float(rpm[last])))
                start = None
        return bands

    def rows(self) -> list[dict]:
        """One dict per speed, for a CSV."""
        out = []
        for i, rpm in enumerate(self.rpm):
            row = dict(rpm=float(rpm))
            row.update({f"peak:{c}": float(v[i]) for c, v in self.peaks.items()})
            row.update(max_mesh_force=float(self.max_mesh_force[i]), dynamic_factor=float(self.dynamic_factor[i]),
                       floquet_radius=float(self.floquet_radius[i]))
            out.append(row)
        return out


def resonances(params, rpm_min: float = 0.0, rpm_max: float = float("inf"), *, harmonics: int = 4,
               formulation: str = "consistent") -> list[dict]:
    """Worm speeds (rpm) in [rpm_min, rpm_max] where an elastic natural frequency of the
    mean-stiffness drive equals k times the mesh frequency, k = 1 .. harmonics, by speed.

    Modes are numbered as in every output of ``wormjax modes``: 0 is the rigid rotation,
    1, 2, ... the elastic modes by increasing frequency.

    Returns:
        A list of dicts: mode, frequency (Hz), harmonic, resonant_rpm.
    """
    state = _modal.modes(params, formulation=formulation).states["mean"]
    per_rpm = float(_assembly.mesh_frequency(params)) / (float(params.worm_speed) / RPM)
    elastic = sorted(float(f) for i, f in enumerate(state.frequencies) if i not in state.rigid and np.isfinite(f))
    out = []
    for number, f in enumerate(elastic, start=1):
        for k in range(1, harmonics + 1):
            rpm = f / (k * per_rpm)
            if rpm_min <= rpm <= rpm_max:
                out.append(dict(mode=number, frequency=f, harmonic=k, resonant_rpm=rpm))
    return sorted(out, key=lambda r: r["resonant_rpm"])


def _checked_speeds(rpm, channels):
    rpm = np.asarray(rpm, dtype=np.float64).reshape(-1)
    if rpm.size == 0 or not np.all(np.isfinite(rpm)) or np.any(rpm <= 0.0):
        raise ValueError(f"rpm must be finite speeds > 0, got {rpm.tolist()}")
    return rpm, ((channels,) if isinstance(channels, str) else tuple(channels))


def speed_response(params, rpm, *, channels=DEFAULT_CHANNELS, dt: float = _defaults.DT,
                   formulation: str = "consistent", gamma: float = _defaults.GAMMA,
                   beta: float = _defaults.BETA, harmonics: int = 4, batch_size: int | None = None,
                   shard: bool = True, progress=None) -> SpeedResponse:
    """The operating state of the drive with the linear mesh at each worm speed.

    Args:
        params: a :class:`wormjax.Params`; its motor torque is kept at every speed.
        rpm: worm speeds (rpm), > 0.
        channels: DOF or channel names whose steady peaks are kept.
        dt: the step at the lowest speed (s); every speed takes the same steps per period.
        formulation: the mesh formulation.
        gamma: Newmark parameter.
        beta: Newmark parameter.
        harmonics: mesh-frequency harmonics of the resonances.
        batch_size: as :func:`wormjax.sweep`.
        shard: as :func:`wormjax.sweep`.
        progress: as :func:`wormjax.sweep`.

    Returns:
        A :class:`SpeedResponse` (NaN peaks at the Floquet-unstable speeds).
    """
    rpm, channels = _checked_speeds(rpm, channels)
    names = tuple(f"peak:{c}" for c in channels) + ("max_mesh_force", "floquet_radius")
    base = params.replace(worm_speed=float(rpm.min()) * RPM)   # fixes the steps per period
    result = _sweep.sweep(base, {"worm_speed": list(rpm * RPM)}, mode="zip", metrics=names, response="steady",
                          dt=dt, formulation=formulation, gamma=gamma, beta=beta, batch_size=batch_size,
                          shard=shard, progress=progress)
    assembly = _assembly.assemble(params, formulation=formulation)
    static = _assembly.static_equilibrium(assembly)
    static_force = float(assembly.mean_fluctuation * assembly.pair_stiffness
                         * (assembly.deflection_vector @ static))
    max_force = np.asarray(result.metrics["max_mesh_force"])
    return SpeedResponse(
        rpm=rpm, peaks={c: np.asarray(result.metrics[f"peak:{c}"]) for c in channels},
        max_mesh_force=max_force, static_mesh_force=static_force, dynamic_factor=max_force / static_force,
        floquet_radius=np.asarray(result.metrics["floquet_radius"]),
        resonances=resonances(params, float(rpm.min()), float(rpm.max()), harmonics=harmonics,
                              formulation=formulation),
        settings=dict(result.settings, formulation=formulation, harmonics=harmonics),
    )


@dataclasses.dataclass(frozen=True)
class ContactSpeedResponse:
    """The speed response of a drive with a contact law (numpy arrays).

    The branch (one entry per continuation point, in branch order; rpm is not monotone past
    a fold): rpm, peaks (channel -> steady peak of the orbit), max_mesh_force (N),
    dynamic_factor (K_v), floquet_radius, stable, separated (fraction of the period both
    flanks are unloaded), back_reach (the largest back flank approach ``delta_back`` of the
    period, m: beyond ``backlash``, the Params' clearance, a one-sided orbit would have struck
    the back flank a drive with that clearance has), residual (|R| / |y| of the orbit).
    folds: list of dicts (rpm of the fold, between: the neighbouring points' speeds, index).
    branch: the :class:`wormjax._periodic.continuation.Branch`. backlash: the Params' clearance (m).

    The brute-force check: sweep_rpm, the increasing grid, and sweep (direction "up" /
    "down" -> dict of peaks (channel -> (k,)), max_mesh_force, dynamic_factor, separated,
    back_reach):
    the last of ``sweep_periods`` periods of time stepping at each speed, from the previous
    speed's state. jumps: :func:`wormjax._periodic.continuation.jumps` of the first channel's peak
    (up, down: the jump speeds, None where the sweeps part nowhere; band: where they differ by
    more than 10 % and by more than three times their scatter).
    static_mesh_force (N), resonances, settings as :class:`SpeedResponse`.
    """

    contact: str
    rpm: np.ndarray
    peaks: dict
    max_mesh_force: np.ndarray
    static_mesh_force: float
    dynamic_factor: np.ndarray
    floquet_radius: np.ndarray
    stable: np.ndarray
    separated: np.ndarray
    back_reach: np.ndarray
    backlash: float
    residual: np.ndarray
    folds: list
    sweep_rpm: np.ndarray
    sweep: dict
    jumps: dict
    resonances: list
    branch: object
    settings: dict

    @property
    def unstable(self) -> np.ndarray:
        """True at the branch points whose orbit is unstable (Floquet radius > 1)."""
        return ~self.stable

    def rows(self) -> list[dict]:
        """One dict per branch point, for a CSV."""
        out = []
        for i, rpm in enumerate(self.rpm):
            row = dict(point=i, rpm=float(rpm))
            row.update({f"peak:{c}": float(v[i]) for c, v in self.peaks.items()})
            row.update(max_mesh_force=float(self.max_mesh_force[i]), dynamic_factor=float(self.dynamic_factor[i]),
                       floquet_radius=float(self.floquet_radius[i]), stable=int(self.stable[i]),
                       separated=float(self.separated[i]), back_reach=float(self.back_reach[i]),
                       residual=float(self.residual[i]))
            out.append(row)
        return out

    def sweep_rows(self) -> list[dict]:
        """One dict per speed and direction of the brute-force sweeps (up first), for a CSV."""
        out = []
        for direction in ("up", "down"):
            d = self.sweep[direction]
            order = range(len(self.sweep_rpm)) if direction == "up" else range(len(self.sweep_rpm) - 1, -1, -1)
            for i in order:
                row = dict(direction=direction, rpm=float(self.sweep_rpm[i]))
                row.update({f"peak:{c}": float(v[i]) for c, v in d["peaks"].items()})
                row.update(max_mesh_force=float(d["max_mesh_force"][i]),
                           dynamic_factor=float(d["dynamic_factor"][i]), separated=float(d["separated"][i]),
                           back_reach=float(d["back_reach"][i]))
                out.append(row)
        return out

    def summary(self) -> dict:
        """Plain-Python summary: folds, jump speeds, hysteresis band, stability counts."""
        return dict(
            contact=self.contact, points=int(self.rpm.size), complete=bool(self.branch.complete),
            message=self.branch.message, folds_rpm=[f["rpm"] for f in self.folds],
            unstable_points=int(np.count_nonzero(self.unstable)),
            jump_up_rpm=self.jumps.get("up"), jump_down_rpm=self.jumps.get("down"),
            jump_up_interval_rpm=self.jumps.get("up_interval"),
            jump_down_interval_rpm=self.jumps.get("down_interval"),
            hysteresis_band_rpm=self.jumps.get("band"), sweep_scatter=self.jumps.get("scatter"),
            static_mesh_force=self.static_mesh_force,
            dynamic_factor_max=float(np.nanmax(self.dynamic_factor)) if self.rpm.size else None,
            max_residual=float(np.max(self.residual)) if self.rpm.size else None,
            beyond_clearance=self.beyond_clearance(), settings=self.settings)

    def beyond_clearance(self) -> dict:
        """Where the flanks part by more than ``backlash`` (a one-sided drive would strike the
        back flank it leaves out there; a backlash drive does strike it): the count of branch
        points and the sweeps' speeds (rpm) whose period goes beyond."""
        over = lambda reach: reach > self.backlash   # noqa: E731
        return dict(branch_points=int(np.count_nonzero(over(self.back_reach))),
                    **{f"sweep_{d}_rpm": self.sweep_rpm[over(self.sweep[d]["back_reach"])].tolist()
                       for d in ("up", "down")})


def contact_speed_response(params, rpm, *, contact: str = "one_sided", channels=DEFAULT_CHANNELS,
                           dt: float = _defaults.DT, formulation: str = "consistent", harmonics: int = 4,
                           sweep_periods: int = SWEEP_PERIODS, max_points: int = MAX_BRANCH_POINTS,
                           ds_max: float = 0.1, periods: int = 1,
                           accept_residual: float = _continuation.ACCEPT_RESIDUAL,
                           progress=None) -> ContactSpeedResponse:
    """The speed response of a drive with a contact law: its periodic branch followed by
    pseudo-arclength continuation beside brute-force up and down sweeps (module docstring).

    Args:
        params: a :class:`wormjax.Params`; its motor torque is kept at every speed.
        rpm: at least two increasing or decreasing worm speeds (rpm): the branch runs from
            the first to the last, the brute-force sweeps over them in increasing order.
        contact: ``"one_sided"`` or ``"backlash"``.
        channels: as :func:`speed_response`.
        dt: as :func:`speed_response`.
        formulation: as :func:`speed_response`.
        harmonics: as :func:`speed_response`.
        sweep_periods: mesh periods per speed of the brute-force sweeps.
        max_points: of the continuation
            (:func:`wormjax._periodic.continuation.follow`).
        ds_max: of the continuation
            (:func:`wormjax._periodic.continuation.follow`).
        accept_residual: of the continuation
            (:func:`wormjax._periodic.continuation.follow`).
        periods: k, the branch's orbits' length in mesh periods (k > 1 follows a
            subharmonic branch from the first speed, where :func:`wormjax.steady_state` must
            find a k-period orbit).
        progress: callable(fraction, done, total) over the continuation and the sweeps.

    Returns:
        A :class:`ContactSpeedResponse`.
    """
    import warnings

    from wormjax._design import metrics as _metrics
    from wormjax._response import drive as _drive
    from wormjax._response import steady_state as _steady_state
    from wormjax._integrate import step as _step

    if _contact.check_law(contact) == "linear":
        raise ValueError("contact_speed_response needs contact = 'one_sided' or 'backlash'; "
                         "wormjax.speed_response gives the linear mesh's")
    rpm, channels = _checked_speeds(rpm, channels)
    steps_apart = np.diff(rpm)
    if rpm.size < 2 or not (np.all(steps_apart > 0.0) or np.all(steps_apart < 0.0)):
        raise ValueError(f"rpm must be at least two increasing or decreasing speeds with a contact law (the branch "
                         f"runs from the first to the last, the sweeps over all), got {rpm.tolist()}")
    _continuation.check_branch_options(periods, accept_residual)   # before the work below
    keys = [_metrics.channel_key(c) for c in channels]
    grid = np.sort(rpm)
    lowest = params.replace(worm_speed=float(grid[0]) * RPM)   # fixes the steps per period
    at_first = params.replace(worm_speed=float(rpm[0]) * RPM)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        steps, _ = _step.steps_per_period(_assembly.mesh_frequency(lowest), dt)
        start = _steady_state.steady_state(at_first, steps_per_period=steps, formulation=formulation, contact=contact)
    if periods > 1 and start.orbit_periods != periods:
        found = start.orbit_periods
        raise StartOrbitError(f"the operating state at the first speed, {rpm[0]:g} rpm, is "
                              + (f"an orbit of {found} mesh period{'s' if found > 1 else ''}" if found
                                 else "no periodic orbit")
                              + f"; start the branch where steady_state finds an orbit of {periods} periods")
    assembly, static, obs = _drive.drive_parts(lowest, formulation=formulation, contact=contact)
    system = assembly.system
    per_rpm = float(_assembly.mesh_frequency(lowest)) / float(grid[0])
    # The branch starts on steady_state's orbit where that has the branch's period, else (a
    # T-periodic branch) on the linear orbit: the T-periodic orbit then exists but is unstable.
    z_first = np.concatenate([np.asarray(start.final.q), np.asarray(start.final.v)])
    z_start = z_first if start.orbit_periods == periods else None
    stage = (lambda a, b: (lambda f, d, t: progress(a + (b - a) * f, d, t))) if progress is not None else None
    branch = _continuation.follow(system, float(rpm[0]), float(rpm[-1]), steps=steps, frequency_per_unit=per_rpm,
                                  z_start=z_start, max_points=max_points, ds_max=ds_max, periods=int(periods),
                                  accept_residual=float(accept_residual),
                                  progress=stage(0.0, 0.5) if stage else None)
    static_force = float(assembly.mean_fluctuation * assembly.pair_stiffness
                         * (assembly.deflection_vector @ static))

    def measure(values, states, orbit_periods=1):
        stats = [_continuation.period_stats(system, v, z, steps=steps, frequency_per_unit=per_rpm, obs=obs,
                                            periods=orbit_periods)[0]
                 for v, z in zip(values, states)]
        names = stats[0].names if stats else ()
        col = lambda key, kind: np.array([float(getattr(st, kind)[names.index(key)]) for st in stats])   # noqa: E731
        fmax = col("F_n", "max")
        return dict(peaks={c: col(k, "peak") for c, k in zip(channels, keys)}, max_mesh_force=fmax,
                    dynamic_factor=fmax / static_force, separated=col("separated", "mean"),
                    back_reach=col("delta_back", "max"))

    on_branch = measure(branch.values, branch.states, int(periods))
    # The up sweep starts on the T-periodic operating state at the lowest speed where that is
    # the branch's start, else on the linear orbit there.
    z_sweep = z_first if (rpm[0] == grid[0] and start.orbit_periods == 1) else None
    sweep = _continuation.sweep_up_down(system, grid, steps=steps, periods=sweep_periods, frequency_per_unit=per_rpm,
                                        z_start=z_sweep, progress=stage(0.5, 1.0) if stage else None)
    sweeps = dict(up=measure(grid, sweep.up), down=measure(grid, sweep.down))
    first = channels[0]
    found = _continuation.jumps(grid, sweeps["up"]["peaks"][first], sweeps["down"]["peaks"][first])
    folds = [dict(rpm=f["value"], between=tuple(float(x) for x in f["between"]), index=f["index"])
             for f in branch.folds]
    return ContactSpeedResponse(
        contact=contact, rpm=branch.values, peaks=on_branch["peaks"], max_mesh_force=on_branch["max_mesh_force"],
        static_mesh_force=static_force, dynamic_factor=on_branch["dynamic_factor"],
        floquet_radius=branch.radius, stable=branch.stable, separated=on_branch["separated"],
        back_reach=on_branch["back_reach"], backlash=float(params.backlash), residual=branch.residual,
        folds=folds, sweep_rpm=grid, sweep=sweeps, jumps=found,
        resonances=resonances(params, float(grid[0]), float(grid[-1]), harmonics=harmonics, formulation=formulation),
        branch=branch,
        settings=dict(contact=contact, formulation=formulation, steps_per_period=steps,
                      dt_at_lowest_speed=1.0 / (per_rpm * float(grid[0]) * steps), sweep_periods=int(sweep_periods),
                      max_points=int(max_points), ds_max=float(ds_max), harmonics=harmonics, periods=int(periods),
                      accept_residual=float(accept_residual),
                      start="steady_state orbit" if z_start is not None else "linear orbit",
                      branch_message=branch.message))
