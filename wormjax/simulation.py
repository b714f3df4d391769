"""One run of the drive: assemble, integrate, and read what a gear engineer reads first.

The response's ``q`` is the solution of the equations as assembled (absolute
coordinates). Besides it, every run carries channels (running peaks, extremes, RMS and,
where kept, histories):

- ``vib.<dof>``: vibration of each DOF about the static equilibrium at the mean mesh
  stiffness (the state with no rigid-body component, docs/model.md section 4), with the
  rigid-body component of every sample removed (:func:`wormjax.statics.rigid_projector`:
  a rigid rotation is not vibration). "Peak amplitude" in wormjax always means the peak
  of these after the settling time.
- ``F_n``: the normal mesh load f(t) k_wg (d . q) (N), and its components ``F_x``,
  ``F_y``, ``F_z`` of (1)-(3). F_n < 0 would mean the flanks separate, which the linear
  model does not represent: ``F_n`` min tells whether it stays in contact.
  With a contact law (``contact="one_sided"`` or ``"backlash"``, :mod:`wormjax.contact`)
  ``F_n`` is the drive flank's normal load as the law gives it (>= 0, dampers included),
  ``F_x``..``F_z`` the components of both flanks' loads, and three channels join:
  ``F_back``, the back flank's normal load (N), ``separated``, 1 while both flanks
  are unloaded (its mean is the fraction of the time the flanks are apart), and
  ``delta_back``, the back flank's approach w_b . q (m; the back flank strikes where it
  reaches ``backlash``: a one-sided run warns where it goes beyond).
- ``delta``: the mesh deflection d . q (m).
- ``transmission_error``: R_g (theta_gx - theta_wy / i), i the model's speed ratio, about
  its static value (m, along the wheel's pitch circle): the dynamic transmission error.
- ``bearing_x1`` ... ``bearing_gz``: the loads the bearings carry, k q (N or N m).

Every run is reported with the Floquet radius of its discretised system (note 11),
warnings about the time step, and the first non-finite step if there is one.

Two responses answer two questions: :func:`simulate` the paper's, a run from rest (the
start-up, whose first torsional mode decays over tens of seconds), and :func:`steady_state`
the operating state, one period of the periodic orbit the time stepping converges to.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from wormjax import checks as _checks
from wormjax import contact as _contact
from wormjax import defaults as _defaults
from wormjax import mesh as _mesh
from wormjax import model as _model
from wormjax import newmark as _newmark
from wormjax import params as _params
from wormjax import shooting as _shooting
from wormjax import stability as _stability
from wormjax import statics as _statics
from wormjax import steady as _steady


VIBRATION_PREFIX = "vib."
BEARING_CHANNELS = (
    ("bearing_x1", "x1", "k_x1"), ("bearing_y1", "y1", "k_y1"), ("bearing_z1", "z1", "k_z1"),
    ("bearing_x2", "x2", "k_x2"), ("bearing_y2", "y2", "k_y2"), ("bearing_z2", "z2", "k_z2"),
    ("bearing_wx", "theta_wx", "k_wx"), ("bearing_wz", "theta_wz", "k_wz"),
    ("bearing_gy", "theta_gy", "k_gy"), ("bearing_gz", "theta_gz", "k_gz"),
)
MESH_CHANNELS = ("F_n", "F_x", "F_y", "F_z", "delta", "transmission_error")
CONTACT_CHANNELS = ("F_back", "separated", "delta_back")
CHANNEL_UNITS = {
    "F_back": "N", "separated": "-", "delta_back": "m",
    "F_n": "N", "F_x": "N", "F_y": "N", "F_z": "N", "delta": "m", "transmission_error": "m",
    **{name: ("N" if not dof.startswith("theta") else "N m") for name, dof, _ in BEARING_CHANNELS},
    **{VIBRATION_PREFIX + dof: unit for dof, unit in zip(_mesh.DOF_NAMES, _mesh.DOF_UNITS)},
}


def channel_names(contact: str = "linear") -> tuple:
    """Names of every channel a run with the contact law ``contact`` carries, in order."""
    return (tuple(VIBRATION_PREFIX + d for d in _mesh.DOF_NAMES) + MESH_CHANNELS
            + tuple(name for name, _, _ in BEARING_CHANNELS)
            + (() if contact == "linear" else CONTACT_CHANNELS))


def drive_observables(params, assembly, static=None) -> _newmark.Observables:
    """The channels of the module docstring as linear observables of q."""
    n = _mesh.N_DOF
    static = _model.static_equilibrium(assembly) if static is None else static
    eye = jnp.eye(n)
    d = assembly.deflection_vector
    k = assembly.pair_stiffness
    t11, t12, t13 = _mesh.projections(params, params.mu)
    r = assembly.rigid_mode
    i_wy, i_gx = _mesh.dof_index("theta_wy"), _mesh.dof_index("theta_gx")
    te_row = params.wheel_pitch_radius * (eye[i_gx] - (r[i_gx] / r[i_wy]) * eye[i_wy])
    bearing_rows = jnp.stack([getattr(params, kname) * eye[_mesh.dof_index(dof)]
                              for _, dof, kname in BEARING_CHANNELS])
    projector = _statics.rigid_projector(assembly.system)
    rows = jnp.concatenate([
        projector,
        jnp.stack([k * d, t11 * k * d, t12 * k * d, t13 * k * d, d, te_row]),
        bearing_rows,
    ])
    ref = jnp.concatenate([projector @ static, jnp.zeros(5), (te_row @ static)[None], jnp.zeros(len(BEARING_CHANNELS))])
    scaled = (False,) * n + (True, True, True, True, False, False) + (False,) * len(BEARING_CHANNELS)
    if assembly.contact == "linear":
        return _newmark.observables(channel_names(), rows, ref, scaled=scaled)
    # Scaled channels read the law's loads: the drive flank's along b, the back flank's along b_back.
    back = _mesh.back_force_vector(params)
    zero_mesh = jnp.zeros((len(rows), 2))
    mesh_rows = jnp.stack([jnp.stack([k, 0.0 * k]), jnp.stack([t11 * k, back[0] * k]),
                           jnp.stack([t12 * k, back[1] * k]), jnp.stack([t13 * k, back[2] * k])])
    loads = zero_mesh.at[n: n + 4].set(mesh_rows)
    loads = jnp.concatenate([loads, jnp.stack([jnp.stack([0.0 * k, k]), jnp.zeros(2), jnp.zeros(2)])])
    apart = jnp.zeros(len(rows) + 3).at[-2].set(1.0)
    # delta_back reads the back flank's geometry under every law, so that a one-sided run can
    # tell where the back flank it leaves out would have struck.
    back_rows = jnp.stack([jnp.zeros(n), jnp.zeros(n), _mesh.back_deflection_vector(params, assembly.formulation)])
    return _newmark.observables(
        channel_names(assembly.contact), jnp.concatenate([rows, back_rows]),
        jnp.concatenate([ref, jnp.zeros(3)]), scaled=scaled + (True, True, False), loads=loads, apart=apart)


@dataclasses.dataclass(frozen=True)
class DriveResponse:
    """A run of the drive (a pytree; vmap and grad go through it).

    t: (k,) times (s); q, v, a: (k, n_kept) histories of the kept DOFs (absolute
    coordinates, the solution as assembled); dof_names: their names.
    channels: :class:`wormjax.newmark.Stats` of every channel (see module docstring);
    y: (k, n_channels) channel histories where kept; channel_names: their names.
    static: (14,) the static equilibrium the vibration is measured from.
    final: state at the last step. first_nonfinite: -1 or the first bad step.
    floquet: :class:`wormjax.stability.FloquetReport` (None under tracing or when off).
    warnings: what the run found worth saying (time step, stability, contact loss).
    closure: for a steady state, how well one period closes the orbit (relative), else None.
    orbit_periods: for a steady state, the orbit's length in mesh periods (1, or k > 1 for
    a subharmonic orbit of a contact law; 0 when no stable orbit was found).
    envelope: (min, max) of every kept DOF and channel over the steps each history sample
    stands for (``simulate(envelope=True)``), else None; read with :meth:`channel_envelope`.
    """

    t: jax.Array | None
    q: jax.Array | None
    v: jax.Array | None
    a: jax.Array | None
    y: jax.Array | None
    channels: _newmark.Stats
    static: jax.Array
    final: _newmark.State
    first_nonfinite: jax.Array
    closure: jax.Array | None = None
    envelope: tuple | None = None
    dof_names: tuple = ()
    channel_names: tuple = ()
    formulation: str = "consistent"
    contact: str = "linear"
    orbit_periods: int = 1
    dt: float = 0.0
    n_steps: int = 0
    settle_time: float = 0.0
    floquet: object = None
    warnings: tuple = ()

    def peak(self, name: str):
        """Peak after the settling time: of the vibration about equilibrium for a DOF name
        (``"theta_gx"``), else of the channel (``"F_n"``)."""
        return self._stat(name, "peak")

    def rms(self, name: str):
        return self._stat(name, "rms")

    def extremes(self, name: str):
        """(min, max) of a channel after the settling time."""
        return self._stat(name, "min"), self._stat(name, "max")

    def _stat(self, name, kind):
        key = VIBRATION_PREFIX + name if name in _mesh.DOF_NAMES else name
        if key not in self.channel_names:
            extra = "" if self.contact == "linear" else " " + " ".join(CONTACT_CHANNELS)
            raise KeyError(f"no channel {name!r}; DOFs: {' '.join(_mesh.DOF_NAMES)}; "
                           f"channels: {' '.join(MESH_CHANNELS)}{extra} and bearing_*")
        return getattr(self.channels, kind)[..., self.channels.names.index(key)]

    def channel(self, name: str):
        """History of a channel (DOF names give the vibration about equilibrium)."""
        key = VIBRATION_PREFIX + name if name in _mesh.DOF_NAMES else name
        if self.y is None:
            raise ValueError("no history was kept (history=False)")
        return self.y[..., self.channel_names.index(key)]

    def channel_envelope(self, name: str):
        """(min, max) histories of a channel over the steps each sample stands for."""
        key = VIBRATION_PREFIX + name if name in _mesh.DOF_NAMES else name
        if self.envelope is None:
            raise ValueError("no envelope was kept (simulate(envelope=True) with every > 1)")
        i = len(self.dof_names) + self.channel_names.index(key)
        return self.envelope[0][..., i], self.envelope[1][..., i]

    def summary(self) -> dict:
        """Plain-Python summary: peaks of every DOF and channel, extremes of the mesh load."""
        out = {
            "formulation": self.formulation, "contact": self.contact, "dt": self.dt, "n_steps": self.n_steps,
            "t_end": self.n_steps * self.dt, "settle_time": self.settle_time,
            "peak_amplitude": {d: float(self.peak(d)) for d in _mesh.DOF_NAMES},
            "channels": {c: {"peak": float(self.peak(c)), "min": float(self._stat(c, "min")),
                             "max": float(self._stat(c, "max")), "rms": float(self.rms(c)),
                             "unit": CHANNEL_UNITS[c]}
                         for c in self.channel_names if not c.startswith(VIBRATION_PREFIX)},
            "warnings": list(self.warnings),
        }
        if self.closure is not None:
            out["closure"] = float(self.closure)
            out["orbit_periods"] = self.orbit_periods
        if self.floquet is not None:
            out["floquet"] = {"radius": self.floquet.radius, "growth_over_run": self.floquet.growth,
                              "stable": self.floquet.stable, "message": self.floquet.message}
        return out


jax.tree_util.register_dataclass(
    DriveResponse,
    data_fields=["t", "q", "v", "a", "y", "channels", "static", "final", "first_nonfinite", "closure",
                 "envelope"],
    meta_fields=["dof_names", "channel_names", "formulation", "contact", "orbit_periods", "dt", "n_steps", "settle_time",
                 "floquet", "warnings"],
)


def _drive_response(out, static, **fields) -> DriveResponse:
    """The :class:`DriveResponse` of an integrator or orbit output ``out`` (a
    :class:`wormjax.response.Response`): every DriveResponse is made here."""
    fields = dict(dict(t=out.t, q=out.q, v=out.v, a=out.a, y=out.y, channels=out.stats,
                       final=out.final, first_nonfinite=out.first_nonfinite,
                       envelope=getattr(out, "envelope", None), dof_names=out.dof_names,
                       channel_names=out.observable_names, dt=out.dt, n_steps=out.n_steps), **fields)
    return DriveResponse(static=static, **fields)


@contextlib.contextmanager
def forward_mode_hint():
    """Turns JAX's error for forward mode through the reverse-only adjoint into one line
    naming the option that supports it."""
    try:
        yield
    except TypeError as err:
        if "forward-mode" in str(err) and "custom_vjp" in str(err):
            raise TypeError("forward-mode differentiation (jax.jvp, jax.jacfwd, jax.hessian) of a run needs "
                            "adjoint=wormjax.DirectAdjoint(); the default wormjax.CheckpointAdjoint() is "
                            "reverse mode only") from None
        raise


def _with_warnings(response: DriveResponse, found: list, where: str, backlash: float) -> DriveResponse:
    """The response with its warnings, each also issued as a Python warning: for the linear
    mesh a flank separation where F_n < 0, for the one-sided law a back flank that would
    have struck (delta_back beyond the clearance ``backlash``, m)."""
    fn_min = float(response.extremes("F_n")[0])
    if fn_min < 0.0 and response.contact == "linear":
        found = found + [f"the normal mesh load falls to {fn_min:.4g} N < 0{where}: the flanks would "
                         f"separate, which this linear model does not represent"]
    if response.contact == "one_sided":
        reach = float(response.extremes("delta_back")[1])
        if reach > backlash:
            found = found + [f"the flanks separate so far{where} that the back flank closes by {reach:.4g} m, "
                             f"beyond the clearance backlash = {backlash:.4g} m: a drive with that clearance "
                             f"strikes its back flank, which the one-sided law leaves out "
                             f"(contact=\"backlash\" models it)"]
    for message in found:
        warnings.warn(message, stacklevel=3)
    return dataclasses.replace(response, warnings=tuple(found))


@functools.partial(jax.jit, static_argnames=("formulation", "contact"))
def drive_parts(params, *, formulation, contact="linear"):
    """The assembled drive, its static equilibrium and its channels, in one compiled call."""
    assembly = _model.assemble(params, formulation, contact)
    static = _model.static_equilibrium(assembly)
    return assembly, static, drive_observables(params, assembly, static)


def simulate(params, *, t_end: float = _defaults.T_END, dt: float = _defaults.DT,
             formulation: str = "consistent", contact: str = "linear", settle_time: float | None = None,
             dofs=None, every: int = 1, t_start: float = 0.0, t_stop: float | None = None,
             history: bool = True, velocities: bool = False, accelerations: bool = False,
             envelope: bool = False,
             gamma: float = _defaults.GAMMA, beta: float = _defaults.BETA, q0=None, v0=None,
             floquet: bool = True, progress=None, chunk_steps: int | None = None,
             segment_steps: int | None = None, on_segment=None,
             adjoint=_newmark.CheckpointAdjoint()) -> DriveResponse:
    """Simulate the drive from rest in static equilibrium (or from q0, v0).

    t_end, dt: horizon and step (s). contact: the mesh's contact law, ``"linear"`` (the
    paper's), ``"one_sided"`` or ``"backlash"`` (:mod:`wormjax.contact`).
    settle_time: peaks and RMS use t >= settle_time (s);
    None: ``min(0.5 s, t_end / 4)`` (:func:`wormjax.defaults.settle_time`).
    dofs: DOF names whose histories are kept (default all); every: keep every k-th step;
    t_start, t_stop: history window (s); history=False keeps only the reductions (memory
    independent of the number of steps). envelope: with every > 1, also keep each sample's
    min and max over the steps it stands for (:meth:`DriveResponse.channel_envelope`).
    gamma, beta: Newmark parameters.
    q0, v0: initial state (default: the static equilibrium at f(0), at rest).
    floquet: compute and report the Floquet radius of the discretised system (of the
        linear mesh only: a contact law's drive is not a linear periodic system; its
        operating state and that state's stability are :func:`steady_state`'s).
    progress: callable(fraction, steps_done, total) called between chunks.
    chunk_steps: steps per checkpointed chunk (None: :func:`wormjax.newmark.default_chunk`).
    Under ``jax.vmap`` of B runs, ``newmark.default_chunk(n_steps, designs=B)`` keeps the B
    runs' states of a chunk in the cache (``wormjax.sweep`` does so itself): a 64-point
    sweep of one peak ran 1.3-1.7x faster so; with every channel reduced, as here, the
    channels' work dominates and 64 runs gain about 3 %.
    segment_steps: integrate in segments of this many steps (a multiple of ``every``), each
    continued from the previous one's final state, so that the memory a history needs is
    bounded by one segment. Each segment's response (the histories of its samples; its
    ``channels`` are that segment's alone) is passed to ``on_segment(segment)`` and then
    dropped. The response returned has no histories (t, q, y and envelope None) and the
    reductions of the whole run (:func:`wormjax.newmark.combine_stats`): the same states,
    histories and peaks as the one-shot run, RMS and mean to round-off. Not with t_start,
    t_stop, or traced arguments.
    adjoint: how the run is differentiated: :class:`wormjax.CheckpointAdjoint` (default,
    reverse mode in bounded memory) or :class:`wormjax.DirectAdjoint` (forward and reverse
    mode: ``jax.jvp``, ``jax.jacfwd``, ``jax.hessian``).

    Example:
        >>> import wormjax
        >>> r = wormjax.simulate(wormjax.paper_preset(), t_end=0.05, dt=1e-5, settle_time=0.0)
        >>> r.q.shape, bool(r.peak("theta_gx") > 0)
        ((5001, 14), True)
    """
    settle_time = _defaults.settle_time(t_end, settle_time)
    _model.check_formulation(formulation)
    _contact.check_law(contact)
    _params.validate(params)
    assembly, static, observables = drive_parts(params, formulation=formulation, contact=contact)
    save = _newmark.Save(
        dofs=dofs, observables=observables, history=history,
        every=every, t_start=t_start, t_stop=t_stop, velocities=velocities,
        accelerations=accelerations, settle_time=settle_time, envelope=envelope,
    )
    concrete = not _checks.is_traced(params, q0, v0)
    with warnings.catch_warnings(record=True) as caught, forward_mode_hint():
        warnings.simplefilter("always")
        if segment_steps is None:
            out = _newmark.integrate(assembly.system, t_end=t_end, dt=dt, gamma=gamma, beta=beta,
                                     q0=q0, v0=v0, save=save, progress=progress, chunk_steps=chunk_steps,
                                     adjoint=adjoint)
        else:
            if not concrete or t_start != 0.0 or t_stop is not None:
                raise ValueError("segment_steps needs concrete arguments and the whole run's history "
                                 "(t_start = 0, t_stop = None)")
            out = _segments(assembly, static, save, t_end=t_end, dt=dt, gamma=gamma, beta=beta, q0=q0,
                            v0=v0, progress=progress, chunk_steps=chunk_steps, segment_steps=segment_steps,
                            on_segment=on_segment, meta=dict(formulation=formulation, contact=contact,
                                                              settle_time=float(settle_time)))
    found = [str(w.message) for w in caught]
    report = None
    if floquet and concrete and contact == "linear":
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            report = _stability.report(assembly.system, dt, t_end=t_end, gamma=gamma, beta=beta)
        found += [str(w.message) for w in caught]
        if not report.stable:
            found.append(f"Floquet: {report.message}; peak amplitudes of this run are not meaningful")
    response = _drive_response(out, static, formulation=formulation, contact=contact,
                               settle_time=float(settle_time), floquet=report)
    return _with_warnings(response, found, "", float(params.backlash)) if concrete else response


def _segments(assembly, static, save, *, t_end, dt, gamma, beta, q0, v0, progress, chunk_steps,
              segment_steps, on_segment, meta) -> _newmark.Response:
    """The run of :func:`simulate` in segments of ``segment_steps`` steps (see there).

    Args:
        assembly, static: the drive and its static equilibrium. save: what to keep.
        segment_steps: steps per segment (a multiple of save.every). on_segment: called
            with each segment's :class:`DriveResponse` (or None). meta: the DriveResponse
            fields that are the same for every segment (formulation, settle_time).
        The other arguments are :func:`wormjax.newmark.integrate`'s.

    Returns:
        A :class:`wormjax.newmark.Response` without histories: the combined reductions,
        the final state of the last segment, ``n_steps`` of the whole run.
    """
    if not _checks.is_integer(segment_steps) or segment_steps < 1 or segment_steps % save.every:
        raise ValueError(f"segment_steps must be a positive multiple of every = {save.every}, "
                         f"got {segment_steps!r}")
    n_total = _newmark.step_count(t_end, dt)
    parts, k, out = [], 0, None
    while k < n_total:
        stop = min(k + int(segment_steps), n_total)
        report = None
        if progress is not None:   # a segment's fraction -> the whole run's
            def report(fraction, done, total, k=k):
                progress((k + done) / n_total, k + done, n_total)
        out = _newmark.integrate(assembly.system, t_end=t_end, dt=dt, gamma=gamma, beta=beta, q0=q0, v0=v0,
                                 save=save, progress=report, chunk_steps=chunk_steps, start_step=k,
                                 stop_step=stop, check_dt=k == 0)
        parts.append(out.stats)
        if on_segment is not None:
            on_segment(_drive_response(out, static, **meta))
        q0, v0, k = out.final.q, out.final.v, stop
    return dataclasses.replace(out, t=None, q=None, v=None, a=None, y=None, envelope=None,
                               stats=_newmark.combine_stats(parts), n_steps=n_total)


@functools.partial(jax.jit, static_argnames=("steps", "formulation", "gamma", "beta", "adjoint"))
def _steady_parts(params, *, steps, formulation, gamma, beta, adjoint):
    """The orbit, its period response with the drive's channels, the static state, closure."""
    assembly = _model.assemble(params, formulation)
    static = _model.static_equilibrium(assembly)
    orbit = _steady.periodic_orbit(assembly.system, gamma=gamma, beta=beta, steps_per_period=steps)
    out = _steady.orbit_response(assembly.system, orbit, drive_observables(params, assembly, static),
                                 adjoint=adjoint)
    return orbit, out, static, _steady.closure(assembly.system, orbit, out.final)


