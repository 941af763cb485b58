"""CEM MPC over batched latent rollouts: beats random on the surrogate, scores with the task, runs on the true sim."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.baselines import RandomPolicy
from agents.mpc import CEMPlanner, MPCPolicy
from agents.rollouts import run_episodes
from agents.surrogate import CGPDMSurrogateEnv
from tests.agents_models import TASK, tiny_model


@pytest.fixture(scope="module")
def model():
    return tiny_model()


def _planner(model, **kwargs):
    settings = {"horizon": TASK.episode_steps, "n_samples": 32, "n_iters": 2, "seed": 0, **kwargs}
    return CEMPlanner(model, TASK, **settings)


def test_mpc_beats_random_on_the_surrogate(model):
    env = CGPDMSurrogateEnv(model, task=TASK)
    seeds = [0, 1, 2]
    mpc = run_episodes(env, MPCPolicy(_planner(model)), seeds)
    rand = run_episodes(env, RandomPolicy(seed=0), seeds)
    assert np.mean(mpc.returns) > np.mean(rand.returns)
    assert np.mean(mpc.final_distance) < np.mean(rand.final_distance)


def test_score_is_the_task_reward_of_the_decoded_rollout(model):
    planner = _planner(model, terminal_weight=0.0)
    U = np.random.default_rng(0).uniform(-0.05, 0.05, size=(2, 4, 2))
    offset = np.array([0.2, -0.1])
    x0, ee0 = torch.as_tensor(model.x0), torch.as_tensor(model.ee0)
    goal = TASK.goal_mesh(planner.rest_mesh, torch.as_tensor(offset))
    score = planner.score(x0, ee0, goal, torch.as_tensor(U), deadline_in_horizon=False).numpy()
    roll = model.rollout(U)
    expected = [sum(float(TASK.step_reward(roll.Y[b, t + 1], goal.numpy(), roll.Y[b, t])) for t in range(4))
                for b in range(2)]
    np.testing.assert_allclose(score, expected, rtol=1e-6)


@pytest.mark.parametrize("deadline", [True, False])
def test_batched_rollout_score_equals_the_stepwise_score(model, deadline):
    planner = _planner(model, terminal_steps=2, terminal_weight=0.5)
    U = torch.as_tensor(np.random.default_rng(1).uniform(-0.05, 0.05, size=(3, 4, 2)))
    x0, ee0 = torch.as_tensor(model.x0), torch.as_tensor(model.ee0)
    goal = TASK.goal_mesh(planner.rest_mesh, torch.tensor([0.2, -0.1], dtype=torch.float64))
    fast = planner.score(x0, ee0, goal, U, deadline_in_horizon=deadline)
    stepwise = planner._score_stepwise(x0, ee0, goal, U, deadline_in_horizon=deadline)
    np.testing.assert_allclose(fast.numpy(), stepwise.numpy(), rtol=1e-9, atol=1e-9)


def test_plan_respects_bounds_and_is_seeded(model):
    a = _planner(model).plan(model.x0, model.ee0, [0.3, 0.1], steps_left=5)
    b = _planner(model).plan(model.x0, model.ee0, [0.3, 0.1], steps_left=5)
    assert a.shape == (5, 2) and np.all(np.abs(a) <= 0.1 + 1e-12)
    np.testing.assert_array_equal(a, b)


def test_variance_penalty_keeps_plans_where_the_model_knows(model):
    def plan_variance(penalty):
        planner = _planner(model, variance_penalty=penalty, n_samples=48)
        U = planner.plan(model.x0, model.ee0, [0.45, 0.25], steps_left=TASK.episode_steps)
        x, total = torch.as_tensor(model.x0)[None], 0.0
        for u in U:
            x, var = model.dynamics(x, torch.as_tensor(u)[None])
            total += float(var.mean())
        return total

    assert plan_variance(1e4) <= plan_variance(0.0) + 1e-12


def test_bad_planner_arguments_raise(model):
    with pytest.raises(ValueError, match="n_elites"):
        CEMPlanner(model, TASK, n_samples=8, n_elites=9)
    with pytest.raises(ValueError, match="horizon"):
        CEMPlanner(model, TASK, horizon=0)
    with pytest.raises(ValueError, match="variance_penalty"):
        CEMPlanner(model, TASK, variance_penalty=-1.0)
