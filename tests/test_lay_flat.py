"""cloth_gym/ClothLayFlat-v0: the table, the task functions (batched, numpy = torch), the env's API and
checks, and the qualification study at toy size."""

from __future__ import annotations

import copy
import dataclasses
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import cloth_gym
from cloth_gym import ClothLayFlatEnv, LayFlatTask
from cloth_gym.envs.lay_flat_env import table_of
from cloth_gym.sim.table import Table, TableClothSim
from cloth_gym.tasks import coverage

ENV_ID = "cloth_gym/ClothLayFlat-v0"
TASK = LayFlatTask()
# A two-phase move that lays the cloth on the table: swing over to (final + 0.55, 1.5) in 14 steps,
# down to the final position in 6 (the study's knot paths, agents.studies.lay_flat_qualification).
SWING, LAY = 14, 6


@pytest.fixture(scope="module")
def env():
    env = ClothLayFlatEnv()
    yield env
    env.close()


@pytest.fixture(scope="module")
def long_env():
    """The task with a 3 s deadline: time for the laid cloth to come to rest whatever the move."""
    env = ClothLayFlatEnv(task=LayFlatTask(deadline_steps=60))
    yield env
    env.close()


def lay(env: ClothLayFlatEnv, offset=(0.0, 0.0), seed: int = 0, hold: int = 0):
    """Lay the cloth with the two-phase move; returns the meshes [T+1, 64, 3] and the last info."""
    from agents.studies.lay_flat_qualification import knot_path, two_phase_knots

    offset = np.asarray(offset, dtype=np.float64)
    env.reset(seed=seed, options={"goal_offset": offset})
    targets = knot_path(two_phase_knots(env, offset, 0.55, 1.5, SWING, LAY), env.episode_steps)
    meshes, info = [env.sim.mesh], {}
    for target in targets:
        _, _, _, _, info = env.step((target - env.sim.ee_position[1:]).astype(np.float32))
        meshes.append(env.sim.mesh)
    for _ in range(hold):  # past the deadline: drive the sim directly (the env's episode is over)
        meshes.append(env.sim.step(np.zeros(3)))
    return np.stack(meshes), info


# ----------------------------------------------------------------------------- the task functions
def test_goal_mesh_is_flat_on_the_table_top_with_the_far_edge_at_the_goal():
    goal = TASK.goal_mesh(np.zeros((64, 3)), np.array([0.1, 0.0]))
    assert goal.shape == (64, 3)
    np.testing.assert_allclose(goal[:, 2], TASK.table_top + TASK.rest_height)
    np.testing.assert_allclose(goal[:8, 1], TASK.nominal_far_y + 0.1)  # row 0: the free edge
    np.testing.assert_allclose(goal[56:, 1], TASK.nominal_far_y + 0.1 - TASK.side_length)  # the held edge
    np.testing.assert_allclose(TASK.final_hand_position([0.1, 0.0]), [goal[56:, 1].mean(), TASK.hand_floor])
    assert goal[:, 0].min() == -0.5 and goal[:, 0].max() == 0.5
    table = table_of(TASK)
    assert np.all((goal[:, 0] > table.low[0]) & (goal[:, 0] < table.high[0]))
    assert np.all((goal[:, 1] > table.low[1]) & (goal[:, 1] < table.high[1]))
    flat = TASK.goal_mesh(np.zeros(192), np.zeros(2))
    assert flat.shape == (192,)