def steady_state(params, *, steps_per_period: int | None = None, dt: float | None = None,
                 formulation: str = "consistent", contact: str = "linear",
                 gamma: float = _defaults.GAMMA, beta: float = _defaults.BETA,
                 warmup_periods: int = _defaults.WARMUP_PERIODS,
                 max_periods: int = _defaults.MAX_ORBIT_PERIODS,
                 adjoint=_newmark.CheckpointAdjoint()) -> DriveResponse:
    """The operating state: one mesh period of the drive's periodic steady state.

    The T-periodic orbit of the discretised drive under its constant load
    (:func:`wormjax.steady.periodic_orbit`, the state the time stepping converges to),
    then one period of the ordinary step from it. The response has the channels and
    methods of :func:`simulate`'s (``peak``, ``rms``, ``extremes``, ``channel``,
    ``summary``) over the N samples of the period, ``closure`` (how well the period
    closes the orbit) and ``floquet`` (the orbit's stability). An unstable drive
    (Floquet radius > 1) has no operating state: its peaks are NaN, with a warning.

    Args:
        params: a :class:`wormjax.Params`.
        steps_per_period: the steps of one mesh period T, each T / steps long (default
            :data:`wormjax.defaults.STEPS_PER_PERIOD`, 8000: T / 5e-6 s at the presets).
        dt: instead of steps_per_period, a requested step (s): the period is then
            round(T / dt) steps of T / steps (the worm speed must not be traced).
        formulation: ``"consistent"`` or ``"paper"``. gamma, beta: Newmark parameters.
        contact: the mesh's contact law (:mod:`wormjax.contact`). With ``"one_sided"`` or
            ``"backlash"`` the orbit is found by Newton shooting (:mod:`wormjax.shooting`),
            first from the linear orbit; where that gives no stable orbit, from the state
            reached after ``warmup_periods`` mesh periods of time stepping started on the
            linear orbit nudged along its most unstable Floquet mode, trying orbits of
            1 .. ``max_periods`` mesh periods (subharmonics) in turn. Where none is stable
            the drive has no periodic operating state within that bound: NaN peaks and a
            warning (``orbit_periods`` 0). That search runs outside jit and vmap.
        warmup_periods, max_periods: the bounds of that search (contact laws only).
        adjoint: how the period's steps are differentiated (as :func:`simulate`).

    Returns:
        A :class:`DriveResponse` of one period, or of k periods for a subharmonic orbit
        (``settle_time`` 0).

    Example:
        >>> import wormjax
        >>> r = wormjax.steady_state(wormjax.paper_preset(), steps_per_period=4000)
        >>> r.n_steps, bool(r.extremes("F_n")[0] > 0)   # in operation the flanks stay loaded
        (4000, True)
    """
    _model.check_formulation(formulation)
    _contact.check_law(contact)
    _params.validate(params)
    gamma, beta = _checks.scheme(gamma, beta)
    concrete = not _checks.is_traced(params)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        steps, dt_used = _steady.resolve_steps(_model.mesh_frequency(params), dt, steps_per_period)
    found = [str(w.message) for w in caught]
    if contact != "linear":
        return _contact_steady_state(params, dt_used, steps=steps, formulation=formulation, contact=contact,
                                     gamma=gamma, beta=beta, warmup_periods=warmup_periods,
                                     max_periods=max_periods, found=found, concrete=concrete)
    with forward_mode_hint():
        orbit, out, static, closure = _steady_parts(params, steps=steps, formulation=formulation,
                                                    gamma=gamma, beta=beta, adjoint=adjoint)
    report = None
    if concrete:
        lam = np.linalg.eigvals(np.asarray(orbit.elastic))
        report = _stability.report_of(lam[np.argsort(-np.abs(lam))],
                                      period=1.0 / float(_model.mesh_frequency(params)),
                                      steps=steps, dt=float(dt_used))
        if not report.stable:
            found.append(f"Floquet: {report.message}; the drive has no operating state, its steady "
                         f"peaks are NaN")
    response = _drive_response(out, static, a=None, closure=closure, formulation=formulation,
                               dt=float(dt_used) if concrete else 0.0, n_steps=steps, settle_time=0.0,
                               floquet=report)
    return (_with_warnings(response, found, " in the operating state", float(params.backlash)) if concrete
            else response)


