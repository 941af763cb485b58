"""Issue 27: the loop's config, evaluate_on_true_sim, LatentPolicy and its files, SB3 policy files,
SparseCGPDM files, strings/booleans as numbers and failed calls, each at its validation path
(the command line is tests/test_command_line.py)."""

from __future__ import annotations

import io
import json
import pickle

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.control.latent_policy import MAX_WIDTH, LatentPolicy
from agents.loop.evaluation import evaluate_on_true_sim
from agents.loop.mbrl import CHECKPOINT, MBRLConfig, _save_state, checkpoint_policy, run_mbrl
from agents.loop.rollouts import EpisodeBatch, run_episodes
from cloth_gym.sim import ClothConfig
from cloth_gym.tasks import DeadlineTransportTask
from cloth_gym.utils import MAX_SEED
from tests.test_defect_classes import data, pca  # noqa: F401  (fixtures)

# ----------------------------------------------------------------------------- A: MBRLConfig

BAD_CONFIGS = [
    ({"iterations": -1}, "iterations"), ({"iterations": 0}, "iterations"), ({"eval_goals": 0}, "eval_goals"),
    ({"action_noise": float("nan")}, "action_noise"), ({"action_noise": 5.0}, "action_noise"),
    ({"seed": True}, "seed"), ({"seed": -1}, "seed"), ({"seed": 2**64}, "seed"), ({"seed": 1.0}, "seed"),
    ({"model_kind": "gp"}, "model_kind"), ({"n_samples": 0}, "n_samples"), ({"n_iters": 0}, "n_iters"),
    ({"initial_episodes": 0}, "initial_episodes"), ({"episodes_per_iter": -1}, "episodes_per_iter"),
    ({"latent_dim": 0}, "latent_dim"), ({"max_iter": -1}, "max_iter"), ({"variance_penalty": -1.0}, "variance_penalty"),
    ({"task": {"nosuch": 1}}, "task"), ({"task": {"deadline_steps": 0}}, "task"), ({"task": None}, "task"),
    ({"policy": None}, "policy"), ({"policy": {"hidden": [0]}}, "policy"), ({"policy": {"seed": 1}}, "policy"),
    ({"cloth": {"mass": "abc"}}, "cloth"), ({"cloth": []}, "cloth"), ({"agent": "sac"}, "agent"),
    ({"policy_warm_start": 1}, "policy_warm_start"), ({"policy_refine_iterations": -1}, "policy_refine_iterations"),
]


@pytest.mark.parametrize("kwargs, field", BAD_CONFIGS, ids=[f for _, f in BAD_CONFIGS])
def test_mbrl_config_refuses_every_bad_field_naming_it(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}\b"):
        MBRLConfig(**kwargs)


@settings(max_examples=40, deadline=None)
@given(st.one_of(st.booleans(), st.floats(), st.text(max_size=3), st.integers(max_value=0), st.none()))
def test_mbrl_config_counts_take_only_positive_integers(value):
    with pytest.raises(ValueError, match="^eval_goals"):
        MBRLConfig(eval_goals=value)


def test_a_bad_config_or_folder_is_refused_before_any_file_or_step(tmp_path, data, pca):  # noqa: F811
    with pytest.raises(ValueError, match="^task"):
        run_mbrl(MBRLConfig(task={"nosuch": 1}), tmp_path / "new", progress=False)
    assert not (tmp_path / "new").exists()
    with pytest.raises(ValueError, match="holds no checkpoint.npz"):
        run_mbrl(MBRLConfig(model_kind="pca"), tmp_path / "empty", resume=True, progress=False)  # G: not started fresh
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(ValueError, match="not a folder"):
        run_mbrl(MBRLConfig(model_kind="pca"), a_file, progress=False)
    # G: a folder holding another config's run is never overwritten without resume
    config = MBRLConfig(iterations=1, model_kind="pca")
    Ys, Us = data
    log = [{"iteration": 0, "real_steps": sum(len(U) for U in Us), "n_fit_episodes": len(Us)}]
    _save_state(tmp_path, config, log, EpisodeBatch(Ys=list(Ys), Us=list(Us)), pca)
    before = (tmp_path / CHECKPOINT).read_bytes()
    with pytest.raises(ValueError, match=r"another run \(config differs in \['seed'\]\)"):
        run_mbrl(MBRLConfig(iterations=1, model_kind="pca", seed=4), tmp_path, progress=False)
    assert (tmp_path / CHECKPOINT).read_bytes() == before


