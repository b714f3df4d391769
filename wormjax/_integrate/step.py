"""One Newmark-beta step of ``M q'' + C q' + (Kc + f(t) Kt) q = F (+ g(t) F_dir)``: the one
definition every scan uses (time stepping, its reverse pass, period maps, shooting).

The Newmark family (gamma, beta) solves ``(A + f_{n+1} Kt) q_{n+1} = rhs`` per step with
``A = M / (beta dt^2) + gamma C / (beta dt) + Kc``. Because ``Kt = outer(u, w)`` is rank
one, Sherman-Morrison gives the solution exactly from ``A^-1`` alone, so everything but two
scalars per step is precomputed once (:func:`build`) and a step is one small
matrix-vector product (:func:`apply`) on the state ``z = (q, v)``:

    y      = transition @ z                 (rows: L z, h . z, p_n = w . q_n)
    c      = h . z + c_offset - f_n c_mesh p_n
    z_n+1  = L z + offset - f_n p_n mesh_now - weight_n+1 c mesh_next

with the Sherman-Morrison weight ``weight = f / (1 + f w.A^-1 u)``
(:func:`sherman_morrison_weight`). The acceleration is not carried: Newmark's a_n
satisfies the equation of motion at t_n exactly, so it is a function of (q_n, v_n, t_n)
(:func:`acceleration`) and is rebuilt where it is asked for. This is the textbook
(q, v, a) recursion with a 2n instead of a 3n state.

A step is affine in z: :func:`linearise` gives ``(S_k, b_k)`` with
``S_k z + b_k == apply(op, z, x)``, :func:`transpose` applies ``S_k^T`` (the reverse pass),
and :func:`compose` multiplies the steps of a sequence into ``z -> Phi z + c``.

Example:
    >>> import numpy as np, wormjax
    >>> from wormjax._integrate import step
    >>> sys = wormjax._model.system.from_matrices(np.eye(1), np.zeros((1, 1)), 4.0 * np.eye(1),
    ...                                    np.zeros((1, 1)), np.zeros(1))
    >>> op = step.build(sys, 1e-3, 0.5, 0.25)
    >>> xs = step.inputs(sys, op, 1e-3, 0, 1000)
    >>> Phi, c = step.compose(op, xs)
    >>> round(float((Phi @ np.array([1.0, 0.0]))[0]), 3)   # cos(2 t) at t = 1
    -0.416
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import jax
import jax.numpy as jnp

from wormjax import _checks
from wormjax._model import contact as _contact
from wormjax import _linalg

__all__ = [
    "ContactOperator",
    "StepInputs",
    "StepOperator",
    "acceleration",
    "apply",
    "augmented",
    "build",
    "compose",
    "inputs",
    "inputs_at",
    "jacobian",
    "law_rows",
    "levels",
    "linear_mesh",
    "linearise",
    "mesh_loads",
    "sherman_morrison_weight",
    "steps_per_period",
    "transpose",
    "transposed",
]


@dataclasses.dataclass(frozen=True)
class StepOperator:
    """Everything one step needs, precomputed from a system, dt, gamma and beta (a pytree).

    transition: (2n + 2, 2n), rows L (2n), h (1) and (w, 0) (1), applied to z in one product.
    offset: (2n,) constant part of z_n+1. mesh_now: (2n,) multiplies f_n p_n.
    mesh_next: (2n,) multiplies weight_n+1 c. c_offset, c_mesh: constant and f_n p_n parts
    of c. flexibility: w . A^-1 u (enters the Sherman-Morrison weight).
    accel_*: the acceleration from the equation of motion,
    ``a = accel_load + g accel_dir - accel_v v - accel_q q - f (w . q) accel_mesh``.
    load_now, load_next (2n,), c_load_now, c_load_next: the terms of a time-dependent load
    g(t) F_dir at t_n and t_n+1 (zeros without one).
    """

    transition: jax.Array
    offset: jax.Array
    mesh_now: jax.Array
    mesh_next: jax.Array
    c_offset: jax.Array
    c_mesh: jax.Array
    flexibility: jax.Array
    accel_q: jax.Array
    accel_v: jax.Array
    accel_mesh: jax.Array
    accel_load: jax.Array
    accel_dir: jax.Array
    load_now: jax.Array
    load_next: jax.Array
    c_load_now: jax.Array
    c_load_next: jax.Array

    @property
    def size(self) -> int:
        """2n, the length of the state z = (q, v)."""
        return self.offset.shape[-1]


jax.tree_util.register_dataclass(
    StepOperator, data_fields=[f.name for f in dataclasses.fields(StepOperator)], meta_fields=[])


@dataclasses.dataclass(frozen=True)
class StepInputs:
    """Per-step inputs of a sequence of k steps (a pytree; each leaf (k,)).

    f_now: f at t_n. weight_next: what the new mesh load needs of f at t_n+1: the
    Sherman-Morrison weight (a linear mesh), or
    :func:`wormjax._model.contact.step_coefficients` (a contact law; (k, 8) with two flanks).
    g_now, g_next: the time-dependent load's g at t_n and t_n+1, or None without one.
    f_next: f at t_n+1 for a step with a contact law (which finds its own loads), or None.
    """

    f_now: jax.Array
    weight_next: jax.Array | None
    g_now: jax.Array | None = None
    g_next: jax.Array | None = None
    f_next: jax.Array | None = None


jax.tree_util.register_dataclass(
    StepInputs, data_fields=["f_now", "weight_next", "g_now", "g_next", "f_next"], meta_fields=[])


@dataclasses.dataclass(frozen=True)
class ContactOperator:
    """The step of a system with a contact law (:mod:`wormjax._model.contact`), a pytree.

    The step is the linear mesh's (``base``: the :class:`StepOperator` of the system with the
    law's damper put back in C, :func:`linear_mesh`) plus the loads the law adds to it: the
    drive flank's release ``r = max(0, -(f delta + eta delta'))``, which cancels the linear
    mesh's tension, and the back flank's load s_b, at t_n from the state and at t_n+1 by
    :func:`wormjax._model.contact.step_loads`. Where the drive flank pushes and the back flank stays
    open both are exactly 0 and the step does the linear mesh's arithmetic.

    transition: (2n + 2 + 4k, 2n) for k flanks (1 one-sided, 2 with backlash): the rows of
    base, the law's rows and the law's rows times L: one product gives the linear step's
    ``y``, the flanks' compressions and eta times their rates now, and those of the linear
    solution's L z part (no second product in the step's chain).
    probe: (2k, 2n) rows giving the flanks' compressions and then their rates of a state,
    (w . q [, w_b . q], w . v [, w_b . v]).
    free_offset, free_now, free_next, free_back: (2k,) the law's rows applied to base.offset
    (the clearance taken off the back flank's compression), base.mesh_now, base.mesh_next and
    back_now. back_now, back_next: (2n,) what a unit load of the back flank at t_n, t_n+1
    does to z_n+1 without the mesh spring at t_n+1; c_back: its t_n load's part of the
    Sherman-Morrison scalar c. clear: (k,) the clearance of each flank's compression.
    flexibility: (2, 2) the flanks' compressions per unit load at t_n+1 without the mesh
    spring (:func:`wormjax._model.contact.step_coefficients`). a1: gamma / (beta dt).
    accel_back: (n,) M^-1 u_b. contact: the law.
    """

    base: StepOperator
    transition: jax.Array
    probe: jax.Array
    free_offset: jax.Array
    free_now: jax.Array
    free_next: jax.Array
    free_back: jax.Array
    back_now: jax.Array
    back_next: jax.Array
    c_back: jax.Array
    flexibility: jax.Array
    a1: jax.Array
    accel_back: jax.Array
    clear: jax.Array
    contact: _contact.Contact

    @property
    def size(self) -> int:
        return self.base.size

    @property
    def flanks(self) -> int:
        """k, the flanks the law loads (1 one-sided, 2 with backlash)."""
        return self.clear.shape[-1]


jax.tree_util.register_dataclass(
    ContactOperator, data_fields=[f.name for f in dataclasses.fields(ContactOperator)], meta_fields=[])


def newmark_constants(dt, gamma, beta) -> dict:
    """The coefficients a0..a5 of the displacement form of Newmark's scheme."""
    return dict(
        a0=1.0 / (beta * dt**2), a1=gamma / (beta * dt), a2=1.0 / (beta * dt),
        a3=1.0 / (2.0 * beta) - 1.0, a4=gamma / beta - 1.0, a5=dt * (gamma / (2.0 * beta) - 1.0),
    )


def _build(system, dt, gamma, beta, load_direction=None) -> StepOperator:
    M, C, Kc = system.M, system.C, system.Kc
    u, w, F = system.kt_force, system.kt_deflection, system.F
    n = M.shape[0]
    k = newmark_constants(dt, gamma, beta)
    eye = jnp.eye(n)
    zero = jnp.zeros((n, n))
    A = k["a0"] * M + k["a1"] * C + Kc
    B = jnp.concatenate(
        [k["a0"] * M + k["a1"] * C, k["a2"] * M + k["a4"] * C, k["a3"] * M + k["a5"] * C], axis=1)
    F_dir = jnp.zeros(n) if load_direction is None else load_direction
    # One factorisation of A for all right-hand sides.
    sol = _linalg.solve(A, jnp.concatenate([B, jnp.stack([F, u, F_dir], axis=1)], axis=1))
    P, p_load, p_mesh, p_dir = sol[:, : 3 * n], sol[:, 3 * n], sol[:, 3 * n + 1], sol[:, 3 * n + 2]
    h = w @ P
    # The textbook (q, v, a) step: z3' = G q' + D z3 with q' the solution of the step.
    G = jnp.concatenate([eye, k["a1"] * eye], axis=0)
    D = jnp.block([
        [zero, zero, zero],
        [-k["a1"] * eye, (1.0 - gamma / beta) * eye, dt * (1.0 - gamma / (2.0 * beta)) * eye],
    ])
    L3 = G @ P + D
    # a_n from the equation of motion: z3 = E z + e_load + g e_dir - f (w . q) e_mesh.
    Minv = _linalg.solve(M, jnp.concatenate([C, Kc, jnp.stack([F, u, F_dir], axis=1)], axis=1))
    accel_v, accel_q = Minv[:, :n], Minv[:, n: 2 * n]
    accel_load, accel_mesh, accel_dir = Minv[:, 2 * n], Minv[:, 2 * n + 1], Minv[:, 2 * n + 2]
    E = jnp.block([[eye, zero], [zero, eye], [-accel_q, -accel_v]])
    pad = jnp.zeros(n)
    e_load, e_mesh, e_dir = (jnp.concatenate([pad, pad, x]) for x in (accel_load, accel_mesh, accel_dir))
    transition = jnp.concatenate(
        [L3 @ E, (h @ E)[None, :], jnp.concatenate([w, pad])[None, :]], axis=0)
    return StepOperator(
        transition=transition, offset=L3 @ e_load + G @ p_load, mesh_now=L3 @ e_mesh,
        mesh_next=G @ p_mesh, c_offset=h @ e_load + w @ p_load, c_mesh=h @ e_mesh,
        flexibility=w @ p_mesh,
        accel_q=accel_q, accel_v=accel_v, accel_mesh=accel_mesh, accel_load=accel_load,
        accel_dir=accel_dir, load_now=L3 @ e_dir, load_next=G @ p_dir, c_load_now=h @ e_dir,
        c_load_next=w @ p_dir,
    )


def linear_mesh(system):
    """The same drive with the linear mesh: the law's damper ``eta outer(u, w)`` back in C,
    no contact law (the system itself where it has none)."""
    law = system.contact
    if law is None:
        return system
    C = system.C + law.damping * jnp.outer(system.kt_force, system.kt_deflection)
    return dataclasses.replace(system, C=C, contact=None)


def _build_contact(system, dt, gamma, beta, load_direction=None) -> ContactOperator:
    contact = system.contact
    linear = linear_mesh(system)
    base = _build(linear, dt, gamma, beta, load_direction)
    n = system.M.shape[0]
    u_b, w_b, w = contact.back_force, contact.back_deflection, system.kt_deflection
    pad = jnp.zeros(n)
    deflections = [w, w_b] if contact.has_back_flank else [w]
    k = len(deflections)
    probe = jnp.stack([jnp.concatenate([d, pad]) for d in deflections]
                      + [jnp.concatenate([pad, d]) for d in deflections])
    rows = probe * jnp.concatenate([jnp.ones(k), jnp.full(k, contact.damping)])[:, None]
    if contact.has_back_flank:
        # The back flank's loads through the linear step: its mesh_now / mesh_next / c_mesh.
        back = _build(dataclasses.replace(linear, kt_force=u_b), dt, gamma, beta)
        back_now, back_next, c_back, accel_back = back.mesh_now, back.mesh_next, back.c_mesh, back.accel_mesh
    else:
        back_now = back_next = jnp.zeros(2 * n)
        c_back, accel_back = jnp.zeros(()), pad
    responses = jnp.stack([base.mesh_next[:n], back_next[:n]], axis=1)   # A^-1 u, A^-1 u_b
    clear = jnp.stack([0.0, contact.clearance])[:k]
    L = base.transition[: 2 * n]
    return ContactOperator(
        base=base, transition=jnp.concatenate([base.transition, rows, rows @ L]), probe=probe,
        free_offset=rows @ base.offset - jnp.concatenate([clear, jnp.zeros(k)]),
        free_now=rows @ base.mesh_now, free_next=rows @ base.mesh_next, free_back=rows @ back_now,
        back_now=back_now, back_next=back_next, c_back=c_back,
        flexibility=(jnp.stack([w, w_b]) @ responses).at[0, 0].set(base.flexibility),
        a1=newmark_constants(dt, gamma, beta)["a1"], accel_back=accel_back, clear=clear, contact=contact)


def _build_any(system, dt, gamma, beta, load_direction=None):
    if getattr(system, "contact", None) is not None:
        return _build_contact(system, dt, gamma, beta, load_direction)
    return _build(system, dt, gamma, beta, load_direction)


# dt, gamma and beta are traced: one compilation serves every step size.
_build_jit = jax.jit(_build_any)


def build(system, dt, gamma=0.5, beta=0.25, load_direction=None) -> StepOperator:
    """The step operator of a system for the step dt (s) and Newmark (gamma, beta).

    Args:
        system: a :class:`wormjax._model.system.LinearSystem`.
        dt: time step (s); may be traced.
        gamma, beta: Newmark parameters (checked by the callers' entry points).
        load_direction: (n,) direction of a time-dependent load g(t) F_dir, or None.

    Returns:
        A :class:`StepOperator`, or a :class:`ContactOperator` for a system with a
        contact law.
    """
    return _build_jit(system, dt, gamma, beta, load_direction)


def sherman_morrison_weight(f, flexibility):
    """``f / (1 + f w.A^-1 u)``: (A + f u w^T)^-1 = A^-1 - weight A^-1 u w^T A^-1."""
    return f / (1.0 + f * flexibility)


def levels(system, dt, ks):
    """f at the step indices ks (t = k dt), vectorised."""
    return jax.vmap(system.fluctuation)(ks * (dt * system.mesh_frequency))


def inputs_at(op: StepOperator, f, g=None) -> StepInputs:
    """The inputs of k steps from f (k + 1,) at t_0..t_k (and g, the load shape, or None)."""
    g_now, g_next = (None, None) if g is None else (g[:-1], g[1:])
    if isinstance(op, ContactOperator):
        # What the loads at t_n+1 need of f alone, vectorised here rather than in the loop.
        coefficients = _contact.step_coefficients(op.contact, f[1:], op.flexibility, op.a1)
        return StepInputs(f_now=f[:-1], weight_next=coefficients, g_now=g_now, g_next=g_next,
                          f_next=f[1:])
    return StepInputs(f_now=f[:-1], weight_next=sherman_morrison_weight(f[1:], op.flexibility),
                      g_now=g_now, g_next=g_next)


def inputs(system, op: StepOperator, dt, k0, count: int, load=None) -> StepInputs:
    """The inputs of the ``count`` steps from step index k0 (t_n = n dt).

    Args:
        system: the system (its fluctuation and mesh frequency give f(t)).
        op: the step operator (its flexibility gives the weights).
        dt: step (s). k0: index of the first step (may be traced). count: number of steps.
        load: an optional time-dependent load with a callable ``shape(t)`` (g(t)).

    Returns:
        :class:`StepInputs` with leaves of shape (count,).
    """
    ks = k0 + jnp.arange(count + 1)
    g = None if load is None else jax.vmap(load.shape)(ks * dt)
    return inputs_at(op, levels(system, dt, ks), g)


def _apply_contact(op: ContactOperator, z, x: StepInputs):
    """The step with a contact law: the linear mesh's step with the law's loads added, those
    at t_n from the law at (q_n, v_n), those at t_n+1 by :func:`wormjax._model.contact.step_loads`;
    still one product with the transition. Each load is added to a linear-mesh term
    (``f_n p + r_n``, ``weight c + r spring``), so that where the loads are 0 the step is the
    linear mesh's to the bit. Written flank by flank in scalars: the fewest operations in
    the step's chain."""
    base, m, k = op.base, op.size, op.flanks
    weight, spring = x.weight_next[..., 0], x.weight_next[..., 1]
    y = op.transition @ z
    p = y[m + 1]
    law = y[m + 2: m + 2 + 2 * k]                              # compressions, eta rates at t_n
    c = y[m] + base.c_offset - x.f_now * base.c_mesh * p
    z_next = y[:m] + base.offset
    free = y[m + 2 + 2 * k:] + op.free_offset - (x.f_now * p) * op.free_now
    if x.g_now is not None:
        c = c + x.g_now * base.c_load_now + x.g_next * base.c_load_next
        z_next = z_next + x.g_now * base.load_now + x.g_next * base.load_next
        free = free + law_rows(op) @ (x.g_now * base.load_now + x.g_next * base.load_next)
    # The law's rows of the linear-mesh solution, and what a load at t_n moves them by (its
    # part of weight c included): computed off the chain from the loads at t_n to the push.
    free = free - (weight * c) * op.free_next
    release = jnp.maximum(0.0, -(x.f_now * law[0] + law[k]))
    free = free - release * (op.free_now - (weight * base.c_mesh) * op.free_next)
    c = c - release * base.c_mesh
    z_next = z_next - (x.f_now * p + release) * base.mesh_now
    if k > 1:
        back = jnp.maximum(0.0, x.f_now * (law[1] - op.clear[1]) + law[k + 1])
        free = free - back * (op.free_back - (weight * op.c_back) * op.free_next)
        c = c - back * op.c_back
        z_next = z_next - back * op.back_now
    push = [x.f_next * free[i] + free[k + i] for i in range(k)]
    r, s_b = _contact.step_loads(op.contact, x.weight_next, push)
    if k == 1:
        return z_next - (weight * c + r * spring) * base.mesh_next
    return (z_next - (weight * c + r * spring - s_b * x.weight_next[..., 3]) * base.mesh_next
            - s_b * op.back_next)


def law_rows(op: ContactOperator) -> jax.Array:
    """(2k, 2n) the law's rows of the transition: the flanks' compressions and eta times
    their rates."""
    m, k = op.size, op.flanks
    return op.transition[m + 2: m + 2 + 2 * k]


def apply(op: StepOperator, z, x: StepInputs):
    """One step: z_n+1 from z_n = (q_n, v_n) and the inputs x of this step."""
    if isinstance(op, ContactOperator):
        return _apply_contact(op, z, x)
    m = op.size
    y = op.transition @ z
    p = y[m + 1]
    c = y[m] + op.c_offset - x.f_now * op.c_mesh * p
    z_next = y[:m] + op.offset - (x.f_now * p) * op.mesh_now
    if x.g_now is not None:
        c = c + x.g_now * op.c_load_now + x.g_next * op.c_load_next
        z_next = z_next + x.g_now * op.load_now + x.g_next * op.load_next
    return z_next - (x.weight_next * c) * op.mesh_next


def jacobian(op, z, x: StepInputs):
    """d z_n+1 / d z_n of one step at the state z (for a contact law: on the active piece
    of each flank's law; for a linear mesh: S_k of :func:`linearise`)."""
    return jax.jacfwd(lambda zz: apply(op, zz, x))(z)


def mesh_loads(op, Z, f):
    """The mesh loads (s, s_b) of states Z (..., 2n) at levels f (...): the contact law's, or
    ``f (w . q)`` and 0 for a linear mesh (its damper sits in C and is not a mesh load)."""
    if isinstance(op, ContactOperator):
        y = Z @ op.probe.T
        if not op.contact.has_back_flank:
            return _contact.law_loads(op.contact, f, y[..., 0], y[..., 1], None, None)
        return _contact.law_loads(op.contact, f, y[..., 0], y[..., 2],
                                  y[..., 1] - op.contact.clearance, y[..., 3])
    n = op.size // 2
    s = f * (Z[..., :n] @ op.transition[op.size + 1, :n])
    return s, jnp.zeros_like(s)


def linearise(op: StepOperator, x: StepInputs):
    """(S_k, b_k) with ``S_k z + b_k == apply(op, z, x)``: the step as a matrix and a vector."""
    _require_linear(op, "linearise")
    m = op.size
    L, h, p_row = op.transition[:m], op.transition[m], op.transition[m + 1]
    S_k = (L - x.f_now * jnp.outer(op.mesh_now, p_row)
           - x.weight_next * jnp.outer(op.mesh_next, h - x.f_now * op.c_mesh * p_row))
    b_k = apply(op, jnp.zeros(m), x)
    return S_k, b_k


def augmented(op: StepOperator, f_now, f_next):
    """The step from level f_now to f_next as one (2n + 1, 2n + 1) matrix ``[[S, b], [0, 1]]``
    on the augmented state (z, 1) (:func:`linearise`)."""
    x = StepInputs(f_now=f_now, weight_next=sherman_morrison_weight(f_next, op.flexibility))
    S, b = linearise(op, x)
    m = op.size
    return jnp.block([[S, b[:, None]], [jnp.zeros((1, m)), jnp.ones((1, 1))]])


def _require_linear(op, what: str) -> None:
    if isinstance(op, ContactOperator):
        raise TypeError(f"step.{what} needs a linear mesh; a step with a contact law is piecewise "
                        f"linear in z (use step.jacobian at a state)")


def transposed(op: StepOperator) -> jax.Array:
    """The rows ``[mesh_next; mesh_now; L^T]`` (2n + 2, 2n) that :func:`transpose` applies in
    one product; build it once for a sequence of reverse steps."""
    m = op.size
    return jnp.concatenate([op.mesh_next[None], op.mesh_now[None], op.transition[:m].T])


def transpose(op: StepOperator, g, x: StepInputs, rows=None):
    """``S_k^T g`` for the step's linear part S_k, at the cost of one step (the reverse pass).
    ``rows``: :func:`transposed` of op, where it is precomputed."""
    m = op.size
    rows = transposed(op) if rows is None else rows
    w = rows @ g
    c_bar = -x.weight_next * w[0]
    p_bar = -x.f_now * (w[1] + op.c_mesh * c_bar)
    return w[2:] + c_bar * op.transition[m] + p_bar * op.transition[m + 1]


def compose(op: StepOperator, xs: StepInputs):
    """(Phi, c) with ``z_k = Phi z_0 + c`` after the steps of xs (leaves (k,)), in order."""
    m = op.size

    def one(carry, x):
        Phi, c = carry
        S_k, b_k = linearise(op, x)
        return (S_k @ Phi, S_k @ c + b_k), None

    (Phi, c), _ = jax.lax.scan(one, (jnp.eye(m), jnp.zeros(m)), xs)
    return Phi, c


def acceleration(op: StepOperator, q, v, f, g=None, w=None):
    """Accelerations from the equation of motion; q, v (..., n), f and g (...) (g: the load
    shape, None without a time-dependent load); w: the deflection row (default the
    operator's; a contact law reads its own)."""
    if isinstance(op, ContactOperator):
        # The linear mesh's accelerations, the drive flank's release and the back flank's load.
        base = op.base
        y = jnp.concatenate([q, v], axis=-1) @ op.probe.T
        k = op.flanks
        linear = f * y[..., 0] + op.contact.damping * y[..., k]
        _, s_b = mesh_loads(op, jnp.concatenate([q, v], axis=-1), f)
        a = (acceleration(base, q, v, f, g)
             - jnp.maximum(0.0, -linear)[..., None] * base.accel_mesh - s_b[..., None] * op.accel_back)
        return a
    n = op.accel_q.shape[0]
    w = op.transition[op.size + 1, :n] if w is None else w
    a = op.accel_load - v @ op.accel_v.T - q @ op.accel_q.T - ((q @ w) * f)[..., None] * op.accel_mesh
    if g is not None:
        a = a + g[..., None] * op.accel_dir
    return a


def steps_per_period(mesh_frequency, dt, steps_per_period=None, *, stacklevel: int = 3):
    """Steps in one mesh period and the step T / steps (s) that makes it exact.

    Args:
        mesh_frequency: the mesh frequency (Hz), 1 / T; may be traced when
            ``steps_per_period`` is given.
        dt: the requested step (s); ignored when ``steps_per_period`` is given.
        steps_per_period: the number of steps, given directly (needed when the mesh
            frequency is traced, under jit or vmap).

    Returns:
        (steps, dt_used): an int and the adjusted step ``T / steps``; a warning is issued
        when dt moves by more than 1e-6 relative.
    """
    if steps_per_period is not None:
        if not _checks.is_integer(steps_per_period) or steps_per_period < 1:
            raise ValueError(f"steps_per_period must be an integer >= 1, got {steps_per_period!r}")
        return int(steps_per_period), 1.0 / (mesh_frequency * steps_per_period)
    dt = _checks.number("dt", dt)
    freq = _checks.concrete_float(mesh_frequency)
    if freq is None:
        raise TypeError(
            "the number of steps per period depends on mesh_frequency, which is traced here "
            "(jit or vmap); pass steps_per_period= to fix it")
    if not (math.isfinite(freq) and freq > 0.0):
        raise ValueError(f"mesh_frequency must be > 0, got {freq!r}")
    period = 1.0 / freq
    steps = max(1, int(round(period / dt)))
    dt_used = period / steps
    if abs(dt_used - dt) > 1e-6 * dt:
        warnings.warn(
            f"dt adjusted from {dt:.6g} s to {dt_used:.6g} s (relative {abs(dt_used - dt) / dt:.2e}) "
            f"so that one mesh period T = {period:.6g} s is {steps} steps", stacklevel=stacklevel)
    return steps, jnp.asarray(dt_used)


def cotangents(op: StepOperator, before, G, xs: StepInputs):
    """Cotangents of the operator and the inputs of a sequence of steps without a
    time-dependent load, from the states entering each step and their output cotangents.

    Args:
        op: the step operator. before: (k, 2n) the state entering each step.
        G: (k, 2n) the cotangent of each step's result. xs: the k steps' inputs.

    Returns:
        (op_bar, xs_bar): a :class:`StepOperator` and :class:`StepInputs` of cotangents
        (zero for the acceleration and load terms, which a step does not read). Taken as
        matrix products over the whole sequence, not step by step.
    """
    m = op.size
    y = before @ op.transition[m:].T             # the rows h and (w, 0) alone
    p = y[:, 1]
    c = y[:, 0] + op.c_offset - xs.f_now * op.c_mesh * p
    G_now, G_next = G @ op.mesh_now, G @ op.mesh_next
    c_bar = -xs.weight_next * G_next
    p_bar = -xs.f_now * (G_now + op.c_mesh * c_bar)
    # Y_bar^T laid out (2n + 2, k) before the product: XLA's CPU dot of two row-major
    # operands runs 1.6x faster than one contracting the leading axis of both.
    Y_bar_T = jax.lax.optimization_barrier(jnp.concatenate([G.T, c_bar[None], p_bar[None]]))
    zero = jax.tree_util.tree_map(jnp.zeros_like, op)
    op_bar = dataclasses.replace(
        zero,
        transition=Y_bar_T @ before,
        offset=jnp.sum(G, axis=0),
        mesh_now=-(xs.f_now * p) @ G,
        mesh_next=-(xs.weight_next * c) @ G,
        c_offset=jnp.sum(c_bar),
        c_mesh=-jnp.sum(xs.f_now * p * c_bar),
    )
    xs_bar = StepInputs(f_now=-p * G_now - op.c_mesh * p * c_bar, weight_next=-c * G_next)
    return op_bar, xs_bar
