"""CEM MPC over batched latent rollouts: beats random on the surrogate, scores with the task, runs on the true sim."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.control.baselines import RandomPolicy
from agents.control.mpc import CEMPlanner, MPCPolicy, MPPIPlanner, mppi_weights, shift_plan
from agents.control.surrogate import CGPDMSurrogateEnv
from agents.loop.rollouts import run_episodes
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


def test_shift_plan_drops_the_executed_step_and_appends_a_zero_action():
    plan = np.arange(12, dtype=float).reshape(6, 2)
    shifted = shift_plan(plan)
    assert shifted.shape == plan.shape
    np.testing.assert_array_equal(shifted[:-1], plan[1:])
    np.testing.assert_array_equal(shifted[-1], [0.0, 0.0])
    with pytest.raises(ValueError, match="plan"):
        shift_plan(np.zeros(3))


def test_policy_warm_starts_from_the_shifted_previous_plan(model):
    planner = _planner(model, warm_iters=1)
    calls = []
    original = planner.plan

    def spy(*args, **kwargs):
        calls.append({"init": None if kwargs["init"] is None else np.array(kwargs["init"]), "warm": kwargs["warm"]})
        return original(*args, **kwargs)

    planner.plan = spy
    policy = MPCPolicy(planner)
    env = CGPDMSurrogateEnv(model, task=TASK)
    obs, _ = env.reset(seed=3)
    policy.reset()
    first = policy(obs)
    plan_0 = policy._previous.copy()
    np.testing.assert_allclose(first, plan_0[0].astype(np.float32))
    obs, *_ = env.step(first)
    policy(obs)
    assert calls[0]["warm"] is False and calls[1]["warm"] is True
    np.testing.assert_array_equal(calls[1]["init"], shift_plan(plan_0))
    policy.reset()
    policy(obs)
    assert calls[2]["warm"] is False  # reset forgets the warm start


def test_warm_plan_uses_warm_iters(model):
    counts = []
    planner = _planner(model, n_iters=3, warm_iters=1)
    original = planner.score
    planner.score = lambda *a, **k: counts.append(1) or original(*a, **k)
    planner.plan(model.x0, model.ee0, [0.2, 0.0], steps_left=6)
    assert len(counts) == 3
    planner.plan(model.x0, model.ee0, [0.2, 0.0], steps_left=6, init=np.zeros((6, 2)), warm=True)
    assert len(counts) == 4


def test_mppi_weights_are_a_stable_softmax_and_ignore_nan():
    scores = torch.tensor([0.0, -1.0, -2.0, float("nan"), 1000.0], dtype=torch.float64)
    w = mppi_weights(scores, temperature=1.0)
    assert float(w.sum()) == pytest.approx(1.0) and torch.isfinite(w).all()
    assert float(w[3]) == 0.0 and float(w[4]) == pytest.approx(1.0)  # no overflow at 1000
    w = mppi_weights(scores[:3], temperature=0.5)
    expected = np.exp(np.array([0.0, -1.0, -2.0]) / 0.5)
    np.testing.assert_allclose(w.numpy(), expected / expected.sum(), rtol=1e-12)
    with pytest.raises(ValueError, match="NaN"):
        mppi_weights(torch.tensor([float("nan")] * 2), 1.0)


def test_mppi_update_is_the_weighted_mean(model):
    planner = MPPIPlanner(model, TASK, temperature=0.1, momentum=0.0, horizon=4, n_samples=3, n_iters=1)
    U = torch.as_tensor(np.random.default_rng(0).uniform(-0.05, 0.05, size=(3, 4, 2)))
    scores = torch.tensor([0.0, -0.1, -0.3], dtype=torch.float64)
    std = torch.full((4, 2), 0.01, dtype=torch.float64)
    mu, new_std = planner._update(U, scores, torch.zeros(4, 2, dtype=torch.float64), std)
    w = mppi_weights(scores, 0.1)
    np.testing.assert_allclose(mu.numpy(), (w[:, None, None] * U).sum(0).numpy(), rtol=1e-12)
    assert torch.equal(new_std, std)
    plan = MPCPolicy(MPPIPlanner(model, TASK, horizon=TASK.episode_steps, n_samples=16, n_iters=1))(
        CGPDMSurrogateEnv(model, task=TASK).reset(seed=0)[0])
    assert plan.shape == (2,) and np.all(np.abs(plan) <= 0.1 + 1e-6)


def test_held_edge_running_cost_decodes_only_the_terminal_window(model):
    planner = _planner(model, running_cost="held_edge", terminal_steps=2, terminal_weight=1.0)
    exact = _planner(model, terminal_steps=2, terminal_weight=1.0)
    U = torch.as_tensor(np.random.default_rng(2).uniform(-0.05, 0.05, size=(3, 5, 2)))
    x0, ee0 = torch.as_tensor(model.x0), torch.as_tensor(model.ee0)
    offset = torch.tensor([0.2, -0.1], dtype=torch.float64)
    goal = TASK.goal_mesh(planner.rest_mesh, offset)
    score = planner.score(x0, ee0, goal, U, deadline_in_horizon=True)
    # the terminal part equals the exact scorer's terminal part (same meshes in the window)
    path = ee0 + torch.cumsum(torch.cat([torch.zeros(3, 5, 1, dtype=torch.float64), U], -1), dim=1)
    ee_goal = torch.as_tensor(model.ee0) + torch.cat([torch.zeros(1, dtype=torch.float64), offset])
    running = -(path - ee_goal).norm(dim=-1).sum(1) - TASK.speed_weight * (U.norm(dim=-1) / TASK.dt).sum(1)
    roll = torch.as_tensor(model.rollout(U.numpy()).Y)
    terminal = exact._terminal_cost(roll[:, 4:], goal, roll[:, 3:5]).mean(1)
    np.testing.assert_allclose(score.numpy(), (running - terminal).numpy(), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(planner._goal_offset(goal).numpy(), offset.numpy(), atol=1e-12)


def test_nan_inputs_and_degenerate_settings_raise_clear_errors(model):
    planner = _planner(model)
    with pytest.raises(ValueError, match="goal_offset"):
        planner.plan(model.x0, model.ee0, [np.nan, 0.1], steps_left=5)
    with pytest.raises(ValueError, match="x "):
        planner.plan(np.full(3, np.nan), model.ee0, [0.2, 0.1], steps_left=5)
    with pytest.raises(ValueError, match="init_std"):
        CEMPlanner(model, TASK, init_std=None)
    with pytest.raises(ValueError, match="warm_iters"):
        CEMPlanner(model, TASK, warm_iters=0)
    with pytest.raises(ValueError, match="running_cost"):
        CEMPlanner(model, TASK, running_cost="latent")
    with pytest.raises(ValueError, match="temperature"):
        MPPIPlanner(model, TASK, temperature=0.0)
    policy = MPCPolicy(planner)
    obs = CGPDMSurrogateEnv(model, task=TASK).reset(seed=0)[0].astype(np.float64)
    obs[0] = np.nan
    with pytest.raises(ValueError, match="obs"):
        policy(obs)
    with pytest.raises(ValueError, match="obs"):
        policy(obs[:-1] * 0)


def test_one_elite_gives_a_finite_std_and_a_plan(model):
    planner = _planner(model, n_samples=4, n_elites=1, n_iters=2)
    U = torch.as_tensor(np.random.default_rng(0).uniform(-0.05, 0.05, size=(4, 3, 2)))
    mu, std = planner._update(U, torch.tensor([0.0, 1.0, -1.0, 0.5], dtype=torch.float64),
                              torch.zeros(3, 2, dtype=torch.float64), torch.full((3, 2), 0.01, dtype=torch.float64))
    assert torch.isfinite(std).all() and torch.isfinite(mu).all()
    np.testing.assert_allclose(mu.numpy(), 0.9 * U[1].numpy(), rtol=1e-12)  # momentum 0.1 on a zero mean
    plan = planner.plan(model.x0, model.ee0, [0.2, 0.1], steps_left=3)
    assert np.all(np.isfinite(plan))


def test_nan_scores_are_ranked_last(model):
    planner = _planner(model, n_samples=4, n_elites=2)
    U = torch.as_tensor(np.random.default_rng(0).uniform(-0.05, 0.05, size=(4, 3, 2)))
    scores = torch.tensor([float("nan"), 1.0, -1.0, 0.5], dtype=torch.float64)  # topk alone ranks NaN first
    mu, _ = planner._update(U, scores, torch.zeros(3, 2, dtype=torch.float64), torch.full((3, 2), 0.01,
                                                                                          dtype=torch.float64))
    np.testing.assert_allclose(mu.numpy(), 0.9 * U[[1, 3]].mean(0).numpy(), rtol=1e-12)


def test_linearised_rollout_is_exact_at_the_mean_and_first_order_nearby(model):
    planner = _planner(model, rollout="linear", terminal_steps=2)
    exact = _planner(model, terminal_steps=2)
    rng = np.random.default_rng(5)
    U_bar = torch.as_tensor(rng.uniform(-0.03, 0.03, size=(6, 2)))
    x0, ee0 = torch.as_tensor(model.x0), torch.as_tensor(model.ee0)
    goal = TASK.goal_mesh(planner.rest_mesh, torch.tensor([0.2, -0.1], dtype=torch.float64))
    lin = planner.linearize(x0, ee0, U_bar)
    np.testing.assert_allclose(lin["Y_bar"].numpy(), model.rollout(U_bar[None].numpy()).Y[0], atol=1e-12)
    at_mean = planner.score_linear(lin, goal, U_bar[None], True)
    np.testing.assert_allclose(at_mean.numpy(), exact.score(x0, ee0, goal, U_bar[None], True).numpy(),
                               rtol=1e-5)  # the samples are scored in float32
    # a small perturbation: the linear prediction of the meshes is first-order accurate
    dU = torch.as_tensor(rng.normal(0, 1e-3, size=(4, 6, 2)))
    U = U_bar + dU
    lin_meshes = lin["Y_bar"] + torch.einsum("thd,ntd->nth", lin["C"], torch.stack(
        _linear_states(lin, dU), dim=1)) + torch.cat([torch.zeros(4, 1, 3, dtype=torch.float64),
                                                       torch.cumsum(torch.cat([torch.zeros(4, 6, 1, dtype=torch.float64),
                                                                               dU], -1), 1)], 1) @ lin["G"].T
    true_meshes = torch.as_tensor(model.rollout(U.numpy()).Y)
    change = (true_meshes - lin["Y_bar"]).abs().max()
    assert float((lin_meshes - true_meshes).abs().max()) < 0.05 * float(change)
    lin_scores = planner.score_linear(lin, goal, U, True) - at_mean
    true_scores = exact.score(x0, ee0, goal, U, True) - at_mean
    np.testing.assert_allclose(lin_scores.numpy(), true_scores.numpy(), rtol=0.2, atol=1e-4)


def _linear_states(lin, dU):
    dx = torch.zeros(dU.shape[0], lin["A"].shape[1], dtype=torch.float64)
    out = [dx]
    for t in range(dU.shape[1]):
        dx = dx @ lin["A"][t].T + dU[:, t] @ lin["B"][t].T
        out.append(dx)
    return out


def test_linear_rollout_plans_within_bounds_and_refuses_the_variance_penalty(model):
    plan = _planner(model, rollout="linear").plan(model.x0, model.ee0, [0.3, 0.1], steps_left=5)
    assert plan.shape == (5, 2) and np.all(np.abs(plan) <= 0.1 + 1e-12)
    with pytest.raises(ValueError, match="variance_penalty"):
        CEMPlanner(model, TASK, rollout="linear", variance_penalty=1.0)
    with pytest.raises(ValueError, match="rollout"):
        CEMPlanner(model, TASK, rollout="sampled")


def test_the_cem_optimizer_minimises_a_cost_callable_and_is_seeded():
    from agents.control.cem import CEMOptimizer, MPPIOptimizer

    target = torch.tensor([[0.3, -0.2], [0.1, 0.4], [-0.5, 0.0]], dtype=torch.float64)

    def cost(U):
        return ((U - target) ** 2).sum(dim=(1, 2))

    start = torch.zeros(3, 2, dtype=torch.float64)
    runs = [CEMOptimizer(n_samples=64, n_iters=20, init_std=0.3, momentum=0.1, bounds=(-0.45, 0.45), seed=3)
            .optimize(cost, start) for _ in range(2)]
    assert torch.equal(runs[0], runs[1]) and torch.equal(start, torch.zeros(3, 2, dtype=torch.float64))
    assert float(cost(runs[0][None])[0]) < 0.01 + 0.05 ** 2  # the bound clips target[2, 0] = -0.5 to -0.45
    assert float(runs[0].abs().max()) <= 0.45
    mppi = MPPIOptimizer(temperature=0.01, n_samples=64, n_iters=20, init_std=0.1, seed=3).optimize(cost, start)
    assert float(cost(mppi[None])[0]) < float(cost(start[None])[0])
    with pytest.raises(ValueError, match="n_elites"):
        CEMOptimizer(n_samples=4, n_elites=5)
    with pytest.raises(ValueError, match="bounds"):
        CEMOptimizer(n_samples=4, bounds=(1.0, -1.0))


def test_the_planner_is_its_optimizer_with_the_task_cost(model):
    """CEMPlanner.plan == CEMOptimizer.optimize of −score on the same seed, bit for bit."""
    from agents.control.cem import CEMOptimizer

    planner = _planner(model, n_samples=16, n_iters=2, seed=11)
    plan = planner.plan(model.x0, model.ee0, [0.2, 0.1], steps_left=5)
    x0, ee0 = torch.as_tensor(model.x0), torch.as_tensor(model.ee0)
    goal = TASK.goal_mesh(planner.rest_mesh, torch.tensor([0.2, 0.1], dtype=torch.float64))
    optimizer = CEMOptimizer(n_samples=16, n_iters=2, init_std=0.01, momentum=0.1, knot_steps=3,
                             bounds=(-planner.max_delta, planner.max_delta), seed=11)
    with torch.inference_mode():
        best = optimizer.optimize(lambda U: -planner.score(x0, ee0, goal, U, True), torch.zeros(5, 2, dtype=torch.float64))
    assert np.array_equal(plan, best.numpy())
