"""The defaults of every run, sweep and tuning, in one place.

Every entry point (``simulate``, the metrics, ``sweep``, ``tune``, the configuration files
and the ``wormjax`` command) takes its defaults from here, so a value is changed once.

The settling time rule: peaks, RMS and extremes are taken over ``t >= settle_time``. Left
out (None), it is ``min(SETTLE_TIME, SETTLE_FRACTION * t_end)``: 0.5 s for the default
2 s run and a quarter of any run shorter than 2 s, so a short run never fails for a
default it did not choose. A settle time that is given must lie in [0, t_end).

Example:
    >>> from wormjax import _defaults as defaults
    >>> defaults.settle_time(2.0), defaults.settle_time(0.1)
    (0.5, 0.025)
"""

from __future__ import annotations

import math

# Time stepping (s). Halving DT changes every peak amplitude by less than 1 %
# (tests/test_simulation.py::test_default_time_step_is_converged, docs/model.md).
DT = 5e-6
T_END = 2.0
SETTLE_TIME = 0.5
SETTLE_FRACTION = 0.25
GAMMA = 0.5    # Newmark average acceleration: unconditionally stable, second order
BETA = 0.25
# The operating state (a periodic orbit) is computed at this many steps per mesh period
# unless a dt is asked for: a number that does not depend on the worm speed, so that it is
# known under jax.jit with the parameters traced. At the presets' 25 Hz mesh it is T / DT.
STEPS_PER_PERIOD = 8000

# Sweeps: the operating peaks of the wheel's and worm's main rotations, then efficiency
# and stability.
SWEEP_METRICS = ("peak:theta_gy", "peak:theta_wy", "peak:theta_gx", "efficiency", "floquet_radius")

# Design tuning (wormjax.tune): Adam on the bounded log reparametrisation.
TUNE_ITERATIONS = 10
TUNE_LEARNING_RATE = 0.2


def settle_time(t_end: float, settle_time: float | None = None) -> float:
    """The settling time (s) of a run of length t_end (s), by the rule of the module docstring.

    Args:
        t_end: the run's length (s), > 0.
        settle_time: the value asked for (s), or None for the default rule.

    Returns:
        The settling time (s); a given value outside [0, t_end) raises ValueError naming it.
    """
    if settle_time is None:
        return min(SETTLE_TIME, SETTLE_FRACTION * float(t_end))
    value = float(settle_time)
    if not (math.isfinite(value) and 0.0 <= value < float(t_end)):
        raise ValueError(
            f"settle_time must be in [0, t_end) = [0, {float(t_end):g}) s so that something is left "
            f"to reduce, got settle_time = {settle_time!r} s (leave it out for "
            f"min({SETTLE_TIME:g} s, t_end / {1 / SETTLE_FRACTION:g}))")
    return value

# The search for a contact law's operating state (wormjax.steady_state): mesh periods of
# time stepping before shooting where the linear orbit is not the attractor (the bronze
# drive's parametric growth, about 1.05 per period at mu = 0.069, needs about 100 of them
# to reach the flanks' separation from a 1 % nudge), and the longest subharmonic tried.
WARMUP_PERIODS = 300
MAX_ORBIT_PERIODS = 4
