"""Gymnasium environments: API compliance, determinism, task numbers, bad input, faults, vector envs."""

from __future__ import annotations

import os
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import cloth_gym
from cloth_gym import (
    ClothDynamicsEnv,
    ClothTransportEnv,
    ResetNeededError,
    TransportTask,
)
from cloth_gym.tasks import mean_node_distance

DYNAMICS_ID, TRANSPORT_ID = "cloth_gym/ClothDynamics-v0", "cloth_gym/ClothTransport-v0"
N_NODES, OBS_DIM = 64, 192
# float32 observations carry ~6e-8 relative error on ~1 m coordinates.
FLOAT32_TOL = 1e-6


@pytest.fixture
def dynamics_env():
    env = ClothDynamicsEnv()
    yield env
    env.close()


@pytest.fixture
def transport_env():
    env = ClothTransportEnv()
    yield env
    env.close()


def _rollout(env: gym.Env, actions: np.ndarray, seed: int, options: dict | None = None):
    obs, info = env.reset(seed=seed, options=options)
    out = [(obs, 0.0, False, False, info)]
    for action in actions:
        out.append(env.step(action))
    return out


def _flat(obs) -> np.ndarray:
    return obs["observation"] if isinstance(obs, dict) else obs


# ----------------------------------------------------------------------------- registration, spaces
def test_registered_ids_build_the_envs_with_a_time_limit_equal_to_their_own_length():
    for env_id, cls in [(DYNAMICS_ID, ClothDynamicsEnv), (TRANSPORT_ID, ClothTransportEnv)]:
        env = gym.make(env_id)
        try:
            assert isinstance(env.unwrapped, cls)
            assert env.spec.max_episode_steps == env.unwrapped.episode_steps  # tests/test_registration.py
        finally:
            env.close()


def test_reimporting_does_not_register_twice():
    import importlib

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an id is overridden
        importlib.reload(cloth_gym)
    assert DYNAMICS_ID in gym.registry and TRANSPORT_ID in gym.registry


def test_dynamics_spaces_and_dtypes(dynamics_env):
    env = dynamics_env
    assert env.observation_space.shape == (OBS_DIM,) and env.observation_space.dtype == np.float32
    assert np.all(np.isfinite(env.observation_space.low)) and np.all(np.isfinite(env.observation_space.high))
    assert env.action_space.shape == (2,) and env.action_space.dtype == np.float32
    np.testing.assert_allclose(env.action_space.high, 0.1, rtol=1e-7)
    np.testing.assert_allclose(env.action_space.low, -0.1, rtol=1e-7)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs in env.observation_space
    assert set(info) >= {"ee_position", "time", "sim_unstable", "unstable_reason"}
    assert info["ee_position"].shape == (3,) and info["time"] == 0.0 and info["sim_unstable"] is False
    assert info["unstable_reason"] is None
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.dtype == np.float32 and obs in env.observation_space
    assert reward == 0.0 and terminated is False and truncated is False


def test_observation_is_the_sim_mesh_in_documented_order(dynamics_env):
    obs, _ = dynamics_env.reset(seed=0)
    np.testing.assert_allclose(obs.reshape(N_NODES, 3), dynamics_env.sim.rest_mesh, atol=FLOAT32_TOL)
    mesh = obs.reshape(N_NODES, 3)
    # Node 56/63 are the held top-row ends; node 0 is bottom-left: below and at -X of node 63.
    held_mid = (mesh[56] + mesh[63]) / 2
    _, info = dynamics_env.reset()
    np.testing.assert_allclose(held_mid, info["ee_position"], atol=1e-3)
    assert mesh[0, 2] < mesh[56, 2] and mesh[0, 0] < mesh[7, 0]


