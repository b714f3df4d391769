"""wormjax: a differentiable simulator of worm gear drive dynamics in JAX.

Importing wormjax turns on JAX's float64 mode (``jax_enable_x64``): every array the
package makes is float64, and the model's stiffness ratios (1e8 N/m beside 1e-3 kg m^2)
need it. Code that imported jax before wormjax keeps working; arrays it made in float32
before the import stay float32, and wormjax refuses them where it receives them.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from wormjax import fluctuation, system  # noqa: E402

__all__ = ["fluctuation", "system"]
