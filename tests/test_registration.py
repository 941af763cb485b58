"""The registered specs carry ``max_episode_steps`` equal to the length each env counts itself.

``gym.make`` then adds a ``TimeLimit`` that fires on the very step the env truncates: one
``truncated=True`` per episode, the success verdict still computed on the env's last step.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import cloth_gym
from cloth_gym import DeadlineTransportTask


@pytest.mark.parametrize("env_id", sorted(cloth_gym.MAX_EPISODE_STEPS))
def test_spec_max_episode_steps_is_the_envs_own_length(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # v0 is out of date, on purpose
        env = gym.make(env_id)
    try:
        assert gym.spec(env_id).max_episode_steps == cloth_gym.MAX_EPISODE_STEPS[env_id]
        assert env.spec.max_episode_steps == env.unwrapped.episode_steps
    finally:
        env.close()


def test_time_limit_and_env_truncate_on_the_same_step_once():
    env = gym.make("cloth_gym/ClothDeadlineTransport-v1")
    try:
        for episode in range(2):
            env.reset(seed=episode)
            flags = []
            info = {}
            for _ in range(env.spec.max_episode_steps):
                _, _, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
                flags.append((terminated, truncated))
            assert flags[-1] == (False, True) and not any(t or tr for t, tr in flags[:-1])
            assert isinstance(info["is_success"], bool)  # the env's own last step, verdict included
            assert env.unwrapped.elapsed_steps == env.get_wrapper_attr("_elapsed_steps") == 20
    finally:
        env.close()


def test_another_length_passes_both_and_minus_one_drops_the_limit():
    env = gym.make("cloth_gym/ClothDeadlineTransport-v1", task=DeadlineTransportTask(deadline_steps=5),
                   max_episode_steps=5)
    bare = gym.make("cloth_gym/ClothDynamics-v0", episode_steps=3, max_episode_steps=-1)
    try:
        assert env.spec.max_episode_steps == env.unwrapped.episode_steps == 5
        assert "TimeLimit" not in str(bare) and bare.unwrapped.episode_steps == 3
        bare.reset(seed=0)
        assert [bare.step(np.zeros(2, dtype=np.float32))[3] for _ in range(3)] == [False, False, True]
    finally:
        env.close()
        bare.close()