def test_transport_spaces_and_dtypes(transport_env):
    env = transport_env
    assert isinstance(env.observation_space, gym.spaces.Dict)
    assert set(env.observation_space.spaces) == {"observation", "achieved_goal", "desired_goal"}
    for space in env.observation_space.spaces.values():
        assert space.shape == (OBS_DIM,) and space.dtype == np.float32
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space
    np.testing.assert_array_equal(obs["observation"], obs["achieved_goal"])
    assert info["is_success"] is False and np.all(np.abs(info["goal_offset"]) <= 0.3)


def test_xyz_actions_have_three_dims_and_move_x():
    env = ClothDynamicsEnv(action_dims="xyz", max_delta=0.05)
    try:
        assert env.action_space.shape == (3,)
        np.testing.assert_allclose(env.action_space.high, 0.05, rtol=1e-7)
        _, info0 = env.reset(seed=0)
        _, _, _, _, info1 = env.step(np.array([0.05, 0.0, -0.02], dtype=np.float32))
        np.testing.assert_allclose(info1["ee_position"] - info0["ee_position"], [0.05, 0.0, -0.02], atol=1e-6)
    finally:
        env.close()


# ----------------------------------------------------------------------------- checkers
@pytest.mark.parametrize("env_id", [DYNAMICS_ID, TRANSPORT_ID])
def test_gymnasium_env_checker(env_id):
    env = gym.make(env_id)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # any checker warning is a failure
            gym_check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


@pytest.mark.parametrize("make_kwargs", [{}, {"max_episode_steps": 50}], ids=["plain", "time-limit"])
@pytest.mark.parametrize("env_id", [DYNAMICS_ID, TRANSPORT_ID])
def test_sb3_env_checker_on_exactly_what_gym_make_returns(env_id, make_kwargs):
    env = gym.make(env_id, **make_kwargs)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sb3_check_env(env, warn=True)  # the wrapped env itself, not env.unwrapped
        # The only accepted advice: actions are in meters, not normalised to [-1, 1]
        # (and gym.make's own note when an outer TimeLimit is asked for).
        accepted = ("symmetric and normalized Box action space", "max_episode_steps")
        other = [str(w.message) for w in caught if not any(a in str(w.message) for a in accepted)]
        assert other == []
    finally:
        env.close()


def test_compute_reward_is_reachable_on_every_layer_gym_make_adds():
    env = gym.make(TRANSPORT_ID)
    try:
        obs, _ = env.reset(seed=0)
        _, reward, *_, info = env.step(np.array([0.05, 0.0]))
        layer = env
        while layer is not env.unwrapped:
            got = layer.get_wrapper_attr("compute_reward")(obs["achieved_goal"], obs["desired_goal"], info)
            assert got == env.unwrapped.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
            layer = layer.env
        batch = np.stack([obs["achieved_goal"]] * 3), np.stack([obs["desired_goal"]] * 3)
        assert env.compute_reward(*batch, [info] * 3).shape == (3,)
        assert isinstance(gym.make(env.spec), cloth_gym.GoalEnvInterface)  # the spec recreates it
    finally:
        env.close()


def test_sb3_her_trains_on_the_registered_transport_env():
    from stable_baselines3 import SAC, HerReplayBuffer

    torch.manual_seed(0)
    env = gym.make(TRANSPORT_ID, episode_steps=10)
    model = SAC(
        "MultiInputPolicy", env, replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        learning_starts=100, batch_size=32, buffer_size=1000, policy_kwargs={"net_arch": [32, 32]},
        seed=0, device="cpu",
    )
    try:
        model.learn(total_timesteps=200)
        assert model.num_timesteps == 200 and model.replay_buffer.size() == 200
        # Relabelled rewards come from compute_reward through the wrappers: − mean node
        # distances, 0 exactly when the relabelled goal is the achieved mesh itself.
        batch = model.replay_buffer.sample(64, env=None)
        achieved = batch.next_observations["achieved_goal"].double().numpy()
        desired = batch.observations["desired_goal"].double().numpy()
        expected = env.unwrapped.compute_reward(achieved, desired, None)
        np.testing.assert_allclose(batch.rewards.numpy().ravel(), expected, atol=1e-6)
        assert np.all(batch.rewards.numpy() <= 0)
    finally:
        env.close()


