"""Contact laws of the mesh: the linear mesh of the paper, one-sided contact, backlash.

With a contact law the mesh enters the equations of motion through two scalar mesh loads
(deflection units; the normal loads are ``k_wg s`` and ``k_wg s_b``):

    M q'' + C0 q' + Kc q + u s + u_b s_b = F

- drive flank: compression ``delta = w . q`` (w = kt_deflection, u = kt_force: the
  linear mesh is ``s = f(t) delta``, i.e. the term f Kt q);
- back flank: compression ``delta_b = w_b . q - clearance`` (``back_deflection``,
  ``back_force``; the flank the load reverses onto, with its own normal);
- C0 the damping without the mesh's own damper, ``eta`` (``damping``, s) the mesh damping
  per unit mesh stiffness: a flank's damper acts only while it is in contact.

The laws (:data:`LAWS`):

- ``linear``: ``s = f delta + eta delta'`` always (the paper's; F_n < 0 means the flanks
  would separate, which it does not represent), ``s_b = 0``. Runs with it keep the mesh
  damper in C and never use this module's step.
- ``one_sided``: ``s = max(0, f delta + eta delta')``: the flanks carry load exactly while
  their spring-damper would push; once it would pull they separate and carry none, and a
  flank never pulls (the no-tension Kelvin-Voigt contact); ``s_b = 0``. The damper thus
  takes load a little before the flanks touch when they close fast, within
  ``eta delta' / f`` of contact (nanometres for the presets, against deflections of
  micrometres), and lets go a little before they open.
- ``backlash``: the drive flank as ``one_sided``; free flight across the clearance; the
  back flank ``s_b = max(0, f delta_b + eta delta_b')``.

Each law is a function of the state (q, v), so the accelerations the step needs follow
from the equation of motion at t_n as for the linear mesh. The mesh's damping eta is the
linear mesh's (its damper and the Rayleigh term of its mean stiffness, ``beta mean(f)``;
:func:`wormjax.assemble`), acting in contact only. One implicit Newmark step with a law is
the linear mesh's step (spring and damper in place, :func:`wormjax._integrate.step.linear_mesh`) plus
the loads the law adds to it: the drive flank's release ``r = max(0, -(f delta + eta
delta'))``, the load that cancels the linear mesh's tension (the flank then carries
``max(0, f delta + eta delta')``), and the back flank's load s_b. At t_n they follow from
the state; at t_n+1 (:func:`step_loads`; what depends on f(t_n+1) alone,
:func:`step_coefficients`, is computed ahead of the loop) each flank's law moves linearly
with the new loads from its value x at the linear-mesh solution: ``x - lam Fl r`` (lam =
f + eta a1, a1 = gamma / (beta dt), Fl the step's flexibility through the linear mesh).
For the drive flank alone the release solves ``r = max(0, -(x - lam Fl r))``, a continuous,
monotone piecewise-linear equation with a unique solution on one of two pieces:

- contact: ``x >= 0``, r = 0: the step is the linear mesh's, operation for operation, so a
  law whose flanks stay loaded steps as the linear mesh to the bit;
- free: ``r = -x / (1 - lam Fl)`` otherwise (then the flank carries nothing).

With two flanks, the drive flank's solution stands when the back flank stays unloaded at
it, else the back flank's (the drive flank released) when the drive flank stays unloaded
at it, else both are loaded together (both flanks closed by a radial approach).

Order: a step that crosses a contact change switches the law inside the step, so the
scheme is first order in dt across it (second order between changes); docs/model.md
gives the measured convergence.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

__all__ = ["LAWS", "Contact", "check_law", "law_loads", "step_coefficients", "step_loads"]

LAWS = ("linear", "one_sided", "backlash")


def check_law(law) -> str:
    """The law's name, or ValueError naming it when it is not one of :data:`LAWS`."""
    if law not in LAWS:
        raise ValueError(f"contact must be one of {', '.join(LAWS)}, got {law!r}")
    return law


@dataclasses.dataclass(frozen=True)
class Contact:
    """A contact law of a :class:`wormjax._model.system.LinearSystem` (a pytree).

    law: ``"one_sided"`` or ``"backlash"`` (static; a linear mesh has no Contact).
    damping: eta (s), the mesh damper per unit mesh stiffness, acting in contact only.
    back_force, back_deflection: (n,) u_b and w_b of the back flank (zeros for one_sided).
    clearance: the backlash along the back flank's normal (m; 0 for one_sided).
    """

    damping: jax.Array
    back_force: jax.Array
    back_deflection: jax.Array
    clearance: jax.Array
    law: str = "one_sided"

    @property
    def has_back_flank(self) -> bool:
        return self.law == "backlash"


jax.tree_util.register_dataclass(
    Contact, data_fields=["damping", "back_force", "back_deflection", "clearance"], meta_fields=["law"])


def _flank_load(f, eta, compression, rate):
    """The law of one flank at a state: ``max(0, f delta + eta delta')``."""
    return jnp.maximum(0.0, f * compression + eta * rate)


