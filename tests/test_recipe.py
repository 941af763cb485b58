"""The checked recipe: self-checks flag bad models and failed policies, repairs are counted, keep-best holds.

Small settings (a 12-step task, 4 training episodes, a few policy iterations): every test takes seconds.
The forced failures are real: the values the checks compare were measured on these data (the
comments give them), with thresholds between them.
"""

from __future__ import annotations

import numpy as np
import pytest

from agents.control.latent_policy import LatentPolicyConfig, train_latent_policy
from agents.loop import checks as checks_module
from agents.loop.checks import Check, CheckThresholds, fit_check, in_model_check, true_checks, verdict
from agents.loop.recipe import Attempt, RecipeConfig, _best, run_recipe
from agents.loop.rollouts import EpisodeBatch
from agents.model.presets import fit_cloth_model
from cloth_gym import ClothDeadlineTransportEnv
from tests.agents_models import TASK, training_episodes

TINY_POLICY = {"iterations": 6, "batch_size": 8, "eval_goals": 8, "eval_every": 3}
LOOSE = {"min_model_success": 0.0, "min_true_success": 0.0, "min_margin_success": 0.0, "max_filter_error_m": 1.0,
         "max_new_data_error_m": 1.0}


@pytest.fixture(scope="module")
def data():
    return training_episodes()  # 2 oscillation-law + 2 min-jerk episodes of 12 steps


def test_check_sentences_say_pass_or_fail_in_words():
    good = Check("model fits its data", 0.01, 0.04, False, "m")
    bad = Check("policy succeeds in model", 0.0, 0.5, True)
    assert good.passed and not bad.passed
    assert bad.sentence() == "FAIL policy succeeds in model: 0 (needs >= 0.5)"
    assert verdict([good]) == "passed (1 checks)"
    assert verdict([good, bad]) == "FAILED: policy succeeds in model: 0 (needs >= 0.5)"
    assert not Check("filter follows the cloth", float("nan"), 0.008, False).passed  # no evidence is no pass


def test_thresholds_refuse_values_outside_their_range_naming_them():
    for field, value in (("min_true_success", 1.5), ("max_filter_error_m", 0.0), ("min_model_success", float("nan")),
                         ("true_margin", 0.0), ("true_margin", 1.2)):
        with pytest.raises(ValueError, match=field):
            CheckThresholds(**{field: value})


def test_a_margin_counts_only_the_check_episodes_that_succeed_clear_of_the_task_thresholds():
    """The task: distance < 0.03 m and speed < 0.08 m/s. Margin 0.8: distance < 0.024 m and speed < 0.064 m/s."""
    batch = EpisodeBatch(final_distance=[0.010, 0.026, 0.010, 0.010, 0.020],
                         final_speed=[0.030, 0.030, 0.070, 0.030, 0.060],
                         success=[True, True, True, False, True])  # the 4th: an unstable episode
    assert checks_module.success_with_margin(batch, TASK, 1.0) == pytest.approx(np.mean(batch.success))
    assert checks_module.success_with_margin(batch, TASK, 0.8) == pytest.approx(2 / 5)  # the 1st and the 5th


def test_a_model_fitted_on_one_kind_of_episode_is_flagged_on_new_true_episodes(data):
    """Fitted on the oscillation-law episodes alone, the model mispredicts goal-directed moves (0.064 m
    open loop on the check episodes, threshold 0.04 m); fitted on both kinds it passes (0.016 m)."""
    thresholds = CheckThresholds()
    results = {}
    for name, index in (("oscillation only", [0, 1]), ("both kinds", [0, 1, 2, 3])):
        model = fit_cloth_model([data.Ys[i] for i in index], [data.Us[i] for i in index], latent_dim=3, max_iter=25)
        policy, _ = train_latent_policy(model, TASK, LatentPolicyConfig(**TINY_POLICY))
        found, batch = true_checks(policy, model, TASK, 4, seed=2000, thresholds=thresholds)
        results[name] = {check.name: check for check in found}
        assert found[0].real_steps == batch.n_steps == 4 * TASK.episode_steps
    assert not results["oscillation only"]["model predicts new data"].passed
    assert results["both kinds"]["model predicts new data"].passed


