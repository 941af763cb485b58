"""Wrappers that let one policy run on the surrogate and on the true cloth env unchanged.

- :class:`LatentObservationWrapper`: the true env (``ClothTransport-v0`` or
  ``ClothDeadlineTransport-v1``) seen through the latent observation layout of
  :class:`agents.surrogate.CGPDMSurrogateEnv`, ``[x (d) | ee (3) | goal features (k)]`` float32.
  x is *filtered*: at reset the model's initial latent is the prior; after each action the
  previous estimate is pushed through the model's dynamics, ``(x_prior, v) = dynamics(x, u)``,
  and the observed mesh is encoded with that prior (``encode(mesh, ee, x_prior, prior_var=v)``):
  a MAP filter, not a fresh search per step. ``info["latent_reconstruction_error"]`` is the
  mean node distance (m) between the observed mesh and ``decode(x, ee)``.
- :class:`NormalizeAction`: actions in [−1, 1] ↔ meters (``a · max_delta``), for SB3, on either env.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from agents.surrogate import check_task, latent_observation_space, load_model
from cloth_gym.tasks import mean_node_distance


def _mesh_of(obs: Any, D: int) -> np.ndarray:
    """The flat mesh [D] from a true env's observation (Dict ``observation`` or the first D entries)."""
    if isinstance(obs, dict):
        return np.asarray(obs["observation"], dtype=np.float64)
    return np.asarray(obs, dtype=np.float64)[:D]


class LatentObservationWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Latent observations for a true cloth env (see the module docstring).

    Args:
        env: a ``ClothTransportEnv`` / ``ClothDeadlineTransportEnv`` (possibly wrapped, e.g. by ``gym.make``).
        model: fitted :class:`agents.ClothModel` (or a path); same control dimension as the env.
        min_prior_var: lower bound of the dynamics prior's variance (latent units²) so that the
            filter keeps following the observations when the model is over-confident.
        encode_kwargs: extra arguments of ``model.encode``; default ``{"max_iter": 10}``: warm-started
            from the dynamics prior, 10 BFGS iterations give the same reconstruction error as 100
            (5.2 mm on min-jerk episodes of the deadline task) at 0.07 instead of 0.30 s per step.
    """

    def __init__(self, env: gym.Env, model: Any, min_prior_var: float = 1e-4,
                 encode_kwargs: dict[str, Any] | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, model=model, min_prior_var=min_prior_var,
                                                 encode_kwargs=encode_kwargs)
        gym.Wrapper.__init__(self, env)
        self.model = load_model(model)
        base = env.unwrapped
        self.task = check_task(getattr(base, "task", None))
        E = int(self.model.control_dim)
        if env.action_space.shape != (E,):
            raise ValueError(f"env actions {env.action_space.shape} do not match the model's control dimension {E}")
        if not (np.isfinite(min_prior_var) and min_prior_var > 0):
            raise ValueError(f"min_prior_var must be a finite variance > 0, got {min_prior_var!r}")
        self.min_prior_var = float(min_prior_var)
        self.encode_kwargs = {"max_iter": 10, **(encode_kwargs or {})}
        self.max_delta = float(env.action_space.high[0])
        self.episode_steps = int(base.episode_steps)
        self.observation_space = latent_observation_space(
            self.model.latent_dim, self.task, np.asarray(self.model.ee0), E, self.max_delta, self.episode_steps)
        self.D = int(self.model.observation_dim)
        self.x = np.asarray(self.model.x0, dtype=np.float64)
        self.ee = np.asarray(self.model.ee0, dtype=np.float64)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        x0 = np.asarray(self.model.x0, dtype=np.float64)[None]
        return self._filter(obs, info, x0, np.full_like(x0, self.min_prior_var))

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        u = np.clip(np.asarray(action, dtype=np.float64), -self.max_delta, self.max_delta)
        obs, reward, terminated, truncated, info = self.env.step(action)
        mean, var = self.model.dynamics(torch.as_tensor(self.x[None]), torch.as_tensor(u.reshape(1, -1)))
        prior_var = np.maximum(var.double().numpy(), self.min_prior_var)
        latent, info = self._filter(obs, info, mean.double().numpy(), prior_var)
        return latent, reward, terminated, truncated, info

    def _filter(self, obs: Any, info: dict[str, Any], x_prior: np.ndarray, prior_var: np.ndarray
                ) -> tuple[np.ndarray, dict[str, Any]]:
        mesh = _mesh_of(obs, self.D)
        self.ee = np.asarray(info["ee_position"], dtype=np.float64)
        x = self.model.encode(mesh[None], ee=self.ee[None], x_prior=x_prior, prior_var=prior_var,
                              **self.encode_kwargs)
        self.x = x.detach().double().numpy()[0]
        decoded, _ = self.model.decode(torch.as_tensor(self.x[None]), self.ee[None])
        info = dict(info)
        info["latent_reconstruction_error"] = float(mean_node_distance(decoded.double().numpy()[0], mesh))
        info["mesh"] = mesh.astype(np.float32)
        return self.observation(), info

    def observation(self) -> np.ndarray:
        """The current latent observation [d + 3 + k] float32."""
        base = self.env.unwrapped
        steps_left = self.episode_steps - base.elapsed_steps
        goal = self.task.goal_features(np.asarray(base.goal_offset, dtype=np.float64), float(steps_left))
        obs = np.concatenate([self.x, self.ee, goal]).astype(np.float32)
        return obs


class NormalizeAction(gym.ActionWrapper, gym.utils.RecordConstructorArgs):
    """Actions in ``Box(−1, 1)`` mapped to the wrapped env's symmetric box in meters (``a · max_delta``).

    Out-of-range actions are clipped to [−1, 1] first (as the envs clip meters).
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.ActionWrapper.__init__(self, env)
        space = env.action_space
        if not isinstance(space, spaces.Box) or not np.allclose(space.low, -space.high):
            raise TypeError(f"NormalizeAction needs a symmetric Box action space, got {space}")
        self.scale = np.asarray(space.high, dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=space.shape, dtype=np.float32)

    def action(self, action: Any) -> np.ndarray:
        return (np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) * self.scale).astype(np.float32)

    def reverse_action(self, action: Any) -> np.ndarray:
        return (np.asarray(action, dtype=np.float64) / self.scale).astype(np.float32)
