"""cloth_gym: a PyBullet hanging cloth as a simulator and as Gymnasium environments.

Importing the package registers

- ``cloth_gym/ClothDynamics-v0`` -> :class:`ClothDynamicsEnv` (no task, reward 0, data collection)
- ``cloth_gym/ClothTransport-v0`` -> :class:`ClothTransportEnv` (goal-conditioned anti-sway transport)
- ``cloth_gym/ClothDeadlineTransport-v1`` -> :class:`ClothDeadlineTransportEnv` (a 0.15–0.3 m move,
  at the goal *and* settled at a 1 s deadline: the cloth's dynamics decide success; the default
  :class:`DeadlineTransportTask`)
- ``cloth_gym/ClothDeadlineTransport-v0`` -> the same env with :data:`DEADLINE_TRANSPORT_V0`, the first
  parameters (goals anywhere in ±0.5 m × ±0.3 m, distance < 0.04 m), on which a smooth min-jerk
  move did as well as the planner; kept to reproduce results measured on it
- ``cloth_gym/ClothLayFlat-v0`` -> :class:`ClothLayFlatEnv` (lay the cloth flat on a table at a goal,
  at rest at a 1.75 s deadline, the hands still holding its edge: contact decides; :class:`LayFlatTask`,
  docs/lay_flat.md)

The learned surrogate ``cloth_gym/CGPDMSurrogate-v0`` is registered by ``import agents``, which
implements it (this package knows nothing of learned models).

The true-sim envs count their own episode length (``episode_steps``, default 100 = 5 s at 20 Hz;
the deadline envs: ``task.deadline_steps``, 20 = 1 s; lay flat: 35) and truncate after it. Their specs carry the
same number as ``max_episode_steps`` (:data:`MAX_EPISODE_STEPS`), the RL convention: ``gym.make``
adds a ``TimeLimit`` that ends the episode on the same step as the env does (one
``truncated=True``, never two limits disagreeing). For another length pass both, e.g.
``gym.make(id, episode_steps=n, max_episode_steps=n)`` (deadline envs: ``task=DeadlineTransportTask(
deadline_steps=n), max_episode_steps=n``); ``max_episode_steps=-1`` leaves the ``TimeLimit`` out.
The surrogate's length (``agents``) comes from the ``task`` it is made with, so its spec has none.
"""

from __future__ import annotations

import gymnasium as gym

from cloth_gym.controls import oscillation_controls, sample_oscillation_params
from cloth_gym.envs import (
    DEFAULT_EPISODE_STEPS,
    ClothDeadlineTransportEnv,
    ClothDynamicsEnv,
    ClothLayFlatEnv,
    ClothTransportEnv,
    GoalEnvInterface,
    ResetNeededError,
)
from cloth_gym.sim import ClothConfig, ClothSim
from cloth_gym.tasks import DeadlineTransportTask, LayFlatTask, TransportTask

_ENV_IDS = {
    "cloth_gym/ClothDynamics-v0": "cloth_gym.envs:ClothDynamicsEnv",
    "cloth_gym/ClothTransport-v0": "cloth_gym.envs:ClothTransportEnv",
    "cloth_gym/ClothDeadlineTransport-v1": "cloth_gym.envs:ClothDeadlineTransportEnv",
    "cloth_gym/ClothDeadlineTransport-v0": "cloth_gym.envs:ClothDeadlineTransportEnv",
    "cloth_gym/ClothLayFlat-v0": "cloth_gym.envs:ClothLayFlatEnv",
}


# Outermost wrappers gym.make adds per id: GoalEnvInterface keeps compute_reward reachable
# through PassiveEnvChecker / OrderEnforcing (SB3's check_env and HER look it up there).
_ADDITIONAL_WRAPPERS = {"cloth_gym/ClothTransport-v0": (GoalEnvInterface.wrapper_spec(),)}


# v0 of the deadline transport: the first, non-qualifying parameters (any goal in ±0.5 m × ±0.3 m,
# distance < 0.04 m), kept so that the results measured on it can be reproduced; v1 = the defaults.
DEADLINE_TRANSPORT_V0 = DeadlineTransportTask(goal_range=(0.5, 0.3), min_offset_y=0.0, success_threshold=0.04,
                                              speed_threshold=0.08)
_KWARGS = {"cloth_gym/ClothDeadlineTransport-v0": {"task": DEADLINE_TRANSPORT_V0}}

# Registered spec.max_episode_steps: exactly the length each env counts itself (see the module docstring).
MAX_EPISODE_STEPS = {
    "cloth_gym/ClothDynamics-v0": DEFAULT_EPISODE_STEPS,
    "cloth_gym/ClothTransport-v0": DEFAULT_EPISODE_STEPS,
    "cloth_gym/ClothDeadlineTransport-v1": DeadlineTransportTask().deadline_steps,
    "cloth_gym/ClothDeadlineTransport-v0": DEADLINE_TRANSPORT_V0.deadline_steps,
    "cloth_gym/ClothLayFlat-v0": LayFlatTask().deadline_steps,
}


def _register_envs() -> None:
    """Register the envs once; re-importing (e.g. in vector-env workers) is a no-op."""
    for env_id, entry_point in _ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id, entry_point=entry_point, additional_wrappers=_ADDITIONAL_WRAPPERS.get(env_id, ()),
                kwargs=_KWARGS.get(env_id, {}), max_episode_steps=MAX_EPISODE_STEPS.get(env_id),
            )


_register_envs()

__all__ = [
    "DEADLINE_TRANSPORT_V0",
    "MAX_EPISODE_STEPS",
    "ClothConfig",
    "ClothDeadlineTransportEnv",
    "ClothDynamicsEnv",
    "ClothLayFlatEnv",
    "ClothSim",
    "ClothTransportEnv",
    "ResetNeededError",
    "DeadlineTransportTask",
    "LayFlatTask",
    "TransportTask",
    "oscillation_controls",
    "sample_oscillation_params",
]