def test_task_functions_are_batched_and_agree_between_numpy_and_torch():
    rng = np.random.default_rng(0)
    offsets = np.stack([TASK.sample_goal_offset(rng) for _ in range(6)]).reshape(2, 3, 2)
    goals = TASK.goal_mesh(np.zeros((64, 3)), offsets)  # [2, 3, 64, 3]
    achieved = goals + rng.normal(0, 0.03, goals.shape)
    previous = achieved + rng.normal(0, 0.002, goals.shape)
    t = {name: torch.as_tensor(a) for name, a in (("a", achieved), ("g", goals), ("p", previous))}
    assert torch.allclose(TASK.goal_mesh(torch.zeros(64, 3, dtype=torch.float64), torch.as_tensor(offsets)), t["g"])
    for name in ("step_reward", "step_success", "terminated"):
        got_np = getattr(TASK, name)(achieved, goals, previous)
        got_t = getattr(TASK, name)(t["a"], t["g"], t["p"])
        assert got_np.shape == (2, 3) and tuple(got_t.shape) == (2, 3)
        np.testing.assert_allclose(np.asarray(got_np, dtype=np.float64), got_t.numpy().astype(np.float64))
    cov_np, cov_t = TASK.coverage(achieved, goals), TASK.coverage(t["a"], t["g"])
    assert cov_np.shape == (2, 3)
    np.testing.assert_allclose(cov_np, cov_t.numpy())
    assert TASK.goal_features(offsets, 7.0).shape == (2, 3, 3)
    np.testing.assert_allclose(TASK.goal_features(t["g"][..., 0, :2], 7.0).numpy()[..., 2], 7 / 35)
    # every sample's value equals the unbatched one
    np.testing.assert_allclose(TASK.step_reward(achieved[1, 2], goals[1, 2], previous[1, 2]),
                               TASK.step_reward(achieved, goals, previous)[1, 2])
    # the reward is differentiable in torch
    a = t["a"].clone().requires_grad_(True)
    TASK.step_reward(a, t["g"], t["p"]).sum().backward()
    assert a.grad is not None and torch.isfinite(a.grad).all()