def test_a_checkpoint_whose_policy_holds_nan_weights_is_refused(tmp_path, data, pca):  # noqa: F811
    policy = LatentPolicy(8, 2, (4,))
    with torch.no_grad():
        policy.net[0].weight[0, 0] = float("nan")
    config = MBRLConfig(iterations=1, model_kind="pca", agent="policy")
    Ys, Us = data
    log = [{"iteration": 0, "real_steps": sum(len(U) for U in Us), "n_fit_episodes": len(Us)}]
    _save_state(tmp_path, config, log, EpisodeBatch(Ys=list(Ys), Us=list(Us)), pca, policy)
    with pytest.raises(ValueError, match="policy part is corrupt.*NaN"):
        checkpoint_policy(tmp_path)


# ----------------------------------------------------------------------------- B, H, I: LatentPolicy


def test_latent_policy_refuses_non_real_observations_naming_obs():
    policy = LatentPolicy(5, 2, (4,))
    for obs in (np.ones(5) * (1 + 1j), ["1"] * 5, [True] * 5, np.full(5, np.nan), np.ones(4), np.ones((2, 2, 5))):
        with pytest.raises(ValueError, match="^obs"):
            policy(obs)
    assert policy(np.zeros(5)).shape == (2,) and policy(torch.zeros(3, 5)).shape == (3, 2)


@pytest.mark.parametrize("args, name", [
    (("12", 2), "obs_dim"), ((True, 2), "obs_dim"), ((5, 0), "action_dim"), ((5, 2, (4,), float("nan")), "max_delta"),
    ((5, 2, (4,), -0.1), "max_delta"), ((5, 2, (4,), 1e9), "max_delta"), ((5, 2, [12000, 12000]), "hidden"),
    ((5, 2, [MAX_WIDTH] * 3), "hidden"), ((5, 2, "64"), "hidden"), ((5, 2, (4,), 0.1, [np.nan] * 5), "obs_mean"),
    ((5, 2, (4,), 0.1, None, [0.0] * 5), "obs_std"), ((5, 2, (4,), 0.1, None, None, 2**64), "seed"),
])
def test_latent_policy_refuses_bad_settings_before_allocating(args, name):
    with pytest.raises(ValueError, match=f"^{name}"):
        LatentPolicy(*args)


def _policy_file(tmp_path, edit=None, settings_edit=None):
    policy = LatentPolicy(5, 2, (4,))
    path = policy.save(tmp_path / "policy.pt")
    payload = torch.load(path, weights_only=True)
    if edit:
        edit(payload)
    if settings_edit:
        payload["settings"] = json.dumps(settings_edit(json.loads(payload["settings"])))
    torch.save(payload, path)
    return path


@pytest.mark.parametrize("edit, settings_edit, says", [
    (lambda p: p["net.0.weight"].fill_(float("nan")), None, "NaN"),
    (lambda p: p.update({"net.2.bias": p["net.2.bias"].to(torch.complex128)}), None, "float64"),
    (lambda p: p["obs_mean"].fill_(float("inf")), None, "NaN or inf"),
    (lambda p: p.update({"obs_std": torch.zeros(5, dtype=torch.float64)}), None, "obs_std"),
    (None, lambda s: {**s, "max_delta": -1.0}, "max_delta"), (None, lambda s: {**s, "max_delta": 1e9}, "max_delta"),
    (None, lambda s: {**s, "hidden": [12000, 12000]}, "hidden"), (None, lambda s: [s], "format"),
    (lambda p: p.pop("net.0.bias"), None, "weights must be"),
    (lambda p: p.update({"net.0.weight": torch.zeros(3, 5, dtype=torch.float64)}), None, "shape"),
])
def test_latent_policy_files_with_bad_settings_or_weights_are_refused_naming_the_file(tmp_path, edit, settings_edit,
                                                                                     says):
    path = _policy_file(tmp_path, edit, settings_edit)
    with pytest.raises(ValueError, match=f"{str(path)}.*{says}"):
        LatentPolicy.load(path)


class _Foreign:
    def __reduce__(self):
        return (print, ("this must never run",))


def test_a_pickle_naming_a_foreign_global_is_a_value_error_naming_the_file(tmp_path, capsys):
    from agents.control.policy_io import load_agent

    path = tmp_path / "foreign.pt"
    buffer = io.BytesIO()
    torch.save({"settings": "{}", "x": _Foreign()}, buffer)
    path.write_bytes(buffer.getvalue())
    pickled = tmp_path / "plain.pkl"
    pickled.write_bytes(pickle.dumps(_Foreign()))
    for file in (path, pickled):
        with pytest.raises(ValueError, match=str(file)):
            LatentPolicy.load(file)
        with pytest.raises(ValueError, match=str(file)):
            load_agent(file)
    assert "must never run" not in capsys.readouterr().out


