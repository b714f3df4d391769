"""wormjax: a differentiable simulator of worm gear drive dynamics in JAX.

This namespace is the public API (``wormjax.__all__``): parameters and presets, the drive's
matrices, the run from rest (:func:`simulate`) and the operating state
(:func:`steady_state`), their metrics, sweeps, tuning, speed responses and calibration to
measurements. The
subpackages behind it (``wormjax._model``, ``_integrate``, ``_periodic``, ``_response``,
``_design``, ``_app``) are internal (docs/packages.md).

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

# The public API: everything a user reaches is here; the modules behind it are internal.
from wormjax._model.contact import LAWS as CONTACT_LAWS  # noqa: E402
from wormjax._model.fluctuation import Constant, Harmonic, Rectangular, Smoothed, Table  # noqa: E402
from wormjax._model.geometry import check as check_geometry  # noqa: E402
from wormjax._model.mesh import DOF_NAMES  # noqa: E402
from wormjax._design.metrics import metrics, peak_amplitude, rms_amplitude  # noqa: E402
from wormjax._model.modal import Modes, modes  # noqa: E402
from wormjax._model.assembly import (  # noqa: E402
    Assembly,
    assemble,
    back_driving_efficiency,
    efficiency,
    load_report,
    mesh_fluctuation,
    self_locking_friction,
    static_equilibrium,
)
from wormjax._integrate.adjoints import CheckpointAdjoint, DirectAdjoint  # noqa: E402
from wormjax._model.params import Params  # noqa: E402
from wormjax._model.presets import consistent_preset, paper_preset, preset  # noqa: E402
from wormjax._response.drive import CHANNEL_UNITS, DriveResponse, channel_names
from wormjax._response.steady_state import floquet_radius, steady_state
from wormjax._response.simulation import simulate  # noqa: E402
from wormjax._design.speed import ContactSpeedResponse, SpeedResponse, contact_speed_response, speed_response  # noqa: E402
from wormjax._design.sweep import SweepResult, sweep, sweep_gradients  # noqa: E402
from wormjax._design.tune import RobustObjective, TuneResult, tune  # noqa: E402
from wormjax._design.sensitivity import SensitivityResult, global_sensitivity  # noqa: E402
from wormjax._design.measurements import MeasuredFrequencies, MeasuredHistory, MeasuredSpeedPeaks  # noqa: E402
from wormjax._design.calibrate import CalibrationResult, calibrate  # noqa: E402
from wormjax._app.measurement_files import load_measurements  # noqa: E402
from wormjax._design.devices import use_cpu_devices  # noqa: E402
from wormjax._cache import use_compilation_cache  # noqa: E402
from wormjax._files import open_npz_member  # noqa: E402

__all__ = [
    "__version__",
    # parameters and presets
    "Params", "paper_preset", "consistent_preset", "preset", "check_geometry",
    "Rectangular", "Smoothed", "Harmonic", "Table", "Constant",
    # the drive's matrices and statics
    "Assembly", "assemble", "static_equilibrium", "efficiency", "back_driving_efficiency",
    "self_locking_friction", "load_report", "mesh_fluctuation", "DOF_NAMES", "CONTACT_LAWS",
    # responses
    "simulate", "steady_state", "DriveResponse", "channel_names", "CHANNEL_UNITS",
    "CheckpointAdjoint", "DirectAdjoint",
    # analysis and metrics
    "modes", "Modes", "floquet_radius", "peak_amplitude", "rms_amplitude", "metrics",
    # design
    "sweep", "sweep_gradients", "SweepResult", "tune", "TuneResult", "RobustObjective",
    "global_sensitivity", "SensitivityResult",
    "speed_response", "SpeedResponse", "contact_speed_response", "ContactSpeedResponse",
    # calibration to measurements
    "calibrate", "CalibrationResult", "MeasuredHistory", "MeasuredFrequencies", "MeasuredSpeedPeaks",
    "load_measurements",
    # machines and files
    "use_cpu_devices", "use_compilation_cache", "open_npz_member",
]
