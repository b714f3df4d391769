"""The Gauss-Jordan solve against numpy: pivoting, right-hand sides, vmap, gradients, singular input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import wormjax  # noqa: F401  (float64)
from wormjax._linalg import solve


def _system(seed, n=15, k=3):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n, n)), rng.standard_normal((n, k))


@pytest.mark.parametrize("seed", range(4))
def test_matches_numpy_for_general_matrices(seed):
    A, B = _system(seed)
    np.testing.assert_allclose(solve(A, B), np.linalg.solve(A, B), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(solve(A, B[:, 0]), np.linalg.solve(A, B[:, 0]), rtol=1e-10, atol=1e-12)
    assert solve(A, B[:, 0]).shape == (15,) and solve(A, B).dtype == jnp.float64


def test_needs_pivoting():
    # a zero leading entry: elimination without row exchanges divides by zero
    A = np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 3.0], [4.0, -3.0, 8.0]])
    b = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(solve(A, b), np.linalg.solve(A, b), rtol=1e-13)
    # a tiny pivot: without exchanges the answer loses every digit
    eps = 1e-17
    A = np.array([[eps, 1.0], [1.0, 1.0]])
    b = np.array([1.0, 2.0])
    np.testing.assert_allclose(solve(A, b), np.linalg.solve(A, b), rtol=1e-14)


def test_stiff_scaling_of_the_drive():
    # entries from 1e-3 (inertias) to 1e8 (stiffnesses), as the drive's step matrices
    A, B = _system(7, n=14)
    scale = np.logspace(-3, 8, 14)
    A = A * scale[:, None] + np.diag(scale) * 10
    np.testing.assert_allclose(solve(A, B), np.linalg.solve(A, B), rtol=1e-9)


def test_vmap_equals_one_at_a_time():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((8, 14, 14))
    B = rng.standard_normal((8, 14, 5))
    batched = np.asarray(jax.vmap(solve)(A, B))
    for i in range(8):
        np.testing.assert_array_equal(batched[i], np.asarray(solve(A[i], B[i])))
        np.testing.assert_allclose(batched[i], np.linalg.solve(A[i], B[i]), rtol=1e-10, atol=1e-12)


def test_gradients_match_the_analytic_ones_and_finite_differences():
    A, B = _system(5, n=6, k=1)
    b = B[:, 0]
    c = np.random.default_rng(6).standard_normal(6)

    def f(A, b):
        return c @ solve(A, b)

    gA, gb = jax.grad(f, argnums=(0, 1))(A, b)
    # d(c.x)/db = A^-T c, d(c.x)/dA = -(A^-T c) x^T
    lam = np.linalg.solve(A.T, c)
    x = np.linalg.solve(A, b)
    np.testing.assert_allclose(gb, lam, rtol=1e-10)
    np.testing.assert_allclose(gA, -np.outer(lam, x), rtol=1e-10)
    # central differences along a random direction
    dA = np.random.default_rng(8).standard_normal(A.shape)
    h = 1e-6
    fd = (float(f(A + h * dA, b)) - float(f(A - h * dA, b))) / (2 * h)
    np.testing.assert_allclose(np.sum(np.asarray(gA) * dA), fd, rtol=1e-6)


def test_singular_input_gives_non_finite_values_not_a_plausible_answer():
    A = np.array([[1.0, 2.0], [2.0, 4.0]])
    x = np.asarray(solve(A, np.array([1.0, 1.0])))
    assert not np.all(np.isfinite(x))
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.solve(A, np.array([1.0, 1.0]))


def _well_rooted(seed, n=14, condition=1e10):
    """A nonsymmetric matrix with real positive eigenvalues spread over ``condition``."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    V = Q @ np.diag(np.geomspace(1.0, 10.0, n)) @ Q.T @ np.linalg.qr(rng.standard_normal((n, n)))[0]
    return V @ np.diag(np.geomspace(1.0, condition, n)) @ np.linalg.inv(V)


@pytest.mark.parametrize("tol", [None, 1e-11])
@pytest.mark.parametrize("seed", range(3))
def test_sqrtm_matches_scipy(seed, tol):
    """Both ways of the square root (fixed Denman-Beavers count; Denman-Beavers then
    Newton-Schulz to a tolerance) against scipy's Schur method, and it squares back."""
    import scipy.linalg

    from wormjax._linalg import sqrtm

    A = _well_rooted(seed)
    ref = scipy.linalg.sqrtm(A).real
    Y = np.asarray(sqrtm(jnp.asarray(A), tol=tol))
    np.testing.assert_allclose(Y, ref, rtol=0, atol=1e-9 * np.linalg.norm(ref))
    assert np.linalg.norm(Y @ Y - A) <= 1e-9 * np.linalg.norm(A)


def test_sqrtm_to_a_tolerance_vmaps():
    from wormjax._linalg import sqrtm

    As = jnp.stack([jnp.asarray(_well_rooted(s, n=6, condition=1e6)) for s in range(3)])
    batched = jax.vmap(lambda A: sqrtm(A, tol=1e-12))(As)
    for A, Y in zip(As, batched):
        np.testing.assert_allclose(Y, sqrtm(A), rtol=0, atol=1e-10 * float(jnp.linalg.norm(Y)))


@pytest.mark.slow
def test_sqrtm_to_a_tolerance_differentiates_as_the_fixed_count():
    """Its derivatives, reverse mode and reverse over forward, are those of the fixed
    Denman-Beavers count, and both agree with central differences."""
    from wormjax._linalg import sqrtm

    A = jnp.asarray(_well_rooted(3, n=5, condition=1e4))
    E = jnp.asarray(np.random.default_rng(4).standard_normal((5, 5)))
    W = jnp.asarray(np.random.default_rng(5).standard_normal((5, 5)))

    def f(t, tol):
        return jnp.sum(W * sqrtm(A + t * E, tol=tol))

    for order in (jax.grad, lambda g: jax.grad(jax.jacfwd(g))):
        fixed, adaptive = order(lambda t: f(t, None))(0.0), order(lambda t: f(t, 1e-12))(0.0)
        np.testing.assert_allclose(adaptive, fixed, rtol=1e-9)
    h = 1e-4
    np.testing.assert_allclose(jax.grad(lambda t: f(t, 1e-12))(0.0), (f(h, None) - f(-h, None)) / (2 * h),
                               rtol=1e-6)
