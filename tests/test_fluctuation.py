"""Mesh stiffness fluctuation shapes f(t)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wormjax
from wormjax._model import fluctuation as fl

PHASES = (jnp.arange(20000) + 0.5) / 20000  # midpoints, away from the jumps


@pytest.mark.parametrize("shape", [
    fl.Rectangular(1.6), fl.Rectangular(2.3), fl.Smoothed(1.7, 0.02),
    fl.Harmonic(1.5, jnp.array([0.2, 0.05]), jnp.array([0.0, 0.1])),
    fl.Table(jnp.array([1.0, 2.0, 2.0, 1.5])), fl.Constant(1.3),
])
def test_mean_and_extremes_match_sampling(shape):
    values = jax.vmap(shape)(PHASES)
    assert float(jnp.mean(values)) == pytest.approx(float(shape.mean()), abs=2e-4)
    low, high = shape.extremes()
    assert float(low) == pytest.approx(float(values.min()), abs=1e-3)
    assert float(high) == pytest.approx(float(values.max()), abs=1e-3)
    # periodic in the phase
    np.testing.assert_allclose(jax.vmap(shape)(PHASES + 3.0), values, atol=1e-9)


def test_rectangular_counts_pairs():
    f = fl.Rectangular(1.6)
    assert float(f(0.1)) == 2.0 and float(f(0.7)) == 1.0
    f = fl.Rectangular(2.25)
    assert float(f(0.2)) == 3.0 and float(f(0.3)) == 2.0


@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_smoothed_tends_to_rectangular_and_is_differentiable():
    sharp = fl.Smoothed(1.6, 1e-4)
    rect = fl.Rectangular(1.6)
    away = jnp.array([0.1, 0.3, 0.55, 0.65, 0.9])
    np.testing.assert_allclose(jax.vmap(sharp)(away), jax.vmap(rect)(away), atol=1e-9)
    g = jax.grad(lambda eps: jnp.mean(jax.vmap(fl.Smoothed(eps, 0.05))(PHASES)))(1.6)
    assert float(g) == pytest.approx(1.0, rel=1e-3)  # d mean / d eps = 1
    gw = jax.grad(lambda w: fl.Smoothed(1.6, w)(0.6))(0.05)
    assert np.isfinite(float(gw)) and float(gw) != 0.0


def test_table_interpolates_linearly_and_wraps():
    t = fl.Table(jnp.array([1.0, 3.0]))
    assert float(t(0.25)) == pytest.approx(2.0)
    assert float(t(0.75)) == pytest.approx(2.0)
    assert float(t(0.5)) == pytest.approx(3.0)


def test_mesh_fluctuation_is_periodic_at_the_mesh_frequency():
    p = wormjax.paper_preset()
    t = jnp.linspace(0.0, 0.2, 1001)
    f = wormjax.mesh_fluctuation(p, t)
    np.testing.assert_array_equal(f, wormjax.mesh_fluctuation(p, t + 0.04 * 7))
    eps = float(p.fluctuation.contact_ratio)
    assert set(np.unique(np.asarray(f))) == {1.0, 2.0}
    frac_two = float(jnp.mean(wormjax.mesh_fluctuation(p, jnp.linspace(0, 0.04, 40001)[:-1]) == 2.0))
    assert frac_two == pytest.approx(eps - 1.0, abs=1e-4)


def test_from_config_validates():
    with pytest.raises(ValueError, match="fluctuation.kind must be one of"):
        fl.from_config("triangle")
    with pytest.raises(ValueError, match="no field 'widht'"):
        fl.from_config("smoothed", contact_ratio=1.5, widht=0.1)
    with pytest.raises(ValueError, match="width must be > 0"):
        fl.from_config("smoothed", contact_ratio=1.5, width=0.0)
    with pytest.raises(ValueError, match="at least 2 samples"):
        fl.from_config("table", values=[1.0])
    shape = fl.from_config("harmonic", mean_level=1.5, cos=[0.1], sin=[0.0])
    assert fl.to_config(fl.from_config(**fl.to_config(shape))) == fl.to_config(shape)


@pytest.mark.parametrize("contact_ratio", [1.5, 1.75, 2.25])
def test_rectangular_samples_on_an_edge_take_the_interval_after_it(contact_ratio):
    """With N steps a period (dt = 1 / (f_mesh N)), step k sits at the phase k / N exactly,
    but k dt f_mesh lands a few ulps either side of an edge by rounding, and which side
    changed with f_mesh (and between a jitted and an eager call). Against the exact
    rational phase k / N, over three periods at 200 mesh frequencies: every sample, edges
    (the period's start and k / N = duty) included, counts the pairs of the interval after."""
    import dataclasses
    from fractions import Fraction

    from wormjax._integrate import step
    from wormjax._model import system as _system

    shape = fl.Rectangular(contact_ratio)
    n = int(np.floor(contact_ratio))
    duty = Fraction(contact_ratio) - n
    N = 8                                  # k / N hits 0 and the duty exactly
    ks = np.arange(3 * N + 1)
    exact = np.array([n + 1.0 if Fraction(int(k), N) % 1 < duty else float(n) for k in ks])
    sys_ = _system.from_matrices(np.eye(1), np.zeros((1, 1)), np.eye(1), np.eye(1), np.zeros(1), shape)
    levels = jax.jit(lambda s, dt: step.levels(s, dt, jnp.arange(3 * N + 1)))
    for f_mesh in np.linspace(3.0, 30.0, 200):
        s = dataclasses.replace(sys_, mesh_frequency=jnp.asarray(f_mesh))
        dt = 1.0 / (f_mesh * N)
        np.testing.assert_array_equal(np.asarray(levels(s, dt)), exact)
        np.testing.assert_array_equal(np.asarray(step.levels(s, dt, jnp.arange(3 * N + 1))), exact)