def law_loads(contact: Contact, f, delta, rate, back_delta, back_rate):
    """The mesh loads (s, s_b) the law gives at a state (vectorised).

    Args:
        contact: the law. f: the mesh stiffness level f(t).
        delta, rate: the drive flank's compression w . q (m) and its rate w . v (m/s).
        back_delta, back_rate: the back flank's compression ``w_b . q - clearance`` and rate
            (not read, and may be None, without a back flank).

    Returns:
        (s, s_b), deflection units (the normal loads over k_wg); s_b is 0 for one_sided.
    """
    s = _flank_load(f, contact.damping, delta, rate)
    if not contact.has_back_flank:
        return s, jnp.zeros_like(s)
    return s, _flank_load(f, contact.damping, back_delta, back_rate)


def step_coefficients(contact: Contact, f, flexibility, a1):
    """What the step's loads at t_n+1 need of f(t_n+1), ahead of the loop (vectorised in f).

    The step is the linear mesh's (spring f and damper eta in place, Sherman-Morrison weight
    ``weight = f / (1 + f F_00)``) plus the loads the law adds to it at t_n+1: the drive
    flank's release r and the back flank's load s_b. Through the linear mesh a unit load of
    flank j moves flank i's compression by ``-Fl_ij`` with ``Fl = F - weight F[:, 0] F[0, :]``,
    and its law by ``-lam Fl_ij`` with ``lam = f + eta a1`` (the rate moves by a1 times the
    compression).

    Args:
        contact: the law. f: f(t_n+1) (...,).
        flexibility: (2, 2) F, ``[[w.P, w.P_b], [w_b.P, w_b.P_b]]`` with P, P_b the linear-mesh
            step's displacement response to a unit load of each flank without the mesh spring
            at t_n+1 (A^-1 u, A^-1 u_b; A holds the mesh damper).
        a1: gamma / (beta dt).

    Returns:
        (..., 3) for one flank: the weight, ``1 - weight F_00`` (the drive flank's response
        through the mesh spring) and the release per unit tension ``1 / (1 - lam Fl_00)``.
        (..., 10) for two flanks: those three, ``weight F_01``, ``lam Fl_10`` (the back flank's
        law per unit release), ``1 / (1 + lam Fl_11)`` (the back flank's gain with the drive
        flank loaded) and, by rows, the inverse of ``[[1 - lam Fl_00, -lam Fl_01],
        [lam Fl_10, 1 + lam Fl_11]]`` (the drive flank released and the back flank loaded).
    """
    weight = f / (1.0 + f * flexibility[0, 0])
    lam = f + contact.damping * a1
    spring = 1.0 - weight * flexibility[0, 0]
    fl = lambda i, j: flexibility[i, j] - weight * flexibility[i, 0] * flexibility[0, j]  # noqa: E731
    a = 1.0 - lam * fl(0, 0)
    if not contact.has_back_flank:
        return jnp.stack([weight, spring, 1.0 / a], axis=-1)
    b, e, d = -lam * fl(0, 1), lam * fl(1, 0), 1.0 + lam * fl(1, 1)
    det = a * d - b * e       # Cramer's rule: no LAPACK under vmap
    return jnp.stack([weight, spring, 1.0 / a, weight * flexibility[0, 1], e, 1.0 / d,
                      d / det, -b / det, -e / det, a / det], axis=-1)


def step_loads(contact: Contact, coefficients, push):
    """The loads the law adds to the linear mesh at t_n+1 of one implicit Newmark step.

    Args:
        contact: the law. coefficients: :func:`step_coefficients` of this step.
        push: (k,) each flank's linear-mesh law ``f delta + eta delta'`` at the linear-mesh
            solution of the step (the clearance taken off the back flank's compression).

    Returns:
        (r, s_b) at t_n+1: the drive flank's release (>= 0, the load that cancels the linear
        mesh's tension, so that the flank carries ``max(0, f delta + eta delta')``) and the
        back flank's load. Both are exactly 0 where the drive flank pushes and the back flank
        stays open: the step is then the linear mesh's. Else the drive flank's release where
        the back flank stays unloaded at it, else the back flank's load with the drive flank
        released where the drive flank stays unloaded at it, else the back flank's load with
        the drive flank loaded.
    """
    k = coefficients
    release = jnp.maximum(0.0, -push[0]) * k[..., 2]
    if not contact.has_back_flank:
        return release, jnp.zeros_like(release)
    back_at_drive = push[1] - k[..., 4] * release      # the back flank's law at the drive's solution
    r_apart, s_apart = (k[..., 6] * -push[0] + k[..., 7] * push[1],
                        k[..., 8] * -push[0] + k[..., 9] * push[1])
    both_b = push[1] * k[..., 5]
    drive_only = back_at_drive <= 0.0
    back_only = ~drive_only & (s_apart > 0.0) & (r_apart >= 0.0)
    r = jnp.where(drive_only, release, jnp.where(back_only, r_apart, 0.0))
    s_b = jnp.where(drive_only, 0.0, jnp.where(back_only, s_apart, both_b))
    return r, s_b