def test_a_policy_that_cannot_succeed_in_its_model_is_flagged(data):
    model = fit_cloth_model(data.Ys, data.Us, latent_dim=3, max_iter=25)
    untrained, history = train_latent_policy(model, TASK, LatentPolicyConfig(**{**TINY_POLICY, "iterations": 0}))
    check = in_model_check(history.eval_success, CheckThresholds())
    assert history.eval_success == [0.0] and not check.passed
    assert fit_check(model, data.Ys, data.Us, CheckThresholds()).passed  # the model itself is fine


class StepCounter:
    """Counts every step of every true cloth env created while it is installed."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.steps = 0
        original = ClothDeadlineTransportEnv.step

        def counted(env, action):
            self.steps += 1
            return original(env, action)

        monkeypatch.setattr(ClothDeadlineTransportEnv, "step", counted)


def test_a_forced_failure_is_repaired_and_every_real_step_is_counted(data, monkeypatch):
    """d = 3 fits these data to 0.025 m open loop, d = 2 to 0.016 m: with a 0.02 m limit the first
    candidate fails its free check (no policy, no real step), the repair with d = 2 passes."""
    counter = StepCounter(monkeypatch)
    config = RecipeConfig(latent_dims=(3, 2), check_episodes=3, confirm_episodes=0, max_iter=25, policy=TINY_POLICY,
                          thresholds=CheckThresholds(max_fit_error_m=0.02, **LOOSE))
    result = run_recipe(config, data=data, task=TASK)
    assert result.status == "repaired" and result.flagged and result.chosen == 1
    first, second = result.attempts
    assert not first.checks[0].passed and first.policy is None and first.real_steps == 0
    assert second.passed and result.policy is second.policy and result.model is second.model
    assert counter.steps == 3 * TASK.episode_steps  # the check episodes: the only new true steps
    assert result.real_steps == data.n_steps + counter.steps
    assert "repaired" in result.verdict() and "d = 2" in result.verdict()


def test_when_nothing_passes_the_best_on_its_true_checks_is_kept_and_the_run_says_failed(data, monkeypatch):
    """Every candidate reaches the cloth and fails there (every check episode must succeed; a 6-iteration
    policy does not): the first candidate, then two refits on the check episodes so far, each checked on
    fresh goals; the latent dimensions after the first are for failed free checks and are not tried."""
    counter = StepCounter(monkeypatch)
    config = RecipeConfig(latent_dims=(3, 2, 4), check_episodes=3, refits=2, max_iter=25,
                          policy=TINY_POLICY,
                          thresholds=CheckThresholds(**{**LOOSE, "max_fit_error_m": 1.0, "min_true_success": 1.0}))
    result = run_recipe(config, data=data, task=TASK)
    assert result.status == "failed" and len(result.attempts) == 3
    assert [(a.latent_dim, a.refit, a.fit_episodes) for a in result.attempts] == [(3, 0, 4), (3, 1, 7),
                                                                                  (3, 2, 10)]
    scores = [attempt.true_success for attempt in result.attempts]
    assert result.attempts[result.chosen].true_success == max(scores)
    assert result.verdict().startswith("SELF-CHECK FAILED")
    assert counter.steps == sum(attempt.real_steps for attempt in result.attempts) == 3 * 3 * TASK.episode_steps
    assert result.real_steps == data.n_steps + counter.steps
    goals = [tuple(np.round(g, 12)) for a in result.attempts for g in a.check_data.goals]
    assert len(set(goals)) == len(goals) == 9  # every check on goals no earlier check used


def test_a_model_that_mispredicts_where_the_policy_goes_is_repaired_by_a_refit_on_its_check_episodes(data,
                                                                                                      monkeypatch):
    """Fitted on the two oscillation-law episodes alone, the model mispredicts the policy's own true
    episodes (0.064 m open loop, limit 0.04 m); refitted with those 4 check episodes added it predicts
    the next 4 (on fresh goals) within the limit, and the recipe says it repaired by a refit."""
    counter = StepCounter(monkeypatch)
    oscillation = type(data)(Ys=data.Ys[:2], Us=data.Us[:2])
    config = RecipeConfig(latent_dims=(3,), check_episodes=4, confirm_episodes=0, refits=2, max_iter=25,
                          policy=TINY_POLICY, thresholds=CheckThresholds(**{**LOOSE, "max_new_data_error_m": 0.04}))
    result = run_recipe(config, data=oscillation, task=TASK)
    first, refit = result.attempts
    assert not first.passed and first.checks[-1].name == "model predicts new data" and first.checks[-1].value > 0.04
    assert refit.refit == 1 and refit.passed and refit.fit_episodes == 2 + 4
    assert result.status == "repaired" and result.chosen == 1 and result.model is refit.model
    assert "refitted on 6 true episodes" in result.verdict()
    assert counter.steps == result.real_steps - oscillation.n_steps == 2 * 4 * TASK.episode_steps


def test_a_thin_margin_is_one_that_passed_with_an_episode_short_of_it():
    def cloth(margin: float, success: float = 1.0) -> list[Check]:
        return [Check("policy succeeds on cloth", success, 1.0, True), Check("success has a margin", margin, 0.9, True)]

    assert checks_module.thin_margin(cloth(0.9)) and not checks_module.thin_margin(cloth(1.0))
    assert not checks_module.thin_margin(cloth(0.8))  # failed: a refit, not a confirmation
    assert not checks_module.thin_margin(cloth(0.9, success=0.9))
    assert not checks_module.thin_margin([Check("model fits its data", 0.01, 0.04, False, "m")])


def test_a_check_passed_with_a_thin_margin_is_confirmed_on_fresh_goals_and_judged_on_all_episodes(data, monkeypatch):
    """The tiny policy passes the loose checks with a margin share below 1 (it rarely succeeds at all):
    the recipe runs the confirmation episodes on the confirmation goals, counts their steps, and the
    checks are those of all check episodes together."""
    from agents.common.seeding import CONFIRMATION_SEED_OFFSET
    from agents.loop.evaluation import eval_goals

    counter = StepCounter(monkeypatch)
    config = RecipeConfig(latent_dims=(3,), check_episodes=3, confirm_episodes=2, max_iter=25, policy=TINY_POLICY,
                          thresholds=CheckThresholds(**{**LOOSE, "min_margin_success": 0.0}), seed=1)
    result = run_recipe(config, data=data, task=TASK)
    attempt = result.attempts[0]
    assert attempt.confirmed and len(attempt.check_data.Us) == 5
    assert counter.steps == attempt.real_steps == 5 * TASK.episode_steps == result.real_steps - data.n_steps
    _, confirmation_goals = eval_goals(TASK, 1 + CONFIRMATION_SEED_OFFSET, 2)
    np.testing.assert_allclose(np.array(attempt.check_data.goals[3:]), np.array(confirmation_goals))
    judged = checks_module.cloth_checks(attempt.check_data, attempt.model, TASK, config.thresholds)
    assert [c.value for c in attempt.checks[2:]] == [c.value for c in judged]
    assert result.summary()["attempts"][0]["check_episodes"] == 5


@pytest.mark.parametrize("order", [0, 1, 2, 3, 4, 5])
def test_keep_best_never_returns_a_policy_scoring_lower_on_its_checks(order):
    """Among candidates that all failed, the chosen one has the highest true-check success; ties go to the
    higher success with a margin, then to the one fitted on more episodes, then to the higher in-model
    success; a candidate without a policy is never chosen."""
    rng = np.random.default_rng(order)
    candidates = [(0.6, 0.5, 16, 1.0), (0.4, 0.4, 26, 1.0), (0.6, 0.3, 36, 1.0), (0.6, 0.5, 26, 1.0),
                  (0.6, 0.5, 26, 0.9), (-1, -1, 36, -1)]
    attempts = []
    for i, (true, margin, episodes, in_model) in enumerate(rng.permutation(candidates)):
        checks = [Check("model fits its data", 0.01, 0.04, False, "m")]
        if in_model >= 0:
            checks.append(Check("policy succeeds in model", in_model, 0.5, True))
        if true >= 0:
            checks += [Check("policy succeeds on cloth", true, 0.7, True, real_steps=10),
                       Check("success has a margin", margin, 0.9, True)]
        attempts.append(Attempt(i, None, None if true < 0 else object(), checks, 0.0, fit_episodes=int(episodes)))
    best = attempts[_best(attempts)]
    assert (best.true_success, best.value("success has a margin"), best.fit_episodes,
            best.value("policy succeeds in model")) == (0.6, 0.5, 26, 1.0)


def test_a_passing_first_candidate_is_the_plain_recipe(data):
    """No repair: the returned policy is the one train_latent_policy gives in fit_cloth_model's model."""
    config = RecipeConfig(latent_dims=(3,), check_episodes=2, confirm_episodes=0, max_iter=25, policy=TINY_POLICY,
                          thresholds=CheckThresholds(**LOOSE))
    result = run_recipe(config, data=data, task=TASK)
    assert result.status == "passed" and not result.flagged
    model = fit_cloth_model(data.Ys, data.Us, latent_dim=3, max_iter=25)
    plain, _ = train_latent_policy(model, TASK, LatentPolicyConfig(**TINY_POLICY, seed=0))
    obs = np.zeros((1, plain.obs_dim))
    np.testing.assert_array_equal(result.policy(obs), plain(obs))