def test_saving_a_policy_to_a_folder_is_a_value_error_and_writes_nothing(tmp_path):
    with pytest.raises(ValueError, match="is a folder"):
        LatentPolicy(5, 2, (4,)).save(tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_a_saved_policy_reloads_to_the_same_actions(tmp_path):
    policy = LatentPolicy(5, 2, (4, 3), 0.05, np.arange(5.0), np.full(5, 2.0), seed=3)
    loaded = LatentPolicy.load(policy.save(tmp_path / "p.pt"))
    obs = np.random.default_rng(0).normal(size=(7, 5))
    assert np.array_equal(policy(obs), loaded(obs)) and loaded.max_delta == 0.05


# ----------------------------------------------------------------------------- E: evaluate_on_true_sim


@pytest.mark.parametrize("kwargs, says", [
    ({"n_goals": True}, "n_goals"), ({"n_goals": 0}, "n_goals"), ({"in_surrogate": "no"}, "in_surrogate"),
    ({"policies": {}}, "policies"), ({"policies": {"x": 42}}, "policy 'x' must be a callable"),
    ({"policies": {"x": "nosuch"}}, "unknown policy name"), ({"policies": {"x": lambda obs: obs}}, "needs a model"),
    ({"seed": -1}, "seed"), ({"cloth": {"nosuch": 1}}, "cloth"), ({"cloth": "default"}, "cloth"),
])
def test_evaluate_on_true_sim_checks_every_argument_before_running(kwargs, says):
    arguments = {"policies": {"scripted": "scripted"}, "model": None, "task": DeadlineTransportTask(), **kwargs}
    with pytest.raises(ValueError, match=says):
        evaluate_on_true_sim(**arguments)


# ----------------------------------------------------------------------------- F: strings and bools as numbers


@settings(max_examples=30, deadline=None)
@given(st.sampled_from([("0", "0", "1.5"), (0, 0, True), (0.0, 0.0, 1.5 + 0j), ("a", 0, 1), (np.nan, 0, 1.5)]))
def test_cloth_config_refuses_non_real_start_positions(position):
    with pytest.raises(ValueError, match="initial_ee_position"):
        ClothConfig(initial_ee_position=position)


def test_a_list_start_position_is_the_same_tuple_of_floats():
    assert ClothConfig(initial_ee_position=[0, np.float32(0.5), 1.5]).initial_ee_position == (0.0, 0.5, 1.5)


@pytest.mark.parametrize("kwargs, name", [
    ({"goal_range": ("0.3", "0.15")}, "goal_range"), ({"goal_range": (True, 0.1)}, "goal_range"),
    ({"speed_weight": True}, "speed_weight"), ({"success_threshold": "0.03"}, "success_threshold"),
    ({"min_offset_y": False}, "min_offset_y"), ({"deadline_steps": 12.0}, "deadline_steps"),
])
def test_deadline_task_refuses_strings_and_bools_as_numbers(kwargs, name):
    with pytest.raises(ValueError, match=f"^{name}"):
        DeadlineTransportTask(**kwargs)


def test_cgpdm_fits_refuse_boolean_data():
    from cgpdm import CGPDM

    Ys, Us = [np.random.default_rng(0).normal(size=(6, 4)) for _ in range(2)], [np.zeros((5, 2))] * 2
    for bad_Ys, bad_Us, name in (([np.ones((6, 4), dtype=bool)] * 2, Us, "Ys"), (Ys, [np.ones((5, 2), dtype=bool)] * 2, "Us"),
                                 ([[[True] * 4] * 6] * 2, Us, "Ys")):
        with pytest.raises(TypeError, match=rf"{name}\[0\].*booleans"):
            CGPDM(latent_dim=2).fit(bad_Ys, bad_Us, max_iter=1)


class _Returns:
    def __init__(self, action):
        self.action = action

    def __call__(self, obs):
        return self.action


def test_run_episodes_refuses_nan_noise_and_non_real_actions():
    from cloth_gym import ClothDeadlineTransportEnv

    env = ClothDeadlineTransportEnv(task=DeadlineTransportTask(deadline_steps=2))
    try:
        for noise in (float("nan"), -0.1, 2.0, True):
            with pytest.raises(ValueError, match="action_noise"):
                run_episodes(env, _Returns(np.zeros(2)), [0], action_noise=noise)
        for action in (np.array([0.01 + 1e-3j, 0.0]), ["0.01", "0"], np.array([np.nan, 0.0])):
            with pytest.raises(ValueError, match="the policy's action"):
                run_episodes(env, _Returns(action), [0])
    finally:
        env.close()


# ----------------------------------------------------------------------------- G: a failing fit changes nothing


def test_a_fit_whose_callback_raises_leaves_the_model_as_it_was():
    from cgpdm import CGPDM, SparseCGPDM

    rng = np.random.default_rng(0)
    Ys, Us = [rng.normal(size=(8, 4)) for _ in range(3)], [rng.normal(size=(7, 2)) for _ in range(3)]

    def stop(iteration, model):
        raise RuntimeError("stop")

    for model in (CGPDM(latent_dim=2), SparseCGPDM(latent_dim=2, inducing=5)):
        model.fit(Ys, Us, max_iter=3)
        before, history = model.decode(np.zeros((2, 2)))[0].clone(), list(model.loss_history)
        with pytest.raises(RuntimeError, match="stop"):
            model.fit([2 * Y for Y in Ys], Us, max_iter=3, callback=stop)
        assert torch.equal(model.decode(np.zeros((2, 2)))[0], before) and model.loss_history == history


# ----------------------------------------------------------------------------- J: SparseCGPDM files


def test_a_sparse_file_whose_settings_disagree_with_its_inducing_rows_is_refused(tmp_path):
    from cgpdm import SparseCGPDM
    from cgpdm.serialization import read_payload, write_payload

    rng = np.random.default_rng(0)
    model = SparseCGPDM(latent_dim=2, inducing=5).fit([rng.normal(size=(8, 4)) for _ in range(3)],
                                                      [rng.normal(size=(7, 2)) for _ in range(3)], max_iter=2)
    path = tmp_path / "sparse.pt"
    model.save(path)
    assert SparseCGPDM.load(path).inducing == 5
    payload = read_payload(path)
    payload["config"]["inducing"] = 3  # fewer than the 5 stored rows
    write_payload(path, payload)
    with pytest.raises(ValueError, match="holds 5 rows, but the file's settings"):
        SparseCGPDM.load(path)


# ----------------------------------------------------------------------------- K: SB3 policy files


def test_an_sb3_policy_file_with_infinite_action_bounds_is_refused(tmp_path):
    from agents.control.policy_io import load_policy, save_policy
    from tests.test_defect_classes import _tiny_agent

    path = save_policy(_tiny_agent("sac"), tmp_path / "sac.pt")
    body = torch.load(path, weights_only=True)
    settings = json.loads(body["settings"])
    settings["action_space"]["high"] = [float("inf")] * len(settings["action_space"]["high"])
    body["settings"] = json.dumps(settings)
    torch.save(body, path)
    with pytest.raises(ValueError, match="action_space low and high must be finite"):
        load_policy(path)


# ----------------------------------------------------------------------------- H: seeds


def test_seeds_beyond_the_documented_range_are_refused():
    from cloth_gym.utils import check_seed

    assert check_seed(MAX_SEED) == MAX_SEED
    for seed in (MAX_SEED + 1, 2**64, -1, True, 1.0, "1"):
        with pytest.raises(ValueError, match=r"seed must be an integer in \[0, 2\*\*63 - 1\]"):
            check_seed(seed)



def test_a_policy_training_that_fails_part_way_leaves_the_given_policy_as_it_was(monkeypatch):
    """Class G: ``train_latent_policy(policy=p)`` raising in its 3rd rollout (after two optimiser steps)
    restores ``p``'s weights before the error propagates."""
    from agents.control import latent_policy as module
    from tests.agents_models import TASK, tiny_model

    config = module.LatentPolicyConfig(iterations=4, batch_size=4, eval_goals=4, eval_every=2)
    policy, _ = module.train_latent_policy(tiny_model(), TASK, config)
    before = policy.state()
    run, calls = module.LatentRollout.run, []

    def failing(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 4:  # validate(0), two training steps, then this one
            raise RuntimeError("interrupted")
        return run(self, *args, **kwargs)

    monkeypatch.setattr(module.LatentRollout, "run", failing)
    with pytest.raises(RuntimeError, match="interrupted"):
        module.train_latent_policy(tiny_model(), TASK, config, policy=policy)
    for key, value in policy.state().items():
        assert torch.equal(value, before[key]), key


def test_markdown_table_of_no_rows_is_a_value_error():
    from agents.loop.evaluation import markdown_table

    with pytest.raises(ValueError, match="at least one row"):
        markdown_table([], DeadlineTransportTask())