# ----------------------------------------------------------------------------- episodes, determinism
def test_episode_lasts_100_steps_then_truncates_and_needs_reset(dynamics_env):
    env = dynamics_env
    env.reset(seed=0)
    zero = np.zeros(2, dtype=np.float32)
    for t in range(1, 101):
        _, _, terminated, truncated, info = env.step(zero)
        assert not terminated and truncated == (t == 100)
    assert info["time"] == pytest.approx(5.0)
    with pytest.raises(ResetNeededError, match="reset"):
        env.step(zero)
    env.reset()
    env.step(zero)  # usable again


def test_episode_steps_is_configurable():
    env = ClothTransportEnv(episode_steps=3)
    try:
        env.reset(seed=0)
        flags = [env.step(np.zeros(2))[3] for _ in range(3)]
        assert flags == [False, False, True]
    finally:
        env.close()


@pytest.mark.parametrize("env_cls", [ClothDynamicsEnv, ClothTransportEnv])
def test_same_seed_and_actions_give_identical_observations(env_cls):
    actions = np.random.default_rng(3).uniform(-0.1, 0.1, size=(15, 2))
    env_a, env_b = env_cls(), env_cls()
    try:
        run_a, run_b = _rollout(env_a, actions, seed=11), _rollout(env_b, actions, seed=11)
        rerun_a = _rollout(env_a, actions, seed=11)  # same env again, after an episode
        for (obs_a, r_a, *_), (obs_b, r_b, *_), (obs_c, r_c, *_) in zip(run_a, run_b, rerun_a):
            for key in obs_a if isinstance(obs_a, dict) else [None]:
                a, b, c = (obs_a, obs_b, obs_c) if key is None else (obs_a[key], obs_b[key], obs_c[key])
                np.testing.assert_array_equal(a, b)
                np.testing.assert_array_equal(a, c)
            assert r_a == r_b == r_c
        # The motion is real: the cloth moved away from rest.
        assert np.abs(_flat(run_a[-1][0]) - _flat(run_a[0][0])).max() > 0.05
    finally:
        env_a.close()
        env_b.close()


def test_goal_depends_on_seed_and_is_reproducible(transport_env):
    goals = [transport_env.reset(seed=s)[1]["goal_offset"] for s in (1, 2, 1)]
    np.testing.assert_array_equal(goals[0], goals[2])
    assert not np.array_equal(goals[0], goals[1])


# ----------------------------------------------------------------------------- task numbers
def test_transport_goal_is_the_rest_mesh_shifted(transport_env):
    obs, info = transport_env.reset(seed=0, options={"goal_offset": (0.2, -0.1)})
    expected = transport_env.sim.rest_mesh + np.array([0.0, 0.2, -0.1])
    np.testing.assert_allclose(obs["desired_goal"].reshape(N_NODES, 3), expected, atol=FLOAT32_TOL)
    np.testing.assert_allclose(info["goal_offset"], [0.2, -0.1], atol=1e-7)


def test_reward_is_minus_mean_node_distance_and_compute_reward_agrees(transport_env):
    env = transport_env
    actions = np.random.default_rng(5).uniform(-0.1, 0.1, size=(8, 2))
    steps = _rollout(env, actions, seed=4)[1:]
    achieved = np.stack([obs["achieved_goal"] for obs, *_ in steps])
    desired = np.stack([obs["desired_goal"] for obs, *_ in steps])
    rewards = np.array([r for _, r, *_ in steps])
    a, d = achieved.astype(np.float64).reshape(-1, N_NODES, 3), desired.astype(np.float64).reshape(-1, N_NODES, 3)
    independent = -np.sqrt(((a - d) ** 2).sum(axis=2)).mean(axis=1)
    np.testing.assert_allclose(rewards, independent, rtol=1e-12)
    assert np.all(rewards < -1e-3)  # a random goal is not reached by chance
    infos = [info for *_, info in steps]
    batched = env.compute_reward(achieved, desired, infos)
    assert batched.shape == (len(steps),)
    np.testing.assert_array_equal(batched, rewards)
    per_sample = [env.compute_reward(achieved[i], desired[i], infos[i]) for i in range(len(steps))]
    np.testing.assert_array_equal(per_sample, rewards)
    np.testing.assert_allclose([i["distance"] for i in infos], -rewards, rtol=1e-12)
    as_torch = env.compute_reward(torch.from_numpy(achieved), torch.from_numpy(desired), infos)
    np.testing.assert_allclose(as_torch.numpy(), rewards, rtol=1e-6)  # float32 torch math


