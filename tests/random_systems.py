"""A random n-DOF system for the integrator's tests: modes 1..10 Hz and a rank-one mesh
stiffness, 5 Hz mesh frequency (100 steps a period at dt = 2e-3 s; a rectangular f of
contact ratio 1.6 has stretches of 60 and 40 steps), with an optional contact law."""

import jax.numpy as jnp
import numpy as np

import wormjax._model.system
from wormjax._model import contact


def random_system(shape, *, law=None, n=4, seed=3):
    """The system under the fluctuation ``shape``, with the contact law ``law`` (None: the
    linear mesh) whose back flank mirrors the drive flank across a clearance of 0.02."""
    rng = np.random.default_rng(seed)
    masses = rng.uniform(0.5, 2.0, n)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    root = np.diag(np.sqrt(masses))
    Kc = root @ Q @ np.diag((2.0 * np.pi * np.linspace(1.0, 10.0, n)) ** 2) @ Q.T @ root
    Kc = 0.5 * (Kc + Kc.T)
    w = rng.standard_normal(n) / 3.0
    M = np.diag(masses)
    law_obj = None
    if law is not None:
        law_obj = contact.Contact(damping=jnp.asarray(0.01), back_force=-400.0 * jnp.asarray(w),
                                  back_deflection=-jnp.asarray(w), clearance=jnp.asarray(0.02), law=law)
    return wormjax._model.system.from_matrices(M, 0.2 * M + 1e-4 * Kc, Kc, 400.0 * np.outer(w, w),
                                               10.0 * rng.standard_normal(n), shape, mesh_frequency=5.0,
                                               contact=law_obj)
