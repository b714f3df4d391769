"""The run from rest (the paper's question): assemble, integrate, report.

Every run is reported with the Floquet radius of its discretised system (note 11),
warnings about the time step, and the first non-finite step if there is one.
"""

from __future__ import annotations

import dataclasses
import warnings


from wormjax import _checks
from wormjax._model import contact as _contact
from wormjax import _defaults
from wormjax._model import assembly as _assembly
from wormjax._integrate import newmark as _newmark
from wormjax._model import params as _params
from wormjax._periodic import stability as _stability
from wormjax._response import drive as _drive
from wormjax._integrate import plan as _plan



def simulate(params, *, t_end: float = _defaults.T_END, dt: float = _defaults.DT,
             formulation: str = "consistent", contact: str = "linear", settle_time: float | None = None,
             dofs=None, every: int = 1, t_start: float = 0.0, t_stop: float | None = None,
             history: bool = True, velocities: bool = False, accelerations: bool = False,
             envelope: bool = False,
             gamma: float = _defaults.GAMMA, beta: float = _defaults.BETA, q0=None, v0=None,
             floquet: bool = True, progress=None, chunk_steps: int | None = None,
             segment_steps: int | None = None, on_segment=None,
             adjoint=_newmark.CheckpointAdjoint()) -> _drive.DriveResponse:
    """Simulate the drive from rest in static equilibrium (or from q0, v0).

    t_end, dt: horizon and step (s). contact: the mesh's contact law, ``"linear"`` (the
    paper's), ``"one_sided"`` or ``"backlash"`` (:mod:`wormjax._model.contact`).
    settle_time: peaks and RMS use t >= settle_time (s);
    None: ``min(0.5 s, t_end / 4)`` (:func:`wormjax._defaults.settle_time`).
    dofs: DOF names whose histories are kept (default all); every: keep every k-th step;
    t_start, t_stop: history window (s); history=False keeps only the reductions (memory
    independent of the number of steps). envelope: with every > 1, also keep each sample's
    min and max over the steps it stands for (:meth:`wormjax.DriveResponse.channel_envelope`).
    gamma, beta: Newmark parameters.
    q0, v0: initial state (default: the static equilibrium at f(0), at rest).
    floquet: compute and report the Floquet radius of the discretised system (of the
        linear mesh only: a contact law's drive is not a linear periodic system; its
        operating state and that state's stability are :func:`steady_state`'s).
    progress: callable(fraction, steps_done, total) called between chunks.
    chunk_steps: steps per checkpointed chunk (None: :func:`wormjax._integrate.plan.default_chunk`).
    Under ``jax.vmap`` of B runs, ``plan.default_chunk(n_steps, designs=B)`` keeps the B
    runs' states of a chunk in the cache (``wormjax.sweep`` does so itself): a 64-point
    sweep of one peak ran 1.3-1.7x faster so; with every channel reduced, as here, the
    channels' work dominates and 64 runs gain about 3 %.
    segment_steps: integrate in segments of this many steps (a multiple of ``every``), each
    continued from the previous one's final state, so that the memory a history needs is
    bounded by one segment. Each segment's response (the histories of its samples; its
    ``channels`` are that segment's alone) is passed to ``on_segment(segment)`` and then
    dropped. The response returned has no histories (t, q, y and envelope None) and the
    reductions of the whole run (:func:`wormjax._integrate.newmark.combine_stats`): the same states,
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
    _assembly.check_formulation(formulation)
    _contact.check_law(contact)
    _params.validate(params)
    assembly, static, observables = _drive.drive_parts(params, formulation=formulation, contact=contact)
    save = _newmark.Save(
        dofs=dofs, observables=observables, history=history,
        every=every, t_start=t_start, t_stop=t_stop, velocities=velocities,
        accelerations=accelerations, settle_time=settle_time, envelope=envelope,
    )
    concrete = not _checks.is_traced(params, q0, v0)
    with warnings.catch_warnings(record=True) as caught, _drive.forward_mode_hint():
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
    response = _drive.drive_response(out, static, formulation=formulation, contact=contact,
                               settle_time=float(settle_time), floquet=report)
    return _drive.with_warnings(response, found, "", float(params.backlash)) if concrete else response


def _segments(assembly, static, save, *, t_end, dt, gamma, beta, q0, v0, progress, chunk_steps,
              segment_steps, on_segment, meta) -> _newmark.Response:
    """The run of :func:`simulate` in segments of ``segment_steps`` steps (see there).

    Args:
        assembly, static: the drive and its static equilibrium. save: what to keep.
        segment_steps: steps per segment (a multiple of save.every). on_segment: called
            with each segment's :class:`wormjax.DriveResponse` (or None). meta: the DriveResponse
            fields that are the same for every segment (formulation, settle_time).
        The other arguments are :func:`wormjax._integrate.newmark.integrate`'s.

    Returns:
        A :class:`wormjax._integrate.newmark.Response` without histories: the combined reductions,
        the final state of the last segment, ``n_steps`` of the whole run.
    """
    if not _checks.is_integer(segment_steps) or segment_steps < 1 or segment_steps % save.every:
        raise ValueError(f"segment_steps must be a positive multiple of every = {save.every}, "
                         f"got {segment_steps!r}")
    n_total = _plan.step_count(t_end, dt)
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
            on_segment(_drive.drive_response(out, static, **meta))
        q0, v0, k = out.final.q, out.final.v, stop
    return dataclasses.replace(out, t=None, q=None, v=None, a=None, y=None, envelope=None,
                               stats=_newmark.combine_stats(parts), n_steps=n_total)