def test_success_at_rest_goal_with_zero_actions_only_on_last_step(transport_env):
    env = transport_env
    env.reset(seed=0, options={"goal_offset": (0.0, 0.0)})
    flags = []
    for _ in range(env.episode_steps):
        *_, truncated, info = env.step(np.zeros(2))
        flags.append(info["is_success"])
    assert truncated and flags[-1] is True and not any(flags[:-1])


def test_moving_to_a_displaced_goal_and_waiting_succeeds(transport_env):
    env = transport_env
    env.reset(seed=0, options={"goal_offset": (0.2, -0.1)})
    actions = [np.array([0.1, -0.05])] * 2 + [np.zeros(2)] * (env.episode_steps - 2)
    infos = [env.step(action)[-1] for action in actions]
    np.testing.assert_allclose(infos[-1]["ee_position"] - infos[0]["ee_position"], [0.0, 0.1, -0.05], atol=1e-6)
    assert infos[0]["distance"] > 0.1  # the first step leaves the cloth far from the goal
    assert infos[-1]["is_success"] is True and not any(info["is_success"] for info in infos[:-1])


def test_no_success_for_a_far_goal_with_zero_actions(transport_env):
    env = transport_env
    env.reset(seed=0, options={"goal_offset": (0.3, 0.3)})
    for _ in range(env.episode_steps):
        obs, *_, info = env.step(np.zeros(2))
    assert info["is_success"] is False
    # Triangle inequality: the distance to rest + offset is |offset| up to the distance to rest.
    drift = mean_node_distance(obs["achieved_goal"].astype(np.float64), env.sim.rest_mesh.reshape(-1))
    assert abs(info["distance"] - np.hypot(0.3, 0.3)) <= drift + FLOAT32_TOL
    assert drift < env.task.success_threshold  # the rest goal would have been a success


def test_out_of_range_actions_are_clipped(dynamics_env):
    env = dynamics_env
    _, info0 = env.reset(seed=0)
    _, _, _, _, info1 = env.step(np.array([5.0, -7.0]))
    np.testing.assert_allclose(info1["ee_position"] - info0["ee_position"], [0.0, 0.1, -0.1], atol=1e-6)


def test_ee_position_follows_the_summed_actions(dynamics_env):
    env = dynamics_env
    actions = np.random.default_rng(2).uniform(-0.1, 0.1, size=(10, 2))
    _, info0 = env.reset(seed=0)
    for action in actions:
        *_, info = env.step(action)
    expected = info0["ee_position"] + np.array([0.0, *actions.sum(axis=0)])
    np.testing.assert_allclose(info["ee_position"], expected, atol=1e-5)
    assert info["time"] == pytest.approx(10 * env.dt)


# ----------------------------------------------------------------------------- bad input
NUMPY_NOISE = ("could not convert", "too many values", "not enough values", "inhomogeneous", "setting an array")


