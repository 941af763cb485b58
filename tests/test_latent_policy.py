"""Policies trained through the learned model: gradients, objective, noise, persistence, the loop."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from agents.control.differentiable import ModelSteps, differentiable, values_and_jacobians
from agents.control.latent_policy import LatentPolicy, LatentPolicyConfig, LatentRollout, train_latent_policy
from agents.control.surrogate import SurrogateBatch
from agents.control.vec_surrogate import VecCGPDMSurrogate
from agents.loop.evaluation import HELD_OUT_SEED_OFFSET
from agents.loop.mbrl import MBRLConfig, checkpoint_policy, run_mbrl
from cloth_gym.tasks import DeadlineTransportTask
from tests.agents_models import TASK, tiny_model


def _analytic(x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.sin(x) * u.sum(1, keepdim=True) + x ** 2, torch.exp(-x.square().sum(1, keepdim=True)) * u[:, :1]


def test_finite_difference_gradients_match_autograd_of_the_same_map():
    """The backward pass of :func:`differentiable` on a map with no graph equals autograd on its formula."""
    def no_graph(x, u):
        with torch.no_grad():
            return _analytic(x, u)

    gen = torch.Generator().manual_seed(0)
    x = torch.randn(5, 3, dtype=torch.float64, generator=gen)
    u = torch.randn(5, 2, dtype=torch.float64, generator=gen)
    weights = torch.randn(5, 3, dtype=torch.float64, generator=gen)
    grads = []
    for fn in (differentiable(no_graph), _analytic):
        xr, ur = x.clone().requires_grad_(), u.clone().requires_grad_()
        a, b = fn(xr, ur)
        ((a * weights).sum() + b.square().sum()).backward()
        grads.append((xr.grad, ur.grad))
    # central differences, h = 1e-4 (1 + |x|): truncation ~ h² |f'''| ≲ 1e-7 for these unit-scale maps
    torch.testing.assert_close(grads[0][0], grads[1][0], atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(grads[0][1], grads[1][1], atol=1e-6, rtol=1e-6)


def test_values_of_the_stacked_call_are_the_plain_call():
    x, u = torch.rand(4, 3, dtype=torch.float64), torch.rand(4, 2, dtype=torch.float64)
    values, jac = values_and_jacobians(_analytic, [x, u])
    torch.testing.assert_close(values[0], _analytic(x, u)[0], atol=0, rtol=0)
    assert jac[0][0].shape == (4, 3, 3) and jac[1][1].shape == (4, 1, 2)


def test_model_steps_match_the_models_own_predictions_and_are_differentiable():
    model = tiny_model()
    steps = ModelSteps(model)
    x = torch.as_tensor(model.x0)[None].repeat(3, 1).requires_grad_()
    u = torch.full((3, 2), 0.05, dtype=torch.float64, requires_grad=True)
    mean, var = steps.dynamics(x, u)
    ref_mean, ref_var = model.dynamics(x.detach(), u.detach())
    # the same call on a taller batch: equal up to the BLAS's summation order
    torch.testing.assert_close(mean.detach(), ref_mean.double(), atol=1e-12, rtol=1e-12)
    torch.testing.assert_close(var.detach(), ref_var.double(), atol=1e-12, rtol=1e-12)
    mean.sum().backward()
    assert torch.isfinite(x.grad).all() and torch.isfinite(u.grad).all() and u.grad.abs().sum() > 0


def test_training_lowers_the_loss_and_keeps_actions_in_bounds():
    config = LatentPolicyConfig(iterations=12, batch_size=16, eval_every=6, eval_goals=8, hidden=(16,), seed=1)
    policy, history = train_latent_policy(tiny_model(), TASK, config)
    assert len(history.loss) == 12 and history.eval_iteration == [0, 6, 12]
    assert np.mean(history.loss[-3:]) < np.mean(history.loss[:3])
    obs = np.random.default_rng(0).normal(size=(50, policy.obs_dim)) * 10
    actions = policy(obs)
    assert actions.shape == (50, 2) and actions.dtype == np.float32
    assert np.all(np.abs(actions) <= policy.max_delta + 1e-7)


def test_training_is_reproducible_from_its_seed():
    config = LatentPolicyConfig(iterations=3, batch_size=8, eval_every=3, eval_goals=4, hidden=(8,), seed=4)
    first, h1 = train_latent_policy(tiny_model(), TASK, config)
    second, h2 = train_latent_policy(tiny_model(), TASK, config)
    assert h1.loss == h2.loss
    obs = np.zeros((1, first.obs_dim))
    np.testing.assert_array_equal(first(obs), second(obs))


def test_rollout_success_is_the_tasks_own_success_at_the_deadline():
    """The objective's success flag equals ``task.is_success``-style ``step_success`` on the decoded meshes."""
    model = tiny_model()
    rollout = LatentRollout(model, TASK)
    policy = LatentPolicy(rollout.d + 3 + TASK.goal_dim, 2, (4,))
    offsets = torch.tensor([[0.2, 0.0], [-0.25, 0.1]], dtype=torch.float64)
    with torch.no_grad():
        out = rollout.run(policy, offsets, None, LatentPolicyConfig())
        # replay the same (near-zero) actions in the surrogate core and compare the final numbers
        core = SurrogateBatch(model, TASK, n=2)
        core.reset_rows(np.arange(2), offsets.numpy())
        for _ in range(TASK.episode_steps):
            result = core.step(policy(core.observations()))
    # the surrogate's observations are float32 (SB3's dtype): actions agree to ~1e-7 relative
    np.testing.assert_allclose(out["distance"].numpy(), result["distance"].numpy(), rtol=1e-5)
    np.testing.assert_allclose(out["speed"].numpy(), result["speed"].numpy(), rtol=1e-5)
    assert out["success"].tolist() == result["success"].tolist()


