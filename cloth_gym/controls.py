"""The paper's oscillation law for the held edge, as a reusable open-loop policy.

Sign convention (matches the authors' released data): at control step t (time
``t * dt`` seconds, t = 0 for the first action)

    u_t = A · [cos γ · cos(2π f_Y t dt),  sin γ · cos(2π f_Z t dt)]   (ΔY, ΔZ in meters)

so u_0 = A·(cos γ, sin γ): γ is the inclination of the first step w.r.t. +Y, positive
towards +Z. γ ~ U[−R/2, R/2], f_Y, f_Z ~ U[0.3, 0.6] Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEFAULT_AMPLITUDE = 0.1  # m per 20 Hz control step (released data and Table 1 scale)
DEFAULT_FREQUENCY_RANGE = (0.3, 0.6)  # Hz


@dataclass(frozen=True)
class OscillationParams:
    """One draw of the oscillation law: inclination γ [rad], frequencies f_Y, f_Z [Hz]."""

    gamma: float
    f_y: float
    f_z: float

    def as_array(self) -> np.ndarray:
        """[3] array (γ, f_Y, f_Z)."""
        return np.array([self.gamma, self.f_y, self.f_z], dtype=np.float64)


def sample_oscillation_params(
    rng: np.random.Generator,
    range_deg: float,
    frequency_range: tuple[float, float] = DEFAULT_FREQUENCY_RANGE,
) -> OscillationParams:
    """Draw γ ~ U[−R/2, R/2] (R in degrees) and f_Y, f_Z ~ U[frequency_range] Hz."""
    if not np.isfinite(range_deg) or range_deg < 0:
        raise ValueError(f"range_deg must be a finite angle >= 0 degrees, got {range_deg!r}")
    lo, hi = frequency_range
    if not (0 < lo <= hi):
        raise ValueError(f"frequency_range must satisfy 0 < low <= high, got {frequency_range!r}")
    half = np.deg2rad(range_deg) / 2.0
    gamma = rng.uniform(-half, half)
    f_y, f_z = rng.uniform(lo, hi, size=2)
    return OscillationParams(float(gamma), float(f_y), float(f_z))


def oscillation_controls(
    params: OscillationParams,
    n_steps: int,
    dt: float = 0.05,
    amplitude: float = DEFAULT_AMPLITUDE,
) -> np.ndarray:
    """Controls U [n_steps, 2] = (ΔY, ΔZ) per control step, meters, for ``params``."""
    if n_steps < 0:
        raise ValueError(f"n_steps must be >= 0, got {n_steps}")
    if dt <= 0:
        raise ValueError(f"dt must be > 0 seconds, got {dt}")
    return _controls_at(params, np.arange(n_steps, dtype=np.float64) * dt, amplitude)


def _controls_at(params: OscillationParams, t: np.ndarray, amplitude: float) -> np.ndarray:
    """(ΔY, ΔZ) [len(t), 2] at times ``t`` [s]."""
    du_y = amplitude * np.cos(params.gamma) * np.cos(2 * np.pi * params.f_y * t)
    du_z = amplitude * np.sin(params.gamma) * np.cos(2 * np.pi * params.f_z * t)
    return np.stack([du_y, du_z], axis=1)


class OscillationPolicy:
    """Open-loop policy emitting the oscillation law step by step (E = 2, or E = 3 with ΔX = 0).

    ``policy(obs)`` ignores ``obs`` and returns the next action; ``reset()`` restarts time.
    """

    def __init__(
        self,
        params: OscillationParams,
        dt: float = 0.05,
        amplitude: float = DEFAULT_AMPLITUDE,
        action_dim: int = 2,
    ) -> None:
        if action_dim not in (2, 3):
            raise ValueError(f"action_dim must be 2 (ΔY, ΔZ) or 3 (ΔX, ΔY, ΔZ), got {action_dim}")
        self.params, self.dt, self.amplitude, self.action_dim = params, dt, amplitude, action_dim
        self._t = 0

    def reset(self) -> None:
        self._t = 0

    def __call__(self, obs: object = None) -> np.ndarray:
        du = _controls_at(self.params, np.array([self._t * self.dt]), self.amplitude)[0]
        self._t += 1
        if self.action_dim == 3:
            du = np.concatenate([[0.0], du])
        return du.astype(np.float32)
