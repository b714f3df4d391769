"""Every JAX transformation through the public metrics: grad, jacfwd, jvp, hessian, jit, vmap.

The references are independent of the transformation checked: forward mode against reverse
mode (two different derivative programs: custom_linear_solve's tangent solve against its
transposed solve, a forward scan against a reverse one), the Hessian against central
differences of the gradient, a vmapped jvp against a Python loop of jvps, a jitted
gradient with Params traced against the eager one.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wormjax

STEPS = 1000          # steps per period of the operating state in these tests
T_END, DT = 0.02, 2e-5  # a short run from rest (1000 steps)


@pytest.fixture(scope="module")
def paper():
    return wormjax.paper_preset()


def _steady_peak(params, mu):
    return wormjax.peak_amplitude(params.replace(mu=mu), "theta_gy", steps_per_period=STEPS)


@pytest.mark.slow
def test_steady_jacfwd_equals_grad(paper):
    f = lambda mu: _steady_peak(paper, mu)  # noqa: E731
    forward = float(jax.jit(jax.jacfwd(f))(0.06))
    reverse = float(jax.jit(jax.grad(f))(0.06))
    assert np.isfinite(reverse) and reverse != 0.0
    assert forward == pytest.approx(reverse, rel=1e-10)


@pytest.mark.slow   # a long compilation; the default suite keeps one check per mode
def test_transient_jacfwd_with_direct_adjoint_equals_grad(paper):
    def f(mu, adjoint):
        return wormjax.peak_amplitude(paper.replace(mu=mu), "theta_gy", response="transient", t_end=T_END,
                                      dt=DT, settle_time=0.0, adjoint=adjoint)

    reverse = float(jax.jit(jax.grad(f), static_argnums=1)(0.06, wormjax.CheckpointAdjoint()))
    forward = float(jax.jit(jax.jacfwd(f), static_argnums=1)(0.06, wormjax.DirectAdjoint()))
    assert np.isfinite(reverse) and reverse != 0.0
    assert forward == pytest.approx(reverse, rel=1e-10)


def test_jacfwd_without_the_forward_adjoint_names_the_option(paper):
    f = lambda mu: wormjax.peak_amplitude(paper.replace(mu=mu), "theta_gy", response="transient",  # noqa: E731
                                          t_end=T_END, dt=DT, settle_time=0.0)
    with pytest.raises(TypeError, match=r"adjoint=wormjax\.DirectAdjoint\(\)"):
        jax.jacfwd(f)(0.06)


@pytest.mark.slow   # a long compilation; the default suite keeps one check per mode
def test_steady_hessian_against_central_differences_of_the_gradient(paper):
    # u = (mu, k_w / 1e8, k_g / 1e8): the three of one order; the smooth peak is smooth.
    def f(u):
        p = paper.replace(mu=u[0], k_w=u[1] * 1e8, k_g=u[2] * 1e8)
        return wormjax.peak_amplitude(p, "theta_gy", smooth="lse", steps_per_period=STEPS)

    u0 = jnp.array([0.06, float(paper.k_w) / 1e8, float(paper.k_g) / 1e8])
    H = np.asarray(jax.jit(jax.hessian(f))(u0))
    grad = jax.jit(jax.grad(f))
    h = 1e-4 * np.asarray(u0)
    H_fd = np.stack([(np.asarray(grad(u0.at[j].add(h[j]))) - np.asarray(grad(u0.at[j].add(-h[j])))) / (2 * h[j])
                     for j in range(3)], axis=1)
    assert np.allclose(H, H.T, rtol=1e-8, atol=1e-12 * np.abs(H).max())
    np.testing.assert_allclose(H, H_fd, rtol=1e-4, atol=1e-6 * np.abs(H).max())


@pytest.mark.slow   # a long compilation; the default suite keeps one check per mode
def test_jvp_under_vmap_equals_a_loop(paper):
    mus = jnp.array([0.05, 0.055, 0.06])   # stable: the bronze drive loses its orbit near 0.069
    tangents = jnp.array([1.0, -0.5, 2.0])
    f = lambda mu: _steady_peak(paper, mu)  # noqa: E731
    batched = jax.jit(jax.vmap(lambda m, t: jax.jvp(f, (m,), (t,))))(mus, tangents)
    one = jax.jit(lambda m, t: jax.jvp(f, (m,), (t,)))
    for i in range(3):
        value, tangent = one(mus[i], tangents[i])
        assert float(batched[0][i]) == pytest.approx(float(value), rel=1e-12)
        assert float(batched[1][i]) == pytest.approx(float(tangent), rel=1e-10)


@pytest.mark.slow   # a long compilation; the default suite keeps one check per mode
def test_jit_over_traced_params_needs_no_extra_argument(paper):
    # The default steps per period are known with every leaf of Params traced; the gradient
    # equals that of a program where only mu is traced (the rest constants).
    f = lambda p: wormjax.peak_amplitude(p, "theta_gy")  # noqa: E731
    traced = jax.jit(jax.grad(f))(paper)
    only_mu = jax.jit(jax.grad(lambda mu: f(paper.replace(mu=mu))))(paper.mu)
    assert float(traced.mu) == pytest.approx(float(only_mu), rel=1e-10)
    assert float(traced.mu) != 0.0
    assert all(np.isfinite(float(getattr(traced, name))) for name in ("k_w", "k_g", "worm_speed"))


@pytest.fixture(scope="module")
def unstable():
    # The bronze drive at mu = 0.075 is Floquet-unstable: no operating state.
    p = wormjax.paper_preset().replace(mu=0.075)
    assert float(wormjax.floquet_radius(p, steps_per_period=STEPS)) > 1.0
    return p


@pytest.mark.slow
def test_nan_value_has_nan_derivatives_in_both_modes(unstable):
    f = lambda p: wormjax.peak_amplitude(p, "theta_gy", steps_per_period=STEPS)  # noqa: E731
    value, g = jax.jit(jax.value_and_grad(f))(unstable)
    assert np.isnan(float(value))
    for name in ("mu", "k_w", "k_g"):
        assert np.isnan(float(getattr(g, name))), name
    _, tangent = jax.jit(lambda mu: jax.jvp(lambda m: f(unstable.replace(mu=m)), (mu,), (1.0,)))(0.075)
    assert np.isnan(float(tangent))


@pytest.mark.slow
def test_sweep_gradients_are_nan_exactly_where_the_value_is(paper):
    r = wormjax.sweep_gradients(paper, {"mu": [0.06, 0.075]}, "peak:theta_gy", steps_per_period=STEPS)
    value = r.metrics["peak:theta_gy"]
    assert np.isfinite(value[0]) and np.isnan(value[1])
    for name in ("mu", "k_w", "k_g"):
        grad = r.gradients["peak:theta_gy"][name]
        assert np.isfinite(grad[0]) and grad[0] != 0.0, name
        assert np.isnan(grad[1]), name


@pytest.mark.slow
def test_tune_never_steps_from_a_nan_gradient_and_says_so(unstable):
    with pytest.warns(UserWarning, match="no step was taken"):
        r = wormjax.tune(unstable, ["k_g"], iterations=3, steps_per_period=STEPS)
    assert len(r.path) == 1 and r.stopped is not None
    assert r.best == r.path[0]
