"""Tasks on mesh arrays: numpy and torch agree, batch over leading axes, torch stays differentiable."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from cloth_gym.tasks import TransportTask, mean_node_distance, translate_mesh

N_NODES = 64


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def _reference_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean node distance by an explicit loop over nodes, for a single pair of [N, 3] meshes."""
    return sum(float(np.sqrt(((a[k] - b[k]) ** 2).sum())) for k in range(len(a))) / len(a)


def test_mean_node_distance_matches_loop_and_both_layouts(rng):
    a, b = rng.normal(size=(N_NODES, 3)), rng.normal(size=(N_NODES, 3))
    expected = _reference_distance(a, b)
    assert mean_node_distance(a, b) == pytest.approx(expected, rel=1e-12)
    assert mean_node_distance(a.reshape(-1), b.reshape(-1)) == pytest.approx(expected, rel=1e-12)


def test_mean_node_distance_of_pure_translation_is_its_length(rng):
    mesh = rng.normal(size=(N_NODES, 3))
    shift = np.array([0.0, 0.3, -0.4])
    assert mean_node_distance(mesh + shift, mesh) == pytest.approx(0.5, abs=1e-12)


def test_mean_node_distance_batches_and_broadcasts(rng):
    a, b = rng.normal(size=(4, 5, 3 * N_NODES)), rng.normal(size=(3 * N_NODES,))
    batched = mean_node_distance(a, b)
    assert batched.shape == (4, 5)
    per_sample = [[mean_node_distance(a[i, j], b) for j in range(5)] for i in range(4)]
    np.testing.assert_allclose(batched, per_sample, rtol=1e-12)


def test_numpy_and_torch_agree(rng):
    a, b = rng.normal(size=(6, 3 * N_NODES)), rng.normal(size=(6, 3 * N_NODES))
    task = TransportTask()
    np_out = task.reward(a, b)
    torch_out = task.reward(torch.from_numpy(a), torch.from_numpy(b))
    assert isinstance(torch_out, torch.Tensor) and torch_out.dtype == torch.float64
    np.testing.assert_allclose(torch_out.numpy(), np_out, rtol=1e-12)
    np.testing.assert_array_equal(
        task.is_success(torch.from_numpy(a), torch.from_numpy(b)).numpy(), task.is_success(a, b)
    )


def test_torch_reward_gradient_is_the_mean_unit_direction(rng):
    desired = torch.from_numpy(rng.normal(size=(N_NODES, 3)))
    achieved = (desired + torch.from_numpy(rng.normal(size=(N_NODES, 3)))).requires_grad_(True)
    TransportTask().reward(achieved, desired).backward()
    diff = (achieved - desired).detach()
    expected = -diff / torch.linalg.vector_norm(diff, dim=-1, keepdim=True) / N_NODES
    torch.testing.assert_close(achieved.grad, expected)


def test_torch_gradient_at_the_goal_is_finite():
    goal = torch.zeros(N_NODES, 3, dtype=torch.float64)
    achieved = goal.clone().requires_grad_(True)
    TransportTask().reward(achieved, goal).backward()
    assert torch.isfinite(achieved.grad).all()


def test_mixed_numpy_torch_raises_type_error():
    with pytest.raises(TypeError, match="achieved"):
        mean_node_distance(np.zeros(192), torch.zeros(192))


@pytest.mark.parametrize("shape", [(190,), (64, 4), ()])
def test_bad_mesh_shape_raises_value_error(shape):
    with pytest.raises(ValueError, match="achieved"):
        mean_node_distance(np.zeros(shape), np.zeros(shape))


def test_node_count_mismatch_raises():
    with pytest.raises(ValueError, match="nodes"):
        mean_node_distance(np.zeros(192), np.zeros(189))


def test_goal_mesh_translates_rest_mesh_in_y_and_z_only(rng):
    rest = rng.normal(size=(N_NODES, 3))
    goal = TransportTask().goal_mesh(rest, np.array([0.1, -0.2]))
    np.testing.assert_allclose(goal - rest, np.tile([0.0, 0.1, -0.2], (N_NODES, 1)), atol=1e-15)
    flat = TransportTask().goal_mesh(rest.reshape(-1), np.array([0.1, -0.2]))
    np.testing.assert_array_equal(flat, goal.reshape(-1))


def test_goal_mesh_batched_over_offsets_numpy_and_torch(rng):
    rest = rng.normal(size=(N_NODES, 3))
    offsets = rng.uniform(-0.3, 0.3, size=(5, 2))
    batched = translate_mesh(rest, offsets)
    assert batched.shape == (5, N_NODES, 3)
    for i in range(5):
        np.testing.assert_allclose(batched[i], translate_mesh(rest, offsets[i]), rtol=0, atol=0)
    as_torch = translate_mesh(torch.from_numpy(rest), torch.from_numpy(offsets))
    np.testing.assert_allclose(as_torch.numpy(), batched, rtol=1e-15)