@pytest.mark.parametrize(
    "action",
    [np.zeros(3), np.zeros((1, 2)), np.array([np.nan, 0.0]), np.array([0.0, np.inf]), "up", 0.1,
     ["0.1", "0.0"], [0.1 + 0.2j, 0.0], np.array([0.05, 0.0], dtype=complex), [True, False], None,
     [[0.1], [0.1, 0.2]], {"dy": 0.1}, [10**400, 0], torch.zeros(2, requires_grad=True)],
)
def test_bad_actions_raise_value_error_naming_action(dynamics_env, action):
    dynamics_env.reset(seed=0)
    with pytest.raises(ValueError, match="action") as caught:
        dynamics_env.step(action)
    assert not any(noise in str(caught.value) for noise in NUMPY_NOISE)
    assert caught.value.__cause__ is None  # numpy's wording is not chained in either
    dynamics_env.step(np.zeros(2))  # a refused action does not end or advance the episode
    assert dynamics_env.elapsed_steps == 1


def test_complex_action_is_refused_not_truncated_to_its_real_part(dynamics_env):
    dynamics_env.reset(seed=0)
    with pytest.raises(ValueError, match="not complex"):
        dynamics_env.step(np.array([0.05 + 0.05j, 0.0]))


@pytest.mark.parametrize("action", [[0, 0], (0.05, -0.05), np.array([1, -1], dtype=np.int8), torch.tensor([0.1, 0.0])])
def test_real_array_likes_are_accepted_as_actions(dynamics_env, action):
    _, info0 = dynamics_env.reset(seed=0)
    *_, info = dynamics_env.step(action)
    expected = np.clip(np.asarray(action, dtype=np.float64), -0.1, 0.1)
    np.testing.assert_allclose(info["ee_position"][1:] - info0["ee_position"][1:], expected, atol=1e-6)


@pytest.mark.parametrize("seed", [-1, 1.5, "0", True, [0]])
def test_bad_seeds_raise_value_error_naming_seed(dynamics_env, seed):
    with pytest.raises(ValueError, match="seed must be None or an integer >= 0"):
        dynamics_env.reset(seed=seed)
    dynamics_env.reset(seed=np.int64(3))  # numpy integers are fine


def test_reset_options_with_mixed_key_types_are_named(transport_env):
    with pytest.raises(ValueError, match=r"unknown reset option\(s\) \['x', 1\]"):
        transport_env.reset(options={1: 0, "x": 0, "goal_offset": (0.0, 0.0)})
    with pytest.raises(TypeError, match="options must be a mapping"):
        transport_env.reset(options=[("goal_offset", (0, 0))])


@pytest.mark.parametrize(
    "offset", ["ab", ("0.1", "0.0"), (0.1j, 0.0), (0.1, 0.0, 0.0), None, [[0.1, 0.0]], (True, False)]
)
def test_bad_goal_offsets_name_goal_offset(transport_env, offset):
    with pytest.raises(ValueError, match="goal_offset") as caught:
        transport_env.reset(options={"goal_offset": offset})
    assert not any(noise in str(caught.value) for noise in NUMPY_NOISE)


@pytest.mark.parametrize(
    ("achieved", "desired"),
    [("ab", np.zeros(192)), (np.zeros(192), np.zeros(191)), (np.zeros((2, 192)), np.zeros((3, 192))),
     (np.zeros(192, dtype=complex), np.zeros(192)), (None, np.zeros(192))],
)
def test_compute_reward_bad_input_names_the_argument(transport_env, achieved, desired):
    with pytest.raises(ValueError, match="achieved_goal|desired_goal") as caught:
        transport_env.compute_reward(achieved, desired, None)
    assert not any(noise in str(caught.value) for noise in NUMPY_NOISE)


def test_step_before_reset_raises(dynamics_env):
    with pytest.raises(RuntimeError, match="reset"):
        dynamics_env.step(np.zeros(2))
    with pytest.raises(gym.error.ResetNeeded):
        dynamics_env.step(np.zeros(2))


