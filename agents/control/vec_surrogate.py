"""The surrogate batched as a Stable-Baselines3 ``VecEnv``: n envs, one model call per step.

``VecCGPDMSurrogate(model, n_envs=1024, task=task)`` advances all envs with ONE
``model.dynamics`` and ONE ``model.decode`` call on ``[n_envs, ·]`` torch tensors per step
(:class:`agents.control.surrogate.SurrogateBatch`, the same core as the single
:class:`agents.control.surrogate.CGPDMSurrogateEnv`, so both give the same numbers).

SB3 semantics: ``step_wait`` returns ``(obs [n, d+3+k] float32, rewards [n] float32, dones [n]
bool, infos)``; an env whose episode ends is reset at once and ``obs[i]`` is the first
observation of its next episode, while ``infos[i]["terminal_observation"]`` holds the last one
of the ended episode and ``infos[i]["TimeLimit.truncated"]`` tells truncation from termination
(SB3 bootstraps truncated episodes). ``infos[i]["is_success"]`` and ``["episode"]`` (``r``, ``l``)
are set on the final step; the per-step predictive latent variance of all envs is
``last_latent_variance`` [n, d] (not copied into 1,024 info dicts per step). ``seed(s)`` seeds env i with ``s + i`` for its next reset (goal
draws) and the latent noise generator with ``s``. ``normalize_actions=True`` takes actions in
[−1, 1] (× max_delta m), as :class:`agents.control.wrappers.NormalizeAction` does for single envs.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from agents.common import seeding
from agents.common.contracts import ClothModelLike
from agents.control.surrogate import SurrogateBatch, latent_observation_space
from cloth_gym.envs import DEFAULT_MAX_DELTA
from cloth_gym.tasks import DeadlineTransportTask, Task
from cloth_gym.utils import check_action, check_real


class VecCGPDMSurrogate(VecEnv):
    """``n_envs`` surrogate episodes as one SB3 ``VecEnv`` (see the module docstring).

    Args:
        model: fitted :class:`agents.ClothModel` (or a path).
        n_envs: number of environments.
        task: task object (default :class:`cloth_gym.tasks.DeadlineTransportTask`).
        stochastic: ``noise="step"`` (kept for existing code).
        normalize_actions: action space [−1, 1] instead of ±max_delta meters.
        max_delta, episode_steps, rest_mesh: as :class:`agents.control.surrogate.SurrogateBatch`.
        seed: initial seed (goal draws of env i: :func:`agents.common.seeding.vec_env_goal_rng`, ``seed + i``).
        noise: latent noise mode, :data:`agents.control.surrogate.NOISE_MODES` (default from ``stochastic``).
        bootstrap_deadline: with False, an episode that reaches the deadline of a
            :class:`~cloth_gym.tasks.DeadlineTransportTask` is reported as *terminated* (no
            ``TimeLimit.truncated``), so SB3 does not bootstrap a value past the end of the task:
            the deadline is part of the task, not a time limit of the simulation.
        success_bonus: added to the reward of the final step of every successful episode (the
            task's own ``step_success``), so the training objective contains the success the task measures.
    """

    def __init__(self, model: ClothModelLike | str | Path, n_envs: int = 1024, task: Task | None = None, stochastic: bool = False,
                 normalize_actions: bool = False, max_delta: float = DEFAULT_MAX_DELTA,
                 episode_steps: int | None = None, rest_mesh: Any = None, seed: int | None = 0,
                 noise: str | None = None, bootstrap_deadline: bool = True, success_bonus: float = 0.0) -> None:
        if not isinstance(bootstrap_deadline, bool):
            raise TypeError(f"bootstrap_deadline must be a bool, got {type(bootstrap_deadline).__name__}")
        success_bonus = check_real(success_bonus, "success_bonus")
        self.core = SurrogateBatch(model, task, n_envs, stochastic, max_delta, episode_steps, rest_mesh, seed,
                                   noise=noise)
        self.bootstrap_deadline = bootstrap_deadline or not isinstance(self.core.task, DeadlineTransportTask)
        self.success_bonus = float(success_bonus)
        self.task, self.model = self.core.task, self.core.model
        self.normalize_actions = bool(normalize_actions)
        self.render_mode = None
        bound = 1.0 if normalize_actions else self.core.max_delta
        action_space = spaces.Box(-bound, bound, shape=(self.core.E,), dtype=np.float32)
        observation_space = latent_observation_space(self.core.d, self.task, self.core.ee0.numpy(), self.core.E,
                                                     self.core.max_delta, self.core.episode_steps)
        super().__init__(n_envs, observation_space, action_space)
        self._rngs = [seeding.vec_env_goal_rng(seed, i) for i in range(n_envs)]
        self._returns = np.zeros(n_envs)
        self._actions: np.ndarray | None = None
        self.last_latent_variance = np.zeros((n_envs, self.core.d))  # predictive variance of the last step

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        for i, s in enumerate(self._seeds):
            if s is not None:
                self._rngs[i] = np.random.default_rng(s)
        if self._seeds[0] is not None:
            self.core.seed_noise(self._seeds[0])
        self._reset_seeds()
        self._reset_options()
        self._reset_envs(np.arange(self.num_envs))
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self.core.observations()

    def step_async(self, actions: np.ndarray) -> None:
        actions = check_action(actions, (self.num_envs, self.core.E), "actions")  # one real row per env
        self._actions = actions * self.core.max_delta if self.normalize_actions else actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async()")
        out = self.core.step(self._actions)
        self._actions = None
        self.last_latent_variance = out["latent_variance"].numpy()
        rewards = (out["reward"] + self.success_bonus * out["success"].to(torch.float64)).numpy().astype(np.float32)
        terminated, truncated = out["terminated"].numpy(), out["truncated"].numpy()
        if not self.bootstrap_deadline:
            terminated, truncated = terminated | truncated, np.zeros_like(truncated)
        dones = terminated | truncated
        self._returns += rewards
        obs = self.core.observations()
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        done_idx = np.flatnonzero(dones)
        if done_idx.size:
            success = out["success"].numpy()
            distance, speed = out["distance"].numpy(), out["speed"].numpy()
            for i in done_idx:
                infos[i] = {
                    "terminal_observation": obs[i].copy(),
                    "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                    "is_success": bool(success[i]),
                    "distance": float(distance[i]),
                    "speed": float(speed[i]),
                    "episode": {"r": float(self._returns[i]), "l": int(self.core.steps[i])},
                }
            self._returns[done_idx] = 0.0
            self._reset_envs(done_idx)
            obs[done_idx] = self.core.observations()[done_idx]
        return obs, rewards, dones, infos

    def close(self) -> None:
        """Nothing to free (no processes, no clients)."""

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        value = getattr(self, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    # ------------------------------------------------------------------ helpers
    def _indices(self, indices: Any) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return list(indices)

    def _reset_envs(self, idx: np.ndarray) -> None:
        offsets = np.stack([self.task.sample_goal_offset(self._rngs[i]) for i in idx])
        self.core.reset_rows(torch.as_tensor(idx), offsets)