def test_goal_offset_sampling_is_seeded_uniform_and_in_range():
    task = TransportTask(goal_range=(0.3, 0.1))
    draws = np.array([task.sample_goal_offset(np.random.default_rng(s)) for s in range(2000)])
    assert np.all(np.abs(draws) <= [0.3, 0.1])
    # Uniform on ±h: std = h / sqrt(3); 2000 draws pin it to ~2 %.
    np.testing.assert_allclose(draws.std(axis=0), np.array([0.3, 0.1]) / np.sqrt(3), rtol=0.06)
    np.testing.assert_array_equal(
        task.sample_goal_offset(np.random.default_rng(7)), task.sample_goal_offset(np.random.default_rng(7))
    )


def test_success_threshold_boundary(rng):
    task = TransportTask(success_threshold=0.02)
    goal = rng.normal(size=(N_NODES, 3))
    near = goal + np.array([0.0, 0.0, 0.019])
    far = goal + np.array([0.0, 0.021, 0.0])
    assert task.is_success(near, goal) and not task.is_success(far, goal)
    np.testing.assert_array_equal(task.is_success(np.stack([near, far]), goal), [True, False])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"goal_range": (0.3,)}, "goal_range"),
        ({"goal_range": (-0.1, 0.3)}, "goal_range"),
        ({"goal_range": (np.nan, 0.3)}, "goal_range"),
        ({"success_threshold": 0.0}, "success_threshold"),
        ({"success_threshold": float("inf")}, "success_threshold"),
    ],
)
def test_bad_task_parameters_raise_value_error(kwargs, field):
    with pytest.raises(ValueError, match=field):
        TransportTask(**kwargs)


def test_check_goal_offset():
    task = TransportTask(goal_range=(0.3, 0.3))
    np.testing.assert_array_equal(task.check_goal_offset((0.3, -0.1)), [0.3, -0.1])
    for bad in [(0.4, 0.0), (0.1,), (np.nan, 0.0)]:
        with pytest.raises(ValueError, match="goal_offset"):
            task.check_goal_offset(bad)


# ----------------------------------------------------------------------------- deadline transport
from cloth_gym.tasks import DeadlineTransportTask, mean_node_speed  # noqa: E402


def test_deadline_reward_is_distance_plus_weighted_speed_numpy_and_torch(rng):
    task = DeadlineTransportTask(speed_weight=0.2, dt=0.05)
    a, b, prev = (rng.normal(size=(4, 3 * N_NODES)) for _ in range(3))
    expected = -(mean_node_distance(a, b) + 0.2 * mean_node_distance(a, prev) / 0.05)
    np.testing.assert_allclose(task.step_reward(a, b, prev), expected, rtol=1e-12)
    as_torch = task.step_reward(*(torch.from_numpy(x) for x in (a, b, prev)))
    np.testing.assert_allclose(as_torch.numpy(), expected, rtol=1e-12)


def test_deadline_success_needs_both_distance_and_speed(rng):
    task = DeadlineTransportTask(success_threshold=0.04, speed_threshold=0.1, dt=0.05)
    goal = rng.normal(size=(N_NODES, 3))
    near = goal + np.array([0.0, 0.03, 0.0])
    slow_prev = near - np.array([0.0, 0.004, 0.0])  # 0.08 m/s
    fast_prev = near - np.array([0.0, 0.006, 0.0])  # 0.12 m/s
    far = goal + np.array([0.0, 0.05, 0.0])
    assert task.step_success(near, goal, slow_prev)
    assert not task.step_success(near, goal, fast_prev)
    assert not task.step_success(far, goal, far)
    assert mean_node_speed(near, fast_prev, 0.05) == pytest.approx(0.12)


def test_deadline_goal_features_and_protocol():
    task = DeadlineTransportTask(deadline_steps=20)
    assert task.episode_steps == 20 and task.goal_dim == 3
    np.testing.assert_allclose(task.goal_features(np.array([0.1, -0.2]), 5), [0.1, -0.2, 0.25])
    feats = task.goal_features(torch.zeros(3, 2, dtype=torch.float64), torch.tensor([20.0, 10.0, 0.0]))
    np.testing.assert_allclose(feats[:, 2].numpy(), [1.0, 0.5, 0.0])
    assert not task.terminated(np.zeros((2, 192)), np.ones((2, 192))).any()
    assert TransportTask().goal_dim == 2 and TransportTask().episode_steps == 100


