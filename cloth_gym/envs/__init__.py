"""Gymnasium environments on the PyBullet cloth (see :mod:`cloth_gym.envs.cloth_env`)."""

from __future__ import annotations

from cloth_gym.envs.cloth_env import (
    DEFAULT_EPISODE_STEPS,
    DEFAULT_MAX_DELTA,
    MAX_ACTION_BOUND,
    ClothDynamicsEnv,
    ClothEnv,
    ResetNeededError,
)
from cloth_gym.envs.deadline_env import ClothDeadlineTransportEnv
from cloth_gym.envs.lay_flat_env import ClothLayFlatEnv
from cloth_gym.envs.transport_env import ClothTransportEnv, GoalEnvInterface

__all__ = [
    "DEFAULT_EPISODE_STEPS",
    "DEFAULT_MAX_DELTA",
    "MAX_ACTION_BOUND",
    "ClothDeadlineTransportEnv",
    "ClothDynamicsEnv",
    "ClothEnv",
    "ClothLayFlatEnv",
    "ClothTransportEnv",
    "GoalEnvInterface",
    "ResetNeededError",
]
