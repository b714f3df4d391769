"""wormjax: a differentiable simulator of worm gear drive dynamics in JAX.

Importing wormjax turns on JAX's float64 mode (``jax_enable_x64``): every array the
package makes is float64, and the model's stiffness ratios (1e8 N/m beside 1e-3 kg m^2)
need it. Arrays made in float32 before the import stay float32; wormjax converts what it
receives to float64 and never casts down.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)


def _version() -> str:
    """The installed distribution's version, else the one in the checkout's pyproject.toml."""
    from importlib import metadata
    from pathlib import Path

    try:
        return metadata.version("wormjax")
    except metadata.PackageNotFoundError:
        pass
    try:
        import tomllib

        with open(Path(__file__).resolve().parent.parent / "pyproject.toml", "rb") as f:
            return str(tomllib.load(f)["project"]["version"])
    except (OSError, KeyError, ValueError):
        return "unknown"


__version__ = _version()

from wormjax import fluctuation, mesh, system  # noqa: E402
from wormjax.geometry import check as check_geometry  # noqa: E402
from wormjax.mesh import DOF_NAMES  # noqa: E402
from wormjax.metrics import peak_amplitude  # noqa: E402
from wormjax.modal import modes  # noqa: E402
from wormjax.model import (  # noqa: E402
    Assembly,
    assemble,
    back_driving_efficiency,
    efficiency,
    load_report,
    mesh_fluctuation,
    self_locking_friction,
    static_equilibrium,
)
from wormjax.params import Params  # noqa: E402
from wormjax.presets import consistent_preset, paper_preset, preset  # noqa: E402
from wormjax.simulation import DriveResponse, floquet_radius, simulate, steady_state  # noqa: E402

__all__ = [
    "__version__", "Assembly", "DOF_NAMES", "DriveResponse", "floquet_radius", "simulate", "Params", "assemble", "back_driving_efficiency", "check_geometry",
    "consistent_preset", "efficiency", "fluctuation", "load_report", "mesh", "mesh_fluctuation", "modes",
    "paper_preset", "peak_amplitude", "preset", "self_locking_friction", "static_equilibrium", "steady_state", "system",
]