def test_unknown_reset_options_are_named(dynamics_env, transport_env):
    with pytest.raises(ValueError, match="bogus"):
        transport_env.reset(options={"goal_offset": (0.0, 0.0), "bogus": 1})
    with pytest.raises(ValueError, match="goal_offset"):
        dynamics_env.reset(options={"goal_offset": (0.0, 0.0)})
    for bad in [(0.5, 0.0), (0.1,), (np.nan, 0.0)]:
        with pytest.raises(ValueError, match="goal_offset"):
            transport_env.reset(options={"goal_offset": bad})


@pytest.mark.parametrize(
    ("kwargs", "name", "error"),
    [
        ({"episode_steps": 0}, "episode_steps", ValueError),
        ({"episode_steps": 2.5}, "episode_steps", ValueError),
        ({"action_dims": "xy"}, "action_dims", ValueError),
        ({"max_delta": -0.1}, "max_delta", ValueError),
        ({"max_delta": float("nan")}, "max_delta", ValueError),
        ({"max_delta": 3.4e38}, "max_delta", ValueError),  # the float32 action and mesh boxes would overflow
        ({"render_mode": "rgb"}, "render_mode", ValueError),
        ({"render_size": (0, 10)}, "render_size", ValueError),
        ({"config": {"mass": 1.0}}, "config", TypeError),
        ({"task": "transport"}, "task", TypeError),
        ({"speed": 3}, "speed", TypeError),
    ],
)
def test_bad_kwargs_raise_naming_them(kwargs, name, error):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gym.make's own note about an unknown render_mode
        with pytest.raises(error, match=name):
            gym.make(TRANSPORT_ID, **kwargs).close()


def test_custom_task_sets_goal_range_and_threshold():
    env = ClothTransportEnv(task=TransportTask(goal_range=(0.05, 0.0), success_threshold=0.5))
    try:
        offsets = np.array([env.reset(seed=s)[1]["goal_offset"] for s in range(20)])
        assert np.all(np.abs(offsets[:, 0]) <= 0.05) and np.all(offsets[:, 1] == 0.0)
        env.reset(seed=0, options={"goal_offset": (0.05, 0.0)})
        for _ in range(env.episode_steps):
            *_, info = env.step(np.zeros(2))
        assert info["is_success"] is True  # 0.05 m away, threshold 0.5 m
    finally:
        env.close()


# ----------------------------------------------------------------------------- faults, rendering, lifecycle
# Every validated ClothConfig is simulable, so the blow-up comes from the hands: with
# max_delta = 20 m per 0.05 s step (400 m/s) the cloth is left behind and flagged unstable.
EXPLODING_DELTA = 20.0


@pytest.mark.parametrize("env_cls", [ClothDynamicsEnv, ClothTransportEnv])
def test_instability_truncates_with_flag_and_finite_observation(env_cls):
    env = env_cls(max_delta=EXPLODING_DELTA)
    try:
        obs, _ = env.reset(seed=0)
        rng = np.random.default_rng(0)
        for t in range(env.episode_steps):  # noqa: B007  (t is read after the loop)
            obs, reward, terminated, truncated, info = env.step(rng.uniform(-EXPLODING_DELTA, EXPLODING_DELTA, size=2))
            assert np.all(np.isfinite(_flat(obs))) and obs in env.observation_space and np.isfinite(reward)
            if truncated:
                break
        assert info["sim_unstable"] is True and truncated and not terminated
        assert isinstance(info["unstable_reason"], str) and info["unstable_reason"]
        assert t < env.episode_steps - 1  # ended early, not by the time limit
        if env_cls is ClothTransportEnv:
            assert info["is_success"] is False
        import copy

        twin = copy.deepcopy(env)  # the replay reproduces the blow-up too
        try:
            assert twin.sim.unstable and np.array_equal(twin.sim.mesh, env.sim.mesh)
            with pytest.raises(ResetNeededError):
                twin.step(np.zeros(2))
        finally:
            twin.close()
        with pytest.raises(ResetNeededError):
            env.step(np.zeros(2))
        obs, info = env.reset(seed=0)  # recovers: back at rest
        assert np.all(np.isfinite(_flat(obs))) and info["sim_unstable"] is False and info["unstable_reason"] is None
    finally:
        env.close()


