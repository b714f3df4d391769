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
from the equation of motion at t_n as for the linear mesh. One implicit Newmark step with
a law (:func:`step_loads`; what depends on f(t_n+1) alone, :func:`step_coefficients`, is
computed ahead of the loop): the new state is the free solution (no mesh load at t_n+1)
minus the responses to the new loads, so each flank's new compression is ``delta = c - F s``
(c the free solution's, F the step's flexibility) and its rate ``delta' = c' - a1 F s``
(a1 = gamma / (beta dt)). For one flank the load solves ``s = max(0, f delta + eta delta')``,
a continuous, monotone piecewise-linear equation with a unique solution on one of two
pieces:

- free: ``f c + eta c' <= 0`` (the law gives no load at the free state), s = 0;
- contact: ``s = (f c + eta c') / (1 + (f + eta a1) F)`` otherwise (then s > 0).

With two flanks, the drive flank's solution stands when the back flank stays unloaded at
it, else the back flank's when the drive flank stays unloaded at it, else both are loaded
together (both flanks closed by a radial approach, a 2 x 2 solve).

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

    With ``lam = f + eta a1`` (a flank's law per unit compression of the step, its rate
    moving by ``a1`` times it), a flank alone carries ``max(0, push) / (1 + lam F_ii)`` and
    moves the other flank's push by ``-lam F_oi`` per unit load; both together solve
    ``(I + lam F) s = push``.

    Args:
        contact: the law. f: f(t_n+1) (...,).
        flexibility: (2, 2) ``[[w.P, w.P_b], [w_b.P, w_b.P_b]]`` with P, P_b the new state's
            displacement response to a unit load of each flank.
        a1: gamma / (beta dt).

    Returns:
        One flank: (...,) the load per unit push. Two flanks: (..., 8) the gains of the
        drive and back flank alone, ``lam F_10`` and ``lam F_01`` (the other flank's push per
        unit load of each), and ``(I + lam F)^-1`` by rows.
    """
    lam = f + contact.damping * a1
    if not contact.has_back_flank:
        return 1.0 / (1.0 + lam * flexibility[0, 0])
    a, b = 1.0 + lam * flexibility[0, 0], lam * flexibility[0, 1]
    e, d = lam * flexibility[1, 0], 1.0 + lam * flexibility[1, 1]
    det = a * d - b * e       # Cramer's rule: no LAPACK under vmap
    return jnp.stack([1.0 / a, 1.0 / d, e, b, d / det, -b / det, -e / det, a / det], axis=-1)


def step_loads(contact: Contact, coefficients, push):
    """The mesh loads at t_n+1 of one implicit Newmark step.

    Args:
        contact: the law. coefficients: :func:`step_coefficients` of this step.
        push: (k,) each flank's law at the free solution (no mesh load at t_n+1),
            ``f c + eta c'`` with c the compression (clearance taken off the back flank's)
            and c' its rate.

    Returns:
        (s, s_b) at t_n+1: the drive flank's solution where the back flank stays unloaded
        at it, else the back flank's where the drive flank stays unloaded at it, else both.
    """
    if not contact.has_back_flank:
        s = jnp.maximum(0.0, push[0]) * coefficients
        return s, jnp.zeros_like(s)
    k = coefficients
    alone, alone_b = jnp.maximum(0.0, push[0]) * k[0], jnp.maximum(0.0, push[1]) * k[1]
    back_at_drive = push[1] - k[2] * alone          # the back flank's law at the drive's solution
    drive_at_back = push[0] - k[3] * alone_b
    both, both_b = k[4] * push[0] + k[5] * push[1], k[6] * push[0] + k[7] * push[1]
    drive_only = back_at_drive <= 0.0
    back_only = ~drive_only & (drive_at_back <= 0.0)
    s = jnp.where(drive_only, alone, jnp.where(back_only, 0.0, both))
    s_b = jnp.where(drive_only, 0.0, jnp.where(back_only, alone_b, both_b))
    return s, s_b