def test_deadline_goals_skip_small_offsets_with_min_offset_y():
    task = DeadlineTransportTask(goal_range=(0.3, 0.15), min_offset_y=0.15)
    rng = np.random.default_rng(0)
    goals = np.array([task.sample_goal_offset(rng) for _ in range(400)])
    assert np.all((np.abs(goals[:, 0]) >= 0.15) & (np.abs(goals[:, 0]) <= 0.3)) and np.all(np.abs(goals[:, 1]) <= 0.15)
    assert 0.35 < np.mean(goals[:, 0] > 0) < 0.65  # both signs
    task.check_goal_offset([0.05, 0.0])  # a user goal inside the box stays allowed


def test_deadline_goals_without_min_offset_are_the_transport_box_draws():
    box, deadline = TransportTask(goal_range=(0.5, 0.3)), DeadlineTransportTask(goal_range=(0.5, 0.3), min_offset_y=0.0)
    for seed in range(5):
        np.testing.assert_array_equal(deadline.sample_goal_offset(np.random.default_rng(seed)),
                                      box.sample_goal_offset(np.random.default_rng(seed)))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"deadline_steps": 0}, "deadline_steps"), ({"speed_threshold": 0.0}, "speed_threshold"),
     ({"speed_weight": -1.0}, "speed_weight"), ({"dt": float("nan")}, "dt"), ({"goal_range": (1.0,)}, "goal_range"),
     ({"min_offset_y": 0.6}, "min_offset_y"), ({"min_offset_y": -0.1}, "min_offset_y")],
)
def test_bad_deadline_parameters_raise_value_error(kwargs, field):
    with pytest.raises(ValueError, match=field):
        DeadlineTransportTask(**kwargs)


# ----------------------------------------------------------------------------- the deadline env
def test_deadline_v1_is_the_default_task_and_v0_keeps_the_first_parameters():
    import gymnasium as gym

    from cloth_gym import DEADLINE_TRANSPORT_V0

    v1 = gym.make("cloth_gym/ClothDeadlineTransport-v1")
    with pytest.warns(DeprecationWarning, match="out of date"):
        v0 = gym.make("cloth_gym/ClothDeadlineTransport-v0")
    try:
        assert v1.unwrapped.task == DeadlineTransportTask()
        assert v1.unwrapped.task.min_offset_y == 0.15 and v1.unwrapped.task.success_threshold == 0.03
        assert v0.unwrapped.task == DEADLINE_TRANSPORT_V0
        assert DEADLINE_TRANSPORT_V0.goal_range == (0.5, 0.3) and DEADLINE_TRANSPORT_V0.success_threshold == 0.04
        v1.reset(seed=0)
        assert 0.15 <= abs(v1.unwrapped.goal_offset[0]) <= 0.3
    finally:
        v1.close()
        v0.close()


def test_deadline_env_registered_checked_and_observation_layout():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import cloth_gym  # noqa: F401
    from cloth_gym import ClothDeadlineTransportEnv

    task = DeadlineTransportTask(deadline_steps=4)
    env = gym.make("cloth_gym/ClothDeadlineTransport-v1", task=task)
    try:
        assert isinstance(env.unwrapped, ClothDeadlineTransportEnv) and env.unwrapped.episode_steps == 4
        check_env(env.unwrapped, skip_render_check=True)
        obs, info = env.reset(seed=0, options={"goal_offset": (0.2, -0.1)})
        assert obs.shape == (2 * 192 + 3,) and np.all(obs[192:384] == 0)
        np.testing.assert_allclose(obs[384:], [0.2, -0.1, 1.0], atol=1e-6)
        for t in range(4):
            prev = obs[:192].astype(np.float64)
            obs, reward, terminated, truncated, info = env.step(np.array([0.05, 0.0], dtype=np.float32))
            np.testing.assert_allclose(obs[192:384], (obs[:192] - prev) / 0.05, atol=1e-3)
            assert info["speed"] == pytest.approx(float(mean_node_speed(obs[:192].astype(np.float64), prev, 0.05)),
                                                  rel=1e-5)
            assert reward == pytest.approx(-(info["distance"] + task.speed_weight * info["speed"]), rel=1e-6)
            assert truncated == (t == 3) and not terminated
            assert obs[-1] == pytest.approx((3 - t) / 4)
        assert info["is_success"] is False  # moved 0.2 m at the deadline, still moving
    finally:
        env.close()
    with pytest.raises(ValueError, match="episode_steps"):
        ClothDeadlineTransportEnv(episode_steps=10)
    with pytest.raises(TypeError, match="task"):
        ClothDeadlineTransportEnv(task=TransportTask())
