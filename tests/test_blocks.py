"""Runs in blocks (wormjax._integrate.blocks): the row tables against matrix powers, the branches of
a hand-made f, and runs in blocks against a plain numpy Newmark loop, the same runs
stepped, finite differences and the non-finite index of the steps."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wormjax
from wormjax._integrate import blocks
from wormjax._model import fluctuation
from wormjax._model import mesh
from wormjax._model import assembly as model
from wormjax._integrate import newmark
from wormjax._response import drive as _drive
from wormjax._integrate.newmark import NonFiniteError, Save

import numpy_reference
from random_systems import random_system
from gradient_checks import assert_ties_split_as_autodiff_does, hand_and_autodiff_gradients


@pytest.fixture(scope="module")
def drive():
    p = wormjax.paper_preset()
    a = model.assemble(p)
    # Two observables and two DOFs: few channels, the runs go in blocks by default.
    obs = _drive.drive_observables(p, a, model.static_equilibrium(a)).select(("vib.theta_gx", "F_n"))
    assert blocks.block_length(a.system, 1e-5, 10_000, 4, 28) == 64
    return p, a.system, obs


def _run(system, obs, block_steps, **kw):
    kw = dict(t_end=0.1, dt=1e-5, check_dt=False, **kw)
    save = kw.pop("save", None) or Save(dofs=(0, 3), observables=obs, history=False, settle_time=0.02)
    return newmark.integrate(system, save=save, block_steps=block_steps, **kw)


def test_row_powers_are_the_matrix_powers():
    rng = np.random.default_rng(1)
    G = rng.standard_normal((5, 5)) / 3.0
    rows = rng.standard_normal((2, 5))
    table, power = blocks.row_powers(jnp.asarray(G), jnp.asarray(rows), 16)
    for i in range(16):
        np.testing.assert_allclose(table[i], rows @ np.linalg.matrix_power(G, i + 1), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(power, np.linalg.matrix_power(G, 16), rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="count must be a power of 2, got 12"):
        blocks.row_powers(jnp.asarray(G), jnp.asarray(rows), 12)


def test_branches_mark_the_blocks_with_a_switch():
    t = blocks.Tables(rows=jnp.zeros((4, 1, 6)), powers=jnp.stack([jnp.eye(3)] * 2),
                      level_rows=jnp.zeros((2, 1, 3)), low=jnp.asarray(1.0), high=jnp.asarray(2.0))
    # blocks of 4 steps: [2 2 2 2 | 2] at the high level; the next holds a switch at its
    # end (f_n+1 of its last step is low); then low; then one that switches inside.
    f = jnp.asarray([2, 2, 2, 2, 2, 2, 2, 2, 1, 1, 1, 1, 1, 1, 2, 2, 2], dtype=jnp.float64)
    assert blocks.branches(f, t).tolist() == [2, blocks.STEPPED, 1, blocks.STEPPED]


def test_block_length_follows_the_period_the_stretches_and_the_tables(drive):
    _, system, _ = drive
    # 2 channels of a 28-long state. 4000 steps per period at 1e-5 s: 64 (sqrt 63.2), the
    # stretches 1020 and 2980 steps; 40 000 at 1e-6 s: 256 (sqrt 200).
    assert blocks.block_length(system, 1e-5, 10_000, 2, 28) == 64
    assert blocks.block_length(system, 1e-6, 10 ** 6, 2, 28) == 256
    assert blocks.block_length(system, 1e-7, 10 ** 7, 2, 28) == blocks.MAX_BLOCK
    # 7 channels: the two tables (2 b 7 29 floats) within TABLE_BYTES: 64; 8: no blocks
    # (their rows, 8 x 29 a step, would cost more than a quarter of the step's 30 x 28)
    assert blocks.block_length(system, 1e-6, 10 ** 6, 7, 28) == 64
    assert blocks.block_length(system, 1e-6, 10 ** 6, 8, 28) == 0
    assert blocks.block_length(system, 1e-5, 100, 2, 28) == 0                 # shorter than two blocks
    # a stretch of 40 steps: blocks of 16 (at most half of it)
    short = dataclasses.replace(system, fluctuation=fluctuation.Rectangular(1.01))
    assert blocks.block_length(short, 1e-5, 10_000, 2, 28) == 16
    smooth = dataclasses.replace(system, fluctuation=fluctuation.Smoothed(1.745, 0.02))
    assert blocks.block_length(smooth, 1e-5, 10_000, 2, 28) == 0
    # a traced mesh frequency (the steps per period unknown): the default block
    seen = []
    jax.jit(lambda f: seen.append(blocks.block_length(dataclasses.replace(system, mesh_frequency=f),
                                                      1e-5, 10_000, 2, 28)) or f)(25.0)
    assert seen == [blocks.DEFAULT_BLOCK]


def test_a_run_in_blocks_matches_a_numpy_newmark_loop(drive):
    p, system, obs = drive
    out = _run(system, obs, None)
    assert out.n_steps == 10_000
    ref = numpy_reference.drive_run(p, t_end=0.1, dt=1e-5, settle_time=0.02)
    q = ref["q"]
    k = math.ceil(0.02 / 1e-5 - 1e-9)
    names = list(out.stats.names)
    # a DOF (its displacement) and a vibration channel (about the static state)
    for name, y in ((names[1], q[k:, 3]), ("vib.theta_gx", ref["vib"][:, mesh.dof_index("theta_gx")]),
                    ("F_n", ref["F_n"])):
        i = names.index(name)
        assert float(out.stats.peak[i]) == pytest.approx(np.abs(y).max(), rel=1e-8), name
        assert float(out.stats.max[i]) == pytest.approx(y.max(), rel=1e-8), name
        assert float(out.stats.min[i]) == pytest.approx(y.min(), rel=1e-8), name
        assert float(out.stats.rms[i]) == pytest.approx(np.sqrt(np.mean(y ** 2)), rel=1e-8), name
    np.testing.assert_allclose(out.final.q, q[-1], rtol=0, atol=1e-9 * np.abs(q[-1]).max())


@pytest.mark.parametrize("block_steps", [pytest.param(None, marks=pytest.mark.slow), 8,
                                         pytest.param(256, marks=pytest.mark.slow)])
def test_blocks_give_the_stepped_reductions(drive, block_steps):
    _, system, obs = drive
    stepped = _run(system, obs, 0)
    out = _run(system, obs, block_steps, save=Save(dofs=(0, 3), observables=obs, history=False,
                                                   settle_time=0.0237, power=8.0))
    ref = _run(system, obs, 0, save=Save(dofs=(0, 3), observables=obs, history=False,
                                         settle_time=0.0237, power=8.0))
    for kind in ("peak", "max", "min", "rms", "mean", "smooth_peak"):
        a, b = getattr(ref.stats, kind), getattr(out.stats, kind)
        scale = np.abs(np.asarray(ref.stats.peak))
        np.testing.assert_array_less(np.abs(a - b), 1e-9 * scale, err_msg=kind)
    scale = np.abs(np.asarray(stepped.final.q)).max()
    np.testing.assert_allclose(out.final.q, stepped.final.q, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(out.final.v, stepped.final.v, rtol=0, atol=1e-6 * np.abs(np.asarray(stepped.final.v)).max())
    assert int(out.first_nonfinite) == -1


@pytest.mark.slow
def test_the_blocks_of_a_history_run_and_of_segments(drive):
    _, system, obs = drive
    window = Save(dofs=(3,), observables=obs, every=10, t_start=0.04, t_stop=0.06, settle_time=0.01)
    a = _run(system, obs, None, save=window)
    b = _run(system, obs, 0, save=window)
    scale = np.abs(np.asarray(b.q)).max()
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(a.stats.peak, b.stats.peak, rtol=1e-9)
    # a run in two segments: the second starts from the first's final state
    save = Save(dofs=(0, 3), observables=obs, history=False, settle_time=0.0)
    first = _run(system, obs, None, save=save, stop_step=4321)
    second = _run(system, obs, None, save=save, start_step=4321, q0=first.final.q, v0=first.final.v)
    whole = _run(system, obs, 0, save=save)
    joined = newmark.combine_stats([first.stats, second.stats])
    np.testing.assert_allclose(joined.peak, whole.stats.peak, rtol=1e-9)
    np.testing.assert_allclose(joined.rms, whole.stats.rms, rtol=1e-9)


def _rms(mu, k_g, block_steps):
    p = wormjax.paper_preset().replace(mu=mu, k_g=k_g)
    a = model.assemble(p)
    obs = _drive.drive_observables(p, a, model.static_equilibrium(a)).select(("vib.theta_gx",))
    out = newmark.integrate(a.system, t_end=0.03, dt=1e-5, check_dt=False, block_steps=block_steps,
                            save=Save(dofs=(0,), observables=obs, history=False, settle_time=0.01))
    return out.stats.rms[1]


_GRAD_RMS = jax.jit(jax.grad(_rms, argnums=(0, 1)), static_argnums=2)


@pytest.mark.slow
def test_the_gradient_through_blocks_matches_finite_differences():
    value = jax.jit(_rms, static_argnums=2)
    mu, k_g = 0.05, 3.5e7
    g = _GRAD_RMS(mu, k_g, 64)
    # steps well above the round-off of the values (about 1e-10 relative: a vibration about
    # the static state), well below the curvature
    for h, i, x in ((1e-5, 0, mu), (1e4, 1, k_g)):
        up, down = [mu, k_g], [mu, k_g]
        up[i], down[i] = x + h, x - h
        fd = (value(*up, 64) - value(*down, 64)) / (2 * h)
        assert float(g[i]) == pytest.approx(float(fd), rel=1e-5)


@pytest.mark.slow
def test_the_gradient_through_blocks_is_the_stepped_runs():
    g, g_stepped = _GRAD_RMS(0.05, 3.5e7, 64), _GRAD_RMS(0.05, 3.5e7, 0)
    for a, b in zip(g, g_stepped):
        assert float(a) == pytest.approx(float(b), rel=1e-8)


def _rectangular_system(seed=3, n=4):
    """The random test system under a rectangular f (stretches of 60 and 40 steps)."""
    return random_system(fluctuation.Rectangular(1.6), n=n, seed=seed)


def _blocks_loss(weights, obs):
    """A loss of every reduction (weights: peak, max, min, RMS, mean) of a 4000-step run in
    blocks of 8 (three chunks of blocks: 204, 204 and 92), settled for 250 steps."""
    def loss(system, q0, obs, adjoint):
        out = newmark.integrate(system, t_end=8.0, dt=2e-3, q0=q0, v0=jnp.ones(4) * 0.1, block_steps=8,
                                adjoint=adjoint, save=Save(history=False, observables=obs, dofs=(0, 2),
                                                           settle_time=0.5))
        s = out.stats
        parts = [s.peak, s.max, s.min, s.rms, s.mean]
        return sum(w * jnp.sum(jnp.arange(1.0, 1.0 + p.shape[0]) * p) for w, p in zip(weights, parts))

    return loss


def _random_observables():
    rng = np.random.default_rng(5)
    return (newmark.observables(["Fn"], 300.0 * rng.standard_normal((1, 4)), ref=np.array([0.02]), scaled=True)
            + newmark.observables(["a", "b"], rng.standard_normal((2, 4)), ref=np.array([0.01, -0.03])))


@pytest.mark.slow
@pytest.mark.parametrize("weights", [(1.0, 0.5, -0.7, 2.0, 0.3),
                                     pytest.param((1.0, 0, 0, 0, 0), marks=pytest.mark.slow),
                                     pytest.param((0, 0, 0, 1.0, -2.0), marks=pytest.mark.slow)],
                         ids=["all", "peaks", "sums"])
def test_the_blocks_reverse_pass_equals_autodiff_of_the_plain_blocks(weights):
    # CheckpointAdjoint takes the chain of blocks back by hand (one transposed G^b a block);
    # DirectAdjoint is JAX's autodiff of the plain blocks: the same gradient of the system,
    # q0 and channels.
    system, obs = _rectangular_system(), _random_observables()
    q0 = jnp.asarray(np.random.default_rng(6).standard_normal(4) * 0.01)
    loss = _blocks_loss(weights, obs)
    by_hand = hand_and_autodiff_gradients(loss, (system, q0, obs), "_block_chain")
    assert float(jnp.max(jnp.abs(by_hand[1]))) > 0.0        # q0 moves the loss
    assert float(jnp.max(jnp.abs(by_hand[2].matrix))) > 0.0  # and so do the channels


@pytest.mark.slow
def test_the_blocks_reverse_pass_splits_ties_as_autodiff_does():
    assert_ties_split_as_autodiff_does(_rectangular_system(), t_end=2.0, dt=2e-3, block_steps=8)


@pytest.mark.slow
def test_the_blocks_reverse_pass_under_vmap_equals_each_run_alone():
    system, obs = _rectangular_system(), _random_observables()
    loss = _blocks_loss((1.0, 0.0, -0.7, 0.0, 0.0), obs)
    q0 = jnp.asarray(np.random.default_rng(6).standard_normal(4) * 0.01)

    def designed(q0, damping):
        return loss(dataclasses.replace(system, C=damping * system.C), q0, obs, newmark.CheckpointAdjoint())

    # Damped, the runs peak in their first chunk of blocks; with the damping reversed they
    # grow and peak in the last: vmapped, each design's cotangents reach chunks the others'
    # do not.
    q0s, dampings = jnp.stack([q0, 2.0 * q0, -q0]), jnp.array([1.0, -1.0, 0.5])
    grad = jax.grad(designed, argnums=(0, 1))
    batched = jax.jit(jax.vmap(grad))(q0s, dampings)
    for i in range(3):
        alone = jax.jit(grad)(q0s[i], dampings[i])
        for a, b in zip(batched, alone):
            np.testing.assert_allclose(a[i], b, rtol=1e-11, atol=1e-14 * max(1.0, float(np.max(np.abs(b)))))


@pytest.mark.slow
def test_forward_mode_through_blocks_matches_finite_differences():
    a = model.assemble(wormjax.paper_preset())

    def final(scale):
        sysm = dataclasses.replace(a.system, F=a.system.F * scale)
        return newmark.integrate(sysm, t_end=0.02, dt=1e-5, check_dt=False, adjoint=newmark.DirectAdjoint(),
                                 block_steps=64, save=Save(dofs=(3,), history=False)).final.q[3]

    tangent = jax.jvp(final, (1.0,), (1.0,))[1]
    assert float(tangent) == pytest.approx((float(final(1.0 + 1e-6)) - float(final(1.0 - 1e-6))) / 2e-6, rel=1e-5)


@pytest.mark.slow
def test_a_vmapped_run_in_blocks_equals_a_loop_to_the_bit():
    def stats(mu):
        p = wormjax.paper_preset().replace(mu=mu)
        a = model.assemble(p)
        obs = _drive.drive_observables(p, a, model.static_equilibrium(a)).select(("vib.y2", "vib.theta_gx"))
        out = newmark.integrate(a.system, t_end=0.004, dt=1e-5, check_dt=False,
                                save=Save(dofs=(0,), observables=obs, history=False, settle_time=0.001))
        return out.stats.peak, out.stats.rms

    mus = jnp.asarray([0.03, 0.05, 0.07, 0.04])
    four, two = jax.jit(jax.vmap(stats))(mus), jax.jit(jax.vmap(stats))(mus[:2])
    # bit for bit whatever the number of designs vmapped together (a sweep's results do not
    # depend on how its points are spread over devices and processes)
    for i, mu in enumerate(mus):
        one = jax.jit(stats)(mu)
        for batch in (four, two) if i < 2 else (four,):
            for a, b in zip(batch, one):
                np.testing.assert_array_equal(np.asarray(a[i]).view(np.int64), np.asarray(b).view(np.int64))


@pytest.mark.slow
def test_the_first_nonfinite_step_is_the_one_of_the_steps():
    # exponential growth e^(1000 t): overflow near t = 0.7 s
    sysm = wormjax._model.system.from_matrices(np.eye(1), np.zeros((1, 1)), -1e6 * np.eye(1), np.zeros((1, 1)),
                                        np.zeros(1), fluctuation.Constant(1.0), mesh_frequency=1.0)
    kw = dict(t_end=1.0, dt=1e-3, q0=jnp.ones(1), v0=jnp.zeros(1), check_dt=False)
    run = jax.jit(lambda q0, b: newmark.integrate(sysm, **{**kw, "q0": q0}, block_steps=b,
                                                  save=Save(history=False)).first_nonfinite,
                  static_argnums=1)
    stepped = int(run(jnp.ones(1), 0))
    assert 600 < stepped < 750
    for b in (16, 64):
        assert int(run(jnp.ones(1), b)) == stepped
    with pytest.raises(NonFiniteError, match=rf"step {stepped} "):
        newmark.integrate(sysm, save=Save(history=False), block_steps=16, **kw)


def test_block_steps_is_checked():
    sysm = wormjax._model.system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1), np.zeros((1, 1)), np.zeros(1))
    for bad in (3, -2, 1, 2.5, "64"):
        with pytest.raises(ValueError, match=rf"block_steps must be 0 \(no blocks\) or a power of 2 >= 2, got {bad!r}"):
            newmark.integrate(sysm, t_end=1.0, dt=1e-2, q0=np.ones(1), block_steps=bad)


@pytest.mark.parametrize("power", [None, 6.0])
def test_reductions_of_blocks_are_those_of_one_block_after_another(power):
    from wormjax._integrate import response

    rng = np.random.default_rng(3)
    y = jnp.asarray(rng.standard_normal((5, 16, 3)))
    mask = jnp.asarray(rng.random((5, 16)) > 0.3)
    start = response.reduction_update(response.reduction_init(3, power), y[0, :4], mask[0, :4], power)
    blocked = response.reduction_update_blocks(start, y, mask, power)
    one_by_one = start
    for j in range(5):
        one_by_one = response.reduction_update(one_by_one, y[j], mask[j], power)
    for a, b in zip(blocked, one_by_one):
        if b is not None:   # the power mean's fields, with a power
            np.testing.assert_allclose(a, b, rtol=1e-14, atol=0)
    flat = np.concatenate([np.asarray(y[0, :4])[np.asarray(mask[0, :4])], np.asarray(y)[np.asarray(mask)]])
    np.testing.assert_allclose(blocked.sum_sq, np.sum(flat ** 2, axis=0), rtol=1e-13)
    np.testing.assert_allclose(blocked.peak, np.abs(flat).max(axis=0), rtol=0)


@pytest.mark.slow
def test_a_sweep_that_changes_the_schedule_of_f_is_stepped():
    # Swept worm speeds give each design its own switches of f: blocks would switch apart
    # (a vmapped switch runs every branch), so such a transient sweep is stepped; a sweep of
    # mu keeps one schedule and its blocks. Both agree with runs alone.
    from wormjax._design import metrics
    from wormjax._design import sweep

    p = wormjax.paper_preset()
    kw = dict(metrics=("rms:theta_gx",), response="transient", t_end=0.004, dt=1e-5, settle_time=0.001)
    speeds = sweep.sweep(p, {"worm_speed": [0.95 * p.worm_speed, 1.05 * p.worm_speed]}, **kw)
    mus = sweep.sweep(p, {"mu": [0.03, 0.07]}, **kw)
    assert speeds.settings["block_steps"] == 0 and "block_steps" not in mus.settings
    for result, name in ((speeds, "worm_speed"), (mus, "mu")):
        for i, x in enumerate(result.points[:, 0]):
            alone = metrics.metric(p.replace(**{name: float(x)}), "rms:theta_gx", response="transient",
                                   t_end=0.004, dt=1e-5, settle_time=0.001)
            assert float(result.metrics["rms:theta_gx"][i]) == pytest.approx(float(alone), rel=1e-10)
