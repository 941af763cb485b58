"""Reference controllers: the scripted min-jerk transport and a seeded random policy.

Policies here map a *latent observation* ``[x (d) | ee (3) | goal features (k)]`` (see
:mod:`agents.control.surrogate`) to an action in meters, so they run unchanged on the surrogate and on
the true env through :class:`agents.control.wrappers.LatentObservationWrapper`; the min-jerk
controller also gives its open-loop plan for the raw true env (:meth:`MinJerkController.plan`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agents.control.surrogate import LatentLayout
from cloth_gym.envs import DEFAULT_MAX_DELTA

MIN_JERK_PEAK = 1.875  # peak of d/ds (10 s³ − 15 s⁴ + 6 s⁵): the profile's top speed per unit distance


def min_jerk_positions(offset: np.ndarray, move_steps: int, n_steps: int) -> np.ndarray:
    """Held-edge displacement [n_steps + 1, len(offset)] (m) of a min-jerk move by ``offset`` in
    ``move_steps`` control steps, then held: p(s) = offset · (10 s³ − 15 s⁴ + 6 s⁵), s = t / move_steps."""
    if move_steps < 1 or n_steps < 0:
        raise ValueError(f"move_steps must be >= 1 and n_steps >= 0, got {move_steps}, {n_steps}")
    s = np.clip(np.arange(n_steps + 1) / move_steps, 0.0, 1.0)
    profile = 10 * s**3 - 15 * s**4 + 6 * s**5
    return profile[:, None] * np.asarray(offset, dtype=np.float64)[None]


class MinJerkController:
    """Scripted smooth transport: a min-jerk move of the held edge to the goal, then hold still.

    Args:
        episode_steps: episode length (control steps), e.g. ``task.episode_steps``.
        move_fraction: the move lasts ``round(move_fraction · episode_steps)`` steps, lengthened
            if needed so that its peak speed stays within ``max_delta`` per step.
        max_delta: action bound, m per step.
        latent_dim: d of the latent observations :meth:`__call__` reads.
        ee0: [3] initial held-edge position, m (the goal offset is relative to it).

    ``policy(obs)`` is closed loop on the held edge: it steps towards the planned position of the
    next step from the observed ``ee`` (step index from the observation's clock, or counted since
    :meth:`reset`); ``policy.plan(offset)`` is the open-loop controls [T, 2].
    """

    def __init__(self, episode_steps: int, move_fraction: float = 0.5, max_delta: float = DEFAULT_MAX_DELTA,
                 latent_dim: int = 0, ee0: Any = (0.0, 0.0, 1.5)) -> None:
        if not (0 < move_fraction <= 1):
            raise ValueError(f"move_fraction must be in (0, 1], got {move_fraction!r}")
        if episode_steps < 1:
            raise ValueError(f"episode_steps must be >= 1, got {episode_steps!r}")
        self.episode_steps, self.move_fraction, self.max_delta = int(episode_steps), float(move_fraction), float(max_delta)
        self.latent_dim = int(latent_dim)
        self.ee0 = np.asarray(ee0, dtype=np.float64)
        self._t = 0

    def reset(self) -> None:
        """Restart the step counter (used when the observation has no clock)."""
        self._t = 0

    def move_steps(self, offset: np.ndarray) -> int:
        """Duration of the move (control steps) for ``offset`` [2] (m)."""
        shortest = math.ceil(MIN_JERK_PEAK * float(np.max(np.abs(offset))) / self.max_delta - 1e-9)
        return max(1, round(self.move_fraction * self.episode_steps), shortest)

    def plan(self, offset: Any) -> np.ndarray:
        """Open-loop controls [episode_steps, 2] = (ΔY, ΔZ) per step, m."""
        offset = np.asarray(offset, dtype=np.float64)
        positions = min_jerk_positions(offset, self.move_steps(offset), self.episode_steps)
        return np.clip(np.diff(positions, axis=0), -self.max_delta, self.max_delta)

    def __call__(self, obs: Any) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        layout = LatentLayout.of_size(self.latent_dim, obs.shape[0])
        ee, offset = obs[layout.ee], obs[layout.goal_offset]
        if layout.k > 2:  # deadline task: the observation carries the fraction of the episode left
            t = int(round(self.episode_steps * (1.0 - obs[layout.time_left])))
        else:  # transport: count calls since reset()
            t = self._t
        self._t = t + 1
        positions = min_jerk_positions(offset, self.move_steps(offset), self.episode_steps + 1)
        target = self.ee0[1:] + positions[min(t + 1, self.episode_steps)]
        return np.clip(target - ee[1:], -self.max_delta, self.max_delta).astype(np.float32)


class RandomPolicy:
    """Uniform random actions in ``±max_delta`` (m), seeded; ignores the observation."""

    def __init__(self, action_dim: int = 2, max_delta: float = DEFAULT_MAX_DELTA, seed: int | None = 0) -> None:
        self.action_dim, self.max_delta = int(action_dim), float(max_delta)
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: Any = None) -> np.ndarray:
        return self.rng.uniform(-self.max_delta, self.max_delta, size=self.action_dim).astype(np.float32)