def test_terminal_cost_is_zero_at_the_goal_and_matches_the_success_thresholds():
    """On hand-made meshes the per-step term is distance/θ_d + speed/θ_v: < 2 whenever the task says success."""
    task = DeadlineTransportTask()
    goal = torch.zeros(1, 192, dtype=torch.float64)
    for shift, move in [(0.0, 0.0), (0.029, 0.0039), (0.031, 0.0), (0.0, 0.0041)]:
        mesh = goal + shift / np.sqrt(3)
        previous = mesh - move / np.sqrt(3)
        term = task.distance(mesh, goal) / task.success_threshold + task.speed(mesh, previous) / task.speed_threshold
        success = bool(task.step_success(mesh, goal, previous))
        assert success == (shift < 0.03 and move / task.dt < 0.08)
        if success:
            assert float(term) < 2.0
        if shift == 0 and move == 0:
            assert float(term) == 0.0


def test_variance_penalty_adds_the_summed_latent_variance():
    model = tiny_model()
    rollout = LatentRollout(model, TASK)
    policy = LatentPolicy(rollout.d + 3 + TASK.goal_dim, 2, (4,))
    offsets = torch.tensor([[0.2, 0.0]], dtype=torch.float64)
    with torch.no_grad():
        base = rollout.run(policy, offsets, None, LatentPolicyConfig())["cost"]
        penalised = rollout.run(policy, offsets, None, LatentPolicyConfig(variance_penalty=2.0))["cost"]
        X = torch.as_tensor(model.x0)[None]
        ee = torch.as_tensor(model.ee0)[None]
        total = 0.0
        for t in range(TASK.episode_steps):
            from agents.control.surrogate import latent_observation, pad_actions
            obs = latent_observation(TASK, X, ee, offsets, torch.tensor([TASK.episode_steps - t]))
            u = policy.actions(obs)
            mean, var = model.dynamics(X, u)
            total += float(var.mean())
            X, ee = mean.double(), ee + pad_actions(u)
    assert float(penalised - base) == pytest.approx(2.0 * total, rel=1e-9)


