"""Issue 15's defect classes, one section per class: each refusal names the argument (or the file),
each failing call leaves objects and files as they were, and nothing loaded from disk runs code.

Data: a synthetic 8×8 cloth (D = 192) translated by its controls plus a small seeded swing, fitted
by PCALinear inside a ClothModel: milliseconds per fit, the layout of the real data.
"""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
import torch

from agents import ClothModel
from agents.mbrl import CHECKPOINT, MBRLConfig, _load_state, _save_state, load_checkpoint
from agents.rollouts import EpisodeBatch
from cgpdm.baselines import PCALinear


def sheet(ee: np.ndarray = np.array([0.0, 0.0, 1.5])) -> np.ndarray:
    """[192] an 8×8 sheet of side 1 m hanging in the x-z plane, held corners 56 and 63 centred on ``ee``."""
    row, col = np.divmod(np.arange(64), 8)
    nodes = np.stack([col / 7 - 0.5, np.zeros(64), (row - 7) / 7], axis=1) + ee
    return nodes.ravel()


def episodes(n: int = 4, T: int = 12, seed: int = 0, E: int = 2, start_mm: float = 0.0) -> tuple[list, list]:
    """``n`` sequences ``Y`` [T+1, 192], ``U`` [T, E]: the sheet moved by U with a seeded swing of its free
    nodes; ``start_mm``: each sequence starts that many mm (times a seeded factor) off (0, 0, 1.5)."""
    rng = np.random.default_rng(seed)
    Ys, Us = [], []
    for _ in range(n):
        U = rng.uniform(-0.02, 0.02, (T, E))
        ee0 = np.array([0.0, 0.0, 1.5]) + rng.uniform(-1, 1, 3) * start_mm * 1e-3
        path = ee0 + np.concatenate([np.zeros((1, 3)), np.cumsum(np.c_[np.zeros(T), U] if E == 2 else U, 0)])
        swing = 0.01 * np.sin(np.arange(T + 1) * rng.uniform(0.3, 0.9))[:, None] * (np.arange(192) % 3 == 1)
        free = np.ones(192)
        free[[56 * 3 + k for k in range(3)] + [63 * 3 + k for k in range(3)]] = 0.0
        Ys.append(np.stack([sheet(p) for p in path]) + swing * free)
        Us.append(U)
    return Ys, Us


@pytest.fixture(scope="module")
def data():
    return episodes()


@pytest.fixture(scope="module")
def pca(data):
    return ClothModel(PCALinear(latent_dim=2)).fit(*data)


# ----------------------------------------------------------------------------- class 6: checkpoints


def _checkpoint(tmp_path, data, pca, iterations: int = 1) -> MBRLConfig:
    config = MBRLConfig(iterations=iterations, model_kind="pca")
    Ys, Us = data
    log = [{"iteration": 0, "real_steps": sum(len(U) for U in Us), "n_fit_episodes": len(Us), "success_rate": 0.5}]
    _save_state(tmp_path, config, log, EpisodeBatch(Ys=list(Ys), Us=list(Us)), pca)
    return config


def test_mbrl_checkpoint_round_trip_is_one_verified_file(tmp_path, data, pca):
    config = _checkpoint(tmp_path, data, pca)
    log, batch, model = _load_state(tmp_path, MBRLConfig(iterations=5, model_kind="pca"))
    assert [row["iteration"] for row in log] == [0] and len(batch.Us) == len(data[1])
    for Y, Y_saved in zip(batch.Ys, data[0]):
        np.testing.assert_array_equal(Y, Y_saved)
    np.testing.assert_array_equal(model.predict(data[1][0]), pca.predict(data[1][0]))
    # the readable exports hold the same state
    assert json.loads((tmp_path / "log.json").read_text())["log"] == log
    assert (tmp_path / "model.pt").exists() and (tmp_path / "episodes.npz").exists()
    assert load_checkpoint(tmp_path)[0] == json.loads(json.dumps(config.__dict__))


