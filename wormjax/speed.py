"""Speed response: the operating state of the drive against worm speed.

At each worm speed: the steady peak of chosen channels, the dynamic factor
``K_v = max F_n / F_static`` (the largest normal mesh load of the operating state over
the static one, under the same motor torque) and the Floquet radius, with the speeds where
a mode's natural frequency meets a harmonic of the mesh frequency (the resonances of
``wormjax modes``). Speeds where the radius exceeds 1 have no operating state (NaN peaks):
the drive is parametrically unstable there.

Every speed takes the same number of steps per mesh period, set at the lowest speed by
``dt``, so all points run vmapped in one compiled program (:func:`wormjax.sweep.sweep`)
and every speed's step is at most dt.

Example:
    >>> import wormjax
    >>> from wormjax.speed import speed_response
    >>> r = speed_response(wormjax.paper_preset(), [1200.0, 1500.0], dt=4e-5)
    >>> r.rpm.shape, bool(r.dynamic_factor[1] > 1.0)
    ((2,), True)
"""

from __future__ import annotations

import dataclasses

import numpy as np

from wormjax import defaults as _defaults
from wormjax import modal as _modal
from wormjax import model as _model
from wormjax import sweep as _sweep
from wormjax.params import RPM

__all__ = ["SpeedResponse", "resonances", "speed_response"]

DEFAULT_CHANNELS = ("theta_gy", "theta_wy", "theta_gx")


@dataclasses.dataclass(frozen=True)
class SpeedResponse:
    """The result of :func:`speed_response` (numpy arrays, one entry per speed).

    rpm: worm speeds (rpm). peaks: channel -> steady peak (unit of the channel; NaN where
    unstable). max_mesh_force: largest normal load F_n of the period (N).
    static_mesh_force: F_n of the static equilibrium (N). dynamic_factor: K_v.
    floquet_radius: per speed. resonances: list of dicts (mode, frequency Hz, harmonic,
    resonant_rpm) inside the speed range. settings: how it was computed.
    """

    rpm: np.ndarray
    peaks: dict
    max_mesh_force: np.ndarray
    static_mesh_force: float
    dynamic_factor: np.ndarray
    floquet_radius: np.ndarray
    resonances: list
    settings: dict

    @property
    def unstable(self) -> np.ndarray:
        """True at the speeds with no operating state (Floquet radius > 1)."""
        return self.floquet_radius > 1.0

    def rows(self) -> list[dict]:
        """One dict per speed, for a CSV."""
        out = []
        for i, rpm in enumerate(self.rpm):
            row = dict(rpm=float(rpm))
            row.update({f"peak:{c}": float(v[i]) for c, v in self.peaks.items()})
            row.update(max_mesh_force=float(self.max_mesh_force[i]), dynamic_factor=float(self.dynamic_factor[i]),
                       floquet_radius=float(self.floquet_radius[i]))
            out.append(row)
        return out


def resonances(params, rpm_min: float = 0.0, rpm_max: float = float("inf"), *, harmonics: int = 4,
               formulation: str = "consistent") -> list[dict]:
    """Worm speeds (rpm) in [rpm_min, rpm_max] where an elastic natural frequency of the
    mean-stiffness drive equals k times the mesh frequency, k = 1 .. harmonics, by speed.

    Modes are numbered as in every output of ``wormjax modes``: 0 is the rigid rotation,
    1, 2, ... the elastic modes by increasing frequency.

    Returns:
        A list of dicts: mode, frequency (Hz), harmonic, resonant_rpm.
    """
    state = _modal.modes(params, formulation).states["mean"]
    per_rpm = float(_model.mesh_frequency(params)) / (float(params.worm_speed) / RPM)
    elastic = sorted(float(f) for i, f in enumerate(state.frequencies) if i not in state.rigid and np.isfinite(f))
    out = []
    for number, f in enumerate(elastic, start=1):
        for k in range(1, harmonics + 1):
            rpm = f / (k * per_rpm)
            if rpm_min <= rpm <= rpm_max:
                out.append(dict(mode=number, frequency=f, harmonic=k, resonant_rpm=rpm))
    return sorted(out, key=lambda r: r["resonant_rpm"])


def speed_response(params, rpm, *, channels=DEFAULT_CHANNELS, dt: float = _defaults.DT,
                   formulation: str = "consistent", harmonics: int = 4, batch_size: int | None = None,
                   shard: bool = True, progress=None) -> SpeedResponse:
    """The operating state of the drive at each worm speed.

    Args:
        params: a :class:`wormjax.Params`; its motor torque is kept at every speed.
        rpm: worm speeds (rpm), > 0.
        channels: DOF or channel names whose steady peaks are kept.
        dt: the step at the lowest speed (s); every speed takes the same steps per period.
        formulation: mesh formulation. harmonics: mesh-frequency harmonics of the resonances.
        batch_size, shard, progress: as :func:`wormjax.sweep.sweep`.

    Returns:
        A :class:`SpeedResponse`.
    """
    rpm = np.asarray(rpm, dtype=np.float64).reshape(-1)
    if rpm.size == 0 or not np.all(np.isfinite(rpm)) or np.any(rpm <= 0.0):
        raise ValueError(f"rpm must be finite speeds > 0, got {rpm.tolist()}")
    channels = (channels,) if isinstance(channels, str) else tuple(channels)
    names = tuple(f"peak:{c}" for c in channels) + ("max_mesh_force", "floquet_radius")
    base = params.replace(worm_speed=float(rpm.min()) * RPM)   # fixes the steps per period
    result = _sweep.sweep(base, {"worm_speed": list(rpm * RPM)}, mode="zip", metrics=names, response="steady",
                          dt=dt, formulation=formulation, batch_size=batch_size, shard=shard, progress=progress)
    assembly = _model.assemble(params, formulation)
    static = _model.static_equilibrium(assembly)
    static_force = float(assembly.mean_fluctuation * assembly.pair_stiffness
                         * (assembly.deflection_vector @ static))
    max_force = np.asarray(result.metrics["max_mesh_force"])
    return SpeedResponse(
        rpm=rpm, peaks={c: np.asarray(result.metrics[f"peak:{c}"]) for c in channels},
        max_mesh_force=max_force, static_mesh_force=static_force, dynamic_factor=max_force / static_force,
        floquet_radius=np.asarray(result.metrics["floquet_radius"]),
        resonances=resonances(params, float(rpm.min()), float(rpm.max()), harmonics=harmonics,
                              formulation=formulation),
        settings=dict(result.settings, formulation=formulation, harmonics=harmonics),
    )
