"""The paper's oscillation law for the held edge, as a reusable open-loop policy.

Sign convention (matches the authors' released data): at control step t (time
``t * dt`` seconds, t = 0 for the first action)

    u_t = A · [cos γ · cos(2π f_Y t dt),  sin γ · cos(2π f_Z t dt)]   (ΔY, ΔZ in meters)

so u_0 = A·(cos γ, sin γ): γ is the inclination of the first step w.r.t. +Y, positive
towards +Z. γ ~ U[−R/2, R/2], f_Y, f_Z ~ U[0.3, 0.6] Hz.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cloth_gym.utils import as_real_array, check_int, check_real

DEFAULT_AMPLITUDE = 0.1  # m per 20 Hz control step (released data and Table 1 scale)
DEFAULT_FREQUENCY_RANGE = (0.3, 0.6)  # Hz


@dataclass(frozen=True)
class OscillationParams:
    """One draw of the oscillation law: inclination γ [rad], frequencies f_Y, f_Z [Hz].

    γ must be a finite angle, f_Y and f_Z finite frequencies >= 0 Hz (ValueError naming the field).
    """

    gamma: float
    f_y: float
    f_z: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "gamma", check_real(self.gamma, "gamma", "a finite angle in radians"))
        for name in ("f_y", "f_z"):
            value = check_real(getattr(self, name), name, "a finite frequency >= 0 Hz", minimum=0.0)
            object.__setattr__(self, name, value)

    def as_array(self) -> np.ndarray:
        """[3] array (γ, f_Y, f_Z)."""
        return np.array([self.gamma, self.f_y, self.f_z], dtype=np.float64)


def sample_oscillation_params(
    rng: np.random.Generator,
    range_deg: float,
    frequency_range: tuple[float, float] = DEFAULT_FREQUENCY_RANGE,
) -> OscillationParams:
    """Draw γ ~ U[−R/2, R/2] (R in degrees) and f_Y, f_Z ~ U[frequency_range] Hz."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator (e.g. np.random.default_rng(seed)), got {type(rng).__name__}")
    range_deg = check_real(range_deg, "range_deg", "a finite angle >= 0 degrees", minimum=0.0)
    lo, hi = check_frequency_range(frequency_range)
    half = np.deg2rad(range_deg) / 2.0
    gamma = rng.uniform(-half, half)
    f_y, f_z = rng.uniform(lo, hi, size=2)
    return OscillationParams(float(gamma), float(f_y), float(f_z))


def check_frequency_range(frequency_range: Any) -> tuple[float, float]:
    """(low, high) Hz with 0 < low <= high, both finite; ValueError naming ``frequency_range``."""
    form = "two finite frequencies (low, high) in Hz with 0 < low <= high"
    pair = as_real_array(frequency_range, "frequency_range", form)
    if pair.shape != (2,) or not 0 < pair[0] <= pair[1]:
        raise ValueError(f"frequency_range must be {form}, got {frequency_range!r}")
    return float(pair[0]), float(pair[1])


def oscillation_controls(
    params: OscillationParams,
    n_steps: int,
    dt: float = 0.05,
    amplitude: float = DEFAULT_AMPLITUDE,
) -> np.ndarray:
    """Controls U [n_steps, 2] = (ΔY, ΔZ) per control step, meters, for ``params``.

    ``n_steps`` integer >= 0, ``dt`` finite > 0 s, ``amplitude`` A finite >= 0 m per step.
    """
    _check_params(params)
    n_steps = check_int(n_steps, "n_steps", minimum=0)
    dt = check_real(dt, "dt", "a finite control period > 0 s", minimum=0.0, strict=True)
    amplitude = check_real(amplitude, "amplitude", "a finite amplitude >= 0 m per control step", minimum=0.0)
    return _controls_at(params, np.arange(n_steps, dtype=np.float64) * dt, amplitude)


def _check_params(params: Any) -> None:
    if not isinstance(params, OscillationParams):
        raise TypeError(f"params must be an OscillationParams, got {type(params).__name__}")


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
        _check_params(params)
        if isinstance(action_dim, bool) or action_dim not in (2, 3):
            raise ValueError(f"action_dim must be 2 (ΔY, ΔZ) or 3 (ΔX, ΔY, ΔZ), got {action_dim!r}")
        dt = check_real(dt, "dt", "a finite control period > 0 s", minimum=0.0, strict=True)
        amplitude = check_real(amplitude, "amplitude", "a finite amplitude >= 0 m per control step", minimum=0.0)
        self.params, self.dt, self.amplitude, self.action_dim = params, dt, amplitude, int(action_dim)
        self._t = 0

    def reset(self) -> None:
        self._t = 0

    def __call__(self, obs: object = None) -> np.ndarray:
        du = _controls_at(self.params, np.array([self._t * self.dt]), self.amplitude)[0]
        self._t += 1
        if self.action_dim == 3:
            du = np.concatenate([[0.0], du])
        return du.astype(np.float32)