def test_episode_noise_is_one_draw_per_episode_and_step_noise_is_unchanged():
    model = tiny_model()
    core = SurrogateBatch(model, TASK, n=3, noise="episode", seed=0)
    core.reset_rows(np.arange(3), np.zeros((3, 2)))
    eps = core.eps.clone()
    assert eps.abs().sum() > 0
    X_before = core.X.clone()
    actions = np.full((3, 2), 0.02)
    mean, var = model.dynamics(X_before, torch.as_tensor(actions))
    core.step(actions)
    torch.testing.assert_close(core.X, mean.double() + var.double().sqrt() * eps)
    core.step(actions)
    torch.testing.assert_close(core.eps, eps)  # kept along the episode
    core.reset_rows(np.array([1]), np.zeros((1, 2)))
    assert not torch.equal(core.eps[1], eps[1]) and torch.equal(core.eps[0], eps[0])
    # stochastic=True is noise="step", draw for draw
    a = SurrogateBatch(model, TASK, n=2, stochastic=True, seed=3)
    b = SurrogateBatch(model, TASK, n=2, noise="step", seed=3)
    for core_ in (a, b):
        core_.reset_rows(np.arange(2), np.zeros((2, 2)))
        core_.step(np.zeros((2, 2)))
    torch.testing.assert_close(a.X, b.X, atol=0, rtol=0)
    with pytest.raises(ValueError, match="noise"):
        SurrogateBatch(model, TASK, noise="gaussian")


def test_deadline_as_termination_and_success_bonus_in_the_vec_env():
    model = tiny_model()
    plain = VecCGPDMSurrogate(model, n_envs=2, task=TASK, seed=0)
    shaped = VecCGPDMSurrogate(model, n_envs=2, task=TASK, seed=0, bootstrap_deadline=False, success_bonus=5.0)
    for vec in (plain, shaped):
        vec.reset()
    for _ in range(TASK.episode_steps):
        out = [vec.step(np.zeros((2, 2), dtype=np.float32)) for vec in (plain, shaped)]
    (_, r0, d0, i0), (_, r1, d1, i1) = out
    assert d0.all() and d1.all()
    assert all(info["TimeLimit.truncated"] for info in i0)
    assert not any(info["TimeLimit.truncated"] for info in i1)
    expected = r0 + 5.0 * np.array([info["is_success"] for info in i0], dtype=np.float32)
    np.testing.assert_allclose(r1, expected, rtol=1e-6)
    with pytest.raises(ValueError, match="success_bonus"):
        VecCGPDMSurrogate(model, n_envs=1, task=TASK, success_bonus=float("nan"))


def test_policy_save_load_round_trip_and_refusals(tmp_path):
    policy = LatentPolicy(8, 2, (5, 3), obs_mean=np.arange(8.0), obs_std=np.full(8, 2.0), seed=2)
    path = policy.save(tmp_path / "policy.pt")
    loaded = LatentPolicy.load(path)
    obs = np.random.default_rng(1).normal(size=(4, 8))
    np.testing.assert_array_equal(policy(obs), loaded(obs))
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ValueError, match="policy"):
        LatentPolicy.load(path)
    with pytest.raises(ValueError, match="obs"):
        policy(np.full(8, np.nan))
    with pytest.raises(ValueError, match="iterations"):
        LatentPolicyConfig(iterations=-1)
    with pytest.raises(ValueError, match="hidden"):
        LatentPolicyConfig(hidden=())