@functools.partial(jax.jit, static_argnames=("steps", "formulation", "contact", "gamma", "beta"))
def _linear_start(params, *, steps, formulation, contact, gamma, beta):
    """The drive with its contact law, its channels, and the linear orbit that starts the search."""
    assembly, static, obs = drive_parts(params, formulation=formulation, contact=contact)
    linear = _steady.periodic_orbit(_shooting.linear_system(assembly.system), gamma=gamma, beta=beta,
                                    steps_per_period=steps)
    return assembly, static, obs, linear


@jax.jit
def _orbit_outputs(system, orbit, obs):
    out = _steady.orbit_response(system, orbit, obs)
    return out, _steady.closure(system, orbit, out.final)


def _accepted(result) -> bool:
    return bool(float(result.residual) < _shooting.ACCEPT_RESIDUAL
                and float(result.orbit.radius) <= 1.0 + _steady.MARGINAL_TOL)


def _unstable_direction(system, linear, dt):
    """The linear orbit's most unstable Floquet mode as a state (real part), scaled so
    that it moves the mesh deflection by 1 % of the orbit's mean deflection."""
    scale, Q, _ = _steady.orbit_coordinates(system, dt)
    lam, vecs = np.linalg.eig(np.asarray(linear.elastic))
    mode = np.real(vecs[:, np.argmax(np.abs(lam))])
    z = np.asarray(Q) @ mode / np.asarray(scale)
    n = system.M.shape[0]
    w = np.asarray(system.kt_deflection)
    size = abs(w @ z[:n])
    reference = abs(w @ np.asarray(linear.z0[:n]))
    return z * (0.01 * reference / size if size > 0 else 0.0)


