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

from cloth_gym.envs.deadline_env import SettleByDeadlineEnv
from cloth_gym.sim.config import ClothConfig
from cloth_gym.sim.table import Table, TableClothSim
from cloth_gym.tasks import LayFlatTask


def table_of(task: LayFlatTask) -> Table:
    """The table box of ``task``: X ∈ ±table_half_width, Y ∈ [table_near_y, table_far_y], Z ∈ [0, table_top]."""
    return Table(low=(-task.table_half_width, task.table_near_y, 0.0),
                 high=(task.table_half_width, task.table_far_y, task.table_top))


class ClothLayFlatEnv(SettleByDeadlineEnv):
    """Registered as ``cloth_gym/ClothLayFlat-v0`` (the default :class:`LayFlatTask`).

    Args:
        task: a :class:`LayFlatTask` (None: the defaults); its ``deadline_steps`` is the episode
            length, its ``dt`` must equal the control period and its cloth grid (``n_side``,
            ``side_length``) the config's.
        **kwargs: those of :class:`ClothEnv` except ``episode_steps`` (set by the task).
    """

    task_type = LayFlatTask
    task: LayFlatTask
    sim: TableClothSim

    def _make_sim(self, config: ClothConfig | None) -> TableClothSim:
        return TableClothSim(config, table_of(self.task))

    def _check_task(self) -> None:
        if (self.task.n_side, self.task.side_length) != (self.config.n_side, self.config.side_length):
            raise ValueError(f"the task's cloth (n_side={self.task.n_side}, side_length={self.task.side_length} m) "
                             f"must be the config's ({self.config.n_side}, {self.config.side_length} m)")
        if self.config.initial_ee_position[2] <= self.task.hand_floor:
            raise ValueError(f"the held edge starts at Z = {self.config.initial_ee_position[2]} m, at or below the "
                             f"hands' floor task.hand_floor = {self.task.hand_floor} m")

    def _action_to_delta(self, action: Any) -> np.ndarray:
        """The checked, clipped action as (ΔX, ΔY, ΔZ) [3] m, with ΔZ raised so the hands stay at or
        above ``task.hand_floor``."""
        delta = super()._action_to_delta(action)
        delta[2] = max(delta[2], self.task.hand_floor - float(self.sim.ee_position[2]))
        return delta

    def _task_info(self, mesh: np.ndarray, unstable: bool, final: bool) -> dict[str, Any]:
        info = super()._task_info(mesh, unstable, final)
        info["coverage"] = float(self.task.coverage(mesh.astype(np.float64), self.goal.astype(np.float64)))
        return info
