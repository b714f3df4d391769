"""Matrices of the 14-DOF drive: M, C, Kc, Kt, the balanced load F, and the efficiency.

    M q'' + C q' + (Kc + f(t) Kt) q = F                                   (33), (39), (43)

- M = diag(m1, m1, m1, m2, m2, m2, I_wx, I_wz, I_gy, I_gz, I_wy, I_M, I_gx, I_R)   (36)-(38)
- Kc = diag(k_x1, k_y1, k_z1, k_x2, k_y2, k_z2) (+) the rotational block (42): bearing
  tilting k_wx, k_wz, k_gy, k_gz and the shafts worm-motor k_wy, wheel-receiver k_gx.
- Kt = -k_wg outer(b(mu), d), one tooth pair (see :mod:`wormjax.mesh`).
- C = alpha M + beta Kc + C_modal + eta k_wg (-outer(b(mu), d)): the mesh's damping per
  unit mesh stiffness eta = c_m / k_wg + beta mean(f) (the mesh damper c_m = 2 zeta
  sqrt(mean(f) k_wg m_e), m_e = 1 / (d^T M^-1 d) the mass the mesh sees along its normal,
  and the Rayleigh term of the mean mesh stiffness, so that C = alpha M + beta (Kc +
  mean(f) Kt) - c_m outer(b(mu), d) + C_modal), with C_modal the modal damping of every
  elastic mode of the mean-stiffness drive (:func:`modal_damping`).
- With a contact law (``contact="one_sided"`` or ``"backlash"``, :mod:`wormjax._model.contact`)
  the mesh's damping acts only in contact: C keeps alpha M + beta Kc + C_modal and eta
  becomes the law's ``damping`` (the same number: where the flanks stay loaded the law is
  the linear mesh, its damping included). The back flank carries b_back(mu) and d_back of
  :mod:`wormjax.mesh` with the clearance ``backlash``.
- F: the motor torque on theta_M in the sense that presses the flank (F_n > 0: with the
  signs of (1)-(17) that is -theta_wy), the receiver torque on theta_R that balances it
  in the model's own quasi-static equilibrium.

The chain motor - worm - mesh - wheel - receiver turns freely: K has one right null
vector r (the rigid rotation, the same for every f since Kc r = 0 and d . r = 0) and one
left null vector l. A load F admits a static solution only if l . F = 0; that fixes the
receiver torque, tau_R = tau_M l_M / l_R, and with it the efficiency
eta = -(tau_R omega_R) / (tau_M omega_M) = (l_M r_R) / (l_R r_M). At mu = 0 the mesh is
symmetric, l = r and eta = 1. Driving back from the wheel, the other flank carries the
load while the sliding keeps its direction: friction changes sign relative to the normal,
so the back-driving efficiency is 1 / ((l_M r_R) / (l_R r_M)) evaluated at -mu; the drive
self-locks where it is <= 0.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from wormjax._model import contact as _contact
from wormjax import _linalg
from wormjax._model import mesh as _mesh
from wormjax._model import params as _params
from wormjax._model import statics as _statics
from wormjax._model.statics import null_vector
from wormjax._model.system import LinearSystem

# theta_M always turns in the rigid rotation: it pins the bordered null-vector solves.
RIGID_PIVOT = _mesh.DOF_INDEX["theta_M"]
_I_WY, _I_M = _mesh.DOF_INDEX["theta_wy"], _mesh.DOF_INDEX["theta_M"]
_I_GX, _I_R = _mesh.DOF_INDEX["theta_gx"], _mesh.DOF_INDEX["theta_R"]


@dataclasses.dataclass(frozen=True)
class Assembly:
    """The assembled drive. Arrays in the DOF order of (34), :data:`wormjax._model.mesh.DOF_NAMES`.

    M, C, Kc, Kt: (14, 14); F: (14,) balanced load (N, N m).
    force_vector: b(mu) (14,); deflection_vector: d (14,); pair_stiffness: k_wg (N/m).
    mean_fluctuation: mean of f; motor_torque, receiver_torque: signed torques on theta_M,
    theta_R (N m); rigid_mode: r (14,) with r[theta_M] = 1; left_null: l with l[theta_M] = 1.
    system: the :class:`wormjax._model.system.LinearSystem` the integrator takes.
    """

    M: jax.Array
    C: jax.Array
    Kc: jax.Array
    F: jax.Array
    force_vector: jax.Array
    deflection_vector: jax.Array
    pair_stiffness: jax.Array
    mean_fluctuation: jax.Array
    receiver_torque: jax.Array
    motor_torque: jax.Array
    rigid_mode: jax.Array
    left_null: jax.Array
    system: LinearSystem
    formulation: str = "consistent"
    dof_names: tuple = _mesh.DOF_NAMES
    contact: str = "linear"

    @property
    def Kt(self) -> jax.Array:
        return self.system.Kt

    def K(self, level):
        """K = Kc + level Kt for a fluctuation level (number of pairs in contact)."""
        return self.Kc + level * self.Kt


jax.tree_util.register_dataclass(
    Assembly,
    data_fields=["M", "C", "Kc", "F", "force_vector", "deflection_vector", "pair_stiffness",
                 "mean_fluctuation", "receiver_torque", "motor_torque", "rigid_mode", "left_null", "system"],
    meta_fields=["formulation", "dof_names", "contact"],
)


def mass_matrix(params):
    """M of (36)-(38), diagonal (kg, kg m^2)."""
    p = params
    return jnp.diag(jnp.stack([p.m1, p.m1, p.m1, p.m2, p.m2, p.m2,
                               p.I_wx, p.I_wz, p.I_gy, p.I_gz, p.I_wy, p.I_M, p.I_gx, p.I_R]))


def constant_stiffness(params):
    """Kc of (40)-(42): bearings, tilting, and the two torsion shafts (N/m, N m/rad)."""
    p = params
    K = jnp.diag(jnp.stack([p.k_x1, p.k_y1, p.k_z1, p.k_x2, p.k_y2, p.k_z2,
                            p.k_wx, p.k_wz, p.k_gy, p.k_gz, p.k_wy, p.k_wy, p.k_gx, p.k_gx]))
    K = K.at[_I_WY, _I_M].set(-p.k_wy).at[_I_M, _I_WY].set(-p.k_wy)
    K = K.at[_I_GX, _I_R].set(-p.k_gx).at[_I_R, _I_GX].set(-p.k_gx)
    return K


def _null_vectors(Kc, kt_force, kt_deflection, level):
    K = Kc + level * jnp.outer(kt_force, kt_deflection)
    return null_vector(K, RIGID_PIVOT), null_vector(K.T, RIGID_PIVOT), K


def power_ratio(rigid_mode, left_null):
    """(l_M r_R) / (l_R r_M): output over input power of the quasi-static drive."""
    return (left_null[_I_M] * rigid_mode[_I_R]) / (left_null[_I_R] * rigid_mode[_I_M])


def check_formulation(formulation: str) -> None:
    """Raise ValueError unless formulation is one of :data:`wormjax._model.mesh.FORMULATIONS`."""
    if formulation not in _mesh.FORMULATIONS:
        raise ValueError(f"formulation must be one of {_mesh.FORMULATIONS}, got {formulation!r}")


def assemble(params, *, formulation: str = "consistent", contact: str = "linear") -> Assembly:
    """Assemble M, C, Kc, Kt and the balanced load F of a parameter set.

    formulation: ``"consistent"`` (default; Lagrange-consistent mesh) or ``"paper"``
    (the literal route of (22)-(32)). See docs/model.md.
    contact: ``"linear"`` (default, the paper's mesh), ``"one_sided"`` or ``"backlash"``
    (:mod:`wormjax._model.contact`; the system then carries the law).

    Example:
        >>> import wormjax
        >>> a = wormjax.assemble(wormjax.paper_preset())
        >>> a.M.shape, a.Kt.shape, a.F.shape, a.dof_names[12]
        ((14, 14), (14, 14), (14,), 'theta_gx')
    """
    check_formulation(formulation)
    _contact.check_law(contact)
    _params.validate(params)
    return _assemble(params, formulation, contact)


# One compiled program per formulation and law: op by op, the first call outside jit would
# compile each of its hundreds of operations on its own.
@functools.partial(jax.jit, static_argnums=(1, 2))
def _assemble(p, formulation, contact) -> Assembly:
    """:func:`assemble` once its arguments are checked."""
    M = mass_matrix(p)
    Kc = constant_stiffness(p)
    b = _mesh.force_vector(p)
    d = _mesh.deflection_vector(p, formulation)
    k_wg = _mesh.pair_stiffness(p)
    kt_force = -k_wg * b
    level = p.fluctuation.mean()
    r, l, K_mean = _null_vectors(Kc, kt_force, d, level)

    mesh_mass = 1.0 / jnp.sum(d**2 / jnp.diag(M))
    c_mesh = 2.0 * p.mesh_damping_ratio * jnp.sqrt(level * k_wg * mesh_mass)
    C_structure = p.rayleigh_alpha * M + modal_damping(M, K_mean, r, l, p.modal_damping_ratio)
    # The mesh's damping per unit mesh stiffness (its damper and the Rayleigh term of its mean
    # stiffness): in C as eta outer(u, d) for the linear mesh, the law's damping otherwise.
    # One expression for both, so that a law's step (wormjax._integrate.step.linear_mesh) has the linear
    # mesh's C to the bit.
    eta = c_mesh / k_wg + p.rayleigh_beta * level
    C = C_structure + p.rayleigh_beta * Kc
    law = None
    if contact == "linear":
        C = C + eta * jnp.outer(kt_force, d)
    else:
        law = _contact_law(p, formulation, contact, eta, k_wg)

    motor = -p.motor_torque  # the sense that presses the flank, see module docstring
    receiver = -motor * l[_I_M] / l[_I_R]
    F = jnp.zeros(_mesh.N_DOF).at[_I_M].set(motor).at[_I_R].set(receiver)

    system = LinearSystem(
        M=M, C=C, Kc=Kc, kt_force=kt_force, kt_deflection=d, F=F,
        fluctuation=p.fluctuation, mesh_frequency=mesh_frequency(p),
        dof_names=_mesh.DOF_NAMES, rigid_pivot=RIGID_PIVOT, contact=law,
    )
    return Assembly(
        M=M, C=C, Kc=Kc, F=F, force_vector=b, deflection_vector=d, pair_stiffness=k_wg,
        mean_fluctuation=level, receiver_torque=receiver, motor_torque=motor,
        rigid_mode=r, left_null=l, system=system, formulation=formulation, contact=contact,
    )


def _contact_law(params, formulation, law, damping, k_wg) -> _contact.Contact:
    """The system's :class:`wormjax._model.contact.Contact` for a law other than linear."""
    if law == "backlash":
        back_force = -k_wg * _mesh.back_force_vector(params)
        back_deflection = _mesh.back_deflection_vector(params, formulation)
        clearance = params.backlash
    else:
        back_force = back_deflection = jnp.zeros(_mesh.N_DOF)
        clearance = 0.0 * params.backlash
    return _contact.Contact(damping=damping, back_force=back_force, back_deflection=back_deflection,
                            clearance=clearance, law=law)


# The square root's iteration stops once a step moves it by this, relative, where only its
# value is needed (7 inverse and 3 product steps for the presets, against the 20 inverse
# steps its derivatives take).
_ROOT_TOL = 1e-11


def _modal_shape(M, K, r, l, tol=None):
    """``2 M sqrt(M^-1 K)`` on the elastic modes: the modal damping matrix per unit ratio
    (``tol``: that of :func:`wormjax._linalg.sqrtm`, for the value alone)."""
    X = _linalg.solve(M, K)
    m = M.T @ l
    R = jnp.outer(r, m) / (m @ r)
    shift = jnp.trace(X) / X.shape[0]
    root = _linalg.sqrtm(X + shift * R, tol=tol)
    return 2.0 * M @ root @ (jnp.eye(X.shape[0]) - R)


@jax.jit   # compiled once per shape: a call outside jit would trace its cond anew each time
def modal_damping(M, K, r, l, ratio):
    """``2 zeta M sqrt(M^-1 K)`` on the elastic modes (Caughey's modal damping): every elastic
    mode of ``M q'' + K q = 0`` gets the damping ratio ``zeta`` and the rigid rotation r none.

    The square root is taken of ``M^-1 K + s R`` with ``R = r (M l)^T / ((M l) . r)`` (the
    rigid eigenvalue 0 moved to s > 0, the others kept); the factor ``(I - R)`` then leaves
    the rigid mode undamped exactly (C r = 0) and the elastic modes as they are. At
    ``zeta = 0`` the square root is skipped (a branch of its own unless zeta is vmapped);
    derivatives, including d/d zeta at 0, always take it.

    Args:
        M, K: (n, n) mass and mean stiffness. r, l: right and left null vectors of K.
        ratio: zeta (dimensionless, >= 0).

    Returns:
        The (n, n) damping matrix (N s/m, N m s/rad).
    """
    return _caughey_damping(M, K, r, l, ratio)


@jax.custom_jvp
def _caughey_damping(M, K, r, l, ratio):
    return jax.lax.cond(ratio == 0.0, lambda: jnp.zeros_like(M),
                        lambda: ratio * _modal_shape(M, K, r, l, _ROOT_TOL))


@_caughey_damping.defjvp
def _modal_damping_jvp(primals, tangents):
    M, K, r, l, ratio = primals
    dM, dK, dr, dl, dratio = tangents

    def at_zero():
        # ratio * dshape vanishes: the square root's own tangent (and its reverse pass) is
        # not needed, only the shape for d/d zeta.
        return jnp.zeros_like(M), dratio * _modal_shape(M, K, r, l, _ROOT_TOL)

    def elsewhere():
        shape, dshape = jax.jvp(_modal_shape, (M, K, r, l), (dM, dK, dr, dl))
        return ratio * shape, dratio * shape + ratio * dshape

    return jax.lax.cond(ratio == 0.0, at_zero, elsewhere)


def mesh_schedule(params) -> tuple:
    """What f(t) of the assembled drive is made of: the mesh frequency (Hz) and the leaves of
    the fluctuation shape (floats), concrete."""
    return (float(mesh_frequency(params)),) + tuple(
        float(x) for x in jax.tree_util.tree_leaves(params.fluctuation))


def mesh_frequency(params):
    """Tooth-pair passing frequency (Hz): worm starts times worm revolutions per second."""
    return params.worm_starts * params.worm_speed / (2.0 * jnp.pi)


def mesh_fluctuation(params, t):
    """f(t), the number of tooth pairs in contact at time t (s); vectorised over t.

    Example:
        >>> import wormjax, jax.numpy as jnp
        >>> f = wormjax.mesh_fluctuation(wormjax.paper_preset(), jnp.linspace(0.0, 0.04, 5))
        >>> f.shape
        (5,)
    """
    phase = jnp.asarray(t, dtype=jnp.float64) * mesh_frequency(params)
    return jnp.vectorize(params.fluctuation.__call__)(phase)


def static_equilibrium(assembly: Assembly, level=None):
    """Quasi-static deflection q with (Kc + level Kt) q = F and l^T M q = 0 (no rigid-body
    component); ``level`` defaults to the mean of f."""
    return _statics.static_solution(assembly.system, assembly.mean_fluctuation if level is None else level)


def _ratio_at(params, mu, formulation):
    p = params
    Kc = constant_stiffness(p)
    kt_force = -_mesh.pair_stiffness(p) * _mesh.force_vector(p, mu)
    d = _mesh.deflection_vector(p, formulation)
    r, l, _ = _null_vectors(Kc, kt_force, d, p.fluctuation.mean())
    return power_ratio(r, l)


def efficiency(params, *, formulation: str = "consistent"):
    """Efficiency of the drive with the worm driving, from the model's own quasi-static
    equilibrium (see the module docstring); differentiable.

    Example:
        >>> import wormjax
        >>> round(float(wormjax.efficiency(wormjax.paper_preset().replace(mu=0.0))), 12)
        1.0
    """
    check_formulation(formulation)
    return _ratio_at(params, params.mu, formulation)


def back_driving_efficiency(params, *, formulation: str = "consistent"):
    """Efficiency with the wheel driving the worm; <= 0 means the drive self-locks."""
    check_formulation(formulation)
    return 1.0 / _ratio_at(params, -params.mu, formulation)


def self_locking_friction(params, *, formulation: str = "consistent", tol: float = 1e-12) -> float:
    """The friction coefficient above which the drive cannot be driven back from the wheel
    (the root of the back-driving efficiency in mu, found by bisection on the model)."""
    lo, hi = 0.0, 1.0
    if float(back_driving_efficiency(params.replace(mu=hi), formulation=formulation)) > 0.0:
        return float("inf")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if float(back_driving_efficiency(params.replace(mu=mid), formulation=formulation)) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def load_report(params, *, formulation: str = "consistent") -> dict:
    """Torques, efficiencies and self-locking of a parameter set, as plain floats."""
    a = assemble(params, formulation=formulation)
    back = float(back_driving_efficiency(params, formulation=formulation))
    return dict(
        motor_torque=float(a.motor_torque),
        receiver_torque=float(a.receiver_torque),
        efficiency=float(efficiency(params, formulation=formulation)),
        back_driving_efficiency=back,
        self_locking=bool(back <= 0.0),
        self_locking_friction=self_locking_friction(params, formulation=formulation),
        speed_ratio=float(np.asarray(a.rigid_mode[_I_M] / a.rigid_mode[_I_R])),
    )