def test_recipe_config_refuses_bad_settings_before_any_real_step(monkeypatch):
    counter = StepCounter(monkeypatch)
    for kwargs, field in (({"latent_dims": ()}, "latent_dims"), ({"latent_dims": (6, 6)}, "latent_dims"),
                          ({"check_episodes": 0}, "check_episodes"), ({"policy": {"seed": 1}}, "policy"),
                          ({"refits": -1}, "refits"),
                          ({"check_episodes": 20}, "check goals"), ({"confirm_episodes": 20}, "confirm_episodes"),
                          ({"confirm_episodes": -1}, "confirm_episodes"),
                          ({"policy": {"iterations": -1}}, "iterations"), ({"cloth": {"nosuch": 1}}, "cloth"),
                          ({"seed": True}, "seed")):
        with pytest.raises(ValueError, match=field):
            RecipeConfig(**kwargs)
    assert counter.steps == 0
    assert checks_module.passed([]) is False


def test_the_loop_never_deploys_a_policy_that_scores_lower_than_the_deployed_one(tmp_path, monkeypatch):
    """The policy trained in iteration 1 is sabotaged (its output layer saturated: every action the
    largest step in +Y and +Z, ending metres from any goal): keep-best keeps iteration 0's policy,
    says so, and the next iteration trains on from the kept one; without keep-best it is deployed."""
    import torch

    from agents.loop import mbrl
    from agents.loop.mbrl import MBRLConfig, checkpoint_policy, run_mbrl

    train = mbrl.train_latent_policy
    calls = []

    def sabotaged_in_iteration_1(model, task, settings, policy=None, starts=None):
        trained, history = train(model, task, settings, policy=policy, starts=starts)
        calls.append(policy)
        if len(calls) == 2:
            with torch.no_grad():
                trained.net[-1].bias.fill_(50.0)
        return trained, history

    monkeypatch.setattr(mbrl, "train_latent_policy", sabotaged_in_iteration_1)
    settings = {"iterations": 3, "initial_episodes": 2, "episodes_per_iter": 1, "eval_goals": 4, "max_iter": 15,
                "agent": "policy", "latent_dim": 3, "task": {"deadline_steps": 12}, "policy_refine_iterations": 4,
                "policy": {"iterations": 8, "batch_size": 8, "eval_goals": 8, "eval_every": 4}}
    log = run_mbrl(MBRLConfig(**settings), tmp_path / "kept", progress=False)
    assert [row["deployed_iteration"] for row in log[:2]] == [0, 0]
    assert log[1]["candidate_final_distance"] > 0.5 > log[1]["final_distance"] == log[0]["final_distance"]
    assert log[1]["verdict"].startswith("kept iteration 0's policy")
    for previous, row in zip(log, log[1:]):
        assert (row["success_rate"], -row["final_distance"]) >= (previous["success_rate"], -previous["final_distance"])
    assert float(calls[2].net[-1].bias.detach().abs().max()) < 50.0  # iteration 2 trained on from the kept policy
    assert checkpoint_policy(tmp_path / "kept") is not None
    calls.clear()
    plain = run_mbrl(MBRLConfig(**settings, keep_best=False), tmp_path / "plain", progress=False)
    assert plain[1]["deployed_iteration"] == 1 and plain[1]["final_distance"] > 0.5
