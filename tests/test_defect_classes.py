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
from agents.loop.mbrl import CHECKPOINT, MBRLConfig, _load_state, _save_state, load_checkpoint
from agents.loop.rollouts import EpisodeBatch
from cgpdm.baselines import PCALinear


def sheet(ee: np.ndarray = np.array([0.0, 0.0, 1.5])) -> np.ndarray:  # noqa: B008  (never mutated)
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
    from agents.control.policy_io import load_policy, save_policy

    agent = _tiny_agent(algo)
    agent.learn(40)
    path = save_policy(agent, tmp_path / "agent.pt")
    policy = load_policy(path)
    obs = np.random.default_rng(0).uniform(-1, 1, (6, 5)).astype(np.float32)
    np.testing.assert_array_equal(policy.predict(obs, deterministic=True)[0], agent.predict(obs, deterministic=True)[0])


def test_policy_file_that_would_run_code_is_refused(tmp_path):
    from agents.control.policy_io import load_policy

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
    from agents.control.policy_io import load_policy, save_policy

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


# ----------------------------------------------------------------------------- class 1: complex, str, bool

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

NOT_REAL = st.one_of(
    st.complex_numbers(allow_nan=False, allow_infinity=False, min_magnitude=0.0, max_magnitude=1.0).map(
        lambda c: complex(c.real, c.imag or 1e-3)),
    st.sampled_from(["0.01", "nan", "", b"0.1"]),
    st.booleans(),
)


def _poison(value, rows: int, cols: int, where: tuple[int, int]) -> list:
    grid = [[0.01] * cols for _ in range(rows)]
    grid[where[0]][where[1]] = value
    return grid


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(value=NOT_REAL, where=st.tuples(st.integers(0, 3), st.integers(0, 1)))
def test_cloth_model_refuses_non_real_controls_naming_them(pca, value, where):
    U = _poison(value, 4, 2, where)
    with pytest.raises(ValueError, match=r"^U must be"):
        pca.predict(U)
    with pytest.raises(ValueError, match=r"^U must be"):
        pca.rollout([U])
    with pytest.raises(ValueError, match=r"^ee0 must be"):
        pca.predict(np.zeros((4, 2)), ee0=[0.0, value, 1.5])


def test_cloth_model_refuses_complex_arrays_and_meshes(data, pca):
    Ys, Us = data
    with pytest.raises(ValueError, match=r"^U must be .*complex"):
        pca.predict(np.asarray(Us[0]) + 1j)
    with pytest.raises(ValueError, match=r"^Ys\[1\] must be .*complex"):
        ClothModel(PCALinear(latent_dim=2)).fit([Ys[0], Ys[1] + 0j], Us[:2])
    with pytest.raises(ValueError, match=r"^Y must be .*complex"):
        pca.encode(torch.as_tensor(Ys[0][:2]) + 0j)


@pytest.fixture(scope="module")
def surrogate_env(pca):
    from agents.control.surrogate import CGPDMSurrogateEnv
    from cloth_gym.tasks import DeadlineTransportTask

    return CGPDMSurrogateEnv(pca, DeadlineTransportTask(deadline_steps=8))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(value=NOT_REAL, index=st.integers(0, 1))
def test_surrogate_env_refuses_non_real_actions_like_the_true_env(surrogate_env, value, index):
    surrogate_env.reset(seed=0)
    action = [0.01, 0.01]
    action[index] = value
    with pytest.raises(ValueError, match=r"^action must be"):
        surrogate_env.step(action)
    surrogate_env.step([0.01, 0.01])  # the refused call changed nothing: the episode goes on


# ----------------------------------------------------------------------------- class 2: empty batches


