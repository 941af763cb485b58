"""Lay flat: put the hanging cloth flat on a table at a goal, at rest, by a deadline.

The task (:class:`cloth_gym.tasks.LayFlatTask`) places a rigid table (a PyBullet box with the
cloth's friction, :class:`cloth_gym.sim.table.TableClothSim`) in front of (+Y) and below the
held edge, its top above the hanging cloth's free edge, and fixes the episode length
(``task.deadline_steps``, default 35 control steps = 1.75 s). At reset a goal offset (ΔY, ΔZ)
is drawn by ``task.sample_goal_offset`` (default ΔY uniform in ±0.2 m, ΔZ = 0) from the env's
seeded ``np_random``, or given as ``reset(options={"goal_offset": (dy, dz)})``; the goal mesh is
the cloth lying flat on the table with its free edge at Y = ``task.nominal_far_y`` + ΔY and its
held edge ``side_length`` nearer (``task.goal_mesh``). The hands keep holding the edge.

Observation, action and reward follow :class:`ClothDeadlineTransportEnv`: one flat ``Box``
float32 [2·D + 3] = [mesh (D = 192, m), node velocities (D, m/s, zero at reset), goal features
(ΔY, ΔZ in m, fraction of the episode left; bounds ±goal_range, at least ±0.01 m)]; actions (ΔY, ΔZ) (or (ΔX, ΔY, ΔZ)) of the held
edge per step, clipped to ±max_delta, and then so that the held edge never goes below
``task.hand_floor`` (the height of cloth resting on the table top: the hands cannot enter the
table); reward per step = ``task.step_reward`` = − distance − speed_weight · speed.

Extra ``info``: ``distance`` (m), ``speed`` (mean node speed, m/s), ``coverage`` (share of the
goal area the cloth covers seen from above, ``task.coverage``), ``goal_offset`` [2] float32,
``is_success`` (False before the last step; on it, ``task.step_success`` and a stable simulation).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from cloth_gym.envs.cloth_env import ClothEnv
from cloth_gym.sim.table import Table, TableClothSim
from cloth_gym.tasks import LayFlatTask

MIN_GOAL_BOUND = 0.01  # m, the smallest half-width of a goal feature's observation bound


def table_of(task: LayFlatTask) -> Table:
    """The table box of ``task``: X ∈ ±table_half_width, Y ∈ [table_near_y, table_far_y], Z ∈ [0, table_top]."""
    return Table(low=(-task.table_half_width, task.table_near_y, 0.0),
                 high=(task.table_half_width, task.table_far_y, task.table_top))


class ClothLayFlatEnv(ClothEnv):
    """Registered as ``cloth_gym/ClothLayFlat-v0`` (the default :class:`LayFlatTask`).

    Args:
        task: a :class:`LayFlatTask` (None: the defaults); its ``deadline_steps`` is the episode
            length, its ``dt`` must equal the control period and its cloth grid (``n_side``,
            ``side_length``) the config's.
        **kwargs: those of :class:`ClothEnv` except ``episode_steps`` (set by the task).
    """

    supported_options = frozenset({"goal_offset"})
    task: LayFlatTask
    sim: TableClothSim

    def __init__(self, task: LayFlatTask | None = None, **kwargs: Any) -> None:
        if task is not None and not isinstance(task, LayFlatTask):
            raise TypeError(f"task must be a LayFlatTask or None, got {type(task).__name__}")
        if "episode_steps" in kwargs:
            raise ValueError("episode_steps is set by task.deadline_steps; pass a LayFlatTask instead")
        self.task = task if task is not None else LayFlatTask()
        super().__init__(episode_steps=self.task.deadline_steps, **kwargs)
        # ClothEnv builds a table-free ClothSim; this env's sim is the same cloth with the table.
        self.sim.close()
        self.sim = TableClothSim(self.config, table_of(self.task))
        if abs(self.task.dt - self.dt) > 1e-12:
            raise ValueError(f"task.dt ({self.task.dt} s) must equal the control period 1/control_hz ({self.dt} s)")
        if (self.task.n_side, self.task.side_length) != (self.config.n_side, self.config.side_length):
            raise ValueError(f"the task's cloth (n_side={self.task.n_side}, side_length={self.task.side_length} m) "
                             f"must be the config's ({self.config.n_side}, {self.config.side_length} m)")
        if self.config.initial_ee_position[2] <= self.task.hand_floor:
            raise ValueError(f"the held edge starts at Z = {self.config.initial_ee_position[2]} m, at or below the "
                             f"hands' floor task.hand_floor = {self.task.hand_floor} m")
        span = (self._mesh_high - self._mesh_low) / self.dt
        # ±goal_range, at least ±MIN_GOAL_BOUND (ΔZ is always 0 by default; a Box with equal bounds draws a warning)
        goal_half = np.maximum(np.array([*self.task.goal_range, 1.0]), MIN_GOAL_BOUND)
        low = np.concatenate([self._mesh_low, -span, -goal_half]).astype(np.float32)
        high = np.concatenate([self._mesh_high, span, goal_half]).astype(np.float32)
        self.observation_space: spaces.Box = spaces.Box(low, high, dtype=np.float32)
        self.goal_offset = np.zeros(2)
        self.goal = self._goal_for(self.goal_offset)
        self._previous = self.goal.copy()

    # ----------------------------------------------------------------- task hooks
    def _extra_travel(self) -> np.ndarray:
        return np.array([0.0, *self.task.goal_range])

    def _goal_for(self, offset: np.ndarray) -> np.ndarray:
        return self.task.goal_mesh(self.sim.rest_mesh, offset).reshape(-1).astype(np.float32)

    def _action_to_delta(self, action: Any) -> np.ndarray:
        """The checked, clipped action as (ΔX, ΔY, ΔZ) [3] m, with ΔZ raised so the hands stay at or
        above ``task.hand_floor``."""
        delta = super()._action_to_delta(action)
        delta[2] = max(delta[2], self.task.hand_floor - float(self.sim.ee_position[2]))
        return delta

    def _task_reset(self, options: dict[str, Any]) -> None:
        if "goal_offset" in options:
            self.goal_offset = self.task.check_goal_offset(options["goal_offset"])
        else:
            self.goal_offset = self.task.sample_goal_offset(self.np_random)
        self.goal = self._goal_for(self.goal_offset)
        self._previous = self.sim.mesh.reshape(-1).astype(np.float32)

    def _task_observation(self, mesh: np.ndarray) -> np.ndarray:
        velocity = (mesh.astype(np.float64) - self._previous) / self.dt
        steps_left = self.episode_steps - self.elapsed_steps
        goal = self.task.goal_features(self.goal_offset, steps_left)
        obs = np.concatenate([mesh, velocity, goal]).astype(np.float32)
        self._previous = mesh.copy()  # the observation is built last in reset/step
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def _task_reward(self, mesh: np.ndarray) -> float:
        return float(self.task.step_reward(mesh.astype(np.float64), self.goal.astype(np.float64),
                                           self._previous.astype(np.float64)))

    def _task_info(self, mesh: np.ndarray, unstable: bool, final: bool) -> dict[str, Any]:
        mesh64, goal64, prev64 = mesh.astype(np.float64), self.goal.astype(np.float64), self._previous.astype(np.float64)
        success = bool(self.task.step_success(mesh64, goal64, prev64))
        return {
            "distance": float(self.task.distance(mesh64, goal64)),
            "speed": float(self.task.speed(mesh64, prev64)),
            "coverage": float(self.task.coverage(mesh64, goal64)),
            "goal_offset": self.goal_offset.astype(np.float32),
            "is_success": bool(final and not unstable and success),
        }