def test_rgb_array_rendering():
    env = ClothDynamicsEnv(render_mode="rgb_array", render_size=(64, 48))
    try:
        env.reset(seed=0)
        frame = env.render()
        assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
        assert frame.std() > 0  # not a blank image
        assert env.metadata["render_fps"] == pytest.approx(20.0)
    finally:
        env.close()
    silent = ClothDynamicsEnv()
    try:
        assert silent.render() is None
    finally:
        silent.close()


def test_close_is_idempotent_and_frees_the_client():
    env = ClothDynamicsEnv()
    env.reset(seed=0)
    env.close()
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros(2))


def _rss_mb() -> float:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="needs Linux /proc for the memory reading")
def test_thousand_make_step_close_cycles_leak_no_clients_or_memory():
    def cycle(seed: int) -> int:
        env = gym.make(DYNAMICS_ID)
        env.reset(seed=seed)
        env.step(np.zeros(2))
        client_id = env.unwrapped.sim._client._client
        env.close()
        return client_id

    first_id = cycle(0)
    for seed in range(100):  # warm up allocators and caches
        cycle(seed)
    before = _rss_mb()
    ids = {cycle(seed) for seed in range(1000)}
    growth = _rss_mb() - before
    assert ids == {first_id}  # every client was freed, so the same slot is reused
    # One unclosed env holds ~30 MB (a whole deformable world): 1,000 leaked ones would be
    # ~30 GB; 100 MB leaves room for allocator noise only.
    assert growth < 100.0, f"RSS grew by {growth:.1f} MB over 1,000 cycles"


# ----------------------------------------------------------------------------- vector envs
@pytest.mark.parametrize("vector_cls", [gym.vector.SyncVectorEnv, gym.vector.AsyncVectorEnv])
@pytest.mark.parametrize("env_id", [DYNAMICS_ID, TRANSPORT_ID])
def test_vector_envs_match_single_envs(vector_cls, env_id):
    actions = np.random.default_rng(1).uniform(-0.1, 0.1, size=(4, 2, 2))
    envs = vector_cls([lambda: gym.make(env_id) for _ in range(2)])
    try:
        obs, _ = envs.reset(seed=[5, 6])
        for step_actions in actions:
            obs, rewards, terminated, truncated, infos = envs.step(step_actions)
        assert rewards.shape == (2,) and not truncated.any() and not terminated.any()
        assert infos["ee_position"].shape == (2, 3)
    finally:
        envs.close()
    # Each sub-env reproduces a plain single env with the same seed and actions.
    for i, seed in enumerate([5, 6]):
        single = gym.make(env_id)
        try:
            last = _rollout(single, actions[:, i], seed=seed)[-1][0]
        finally:
            single.close()
        got = obs["observation"][i] if isinstance(obs, dict) else obs[i]
        np.testing.assert_array_equal(got, _flat(last))


# ----------------------------------------------------------------------------- copy and pickle
def _step_both(env_a, env_b, actions):
    for action in actions:
        out_a, out_b = env_a.step(action), env_b.step(action)
        np.testing.assert_array_equal(_flat(out_a[0]), _flat(out_b[0]))
        assert out_a[1:4] == out_b[1:4]


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
@pytest.mark.parametrize("wrapped", [False, True], ids=["unwrapped", "gym.make"])
def test_copies_are_independent_envs_in_the_same_state(how, wrapped):
    import copy
    import gc
    import pickle

    env = gym.make(TRANSPORT_ID) if wrapped else ClothTransportEnv()
    actions = np.random.default_rng(0).uniform(-0.1, 0.1, size=(6, 2))
    try:
        env.reset(seed=2)
        for action in actions[:3]:
            env.step(action)
        twin = copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))
        assert type(twin) is type(env)
        assert twin.unwrapped.sim.client_id != env.unwrapped.sim.client_id
        assert twin.unwrapped.elapsed_steps == 3
        np.testing.assert_array_equal(twin.unwrapped.sim.mesh, env.unwrapped.sim.mesh)
        np.testing.assert_array_equal(twin.unwrapped.goal, env.unwrapped.goal)
        _step_both(env, twin, actions[3:])
        # The random generator was copied too: the next unseeded goals agree.
        np.testing.assert_array_equal(env.reset()[1]["goal_offset"], twin.reset()[1]["goal_offset"])
        twin.close()
        del twin
        gc.collect()
        env.step(actions[0])  # the original survives the copy's close and collection
    finally:
        env.close()


