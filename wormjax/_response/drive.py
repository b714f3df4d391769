"""The drive's channels and its response: what a gear engineer reads first.

The response's ``q`` is the solution of the equations as assembled (absolute
coordinates). Besides it, every run carries channels (running peaks, extremes, RMS and,
where kept, histories):

- ``vib.<dof>``: vibration of each DOF about the static equilibrium at the mean mesh
  stiffness (the state with no rigid-body component, docs/model.md section 4), with the
  rigid-body component of every sample removed (:func:`wormjax._model.statics.rigid_projector`:
  a rigid rotation is not vibration). "Peak amplitude" in wormjax always means the peak
  of these after the settling time.
- ``F_n``: the normal mesh load f(t) k_wg (d . q) (N), and its components ``F_x``,
  ``F_y``, ``F_z`` of (1)-(3). F_n < 0 would mean the flanks separate, which the linear
  model does not represent: ``F_n`` min tells whether it stays in contact.
  With a contact law (``contact="one_sided"`` or ``"backlash"``, :mod:`wormjax._model.contact`)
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

Two responses answer two questions, both as a :class:`DriveResponse`:
:func:`wormjax.simulate` the paper's, a run from rest (the start-up, whose first torsional
mode decays over tens of seconds), and :func:`wormjax.steady_state` the operating state,
one period of the periodic orbit the time stepping converges to.
"""


from __future__ import annotations

import contextlib
import dataclasses
import functools
import warnings

import jax
import jax.numpy as jnp

from wormjax._model import mesh as _mesh
from wormjax._model import assembly as _assembly
from wormjax._integrate import newmark as _newmark
from wormjax._model import statics as _statics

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
    static = _assembly.static_equilibrium(assembly) if static is None else static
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
    channels: :class:`wormjax._integrate.newmark.Stats` of every channel (see module docstring);
    y: (k, n_channels) channel histories where kept; channel_names: their names.
    static: (14,) the static equilibrium the vibration is measured from.
    final: state at the last step. first_nonfinite: -1 or the first bad step.
    floquet: :class:`wormjax._periodic.stability.FloquetReport` (None under tracing or when off).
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


def drive_response(out, static, **fields) -> DriveResponse:
    """The :class:`DriveResponse` of an integrator or orbit output ``out`` (a
    :class:`wormjax._integrate.response.Response`): every DriveResponse is made here."""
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


def with_warnings(response: DriveResponse, found: list, where: str, backlash: float) -> DriveResponse:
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
    assembly = _assembly.assemble(params, formulation=formulation, contact=contact)
    static = _assembly.static_equilibrium(assembly)
    return assembly, static, drive_observables(params, assembly, static)
