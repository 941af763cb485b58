"""A tiny fitted ClothModel on short simulated deadline-transport episodes, shared by the agents tests.

Four 20-step episodes of the true ``ClothDeadlineTransportEnv`` (two min-jerk moves, two
oscillation-law drives), fitted by an advanced CGPDM with d = 3 in the held-edge frame for a
few L-BFGS iterations (the recipe of :func:`agents.model.presets.fit_cloth_model`): seconds,
enough for the surrogate/MPC plumbing to be tested on real data.
"""

from __future__ import annotations

import functools

import numpy as np

from agents import ClothModel
from agents.control.baselines import MinJerkController
from agents.loop.rollouts import EpisodeBatch, OpenLoop, collect_oscillation_episodes, run_episodes
from agents.model.presets import fit_cloth_model
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask

TASK = DeadlineTransportTask(deadline_steps=12)


def training_episodes(task: DeadlineTransportTask = TASK, n_each: int = 2, seed: int = 0) -> EpisodeBatch:
    env = ClothDeadlineTransportEnv(task=task)
    try:
        data = collect_oscillation_episodes(env, n_each, seed=seed)
        controller = MinJerkController(task.episode_steps, 0.4)
        rng = np.random.default_rng(seed)
        for i in range(n_each):
            offset = task.sample_goal_offset(rng)
            data.extend(run_episodes(env, OpenLoop(controller.plan(offset)), [i], goal_offsets=[offset]))
        return data
    finally:
        env.close()


@functools.lru_cache(maxsize=2)
def tiny_model(max_iter: int = 25) -> ClothModel:
    """The shared tiny model (cached per process)."""
    data = training_episodes()
    model: ClothModel = fit_cloth_model(data.Ys, data.Us, "cgpdm", 3, max_iter, seed=0)
    return model
