"""Small dense solves written in JAX itself.

The drive's matrices are 14 x 14 (15 x 15 bordered). ``jnp.linalg.solve`` sends them to
LAPACK on the CPU. jaxlib 0.10's batched LAPACK kernels split a large batch into chunks on
XLA's intra-op thread pool and block their own thread until the chunks are done, while
XLA runs independent operations of a program on threads of that same pool: when as many
batched calls start at once as the pool has threads (the independent solves of a vmapped
sweep's set-up, on one device or two), no thread is left for the chunks and the program
waits for ever. ``python benchmarks/lapack_deadlock.py`` reproduces it with jax 0.10.2 on
2 cores and tries XLA's switches: ``--xla_cpu_multi_thread_eigen=false``, asynchronous
dispatch off and single-threaded BLAS do not help; one thread per process (taskset) and
``--xla_cpu_enable_concurrency_optimized_scheduler=false`` avoided it in that script, as
does a batch of one (``lax.map``), none of them a guarantee for every program. Gauss-Jordan
elimination with partial pivoting as a ``fori_loop`` needs no custom call, vmaps and
differentiates like any JAX code, and costs nothing next to a time integration. A
singular matrix gives non-finite values (a zero pivot), never a plausible answer.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


def _eliminate(A, B):
    """Gauss-Jordan elimination with partial pivoting of [A | B], B (n, k): returns X."""
    n = A.shape[0]
    rows = jnp.arange(n)

    def eliminate(j, T):
        # the largest remaining entry of column j becomes the pivot
        p = jnp.argmax(jnp.where(rows >= j, jnp.abs(T[:, j]), -1.0))
        T = T.at[jnp.stack([j, p])].set(T[jnp.stack([p, j])])
        pivot_row = T[j] / T[j, j]
        factors = T[:, j].at[j].set(0.0)
        return (T - factors[:, None] * pivot_row[None, :]).at[j].set(pivot_row)

    T = jax.lax.fori_loop(0, n, eliminate, jnp.concatenate([A, B], axis=1))
    return T[:, n:]


@jax.jit
def solve(A, B):
    """Solve A X = B for square A (n, n) and B (n,) or (n, k), by Gauss-Jordan elimination
    with partial pivoting.

    Differentiated implicitly (``jax.lax.custom_linear_solve``): forward and reverse mode
    solve with A or A^T again instead of going through the elimination steps.

    Example:
        >>> import jax.numpy as jnp
        >>> from wormjax._linalg import solve
        >>> solve(jnp.array([[0.0, 2.0], [4.0, 0.0]]), jnp.array([2.0, 8.0])).tolist()
        [2.0, 1.0]
    """
    A = jnp.asarray(A)
    B = jnp.asarray(B)
    vector = B.ndim == 1  # shapes are static under jit
    if vector:
        B = B[:, None]
    X = jax.lax.custom_linear_solve(
        lambda X: A @ X, B,
        solve=lambda _, rhs: _eliminate(jax.lax.stop_gradient(A), rhs),
        transpose_solve=lambda _, rhs: _eliminate(jax.lax.stop_gradient(A).T, rhs))
    return X[:, 0] if vector else X


# Newton-Schulz takes over from Denman-Beavers once ||I - Z Y||_F is below this (it
# converges quadratically where the spectral radius of I - Z Y is below 1).
_SCHULZ_START = 0.5


def _denman_beavers(Y, Z):
    """One Denman-Beavers step with norm scaling; both inverses in one elimination (half the
    serial steps of two)."""
    eye = jnp.eye(Y.shape[0], dtype=Y.dtype)
    Y_inv, Z_inv = jax.vmap(lambda X: solve(X, eye))(jnp.stack([Y, Z]))
    scale = (jnp.linalg.norm(Y_inv) * jnp.linalg.norm(Z_inv)
             / (jnp.linalg.norm(Y) * jnp.linalg.norm(Z))) ** 0.25
    return 0.5 * (scale * Y + Z_inv / scale), 0.5 * (scale * Z + Y_inv / scale)


def _sqrtm_fixed(A, iterations: int):
    Y, _ = jax.lax.fori_loop(0, iterations, lambda _, c: _denman_beavers(*c), (A, jnp.eye(A.shape[0], dtype=A.dtype)))
    return Y


@functools.partial(jax.custom_jvp, nondiff_argnums=(1, 2))
def _sqrtm_to_tolerance(A, iterations: int, tol: float):
    eye = jnp.eye(A.shape[0], dtype=A.dtype)

    def far(carry):
        k, Y, Z = carry
        return (k < iterations) & (jnp.linalg.norm(eye - Z @ Y) > _SCHULZ_START)

    _, Y, Z = jax.lax.while_loop(far, lambda c: (c[0] + 1, *_denman_beavers(c[1], c[2])), (0, A, eye))

    def unsettled(carry):
        k, _, _, change = carry
        return (k < iterations) & (change > tol)

    def newton_schulz(carry):
        k, Y, Z, _ = carry
        T = 1.5 * eye - 0.5 * Z @ Y
        Y_next = Y @ T
        return k + 1, Y_next, T @ Z, jnp.linalg.norm(Y_next - Y) / jnp.linalg.norm(Y_next)

    _, Y, _, _ = jax.lax.while_loop(unsettled, newton_schulz, (0, Y, Z, jnp.asarray(jnp.inf, A.dtype)))
    return Y


@_sqrtm_to_tolerance.defjvp
def _sqrtm_to_tolerance_jvp(iterations, tol, primals, tangents):
    # Derivatives, of any order and mode, are those of the fixed count (a loop JAX transposes).
    return jax.jvp(lambda A: _sqrtm_fixed(A, iterations), primals, tangents)


@functools.partial(jax.jit, static_argnames=("iterations", "tol"))
def sqrtm(A, *, iterations: int = 20, tol: float | None = None):
    """Principal square root of a matrix with no eigenvalue on the closed negative real
    axis, by the Denman-Beavers iteration with norm scaling (Y -> A^1/2, Z -> A^-1/2).

    Args:
        A: (n, n).
        iterations: the number of steps (20 reach round-off for condition numbers up to
            ~1e10); with ``tol``, the most of each phase.
        tol: None: exactly ``iterations`` steps. A number: Denman-Beavers until
            ``||I - Z Y||_F <= 1/2``, then the coupled Newton-Schulz iteration (products
            only, no inverse) until a step changes the root by at most tol relative
            (Frobenius norm): the value for fewer eliminations; its derivatives are those
            of the fixed count.

    Returns:
        (n, n) the root; vmaps and differentiates in every mode either way.

    Example:
        >>> import jax.numpy as jnp
        >>> from wormjax._linalg import sqrtm
        >>> [round(float(x), 12) for x in jnp.diag(sqrtm(jnp.diag(jnp.array([4.0, 9.0]))))]
        [2.0, 3.0]
    """
    if tol is None:
        return _sqrtm_fixed(A, iterations)
    return _sqrtm_to_tolerance(A, iterations, tol)
