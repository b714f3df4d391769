"""The mesh: force projections b(mu), deflection vectors d, and the pair stiffness k_wg.

Degrees of freedom in the order of (34), see :data:`DOF_NAMES`.

The normal load F_n and the friction load mu F_n act on the 14 coordinates through the
generalised-force vector b(mu) read off the right-hand sides of (4)-(17):

    F_x = F_n t11,  F_y = F_n t12,  F_z = F_n t13                         (1)-(3)
    t11 = cos(phi) sin(lambda) + mu cos(lambda)
    t12 = cos(phi) cos(lambda) - mu sin(lambda)
    t13 = sin(phi)
    worm  (+):  x1: F_x   y1: F_y   z1: F_z   th_wx: F_z R_w   th_wy: F_x R_w   th_wz: -F_x R_w
    wheel (-):  x2: -F_x  y2: -F_y  z2: -F_z  th_gx: -F_y R_g  th_gy: -(F_x + F_z) R_g  th_gz: -F_x R_g

so that Q = F_n b(mu). The normal load is F_n = f(t) k_wg delta with delta = d . q the
compression of the pair along its normal. The two formulations differ only in d:

- ``consistent``: the mesh is a spring of potential k_wg delta^2 / 2 along the normal;
  its generalised force at mu = 0 is -k_wg delta d, which must equal F_n b(0), so
  d = -b(0). The mesh stiffness -k_wg outer(b(mu), d) = k_wg outer(b(mu), b(0)) is
  symmetric positive semi-definite at mu = 0 (MODEL_NOTES note 10).
- ``paper``: d is the literal sum of (23), (29), (30) divided by the sum of their left
  coefficients (32), with the coefficients (28), (31). X_gy, never defined, is taken 0.

Both stiffnesses are rank one: ``Kt = outer(kt_force, kt_deflection)`` with
``kt_force = -k_wg b(mu)`` (N per unit of deflection) and ``kt_deflection = d``.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

DOF_NAMES = (
    "x1", "y1", "z1", "x2", "y2", "z2",
    "theta_wx", "theta_wz", "theta_gy", "theta_gz", "theta_wy", "theta_M", "theta_gx", "theta_R",
)
DOF_INDEX = {name: i for i, name in enumerate(DOF_NAMES)}
DOF_UNITS = tuple("m" if not n.startswith("theta") else "rad" for n in DOF_NAMES)
N_DOF = len(DOF_NAMES)

FORMULATIONS = ("consistent", "paper")

# Coordinates of the rotating chain: the rigid-body mode lives in their span.
WORM_CHAIN = ("theta_wy", "theta_M")
WHEEL_CHAIN = ("theta_gx", "theta_R")


def dof_index(name: str) -> int:
    """Index of a DOF by name (names of :data:`DOF_NAMES`)."""
    if name not in DOF_INDEX:
        raise ValueError(f"unknown DOF {name!r}; DOF names: {' '.join(DOF_NAMES)}")
    return DOF_INDEX[name]


def projections(params, mu):
    """(t11, t12, t13) of Table 1: the force components (1)-(3) per unit normal load."""
    lam, phi = params.lead_angle, params.pressure_angle
    t11 = jnp.cos(phi) * jnp.sin(lam) + mu * jnp.cos(lam)
    t12 = jnp.cos(phi) * jnp.cos(lam) - mu * jnp.sin(lam)
    t13 = jnp.sin(phi) + 0.0 * mu
    return t11, t12, t13


def force_vector(params, mu=None):
    """b(mu), (14,): generalised force of a unit normal load, from (4)-(17)."""
    mu = params.mu if mu is None else mu
    t11, t12, t13 = projections(params, mu)
    r_w, r_g = params.worm_pitch_radius, params.wheel_pitch_radius
    zero = 0.0 * t11
    return jnp.stack([
        t11, t12, t13,                      # x1 y1 z1            (4)-(6)
        -t11, -t12, -t13,                   # x2 y2 z2            (11)-(13)
        t13 * r_w,                          # theta_wx            (7)
        -t11 * r_w,                         # theta_wz            (9)
        -(t11 + t13) * r_g,                 # theta_gy            (15)
        -t11 * r_g,                         # theta_gz            (16)
        t11 * r_w,                          # theta_wy            (8)
        zero,                               # theta_M             (10)
        -t12 * r_g,                         # theta_gx            (14)
        zero,                               # theta_R             (17)
    ])


def consistent_deflection(params):
    """d = -b(0), (14,): the normal compression per unit of each coordinate (m/m, m/rad)."""
    return -force_vector(params, mu=0.0)


def literal_coefficients(params) -> dict:
    """The coefficients (28) and (31) of the paper (lengths, m)."""
    lam, phi = params.lead_angle, params.pressure_angle
    gam = params.contact_angle
    l_w, l_g = params.contact_offset_worm, params.contact_offset_wheel
    p_w, p_g = params.profile_shift_worm, params.profile_shift_wheel
    r_bw, r_bg = params.worm_base_radius, params.wheel_base_radius
    worm_arm = p_w - l_w * jnp.sin(lam)
    wheel_arm = p_g + l_g * jnp.sin(lam)
    return dict(
        Y_wx=r_bw - worm_arm * jnp.sin(gam - phi),
        Y_wz=l_w * jnp.cos(lam),
        Y_gz=-r_bg * jnp.cos(phi - gam) + wheel_arm * jnp.sin(gam - phi),
        Y_gy=0.0 * lam,
        X_wy=l_w / jnp.tan(lam),
        X_wz=r_bw * jnp.tan(phi - gam) - worm_arm * jnp.cos(gam - phi),
        X_gz=-r_bg * jnp.sin(phi - gam) + wheel_arm * jnp.cos(gam - phi),
        X_gy=0.0 * lam,  # never defined in the paper (MODEL_NOTES note 5)
        Z_wx=-r_bw * jnp.tan(phi - gam) + worm_arm * jnp.cos(gam - phi),
        Z_gx=r_bg * jnp.sin(phi - gam) - wheel_arm * jnp.cos(gam - phi),
        Z_gy=l_g * jnp.cos(lam),
    )


def literal_deflection(params):
    """d of (32): the sum of (23), (29) and (30), each a length, divided by the sum of
    their left-hand coefficients cos(lambda) + sin(lambda) cos(phi) + sin^2(lambda) cos(phi)."""
    lam, phi = params.lead_angle, params.pressure_angle
    c = literal_coefficients(params)
    a = 1.0 / (jnp.cos(lam) + jnp.sin(lam) * jnp.cos(phi) + jnp.sin(lam) ** 2 * jnp.cos(phi))
    one = 1.0 + 0.0 * lam
    zero = 0.0 * lam
    rhs = jnp.stack([
        -one, -one, -one,                                   # x1 y1 z1: (29), (23), (30)
        -one, -one, -one,                                   # x2 y2 z2
        -c["Y_wx"] - c["Z_wx"],                             # theta_wx: (23), (30)
        -c["Y_wz"] - c["X_wz"],                             # theta_wz: (23), (29)
        -c["Y_gy"] - c["X_gy"] - c["Z_gy"],                 # theta_gy: (23), (29), (30)
        -c["Y_gz"] - c["X_gz"],                             # theta_gz: (23), (29)
        params.contact_offset_worm - c["X_wy"],             # theta_wy: (23), (29)
        zero,                                               # theta_M
        -params.wheel_pitch_radius - c["Z_gx"],             # theta_gx: (23), (30)
        zero,                                               # theta_R
    ])
    return a * rhs


def deflection_vector(params, formulation: str = "consistent"):
    """d for a formulation by name: ``"consistent"`` (default) or ``"paper"``."""
    if formulation == "consistent":
        return consistent_deflection(params)
    if formulation == "paper":
        return literal_deflection(params)
    raise ValueError(f"formulation must be one of {FORMULATIONS}, got {formulation!r}")


def _mirrored(params):
    """The drive flank's parameters seen from the back flank: the profile mirrored, so the
    pressure angle (and the literal route's contact angle) change sign."""
    return dataclasses.replace(params, pressure_angle=-params.pressure_angle,
                               contact_angle=-params.contact_angle)


def back_force_vector(params, mu=None):
    """b_back(mu), (14,): generalised force of a unit normal load on the back flank.

    The back flank's normal is the drive flank's with the tangential and axial components
    reversed and the radial one kept (a symmetric thread: both flanks push the wheel away
    from the worm), i.e. ``-n(-phi)``; the worm keeps turning the same way, so friction
    keeps its direction while the normal reverses: ``b_back(mu) = -b(-phi, -mu)``.
    """
    mu = params.mu if mu is None else mu
    return -force_vector(_mirrored(params), -mu)


def back_deflection_vector(params, formulation: str = "consistent"):
    """d_back, (14,): the back flank's compression per unit of each coordinate,
    ``-d(-phi)`` (for the consistent mesh ``-b_back(0)``, so its stiffness is symmetric)."""
    return -deflection_vector(_mirrored(params), formulation)


def pair_stiffness(params):
    """k_wg = k_w k_g / (k_w + k_g), (21): the two teeth of a pair in series (N/m)."""
    return params.k_w * params.k_g / (params.k_w + params.k_g)