def test_copy_before_reset_and_copy_of_a_closed_env():
    import copy

    env = ClothDynamicsEnv(episode_steps=4, action_dims="xyz")
    fresh = copy.deepcopy(env)
    try:
        assert fresh.episode_steps == 4 and fresh.action_space.shape == (3,)
        with pytest.raises(ResetNeededError):
            fresh.step(np.zeros(3))
        fresh.reset(seed=0)
        fresh.step(np.zeros(3))
    finally:
        fresh.close()
    env.close()
    closed = copy.deepcopy(env)
    with pytest.raises(RuntimeError, match="closed"):
        closed.reset()


def test_copy_refuses_a_sim_driven_behind_the_envs_back(dynamics_env):
    import copy

    dynamics_env.reset(seed=0)
    dynamics_env.sim.step(np.array([0.0, 0.05, 0.0]))  # not through env.step: no log entry
    with pytest.raises(TypeError, match="changed outside the env"):
        copy.deepcopy(dynamics_env)
    dynamics_env.step(np.zeros(2))  # the original is untouched
    dynamics_env.reset()
    copy.deepcopy(dynamics_env).close()  # after a reset it copies again


def test_pickled_env_resumes_in_a_fresh_process(tmp_path):
    import pickle
    import subprocess
    import sys

    env = ClothTransportEnv()
    try:
        env.reset(seed=5)
        for action in ([0.1, 0.0], [0.0, -0.1]):
            env.step(np.array(action))
        (tmp_path / "env.pkl").write_bytes(pickle.dumps(env))
        expected = env.step(np.array([0.05, 0.05]))[0]["observation"]
    finally:
        env.close()
    script = (
        "import pickle, sys, numpy as np\n"
        f"env = pickle.loads(open({str(tmp_path / 'env.pkl')!r}, 'rb').read())\n"
        "np.save(sys.argv[1], env.step(np.array([0.05, 0.05]))[0]['observation'])\n"
    )
    out = tmp_path / "obs.npy"
    subprocess.run([sys.executable, "-c", script, str(out)], check=True, timeout=120, capture_output=True)
    np.testing.assert_array_equal(np.load(out), expected)  # rest shape settled anew, bit-identical


def test_env_copies_never_copy_the_simulator(monkeypatch):
    """Copying goes through the constructor arguments only, so it keeps working when ClothSim
    itself refuses to be copied or pickled (it owns a PyBullet client)."""
    import copy
    import pickle

    from cloth_gym.sim import ClothSim

    def refuse(self, *args):
        raise TypeError("ClothSim cannot be copied")

    monkeypatch.setattr(ClothSim, "__deepcopy__", refuse, raising=False)
    monkeypatch.setattr(ClothSim, "__reduce_ex__", refuse)
    env = gym.make(TRANSPORT_ID)
    try:
        env.reset(seed=0)
        env.step(np.array([0.1, 0.0]))
        for twin in (copy.deepcopy(env), pickle.loads(pickle.dumps(env)), copy.copy(env.unwrapped)):
            np.testing.assert_array_equal(twin.unwrapped.sim.mesh, env.unwrapped.sim.mesh)
            twin.close()
        env.step(np.zeros(2))
    finally:
        env.close()
