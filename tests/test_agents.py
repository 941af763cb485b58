"""Baselines, episode collection, SB3 training in the surrogate, and the model-based loop (resume)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from agents.control.baselines import MinJerkController, RandomPolicy, min_jerk_positions
from agents.control.sb3 import SB3Policy, train_in_surrogate
from agents.control.wrappers import LatentObservationWrapper
from agents.loop.mbrl import MBRLConfig, load_checkpoint, run_mbrl
from agents.loop.rollouts import OpenLoop, run_episodes
from cloth_gym import ClothDeadlineTransportEnv
from tests.agents_models import TASK, tiny_model


def test_import_agents_loads_no_submodule_and_every_public_name_resolves():
    import importlib
    import subprocess
    import sys

    import agents

    code = ("import sys, agents, agents.model, agents.control, agents.loop, agents.paper; "
            "print(sorted(m for m in sys.modules if m.startswith('agents.')), "
            "'torch' in sys.modules, 'pybullet' in sys.modules, 'stable_baselines3' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split("]")[0] + "]" == repr(sorted(f"agents.{n}" for n in ("model", "control", "loop", "paper")))
    assert out.stdout.split("]")[1].split() == ["False", "False", "False"]
    for name in agents.__all__:
        assert getattr(agents, name) is getattr(importlib.import_module(agents._EXPORTS[name]), name)
    for package in ("model", "control", "loop", "paper"):
        sub = importlib.import_module(f"agents.{package}")
        assert all(getattr(sub, name) is not None for name in sub.__all__)
    with pytest.raises(AttributeError, match="agents.loop' has no attribute 'nope'"):
        _ = importlib.import_module("agents.loop").nope


def test_min_jerk_plan_reaches_the_goal_smoothly_within_bounds():
    controller = MinJerkController(20, 0.3, max_delta=0.1)
    U = controller.plan([0.5, -0.2])
    assert U.shape == (20, 2) and np.all(np.abs(U) <= 0.1 + 1e-12)
    np.testing.assert_allclose(U.sum(0), [0.5, -0.2], atol=1e-12)
    assert controller.move_steps(np.array([0.5, 0.0])) == 10  # 1.875 · 0.5 / 0.1 → lengthened from 6
    positions = min_jerk_positions(np.array([1.0]), 10, 10)[:, 0]
    assert positions[0] == 0 and positions[-1] == pytest.approx(1.0) and np.all(np.diff(positions) >= 0)


def test_min_jerk_closed_loop_on_latent_obs_matches_open_loop():
    controller = MinJerkController(10, 0.5, latent_dim=2, ee0=(0.0, 0.0, 1.5))
    offset, ee = np.array([0.2, 0.1]), np.array([0.0, 0.0, 1.5])
    U = controller.plan(offset)
    for t in range(10):
        obs = np.concatenate([np.zeros(2), ee, offset, [(10 - t) / 10]])
        u = controller(obs)
        np.testing.assert_allclose(u, U[t], atol=1e-6)
        ee = ee + np.array([0.0, *u])


def test_random_policy_is_seeded_and_bounded():
    a, b = RandomPolicy(seed=3), RandomPolicy(seed=3)
    draws = np.stack([a() for _ in range(100)])
    np.testing.assert_array_equal(draws, np.stack([b() for _ in range(100)]))
    assert np.all(np.abs(draws) <= 0.1)


def test_run_episodes_records_applied_controls_and_meshes():
    env = ClothDeadlineTransportEnv(task=TASK)
    try:
        U = np.full((TASK.episode_steps, 2), 0.3)  # clipped to 0.1 by the env
        batch = run_episodes(env, OpenLoop(U), [0], goal_offsets=[(0.1, 0.0)])
    finally:
        env.close()
    assert batch.Ys[0].shape == (TASK.episode_steps + 1, 192) and batch.Us[0].shape == (TASK.episode_steps, 2)
    np.testing.assert_allclose(batch.Us[0], 0.1)
    held = batch.Ys[0][:, [56 * 3 + 1, 63 * 3 + 1]].mean(1)
    np.testing.assert_allclose(np.diff(held), 0.1, atol=1e-4)
    assert len(batch.success) == 1 and not batch.success[0]


@pytest.mark.slow
def test_short_sb3_run_in_the_surrogate_beats_random_on_the_true_sim():
    model = tiny_model()
    agent = train_in_surrogate(model, TASK, "ppo", total_steps=40_000, n_envs=256, seed=0)
    env = LatentObservationWrapper(gym.make("cloth_gym/ClothDeadlineTransport-v1", task=TASK), model)
    seeds = list(range(5))
    trained = run_episodes(env, SB3Policy(agent), seeds)
    rand = run_episodes(env, RandomPolicy(seed=0), seeds)
    assert np.mean(trained.returns) > np.mean(rand.returns)
    assert np.mean(trained.final_distance) < np.mean(rand.final_distance)


@pytest.mark.slow
def test_mbrl_loop_logs_checkpoints_and_resumes(tmp_path):
    config = MBRLConfig(iterations=2, initial_episodes=2, episodes_per_iter=1, eval_goals=2, max_iter=10,
                        n_samples=16, n_iters=1, task={"deadline_steps": 8})
    first = run_mbrl(MBRLConfig(**{**config.__dict__, "iterations": 1}), tmp_path, progress=False)
    assert len(first) == 1 and (tmp_path / "model.pt").exists()
    with pytest.raises(ValueError, match="different config"):
        run_mbrl(MBRLConfig(**{**config.__dict__, "seed": 5}), tmp_path, resume=True, progress=False)
    # resuming with more iterations continues from the checkpoint (same config except the count)
    log = run_mbrl(config, tmp_path, resume=True, progress=False)
    assert [row["iteration"] for row in log] == [0, 1]
    assert log[1]["real_steps"] > log[0]["real_steps"]
    assert np.isfinite(log[1]["model_error_new_episodes"])
    assert json.loads((tmp_path / "log.json").read_text())["log"] == log


def test_mbrl_loop_runs_on_the_configured_cloth_and_refuses_a_bad_one(tmp_path):
    """``MBRLConfig.cloth`` sets the true env's cloth (a 0.8 m cloth's top edge is 0.8 m wide in every
    stored episode); an unknown field or an out-of-range value is refused before any real step."""
    for bad, match in (({"sidelength": 0.8}, "ClothConfig fields"), ({"mass": -1.0}, "mass must be")):
        with pytest.raises(ValueError, match=match):
            MBRLConfig(cloth=bad)
    config = MBRLConfig(iterations=1, initial_episodes=1, episodes_per_iter=1, eval_goals=1, max_iter=5,
                        n_samples=8, n_iters=1, task={"deadline_steps": 4}, cloth={"side_length": 0.8})
    run_mbrl(config, tmp_path, progress=False)
    _, _, data, _ = load_checkpoint(tmp_path)
    for Y in data.Ys:
        corners = Y[0].reshape(-1, 3)[[56, 63]]  # the two held corners of the 8 x 8 mesh at t = 0
        assert np.linalg.norm(corners[0] - corners[1]) == pytest.approx(0.8, abs=0.02)