def _contact_steady_state(params, dt, *, steps, formulation, contact, gamma, beta, warmup_periods,
                          max_periods, found, concrete) -> DriveResponse:
    """:func:`steady_state` with a contact law (the search of its docstring)."""
    if not concrete:
        raise TypeError("steady_state with a contact law searches for its orbit in Python; under "
                        "jit or vmap use wormjax.shooting.shoot with a fixed start")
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
    period = 1.0 / float(_model.mesh_frequency(params))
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
    response = _drive_response(out, static, a=None, channels=channels, closure=closure, formulation=formulation,
                               contact=contact, orbit_periods=result.periods if accepted else 0, dt=float(dt),
                               n_steps=orbit.steps, settle_time=0.0, floquet=report)
    return _with_warnings(response, found, " in the operating state", float(params.backlash))


def floquet_radius(params, *, steps_per_period: int | None = None, dt: float | None = None,
                   formulation: str = "consistent", gamma: float = _defaults.GAMMA,
                   beta: float = _defaults.BETA):
    """Floquet radius of the discretised drive over one mesh period (differentiable,
    vmappable); > 1 means a free vibration grows by that factor every period.

    Args:
        params: a :class:`wormjax.Params`.
        steps_per_period, dt: the period's steps, as :func:`steady_state`.
        formulation, gamma, beta: as :func:`steady_state`.

    Returns:
        The largest modulus of the elastic Floquet multipliers (a scalar).

    Example:
        >>> import wormjax
        >>> bool(wormjax.floquet_radius(wormjax.paper_preset()) < 1.0)
        True
    """
    assembly = _model.assemble(params, formulation)
    steps, dt_used = _steady.resolve_steps(_model.mesh_frequency(params), dt, steps_per_period)
    return _stability.radius(assembly.system, dt_used, gamma=gamma, beta=beta, steps_per_period=steps)