def test_policy_route_of_the_loop_checkpoints_the_policy_and_resumes_to_the_same_log(tmp_path):
    settings = dict(initial_episodes=1, episodes_per_iter=1, eval_goals=1, max_iter=5, model_kind="pca",
                    agent="policy", task={"deadline_steps": 12}, policy_refine_iterations=2,
                    policy={"iterations": 3, "batch_size": 8, "eval_every": 3, "eval_goals": 4, "hidden": [8]})
    straight = run_mbrl(MBRLConfig(iterations=2, **settings), tmp_path / "a", progress=False)
    run_mbrl(MBRLConfig(iterations=1, **settings), tmp_path / "b", progress=False)
    first_policy = checkpoint_policy(tmp_path / "b")
    assert isinstance(first_policy, LatentPolicy)
    resumed = run_mbrl(MBRLConfig(iterations=2, **settings), tmp_path / "b", resume=True, progress=False)
    def comparable(log):  # wall time differs; NaN (no model error in iteration 0) compares as text
        return json.dumps([{k: v for k, v in row.items() if k != "wall_s"} for row in log])

    assert comparable(straight) == comparable(resumed)
    obs = np.zeros((1, first_policy.obs_dim))
    np.testing.assert_array_equal(checkpoint_policy(tmp_path / "a")(obs), checkpoint_policy(tmp_path / "b")(obs))
    with pytest.raises(ValueError, match="agent"):
        MBRLConfig(agent="dreamer")
    with pytest.raises(ValueError, match="seed"):
        MBRLConfig(agent="policy", policy={"seed": 1})


def test_train_agent_then_evaluate_agent_scripts_round_trip(tmp_path):
    """The README's next steps at tiny sizes: train_agent writes agent.pt, evaluate_agent reads it back."""
    from tests.test_scripts import load_script

    train = load_script("train_agent")
    rows = train.main(["--algo", "latent", "--iterations", "2", "--goals", "1", "--train-episodes", "1",
                       "--inner", "pca", "--out-dir", str(tmp_path)])
    assert rows[0]["controller"].startswith("LatentPolicy") and "surrogate_success" in rows[0]
    assert (tmp_path / "training_history.csv").read_text().startswith("iteration,training_loss")
    evaluate = load_script("evaluate_agent")
    again = evaluate.main(["--model", str(tmp_path / "model_pca.pt"), "--agent", str(tmp_path / "agent.pt"),
                           "--goals", "1", "--seed", str(HELD_OUT_SEED_OFFSET), "--out-dir", str(tmp_path)])
    assert again[0]["success"] == rows[0]["success"]
    assert again[0]["final_distance_m"] == pytest.approx(rows[0]["final_distance_m"], rel=1e-9)
    assert (tmp_path / "agent_true_cloth.gif").stat().st_size > 0
    ppo = train.main(["--algo", "ppo", "--steps", "40", "--n-envs", "2", "--goals", "1", "--train-episodes", "1",
                      "--inner", "pca", "--csv-log", str(tmp_path / "logs"), "--out-dir", str(tmp_path / "ppo")])
    assert ppo[0]["controller"].startswith("PPO")
    assert (tmp_path / "logs" / "progress.csv").exists() and (tmp_path / "ppo" / "agent.pt").exists()


def test_progress_bars_only_on_a_terminal(monkeypatch):
    import io
    import sys

    from cloth_gym.utils import show_progress

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert not show_progress(True)  # a log file: no bar
    monkeypatch.setattr(sys, "stderr", Terminal())
    assert show_progress(True) and not show_progress(False)


def test_fresh_policy_per_refit_trains_the_full_budget_each_time():
    from agents.loop.mbrl import policy_config

    warm = MBRLConfig(agent="policy", policy={"iterations": 30}, policy_refine_iterations=5)
    fresh = MBRLConfig(agent="policy", policy={"iterations": 30}, policy_refine_iterations=5, policy_warm_start=False)
    assert [policy_config(warm, i).iterations for i in range(3)] == [30, 5, 5]
    assert [policy_config(fresh, i).iterations for i in range(3)] == [30, 30, 30]
    assert policy_config(warm, 1).seed != policy_config(warm, 2).seed  # SeedSequence([seed, iteration])
    with pytest.raises(ValueError, match="policy_warm_start"):
        MBRLConfig(policy_warm_start="no")