def test_success_and_coverage_on_hand_made_meshes():
    goal = TASK.goal_mesh(np.zeros((64, 3)), np.zeros(2))
    assert bool(TASK.step_success(goal, goal, goal))
    assert TASK.coverage(goal, goal) == 1.0
    half = goal + np.array([0.0, 0.5, 0.0])  # slid half a side along the table
    assert TASK.coverage(half, goal) == pytest.approx(0.5, abs=0.05)
    assert not bool(TASK.step_success(half, goal, half))
    near = goal + np.array([0.0, 0.0, 0.035])  # 3.5 cm above: within the distance threshold
    assert bool(TASK.step_success(near, goal, near)) and TASK.distance(near, goal) == pytest.approx(0.035)
    moving = goal + np.array([0.0, 0.06 * TASK.dt, 0.0])  # 0.06 m/s since the last step
    assert not bool(TASK.step_success(goal, goal, moving))
    hanging = np.stack([goal[:, 0], np.zeros(64), 1.5 - (np.arange(64) // 8)[::-1] / 7], axis=1)  # vertical
    assert TASK.coverage(hanging, goal) == 0.0


def test_task_refuses_bad_fields_and_goals():
    with pytest.raises(ValueError, match="must lie on the table"):
        LayFlatTask(nominal_far_y=2.3)
    with pytest.raises(ValueError, match="deadline_steps"):
        LayFlatTask(deadline_steps=0)
    with pytest.raises(ValueError, match="table_far_y"):
        LayFlatTask(table_near_y=1.0, table_far_y=0.5)
    with pytest.raises(ValueError, match="success_threshold"):
        LayFlatTask(success_threshold="0.04")
    with pytest.raises(ValueError, match="outside ±goal_range"):
        TASK.check_goal_offset([0.3, 0.0])
    with pytest.raises(ValueError, match="ΔZ must stay"):
        TASK.check_goal_offset([0.0, 0.05])
    with pytest.raises(ValueError, match="goal_offset"):
        TASK.check_goal_offset([0.1])
    with pytest.raises(TypeError, match="both be np.ndarray or both torch.Tensor"):
        TASK.step_reward(np.zeros(192), torch.zeros(192), np.zeros(192))
    with pytest.raises(ValueError, match="n_side"):
        coverage(np.zeros((16, 3)), np.zeros((16, 3)), n_side=8)


# ----------------------------------------------------------------------------- the table
def test_table_is_where_the_task_says_and_clears_the_hanging_cloth(env):
    table = env.sim.table
    assert table == table_of(env.task) and table.top == env.task.table_top
    client = env.sim.bullet_handles.client
    low, high = client.getAABB(env.sim.table_id)
    np.testing.assert_allclose(low, table.low, atol=0.05)  # Bullet pads AABBs by its margin
    np.testing.assert_allclose(high, table.high, atol=0.05)
    assert table.clearance(env.sim.rest_mesh).min() > 0.1
    with pytest.raises(ValueError, match="clear it"):
        TableClothSim(table=Table((-1.0, -0.5, 0.0), (1.0, 0.5, 0.7)))  # under the hanging cloth
    with pytest.raises(TypeError, match="Table"):
        TableClothSim(table=None)


def test_the_table_stops_the_cloth_at_its_top(long_env):
    meshes, info = lay(long_env, offset=(0.05, 0.0), seed=1)
    over = lambda m: (np.abs(m[:, 0]) < TASK.table_half_width) & (m[:, 1] > TASK.table_near_y)  # noqa: E731
    for mesh in meshes:  # no node above the table footprint is ever below its top
        assert np.all(mesh[over(mesh), 2] > TASK.table_top - 0.005)
    final = meshes[-1]
    assert over(final).all()  # laid: every node on the table ...
    np.testing.assert_allclose(final[:, 2], TASK.table_top + TASK.rest_height, atol=0.01)  # ... resting on its top
    assert info["is_success"] and info["coverage"] > 0.95 and not info["sim_unstable"]


def test_hands_never_go_below_the_floor(env):
    env.reset(seed=0)
    for _ in range(env.episode_steps):
        _, _, _, truncated, info = env.step(np.array([0.0, -0.1], dtype=np.float32))
    assert truncated and info["ee_position"][2] == pytest.approx(TASK.hand_floor, abs=1e-6)


@pytest.mark.slow
def test_the_cloth_stays_on_the_table_over_ten_seconds_of_rest(long_env):
    meshes, info = lay(long_env, seed=2, hold=200)  # 10 s more at rest, the hands holding
    assert info["is_success"]
    rest = meshes[-200:]
    assert rest[..., 2].min() > TASK.table_top - 0.005
    assert np.abs(rest - rest[0]).max() < 0.01  # still where it was laid


# ----------------------------------------------------------------------------- the env
def test_gym_make_passes_the_checkers():
    env = gym.make(ENV_ID)
    try:
        assert env.spec.max_episode_steps == env.unwrapped.episode_steps == TASK.deadline_steps
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            gym_check_env(env.unwrapped, skip_render_check=True)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sb3_check_env(env, warn=True)
        other = [str(w.message) for w in caught if "symmetric and normalized Box action space" not in str(w.message)]
        assert other == []
    finally:
        env.close()


def test_observation_layout_and_info(env):
    obs, info = env.reset(seed=0)
    assert obs.shape == (387,) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    np.testing.assert_allclose(obs[:192], env.sim.mesh.reshape(-1), atol=1e-6)
    assert np.all(obs[192:384] == 0)  # velocities are zero at reset
    np.testing.assert_allclose(obs[384:], [*info["goal_offset"], 1.0], atol=1e-6)
    obs, reward, terminated, truncated, info = env.step(np.array([0.05, 0.02], dtype=np.float32))
    assert set(info) >= {"distance", "speed", "coverage", "goal_offset", "is_success"}
    assert not terminated and not truncated and info["is_success"] is False
    assert reward == pytest.approx(-(info["distance"] + TASK.speed_weight * info["speed"]))
    np.testing.assert_allclose(obs[384:], [*info["goal_offset"], 34 / 35], atol=1e-6)


def test_seeded_resets_are_reproducible_and_goals_follow_the_seed(env):
    first, info_a = env.reset(seed=5)
    actions = [np.array([0.08, 0.03], dtype=np.float32)] * 5
    run_a = [env.step(a)[0] for a in actions]
    second, info_b = env.reset(seed=5)
    run_b = [env.step(a)[0] for a in actions]
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(np.stack(run_a), np.stack(run_b))
    np.testing.assert_array_equal(info_a["goal_offset"], info_b["goal_offset"])
    _, info_c = env.reset(seed=6)
    assert info_c["goal_offset"][0] != info_a["goal_offset"][0] and info_c["goal_offset"][1] == 0
    np.testing.assert_allclose(info_a["goal_offset"], TASK.sample_goal_offset(np.random.default_rng(5)), atol=1e-7)
    _, info_d = env.reset(options={"goal_offset": (0.12, 0.0)})
    np.testing.assert_allclose(info_d["goal_offset"], [0.12, 0.0], atol=1e-7)


def test_copy_replays_the_episode_with_the_table(env):
    env.reset(seed=3)
    for _ in range(12):
        env.step(np.array([0.1, 0.05], dtype=np.float32))
    twin = copy.deepcopy(env)
    try:
        np.testing.assert_array_equal(twin.sim.mesh, env.sim.mesh)
        a, b = env.step(np.array([0.0, -0.1], dtype=np.float32)), twin.step(np.array([0.0, -0.1], dtype=np.float32))
        np.testing.assert_array_equal(a[0], b[0])
    finally:
        twin.close()


def test_bad_options_and_arguments_give_clear_errors(env):
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"goal": (0.1, 0.0)})
    with pytest.raises(ValueError, match="outside ±goal_range"):
        env.reset(options={"goal_offset": (0.5, 0.0)})
    with pytest.raises(ValueError, match="goal_offset must be two finite numbers"):
        env.reset(options={"goal_offset": "far"})
    with pytest.raises(ValueError, match="goal_offset must be finite"):
        env.reset(options={"goal_offset": (np.nan, 0.0)})
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(TypeError, match="LayFlatTask"):
        ClothLayFlatEnv(task=cloth_gym.DeadlineTransportTask())
    with pytest.raises(ValueError, match="episode_steps is set by task.deadline_steps"):
        ClothLayFlatEnv(episode_steps=10)
    with pytest.raises(ValueError, match="the task's cloth"):
        ClothLayFlatEnv(task=LayFlatTask(side_length=0.9, nominal_far_y=1.4))


# ----------------------------------------------------------------------------- the qualification study
def test_qualification_study_at_toy_size(tmp_path, monkeypatch):
    from agents.studies import lay_flat_qualification as q

    monkeypatch.setattr(q, "TWO_PHASE_GRID", {"reach": (0.55,), "height": (1.5,), "swing_steps": (14.0,),
                                              "lay_steps": (6.0,)})
    config = q.LayFlatQualificationConfig(goals=2, oracle_goals=1, fractions=(0.5,), tuning_goals=1,
                                          oracle_samples=2, oracle_iters=1, oracle_elites=1, oracle_library=1)
    assert q.tuning_goals(config)[1][0].tolist() == [0.0, 0.0]  # one tuning goal: the middle of the range
    result = q.run(config)
    names = [b.name for b in result.batches]
    assert names[0].startswith("min-jerk") and names[1].startswith("two-phase") and names[2].startswith("dynamics")
    oracle, two_phase = result.batches[2], result.batches[1]
    assert oracle.notes["replay_matches"] == 1 and oracle.true_steps == [2 * TASK.deadline_steps]
    # the oracle's family holds the tuned script, which seeds its first population: never worse on a goal
    assert q.episode_cost(oracle.outcomes[0], TASK) <= q.episode_cost(two_phase.outcomes[0], TASK)
    assert result.save_restore_error > 0.01  # PyBullet does not restore the cloth's nodes
    paths = q.write(result, tmp_path, command="python scripts/qualify_lay_flat.py --goals 2")
    assert [p.name for p in paths] == ["lay_flat_qualification.md", "lay_flat_qualification.csv",
                                       "lay_flat_qualification_goals.csv"]
    text = paths[0].read_text()
    assert "python scripts/qualify_lay_flat.py --goals 2" in text and "| controller |" in text
    with pytest.raises(ValueError, match="oracle_goals"):
        q.LayFlatQualificationConfig(goals=2, oracle_goals=3)


def test_deadline_sweep_replaces_only_the_deadline(tmp_path, monkeypatch):
    from agents.studies import lay_flat_qualification as q

    monkeypatch.setattr(q, "TWO_PHASE_GRID", {"reach": (0.55,), "height": (1.5,), "swing_steps": (8.0,),
                                              "lay_steps": (4.0,)})
    config = q.LayFlatQualificationConfig(goals=1, oracle_goals=0, fractions=(0.5,), tuning_goals=1)
    results = q.sweep(config, [12, 14])
    assert [r.config.task.deadline_steps for r in results] == [12, 14]
    assert results[1].config.task == dataclasses.replace(config.task, deadline_steps=14)
    assert [o.steps for r in results for o in r.batches[0].outcomes] == [12, 14]
    paths = q.write_sweep(results, tmp_path, command="python scripts/qualify_lay_flat.py --deadlines 12 14")
    assert paths[-1].name == "lay_flat_deadline_sweep.md" and paths[0].name == "lay_flat_qualification_d12.md"
    rows = [line for line in paths[-1].read_text().splitlines() if line.startswith("| 1")]
    assert [row.split(" | ")[0] for row in rows] == ["| 12", "| 14"]
    assert all(row.endswith("| – | – | no |") for row in rows)  # no oracle ran: the task cannot qualify


def test_knot_path_is_min_jerk_between_knots():
    from agents.studies.lay_flat_qualification import knot_path

    path = knot_path([(0.0, (0.0, 1.5)), (4.0, (0.4, 1.5)), (6.0, (0.4, 1.0))], 8)
    np.testing.assert_allclose(path[3], [0.4, 1.5])
    np.testing.assert_allclose(path[1], [0.2, 1.5])  # halfway in time = halfway in space (symmetric profile)
    np.testing.assert_allclose(path[5:], [[0.4, 1.0]] * 3)
    with pytest.raises(ValueError, match="increase"):
        knot_path([(0.0, (0, 0)), (0.0, (1, 1))], 3)


# ----------------------------------------------------------------------------- the model study
def test_lay_flat_model_study_at_toy_size(tmp_path):
    from agents.studies import lay_flat_model as m

    config = m.LayFlatModelConfig(train_episodes=2, test_episodes=1, max_iter=3,
                                  candidates=(("pca", "held_edge", 2), ("cgpdm", "world", 2)))
    data = m.collect(config.task, 2, seed=0, action_noise=0.0)
    assert [Y.shape for Y in data.Ys] == [(TASK.deadline_steps + 1, 192)] * 2
    # the controls are the held edge's applied moves: they replay the hands' path exactly
    ee = np.array(ClothLayFlatEnv().config.initial_ee_position)[1:]
    held = data.Ys[0].reshape(-1, 64, 3)[:, [56, 63], 1:].mean(axis=1)
    np.testing.assert_allclose(ee + np.cumsum(data.Us[0], axis=0), held[1:], atol=1e-6)
    again = m.collect(config.task, 1, seed=0, action_noise=0.0, first=1)
    np.testing.assert_array_equal(again.Ys[0], data.Ys[1])  # episode i depends only on (seed, i)
    quiet = m.collect(config.task, 1, seed=0, action_noise=0.0, first=1, redraw=True)
    assert m.spread(again, quiet) == [0.0]  # without noise the re-drawn twin is the same episode
    noisy, twin = (m.collect(config.task, 1, seed=0, action_noise=0.02, redraw=r) for r in (False, True))
    np.testing.assert_array_equal(noisy.Ys[0][0], twin.Ys[0][0])  # same start, other noise
    assert m.spread(noisy, twin)[0] > 0.0 and not np.allclose(noisy.Us[0], twin.Us[0])
    result = m.run(config)
    assert len(result.spread) == 1 and result.spread[0] >= 0.0
    assert [(s.kind, s.frame) for s in result.scores] == [("pca", "held_edge"), ("cgpdm", "world")]
    assert all(len(s.final_errors) == 1 and s.final_errors[0] >= 0 for s in result.scores)
    paths = m.write(result, tmp_path, command="python scripts/lay_flat_model_study.py --train-episodes 2")
    text = paths[0].read_text()
    assert "--train-episodes 2" in text and "| pca | held_edge | 2 |" in text and "70 real steps" in text
    assert "re-drawing the 0.01 m action noise moves the laid cloth" in text and "steady episodes" in text
    with pytest.raises(ValueError, match="frame"):
        m.LayFlatModelConfig(candidates=(("cgpdm", "sideways", 3),))