def test_empty_batches_give_empty_results(pca):
    empty = pca.rollout(np.zeros((0, 5, 2)))
    assert empty.X.shape == (0, 6, 2) and empty.Y.shape == (0, 6, 192) and empty.ee.shape == (0, 6, 3)
    assert pca.rollout(np.zeros((0, 5, 2)), n_samples=3).Y.shape == (0, 3, 6, 192)
    with pytest.raises(ValueError, match="n_samples"):
        pca.rollout(np.zeros((0, 5, 2)), n_samples=0)
    assert tuple(pca.encode(np.zeros((0, 192))).shape) == (0, 2)
    assert pca.to_frame(np.zeros((0, 192))).shape == (0, 192)
    assert pca.to_world(np.zeros((0, 192)), np.zeros((0, 3))).shape == (0, 192)
    assert pca.held_edge_of(np.zeros((0, 7, 192))).shape == (0, 7, 3)


# ----------------------------------------------------------------------------- class 4: failed calls change nothing


def _snapshot(model: ClothModel) -> dict:
    return {"ee0": model.ee0, "offsets": model.held_offsets, "side": model.side, "E": model.control_dim,
            "starts": model.train_starts, "pred": model.predict(np.full((6, 2), 0.01))}


def _same(a: dict, b: dict) -> None:
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_a_failed_fit_leaves_the_model_as_it_was(tmp_path, data):
    Ys, Us = data
    model = ClothModel(PCALinear(latent_dim=2)).fit(Ys, Us)
    before = _snapshot(model)
    shifted = [Y + np.tile([0.5, 0.0, 0.0], 64) for Y in Ys]  # new geometry, then the inner fit fails
    with pytest.raises(TypeError, match="bogus_option"):  # refused by the inner fit, after the new geometry
        model.fit(shifted, [np.c_[np.zeros(len(U)), U] for U in Us], bogus_option=1)
    with pytest.raises((ValueError, TypeError)):
        model.fit(shifted, Us, validation=([Ys[0]], [Us[0][:, :1]]))
    _same(before, _snapshot(model))
    loaded = ClothModel.load(model.save(tmp_path / "m.pt"))  # and save writes a file load accepts
    _same(before, _snapshot(loaded))


# ----------------------------------------------------------------------------- class 5: model files whose parts disagree


def _edited(path, tmp_path, edit):
    body = torch.load(path, weights_only=True)
    edit(body)
    target = tmp_path / "edited.pt"
    torch.save(body, target)
    return target


def _redigest(body):
    from agents.model.model_file import digest

    body["config"]["digest"] = digest(body["config"], body["tensors"])


@pytest.mark.parametrize("frame", ["held_edge", "world"])
def test_model_files_whose_parts_disagree_are_refused(tmp_path, data, frame):
    Ys, Us = data
    model = ClothModel(PCALinear(latent_dim=2), frame=frame).fit(Ys, Us)
    path = model.save(tmp_path / "m.pt")
    other = ClothModel(PCALinear(latent_dim=2), frame="world" if frame == "held_edge" else "held_edge").fit(Ys, Us)
    other_path = other.save(tmp_path / "other.pt")
    other_inner = torch.load(other_path, weights_only=True)["tensors"]["inner_file"]

    def flip(body):
        body["config"]["frame"] = "world" if frame == "held_edge" else "held_edge"

    def swap_inner(body):
        body["tensors"]["inner_file"] = other_inner

    def reorder(body):
        body["config"]["held_nodes"] = body["config"]["held_nodes"][::-1]

    def change_nodes(body):
        body["config"]["held_nodes"] = [48, 55]

    def float32_ee0(body):
        body["tensors"]["ee0"] = body["tensors"]["ee0"].float()

    def side(body):
        body["config"]["side"] = 2.0

    for edit in (flip, swap_inner, reorder, change_nodes, side):
        with pytest.raises(ValueError, match="edited.pt.*inconsistent ClothModel file.*digest"):
            ClothModel.load(_edited(path, tmp_path, edit))
    with pytest.raises(ValueError, match="edited.pt.*inconsistent ClothModel file.*ee0 must be torch.float64"):
        ClothModel.load(_edited(path, tmp_path, float32_ee0))
    # consistent-looking edits (digest recomputed) are still caught by the checks against the inner model
    for edit, reason in ((flip, "frame"), (swap_inner, "frame"), (reorder, "ordered"), (change_nodes, "frame"),
                         (side, "held_offsets")):
        with pytest.raises(ValueError, match=rf"edited.pt.*inconsistent ClothModel file.*{reason}"):
            ClothModel.load(_edited(path, tmp_path, lambda body, e=edit: (e(body), _redigest(body))))
    np.testing.assert_array_equal(ClothModel.load(path).predict(Us[0]), model.predict(Us[0]))


