"""float32 inputs: what wormjax converts to float64 and what it refuses (never a silent
float32 run)."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import wormjax
from wormjax._model import fluctuation
from wormjax._periodic import stability
from wormjax._integrate.newmark import Save, integrate


def matrices(dtype):
    rng = np.random.default_rng(3)
    n = 3
    B = rng.standard_normal((n, n))
    K = B @ B.T + 3.0 * np.eye(n)
    u, w = np.array([1.0, -2.0, 0.5]), np.array([0.25, 1.0, -3.0])   # outer(u, w) exact in float32
    return [np.asarray(x, dtype=dtype) for x in
            (np.diag([1.0, 2.0, 0.5]), 0.05 * K, K, np.outer(u, w), rng.standard_normal(n))]


def build(arrays):
    return wormjax._model.system.from_matrices(*arrays, fluctuation.Rectangular(1.3), mesh_frequency=0.7)


def run(system, q0, v0):
    return integrate(system, t_end=2.0, dt=0.01, q0=q0, v0=v0, save=Save(history=False))


@pytest.mark.slow   # long on 2 cores: python -m pytest -m slow runs it
def test_from_matrices_converts_float32_to_float64():
    single = matrices(np.float32)
    s32 = build(single)
    for name in ("M", "C", "Kc", "kt_force", "kt_deflection", "F", "mesh_frequency"):
        assert jnp.result_type(getattr(s32, name)) == jnp.float64, name
    # the float32 values, widened exactly: the same run as from float64 copies of them
    s64 = build([x.astype(np.float64) for x in single])
    q0 = np.ones(3)
    a, b = run(s32, q0, np.zeros(3)), run(s64, q0, np.zeros(3))
    assert a.final.q.dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(a.final.q), np.asarray(b.final.q))


def test_float32_initial_state_is_widened():
    system = build(matrices(np.float64))
    q32, v32 = np.array([1.0, -0.5, 0.25], np.float32), jnp.asarray([0.1, 0.2, 0.3], dtype=jnp.float32)
    a = run(system, q32, v32)
    b = run(system, q32.astype(np.float64), np.asarray(v32, dtype=np.float64))
    assert a.final.q.dtype == a.final.v.dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(a.final.q), np.asarray(b.final.q))


@pytest.mark.parametrize("field", ["M", "C", "Kc", "kt_force", "kt_deflection", "F"])
def test_a_float32_system_array_is_refused_by_name(field):
    system = build(matrices(np.float64))
    bad = dataclasses.replace(system, **{field: getattr(system, field).astype(jnp.float32)})
    match = f"system.{field} must be float64, got float32"
    with pytest.raises(TypeError, match=match):
        run(bad, np.ones(3), np.zeros(3))
    with pytest.raises(TypeError, match=match):
        stability.monodromy(bad, 0.01)
    with pytest.raises(TypeError, match=match):
        stability.radius(bad, 0.01)


def test_a_float32_parameter_is_widened():
    p = wormjax.paper_preset()
    a = wormjax.assemble(p.replace(I_M=jnp.float32(p.I_M), k_w=np.float32(p.k_w)))
    for name in ("M", "C", "Kc", "F"):
        assert jnp.result_type(getattr(a, name)) == jnp.float64, name
    assert jnp.result_type(a.system.kt_force) == jnp.float64
