"""Goal-conditioned anti-sway transport (Gymnasium-Robotics goal convention).

At reset a goal offset (ΔY, ΔZ) of the held edge is drawn by ``task.sample_goal_offset``
(uniform in ±``task.goal_range``, default ±0.3 m) from the env's seeded ``np_random``, or
given as ``reset(options={"goal_offset": (dy, dz)})``. The goal mesh is the rest mesh
translated by that offset: the cloth at rest hanging from the displaced hands.

Observation ``Dict``: ``observation`` and ``achieved_goal`` = current flat mesh [192],
``desired_goal`` = goal mesh [192]; all float32, meters. Reward per step = − mean node
distance (m) between achieved and desired goal, recomputable in batch with
:meth:`ClothTransportEnv.compute_reward` (what hindsight relabelling needs). The episode is
never terminated early by reaching the goal: the cloth must also stay there.

Extra ``info``: ``distance`` (m, = −reward), ``goal_offset`` [2] float32, and ``is_success``:
False on every step but the last of the episode; on the last step True iff the distance is
below ``task.success_threshold`` (default 0.02 m) and the simulation stayed stable.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cloth_gym.envs.cloth_env import ClothEnv, GoalOffsetMixin
from cloth_gym.tasks import TransportTask
from cloth_gym.utils import as_real_array

try:
    import torch
except ImportError:  # pragma: no cover
    torch = None  # type: ignore[assignment]


class ClothTransportEnv(GoalOffsetMixin, ClothEnv):
    """Bring the hanging cloth to rest at a goal offset of the held edge.

    Registered as ``cloth_gym/ClothTransport-v0``. ``task`` is a :class:`TransportTask`
    (goal range, success threshold); the other kwargs are those of :class:`ClothEnv`.
    """

    supported_options = frozenset({"goal_offset"})
    task: TransportTask

    def __init__(self, task: TransportTask | None = None, **kwargs: Any) -> None:
        if task is not None and not isinstance(task, TransportTask):
            raise TypeError(f"task must be a TransportTask or None, got {type(task).__name__}")
        self.task = task if task is not None else TransportTask()
        super().__init__(**kwargs)
        self.observation_space = spaces.Dict(
            {"observation": self.mesh_space, "achieved_goal": self.mesh_space, "desired_goal": self.mesh_space}
        )
        self.goal_offset = np.zeros(2)
        self.goal = self._goal_for(self.goal_offset)

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> Any:
        """− mean node distance [...] for meshes [..., 192] (any leading batch axes); ``info`` unused.

        numpy in, float64 numpy out; torch tensors pass through differentiably.
        """
        if torch is not None and isinstance(achieved_goal, torch.Tensor):
            return self.task.reward(achieved_goal, desired_goal)
        dim = self.mesh_space.shape[0]
        form = f"a real array of meshes [..., {dim}] in m"
        arrays = {}
        for name, value in (("achieved_goal", achieved_goal), ("desired_goal", desired_goal)):
            array = as_real_array(value, name, form, finite=False)
            if array.ndim == 0 or array.shape[-1] != dim:
                raise ValueError(f"{name} must be {form}, got shape {array.shape}")
            arrays[name] = array
        achieved, desired = arrays["achieved_goal"], arrays["desired_goal"]
        try:
            np.broadcast_shapes(achieved.shape[:-1], desired.shape[:-1])
        except ValueError:
            raise ValueError(
                f"achieved_goal {achieved.shape} and desired_goal {desired.shape} must have broadcastable "
                "batch axes (all but the last)"
            ) from None
        return self.task.reward(achieved, desired)

    def _task_reset(self, options: dict[str, Any]) -> None:
        self._reset_goal(options)

    def _task_observation(self, mesh: np.ndarray) -> dict[str, np.ndarray]:
        return {"observation": mesh, "achieved_goal": mesh.copy(), "desired_goal": self.goal.copy()}

    def _task_reward(self, mesh: np.ndarray) -> float:
        return float(self.compute_reward(mesh, self.goal))

    def _task_info(self, mesh: np.ndarray, unstable: bool, final: bool) -> dict[str, Any]:
        distance = float(self.task.distance(mesh.astype(np.float64), self.goal.astype(np.float64)))
        return {
            "distance": distance,
            "goal_offset": self.goal_offset.astype(np.float32),
            "is_success": bool(final and not unstable and distance < self.task.success_threshold),
        }


class GoalEnvInterface(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Expose the goal-env method ``compute_reward`` on the outside of a wrapper stack.

    Gymnasium ≥ 1.0 wrappers no longer forward unknown attributes, so after ``gym.make``
    wraps the env in ``PassiveEnvChecker`` / ``OrderEnforcing`` (and ``TimeLimit`` if asked
    for) ``env.compute_reward`` would be missing, and Stable-Baselines3's ``check_env``, which
    calls it on exactly the object it is given, would fail. ``cloth_gym/ClothTransport-v0`` is
    registered with this wrapper as its outermost additional wrapper; it changes nothing
    else (observations, rewards and spaces pass through unchanged).
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        try:
            env.get_wrapper_attr("compute_reward")
        except AttributeError:
            raise TypeError(
                f"env must provide compute_reward (a goal-conditioned env), got {env}"
            ) from None

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any = None) -> Any:
        """The wrapped env's ``compute_reward`` (see :meth:`ClothTransportEnv.compute_reward`)."""
        return self.env.get_wrapper_attr("compute_reward")(achieved_goal, desired_goal, info)
