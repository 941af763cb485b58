"""Surrogate env, latent wrapper, action normalisation and the batched VecEnv."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import cloth_gym  # noqa: F401  (registers the ids)
from agents.control.surrogate import CGPDMSurrogateEnv, LatentLayout
from agents.control.vec_surrogate import VecCGPDMSurrogate
from agents.control.wrappers import LatentObservationWrapper, NormalizeAction
from cloth_gym.tasks import mean_node_distance
from tests.agents_models import TASK, tiny_model


@pytest.fixture(scope="module")
def model():
    return tiny_model()


def _actions(n: int, T: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.1, 0.1, size=(n, T, 2))


def test_import_cloth_gym_imports_no_models_or_agents():
    import subprocess
    import sys

    code = "import sys, cloth_gym; print('cgpdm' in sys.modules, 'agents' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_latent_layout_names_the_parts_of_the_observation(model):
    env = CGPDMSurrogateEnv(model, task=TASK)
    obs, info = env.reset(seed=0, options={"goal_offset": (0.2, -0.1)})
    obs, _, _, _, info = env.step(np.array([0.05, 0.02], dtype=np.float32))
    layout = LatentLayout.of(model.latent_dim, TASK)
    assert layout == LatentLayout.of_size(model.latent_dim, obs.shape[0]) == LatentLayout(3, 3)
    assert layout.size == obs.shape[0] == env.observation_space.shape[0]
    x, ee, goal = layout.split(obs)
    np.testing.assert_array_equal(ee, info["ee_position"])
    np.testing.assert_array_equal(obs[layout.goal_offset], info["goal_offset"])
    assert obs[layout.time_left] == goal[2] == pytest.approx((TASK.episode_steps - 1) / TASK.episode_steps)
    np.testing.assert_array_equal(np.concatenate([x, ee, goal]), obs)
    batch = np.stack([obs, obs])
    assert [part.shape for part in layout.split(batch)] == [(2, 3), (2, 3), (2, 3)]


def test_surrogate_episode_equals_model_rollout(model):
    env = gym.make("cloth_gym/CGPDMSurrogate-v0", model=model, task=TASK)
    U = _actions(1, TASK.episode_steps)[0]
    obs, info = env.reset(seed=0)
    X, meshes = [obs[:3].astype(np.float64)], [info["mesh"]]
    for u in U:
        obs, _, terminated, truncated, info = env.step(u.astype(np.float32))
        X.append(env.unwrapped.core.X[0].numpy().copy())
        meshes.append(info["mesh"])
    assert truncated and not terminated
    roll = model.rollout(U.astype(np.float32).astype(np.float64)[None])
    np.testing.assert_allclose(np.stack(X)[1:], roll.X[0, 1:], rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(np.stack(meshes), roll.Y[0], atol=1e-5)  # info meshes are float32
    np.testing.assert_allclose(obs[3:6], roll.ee[0, -1], atol=1e-6)


def test_reward_on_decoded_mesh_equals_task_function(model):
    env = CGPDMSurrogateEnv(model, task=TASK)
    obs, info = env.reset(seed=1)
    previous = env.core.mesh[0].numpy().copy()
    goal = TASK.goal_mesh(env.core.rest_mesh.numpy(), env.core.offsets[0].numpy())
    np.testing.assert_allclose(info["goal_offset"], env.core.offsets[0].numpy(), atol=1e-7)
    for u in _actions(1, 4, seed=1)[0]:
        _, reward, _, _, info = env.step(u)
        mesh = env.core.mesh[0].numpy()
        decoded = model.decode(env.core.X, env.core.ee)[0][0].numpy()
        np.testing.assert_allclose(mesh, decoded, rtol=0, atol=1e-12)
        assert reward == pytest.approx(float(TASK.step_reward(decoded, goal, previous)), rel=1e-9)
        assert info["distance"] == pytest.approx(float(mean_node_distance(decoded, goal)), rel=1e-9)
        assert info["latent_variance"].shape == (model.latent_dim,) and np.all(info["latent_variance"] >= 0)
        previous = mesh.copy()


def test_stochastic_surrogate_is_seeded_and_differs_from_mean(model):
    U = _actions(1, 5, seed=2)[0]

    def run(seed):
        env = CGPDMSurrogateEnv(model, task=TASK, stochastic=True)
        env.reset(seed=seed)
        return np.stack([env.step(u)[0] for u in U])

    np.testing.assert_array_equal(run(3), run(3))
    mean_env = CGPDMSurrogateEnv(model, task=TASK)
    mean_env.reset(seed=3)
    mean = np.stack([mean_env.step(u)[0] for u in U])
    assert not np.allclose(run(3), mean)


def test_surrogate_clips_actions_like_the_true_env(model):
    env = CGPDMSurrogateEnv(model, task=TASK)
    env.reset(seed=0)
    obs, *_ = env.step(np.array([5.0, -5.0], dtype=np.float32))
    np.testing.assert_allclose(obs[3:6], model.ee0 + [0.0, 0.1, -0.1], atol=1e-6)
    with pytest.raises(ValueError, match="action"):
        env.step(np.zeros(3, dtype=np.float32))


# Expected checker warnings, by design: the latent part of the observation is unbounded (a GP latent
# has no box); actions are in meters (the NormalizeAction variant is checked too); and the checker is
# given what gym.make returns, wrappers included, on purpose.
@pytest.mark.filterwarnings("ignore:.*Box observation space m(ax|in)imum value is -?infinity")
@pytest.mark.filterwarnings("ignore:We recommend you to use a symmetric and normalized Box action space")
@pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version")
def test_both_envs_pass_gymnasium_and_sb3_check_env(model):
    surrogate = gym.make("cloth_gym/CGPDMSurrogate-v0", model=model, task=TASK)
    true = LatentObservationWrapper(gym.make("cloth_gym/ClothDeadlineTransport-v1", task=TASK), model)
    for env in (surrogate, true):  # what gym.make returns (and the true env wrapped for latents)
        gym_check_env(env, skip_render_check=True)
        sb3_check_env(env, warn=True)
        sb3_check_env(NormalizeAction(env), warn=True)


def test_wrapper_and_surrogate_observation_spaces_match_and_filter_tracks_mesh(model):
    surrogate = CGPDMSurrogateEnv(model, task=TASK)
    true = LatentObservationWrapper(gym.make("cloth_gym/ClothDeadlineTransport-v1", task=TASK), model)
    assert true.observation_space == surrogate.observation_space
    obs_s, info_s = surrogate.reset(seed=4)
    obs_t, info_t = true.reset(seed=4)
    np.testing.assert_allclose(obs_t[3:], obs_s[3:], atol=1e-6)  # same ee, same goal features
    errors = [info_t["latent_reconstruction_error"]]
    for u in _actions(1, TASK.episode_steps, seed=4)[0] * 0.5:
        obs_t, *_, info_t = true.step(u.astype(np.float32))
        assert true.observation_space.contains(obs_t)
        errors.append(info_t["latent_reconstruction_error"])
    assert np.mean(errors) < 0.1  # m; decode(filtered x) stays near the observed mesh


def test_normalize_action_maps_unit_box_to_meters(model):
    env = NormalizeAction(CGPDMSurrogateEnv(model, task=TASK))
    assert env.action_space.low.tolist() == [-1.0, -1.0] and env.action_space.high.tolist() == [1.0, 1.0]
    env.reset(seed=0)
    obs, *_ = env.step(np.array([0.5, -1.0], dtype=np.float32))
    np.testing.assert_allclose(obs[3:6], model.ee0 + [0.0, 0.05, -0.1], atol=1e-6)


def test_vec_env_matches_single_env_and_auto_resets(model):
    n, T = 3, TASK.episode_steps
    vec = VecCGPDMSurrogate(model, n_envs=n, task=TASK, seed=10)
    vec.seed(10)
    obs = vec.reset()
    U = _actions(n, T + 2, seed=5)
    singles = [CGPDMSurrogateEnv(model, task=TASK) for _ in range(n)]
    single_obs = [env.reset(seed=10 + i)[0] for i, env in enumerate(singles)]
    np.testing.assert_allclose(obs, np.stack(single_obs), atol=1e-6)  # same goals from the same seeds
    for t in range(T):
        obs, rewards, dones, infos = vec.step(U[:, t])
        for i, env in enumerate(singles):
            o, r, _, trunc, info = env.step(U[i, t].astype(np.float32))
            assert rewards[i] == pytest.approx(r, rel=1e-5, abs=1e-7)
            assert bool(dones[i]) == trunc
            if trunc:
                np.testing.assert_allclose(infos[i]["terminal_observation"], o, atol=1e-5)
                assert infos[i]["TimeLimit.truncated"] and infos[i]["is_success"] == info["is_success"]
                assert infos[i]["episode"]["l"] == T
            else:
                np.testing.assert_allclose(obs[i], o, atol=1e-5)
    assert dones.all()
    # after the auto-reset: back at the initial latent and held edge, a full episode ahead
    np.testing.assert_allclose(obs[:, :3], np.tile(model.x0, (n, 1)), atol=1e-6)
    np.testing.assert_allclose(obs[:, 3:6], np.tile(model.ee0, (n, 1)), atol=1e-6)
    assert np.allclose(obs[:, -1], 1.0)
    obs, _, dones, _ = vec.step(U[:, T])
    assert not dones.any()


def test_vec_env_one_batched_model_call_per_step(model):
    calls = {"dynamics": 0, "decode": 0}

    class Counting:
        def __init__(self, inner):
            self.inner = inner

        def __getattr__(self, name):
            return getattr(self.inner, name)

        def dynamics(self, x, u):
            calls["dynamics"] += 1
            assert x.shape[0] == 64
            return self.inner.dynamics(x, u)

        def decode(self, X, ee):
            calls["decode"] += 1
            return self.inner.decode(X, ee)

    vec = VecCGPDMSurrogate(Counting(model), n_envs=64, task=TASK)
    vec.reset()
    calls.update(dynamics=0, decode=0)
    for _t in range(3):
        vec.step(np.zeros((64, 2)))
    assert calls == {"dynamics": 3, "decode": 3}


def test_bad_arguments_raise(model):
    with pytest.raises(ValueError, match="model"):
        CGPDMSurrogateEnv()
    with pytest.raises(TypeError, match="task"):
        CGPDMSurrogateEnv(model, task="transport")
    with pytest.raises(ValueError, match="n"):
        VecCGPDMSurrogate(model, n_envs=0, task=TASK)
    with pytest.raises(ValueError, match="episode_steps"):
        CGPDMSurrogateEnv(model, task=TASK, episode_steps=5)
    with pytest.raises(ValueError, match="goal_offset"):
        CGPDMSurrogateEnv(model, task=TASK).reset(options={"goal_offset": (9.0, 0.0)})
