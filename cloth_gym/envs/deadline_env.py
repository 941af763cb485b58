"""Deadline transport: move the cloth by a large offset and have it settled there at the last step.

The task (:class:`cloth_gym.tasks.DeadlineTransportTask`) fixes the episode length
(``task.deadline_steps``, default 20 control steps = 1 s) and decides success on the last
step only: mean node distance to the goal mesh below ``task.success_threshold`` *and* mean
node speed below ``task.speed_threshold``. At reset a goal offset (ΔY, ΔZ) is drawn by
``task.sample_goal_offset`` (default: |ΔY| uniform in [0.15, 0.3] m with a random sign, ΔZ in
±0.15 m) from the env's seeded ``np_random``, or given as ``reset(options={"goal_offset": (dy, dz)})``.

Observation: one flat ``Box`` float32 [2·D + 3] = [mesh (D = 192, m), node velocities
(D, m/s, (mesh_t − mesh_{t−1}) / dt, zero at reset), goal features (ΔY, ΔZ in m, fraction of
the episode left)]. Reward per step = ``task.step_reward`` = − distance − speed_weight · speed.

Extra ``info``: ``distance`` (m), ``speed`` (mean node speed, m/s), ``goal_offset`` [2]
float32, ``is_success`` (False before the last step; on it, ``task.step_success`` and a
stable simulation).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from cloth_gym.envs.cloth_env import ClothEnv, GoalOffsetMixin
from cloth_gym.tasks import DeadlineTransportTask, LayFlatTask

MIN_GOAL_BOUND = 0.01  # m, the smallest half-width of a goal feature's observation bound


class SettleByDeadlineEnv(GoalOffsetMixin, ClothEnv):
    """Shared by the envs whose task is settled by a deadline (:class:`ClothDeadlineTransportEnv`,
    :class:`cloth_gym.envs.ClothLayFlatEnv`): the task (of :attr:`task_type`) sets the episode length;
    the observation is [mesh, node velocities, goal features]; the reward is the task's.

    Args:
        task: a :attr:`task_type` (None: the defaults); its ``deadline_steps`` is the episode length
            and its ``dt`` must equal the control period.
        **kwargs: those of :class:`ClothEnv` except ``episode_steps`` (set by the task).
    """

    supported_options = frozenset({"goal_offset"})
    task_type: ClassVar[type[DeadlineTransportTask] | type[LayFlatTask]]
    task: Any

    def __init__(self, task: Any = None, **kwargs: Any) -> None:
        name = self.task_type.__name__
        if task is not None and not isinstance(task, self.task_type):
            raise TypeError(f"task must be a {name} or None, got {type(task).__name__}")
        if "episode_steps" in kwargs:
            raise ValueError(f"episode_steps is set by task.deadline_steps; pass a {name} instead")
        self.task = task if task is not None else self.task_type()
        super().__init__(episode_steps=self.task.deadline_steps, **kwargs)
        try:
            if abs(self.task.dt - self.dt) > 1e-12:
                raise ValueError(f"task.dt ({self.task.dt} s) must equal the control period 1/control_hz ({self.dt} s)")
            self._check_task()
        except ValueError:
            self.sim.close()  # a refused env leaves no PyBullet client behind
            raise
        span = (self._mesh_high - self._mesh_low) / self.dt
        # ±goal_range, at least ±MIN_GOAL_BOUND (a Box with equal bounds draws a warning)
        goal_half = np.maximum(np.array([*self.task.goal_range, 1.0]), MIN_GOAL_BOUND)
        low = np.concatenate([self._mesh_low, -span, -goal_half]).astype(np.float32)
        high = np.concatenate([self._mesh_high, span, goal_half]).astype(np.float32)
        self.observation_space: spaces.Box = spaces.Box(low, high, dtype=np.float32)
        self.goal_offset = np.zeros(2)
        self.goal = self._goal_for(self.goal_offset)
        self._previous = self.goal.copy()

    def _check_task(self) -> None:
        """Raise ValueError when the task does not fit the built env (a subclass's own checks)."""

    def _task_reset(self, options: dict[str, Any]) -> None:
        self._reset_goal(options)
        self._previous = self.sim.mesh.reshape(-1).astype(np.float32)

    def _task_observation(self, mesh: np.ndarray) -> np.ndarray:
        velocity = (mesh.astype(np.float64) - self._previous) / self.dt
        steps_left = self.episode_steps - self.elapsed_steps
        goal = self.task.goal_features(self.goal_offset, steps_left)
        obs = np.concatenate([mesh, velocity, goal]).astype(np.float32)
        self._previous = mesh.copy()  # the observation is built last in reset/step
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _terms(self, mesh: np.ndarray) -> tuple[float, float]:
        mesh64, prev64 = mesh.astype(np.float64), self._previous.astype(np.float64)
        return float(self.task.distance(mesh64, self.goal.astype(np.float64))), float(self.task.speed(mesh64, prev64))

    def _task_reward(self, mesh: np.ndarray) -> float:
        return float(self.task.step_reward(mesh.astype(np.float64), self.goal.astype(np.float64),
                                           self._previous.astype(np.float64)))

    def _task_info(self, mesh: np.ndarray, unstable: bool, final: bool) -> dict[str, Any]:
        distance, speed = self._terms(mesh)
        success = bool(self.task.step_success(mesh.astype(np.float64), self.goal.astype(np.float64),
                                              self._previous.astype(np.float64)))
        return {
            "distance": distance,
            "speed": speed,
            "goal_offset": self.goal_offset.astype(np.float32),
            "is_success": bool(final and not unstable and success),
        }


class ClothDeadlineTransportEnv(SettleByDeadlineEnv):
    """Registered as ``cloth_gym/ClothDeadlineTransport-v1`` (the default task) and ``-v0``
    (``cloth_gym.DEADLINE_TRANSPORT_V0``, the first, non-qualifying parameters).

    Args:
        task: a :class:`DeadlineTransportTask` (None: the defaults); its ``deadline_steps``
            is the episode length and its ``dt`` must equal the control period.
        **kwargs: those of :class:`ClothEnv` except ``episode_steps`` (set by the task).
    """

    task_type = DeadlineTransportTask
    task: DeadlineTransportTask
