"""Run policies on the true cloth envs: episodes as training sequences, and seeded evaluations.

A *policy* is any callable ``obs -> action`` (m); an optional ``reset()`` is called at each
episode start. :func:`collect_episodes` returns world-frame meshes ``Y`` [T+1, D] and applied
(clipped) controls ``U`` [T, E] per episode, the layout :meth:`agents.ClothModel.fit` takes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

from agents.common import seeding
from agents.control.wrappers import NormalizeAction, mesh_of
from cloth_gym.controls import OscillationPolicy, sample_oscillation_params
from cloth_gym.utils import as_real_array, check_real, show_progress

Policy = Callable[[Any], Any]
MAX_ACTION_NOISE = 1.0
"""Largest exploration noise std (m per control step): ten times the env's default action bound."""


@runtime_checkable
class Resettable(Protocol):
    """A policy with per-episode state: :func:`run_episodes` calls its ``reset()`` at every episode start."""

    def reset(self) -> None: ...


@dataclass
class EpisodeBatch:
    """Episodes run on one env: meshes ``Ys`` [T+1, D], controls ``Us`` [T, E], and per-episode
    ``returns``, ``final_distance`` (m), ``final_speed`` (m/s), ``success``; ``goals`` [n, 2] (m)."""

    Ys: list[np.ndarray] = field(default_factory=list)
    Us: list[np.ndarray] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    final_distance: list[float] = field(default_factory=list)
    final_speed: list[float] = field(default_factory=list)
    success: list[bool] = field(default_factory=list)
    goals: list[np.ndarray] = field(default_factory=list)
    reconstruction_error: list[float] = field(default_factory=list)

    @property
    def n_steps(self) -> int:
        """Environment steps in these episodes."""
        return int(sum(len(U) for U in self.Us))

    def extend(self, other: EpisodeBatch) -> None:
        for name in self.__dataclass_fields__:
            getattr(self, name).extend(getattr(other, name))

    def summary(self) -> dict[str, float]:
        """Means over episodes: return, final distance, final speed, success rate, and steps."""
        return {
            "return": float(np.mean(self.returns)),
            "final_distance": float(np.mean(self.final_distance)),
            "final_speed": float(np.mean(self.final_speed)),
            "success_rate": float(np.mean(self.success)),
            "steps": self.n_steps,
        }


def run_episodes(env: Any, policy: Policy, seeds: Sequence[int], action_noise: float = 0.0,
                 noise_seed: int = 0, goal_offsets: Sequence[Any] | None = None,
                 progress: bool | str = False) -> EpisodeBatch:
    """One episode per seed (``env.reset(seed=s)``) with ``policy``; Gaussian ``action_noise`` (m, std)
    is added to its actions (then clipped by the env). The mesh comes from ``info["mesh"]`` when a
    wrapper provides it, else from the observation. ``goal_offsets`` overrides the seeded goals.

    ``action_noise`` must be a finite std in [0, 1] m; the policy's actions must be real and finite
    (a complex, string or NaN action is a ValueError naming the policy's action, never converted)."""
    check_real(action_noise, "action_noise", f"a finite std in [0, {MAX_ACTION_NOISE:g}] m", minimum=0.0,
               maximum=MAX_ACTION_NOISE)
    rng = np.random.default_rng(noise_seed)
    out = EpisodeBatch()
    high = np.asarray(env.action_space.high, dtype=np.float64)
    D = _mesh_dim(env)
    label = progress if isinstance(progress, str) else "episodes"
    for i, seed in enumerate(tqdm(list(seeds), desc=label, disable=not show_progress(progress), leave=False)):
        options = None if goal_offsets is None else {"goal_offset": goal_offsets[i]}
        obs, info = env.reset(seed=int(seed), options=options)
        if isinstance(policy, Resettable):
            policy.reset()
        meshes, controls, total, recon = [_mesh_from(obs, info, D)], [], 0.0, []
        while True:
            action = as_real_array(policy(obs), "the policy's action", "a finite real action array (m)")
            if action_noise > 0:
                action = action + rng.normal(0.0, action_noise, size=action.shape)
            action = np.clip(action, -high, high)
            obs, reward, terminated, truncated, info = env.step(action.astype(np.float32))
            meshes.append(_mesh_from(obs, info, D))
            controls.append(_meters(env, action))
            total += float(reward)
            if "latent_reconstruction_error" in info:
                recon.append(info["latent_reconstruction_error"])
            if terminated or truncated:
                break
        out.Ys.append(np.stack(meshes))
        out.Us.append(np.stack(controls))
        out.returns.append(total)
        out.final_distance.append(float(info.get("distance", np.nan)))
        out.final_speed.append(float(info.get("speed", np.nan)))
        out.success.append(bool(info.get("is_success", False)))
        out.goals.append(np.asarray(info.get("goal_offset", np.zeros(2)), dtype=np.float64))
        out.reconstruction_error.append(float(np.mean(recon)) if recon else float("nan"))
    return out


def _mesh_dim(env: Any) -> int | None:
    """The mesh dimension D of the base env (its ``mesh_space``); None for an env without one."""
    space = getattr(getattr(env, "unwrapped", env), "mesh_space", None)
    return None if space is None else int(space.shape[0])


def _mesh_from(obs: Any, info: dict[str, Any], D: int | None) -> np.ndarray:
    """The mesh [D] of a step: ``info["mesh"]`` when a wrapper provides it, else from the observation
    (:func:`~agents.control.wrappers.mesh_of`: the first D entries of a flat one)."""
    if "mesh" in info:
        return np.asarray(info["mesh"], dtype=np.float64)
    return mesh_of(obs, D)


def _meters(env: Any, action: np.ndarray) -> np.ndarray:
    """The action in meters as the base env applies it (undoing a NormalizeAction wrapper)."""
    scale: float | np.ndarray = 1.0  # NormalizeAction.scale: [E] m
    current = env
    while isinstance(current, gym.Wrapper):
        if isinstance(current, NormalizeAction):
            scale = current.scale
        current = current.env
    return np.asarray(action, dtype=np.float64) * scale


class OpenLoop:
    """Replays controls ``U`` [T, E] (m), one row per call (the last row after the end); ``reset()`` restarts."""

    def __init__(self, U: Any) -> None:
        self.U, self.t = np.asarray(U, dtype=np.float64), 0
        if self.U.ndim != 2 or len(self.U) == 0:
            raise ValueError(f"U must be a non-empty [T, E] array, got shape {self.U.shape}")

    def reset(self) -> None:
        self.t = 0

    def __call__(self, obs: Any = None) -> np.ndarray:
        u = self.U[min(self.t, len(self.U) - 1)]
        self.t += 1
        return u.astype(np.float32)


def oscillation_policies(n: int, range_deg: float, seed: int, dt: float = 0.05) -> list[OscillationPolicy]:
    """``n`` seeded oscillation-law policies (the paper's data-collection controller)."""
    rng = seeding.oscillation_params_rng(seed)
    return [OscillationPolicy(sample_oscillation_params(rng, range_deg), dt=dt) for _ in range(n)]


def collect_oscillation_episodes(env: Any, n: int, seed: int, range_deg: float = 90.0,
                                 progress: bool | str = False) -> EpisodeBatch:
    """``n`` true-env episodes driven by the paper's oscillation law (one random draw of (γ, f_Y, f_Z) each)."""
    out = EpisodeBatch()
    for i, policy in enumerate(oscillation_policies(n, range_deg, seed)):
        out.extend(run_episodes(env, policy, [seeding.oscillation_episode_seed(seed, i)], progress=False))
    return out