def test_model_load_names_a_bad_device(tmp_path, pca):
    path = pca.save(tmp_path / "m.pt")
    with pytest.raises(ValueError, match=r"^device 'warp-drive' is not a torch device"):
        ClothModel.load(path, device="warp-drive")


# ----------------------------------------------------------------------------- class 7: caches and outputs


def test_fit_cache_ignores_truncated_and_bit_flipped_files(tmp_path):
    from agents.paper.experiments import FitCache, run_fit, sim_jobs

    Ys, Us = episodes(8, 10, seed=4)
    dataset = type("D", (), {"Y": np.stack(Ys), "U": np.stack([np.r_[u, np.zeros((1, 2))] for u in Us])})()
    job = sim_jobs({30.0: dataset}, ("pca_linear",), (3,), 1, 2, 5, 0)[0]
    cache = FitCache(tmp_path)
    path = cache.save(job.spec, run_fit(job))
    assert cache.load(job.spec) is not None
    raw = path.read_bytes()
    for broken in (raw[: len(raw) // 2], raw[:200] + bytes([raw[200] ^ 0xFF]) + raw[201:], b""):
        path.write_bytes(broken)
        assert cache.load(job.spec) is None  # refitted, never BadZipFile


def test_dataset_file_must_be_named_for_its_range(tmp_path):
    from cloth_gym.data import ClothDataset, check_named_range, load_dataset, load_dataset_dir, save_dataset

    Ys, Us = episodes(2, 4)
    ds = ClothDataset(Y=np.stack(Ys), U=np.stack([np.r_[u, np.zeros((1, 2))] for u in Us]), gamma=np.zeros(2),
                      f_y=np.zeros(2), f_z=np.zeros(2), unstable=np.zeros(2, bool), range_deg=30.0)
    wrong = save_dataset(ds, tmp_path / "8x8_rng_swing_60_deg.npz")
    with pytest.raises(ValueError, match=r"8x8_rng_swing_60_deg.npz: holds R = 30° data"):
        check_named_range(load_dataset(wrong), wrong)
    with pytest.raises(ValueError, match=r"8x8_rng_swing_60_deg.npz: holds R = 30° data"):
        load_dataset_dir(tmp_path)


def test_report_only_never_collects_or_overwrites_datasets(tmp_path, capsys):
    from tests.test_scripts import load_script

    reproduce = load_script("reproduce_paper")
    data = tmp_path / "shared"
    data.mkdir()
    (data / "keep.txt").write_text("x")
    with pytest.raises(SystemExit, match="--report-only fits and writes nothing"):
        reproduce.main(["--report-only", "--datasets", str(data), "--out", str(tmp_path / "out"), "--ranges", "30",
                        "--no-mocap", "--no-progress"])
    assert sorted(p.name for p in data.iterdir()) == ["keep.txt"]


# ----------------------------------------------------------------------------- class 3/10: flags and arguments


@pytest.mark.parametrize("flag", ["--draws", "--n-trajectories", "--mocap-sequences", "--sizes", "--workers",
                                  "--n-test"])
def test_reproduce_paper_refuses_zero_counts_naming_the_flag(flag, capsys):
    from tests.test_scripts import load_script

    reproduce = load_script("reproduce_paper")
    with pytest.raises(SystemExit):
        reproduce.parse_args([flag, "0"])
    assert f"argument {flag}" in capsys.readouterr().err
    assert reproduce.parse_args(["--quick"]).draws == 2
    with pytest.raises(SystemExit):
        reproduce.parse_args(["--n-trajectories", "12", "--sizes", "5"])  # 10 test + 5 > 12
    assert "--n-trajectories 12" in capsys.readouterr().err


@pytest.mark.parametrize("script, flag", [("train_agent", "--goals"), ("collect_data", "--n-traj")])
def test_other_scripts_refuse_zero_counts_before_running(script, flag, capsys):
    from tests.test_scripts import load_script

    module = load_script(script)
    with pytest.raises(SystemExit):
        module.parse_args([flag, "0"])
    assert f"argument {flag}" in capsys.readouterr().err


# ----------------------------------------------------------------------------- class 8: shapes never reinterpreted


def test_vec_surrogate_refuses_action_rows_that_do_not_match_its_envs(pca):
    from agents.control.vec_surrogate import VecCGPDMSurrogate
    from cloth_gym.tasks import DeadlineTransportTask

    vec = VecCGPDMSurrogate(pca, n_envs=4, task=DeadlineTransportTask(deadline_steps=8))
    vec.reset()
    for bad, pattern in ((np.zeros((3, 2)), r"actions must have shape \[4, 2\], got \[3, 2\]"),
                         (np.zeros(8), r"actions must have shape \[4, 2\], got \[8\]"),
                         (np.zeros((4, 2)) + 1j, "actions must be .*complex")):
        with pytest.raises(ValueError, match=pattern):
            vec.step_async(bad)
    vec.step_async(np.zeros((4, 2)))
    assert vec.step_wait()[0].shape[0] == 4


# ----------------------------------------------------------------------------- class 10/11: mocap arguments and time origin


def _recording(t0: float = 0.0):
    from cloth_gym.data.mocap import synthesise_mocap

    Ys, _ = episodes(1, 40, seed=5)
    rec = synthesise_mocap(Ys[0], 0.05, seed=2)
    return rec.t_ee + t0, rec.ee, rec.t_mesh + t0, rec.mesh


@pytest.mark.parametrize("kwargs, name", [({"window_s": None}, "window_s"), ({"rate_hz": "20"}, "rate_hz"),
                                          ({"rate_hz": True}, "rate_hz"), ({"max_gap_s": 0.0}, "max_gap_s"),
                                          ({"duration_s": float("nan")}, "duration_s"),
                                          ({"rate_hz": 1e12}, "rate_hz")])
def test_preprocess_mocap_names_bad_arguments(kwargs, name):
    from cloth_gym.data.mocap import preprocess_mocap

    with pytest.raises(ValueError, match=rf"^{name} "):
        preprocess_mocap(*_recording(), **kwargs)


def test_preprocess_mocap_takes_numpy_scalars():
    from cloth_gym.data.mocap import preprocess_mocap

    a = preprocess_mocap(*_recording(), rate_hz=np.float32(20), window_s=np.float64(0.1))
    np.testing.assert_array_equal(a.Y, preprocess_mocap(*_recording()).Y)


@settings(max_examples=15, deadline=None)
@given(t0=st.sampled_from([1.7e9, 1.7e12]) | st.floats(-1e9, 1e9))
def test_preprocess_mocap_does_not_depend_on_the_time_origin(t0):
    from cloth_gym.data.mocap import preprocess_mocap

    base = preprocess_mocap(*_recording())
    shifted = preprocess_mocap(*_recording(t0))
    assert np.all(np.isfinite(shifted.Y)) and shifted.Y.shape == base.Y.shape
    # the only difference is the input clock's own rounding: ulp(t0) s at the cloth's speed (< 1.5 m/s)
    assert np.abs(shifted.Y - base.Y).max() <= 1.5 * 40 * max(np.spacing(abs(t0)), 1e-15) + 1e-9


@settings(max_examples=30, deadline=None)
@given(value=NOT_REAL)
def test_statistics_and_errors_refuse_non_real_samples_naming_them(value):
    from agents.loop.stats import mean_ci
    from agents.paper.experiments import trajectory_errors
    from agents.paper.stats import ttest

    with pytest.raises(ValueError, match=r"^values must be"):
        mean_ci([0.1, value, 0.3])
    with pytest.raises(ValueError, match=r"^b must be"):
        ttest([0.1, 0.2, 0.3], [0.2, value, 0.4])
    Y = np.zeros((1, 2, 3)).tolist()
    Y[0][1][2] = value
    with pytest.raises(ValueError, match=r"^Y_pred must be"):
        trajectory_errors(np.zeros((1, 2, 3)), Y)