def test_mbrl_checkpoint_parts_that_disagree_are_refused_naming_it(tmp_path, data, pca):
    _checkpoint(tmp_path, data, pca)
    with np.load(tmp_path / CHECKPOINT) as raw:
        parts = {k: raw[k] for k in raw.files}
    state = json.loads(parts["state"].tobytes())
    state["log"][-1]["real_steps"] += 5  # a log that has seen steps the episodes do not hold
    cases = {
        "real steps": {**parts, "state": np.frombuffer(json.dumps(state).encode(), np.uint8)},
        "Y1": {k: v for k, v in parts.items() if k != "Y1"},  # a missing episode
        "model": {**parts, "model": parts["model"][:-40]},  # a truncated model
    }
    for expected, broken in cases.items():
        np.savez(tmp_path / CHECKPOINT, **broken)
        with pytest.raises(ValueError, match=rf"MBRL checkpoint .*{CHECKPOINT}.*{expected}"):
            load_checkpoint(tmp_path)


def test_mbrl_checkpoint_truncated_or_missing_is_a_clear_error(tmp_path, data, pca):
    config = _checkpoint(tmp_path, data, pca)
    raw = (tmp_path / CHECKPOINT).read_bytes()
    (tmp_path / CHECKPOINT).write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match=rf"MBRL checkpoint .*{CHECKPOINT}.* unreadable"):
        _load_state(tmp_path, config)
    (tmp_path / CHECKPOINT).unlink()  # exports without their checkpoint (an older run, or edited)
    with pytest.raises(ValueError, match="no checkpoint.npz"):
        _load_state(tmp_path, config)
    assert _load_state(tmp_path / "fresh", config) == ([], None, None)


def test_mbrl_checkpoint_with_another_config_is_refused(tmp_path, data, pca):
    _checkpoint(tmp_path, data, pca)
    with pytest.raises(ValueError, match="different config"):
        _load_state(tmp_path, MBRLConfig(model_kind="pca", seed=3))


# ----------------------------------------------------------------------------- class 9: code from files


def _tiny_agent(algo: str):
    import gymnasium as gym
    from gymnasium import spaces
    from stable_baselines3 import PPO, SAC

    class Env(gym.Env):
        observation_space = spaces.Box(-1.0, 1.0, (5,), np.float32)
        action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

        def reset(self, seed=None, options=None):
            return np.zeros(5, np.float32), {}

        def step(self, action):
            return np.full(5, 0.1, np.float32), 0.0, False, False, {}

    if algo == "sac":
        return SAC("MlpPolicy", Env(), seed=0, device="cpu", learning_starts=10, policy_kwargs={"net_arch": [8]})
    return PPO("MlpPolicy", Env(), seed=0, device="cpu", n_steps=16, batch_size=8, policy_kwargs={"net_arch": [8]})


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_policy_file_reloads_the_same_actions_without_pickle(tmp_path, algo):
    from agents.policy_io import load_policy, save_policy

    agent = _tiny_agent(algo)
    agent.learn(40)
    path = save_policy(agent, tmp_path / "agent.pt")
    policy = load_policy(path)
    obs = np.random.default_rng(0).uniform(-1, 1, (6, 5)).astype(np.float32)
    np.testing.assert_array_equal(policy.predict(obs, deterministic=True)[0], agent.predict(obs, deterministic=True)[0])


def test_policy_file_that_would_run_code_is_refused(tmp_path):
    from agents.policy_io import load_policy

    class Boom:
        def __reduce__(self):
            return (print, ("pwned",))

    path = tmp_path / "crafted.pt"
    torch.save({"format": "agents.policy", "version": 1, "settings": "{}", "state_dict": Boom()}, path)
    with pytest.raises(ValueError, match="crafted.pt.*not a readable policy file"):
        load_policy(path)
    sb3_zip = tmp_path / "sac_true_sim.zip"
    with zipfile.ZipFile(sb3_zip, "w") as zf:
        zf.writestr("data", "{}")
    with pytest.raises(ValueError, match="sac_true_sim.zip"):
        load_policy(sb3_zip)


def test_policy_file_with_inconsistent_settings_or_weights_is_refused(tmp_path):
    from agents.policy_io import load_policy, save_policy

    path = save_policy(_tiny_agent("sac"), tmp_path / "agent.pt")
    body = torch.load(path, weights_only=True)
    settings = json.loads(body["settings"])
    bad_shape = {**body, "settings": json.dumps({**settings, "observation_space": {
        **settings["observation_space"], "shape": [6]}})}
    key = next(iter(body["state_dict"]))
    nan_weights = {**body, "state_dict": {**body["state_dict"], key: body["state_dict"][key] * np.nan}}
    for name, broken in (("observation_space", bad_shape), (key, nan_weights)):
        torch.save(broken, path)
        with pytest.raises(ValueError, match=rf"agent.pt.*inconsistent.*{name}"):
            load_policy(path)
