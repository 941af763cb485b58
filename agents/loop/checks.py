"""Self-checks of a model-based run: verdicts in plain words, from evidence the run has or pays for.

A policy trained inside a learned model can fail on the true cloth for three reasons: the model's fit
is wrong (a bad optimum of its hyperparameters: the decoder ignores the latent, or interpolates the
training meshes and nothing else), the policy's training failed inside a good model, or the policy
exploits errors of the model that only the true cloth reveals. Each check below looks at one of them:

============================  ==================================================  ===========
check                         evidence                                            real steps
============================  ==================================================  ===========
``model fits its data``       open-loop error (m) on the episodes it was fitted    0
                              on (:func:`agents.model.selection.validation_error`)
``policy succeeds in model``  the policy's best validation success inside the      0
                              model (mean dynamics, :class:`TrainingHistory`)
``policy succeeds on cloth``  success on ``n`` true episodes to goals no training  ``n · T``
                              or final evaluation uses (the recipe: every one)
``success has a margin``      the share of those episodes that succeed with       (same episodes)
                              their final distance and speed below a fraction
                              of the task's thresholds (``true_margin``); when
                              it passes short of 1 (:func:`thin_margin`), the
                              recipe confirms on more episodes
``filter follows the cloth``  the latent filter's mean reconstruction error (m)    (same episodes)
                              on those episodes
``model predicts new data``   the model's open-loop error (m) on those episodes,   (same episodes)
                              which it was not fitted on
============================  ==================================================  ===========

:class:`CheckThresholds` holds the limits (chosen on training seeds 0–19, docs/agents.md "Every
seed"); :func:`verdict` turns a list of :class:`Check` into one sentence.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.control.wrappers import LatentObservationWrapper
from agents.loop.evaluation import eval_goals
from agents.loop.rollouts import EpisodeBatch, run_episodes
from agents.model.selection import validation_error
from cloth_gym.envs import ClothDeadlineTransportEnv
from cloth_gym.sim import ClothConfig
from cloth_gym.utils import check_int, check_real

CHECK_NAMES = ("model fits its data", "policy succeeds in model", "policy succeeds on cloth",
               "success has a margin", "filter follows the cloth", "model predicts new data")
"""Every self-check's name, in the order the recipe runs them."""


@dataclass(frozen=True)
class Check:
    """One self-check: ``value`` against ``threshold`` (``higher_is_better`` says which side passes).

    ``real_steps``: the true-sim steps this check itself took (0 for checks on data the run has)."""

    name: str
    value: float
    threshold: float
    higher_is_better: bool
    unit: str = ""
    real_steps: int = 0

    @property
    def passed(self) -> bool:
        if not np.isfinite(self.value):
            return False
        return self.value >= self.threshold if self.higher_is_better else self.value <= self.threshold

    def sentence(self) -> str:
        """E.g. ``"FAIL policy succeeds in model: 0.00 (needs >= 0.50)"``."""
        side = ">=" if self.higher_is_better else "<="
        unit = f" {self.unit}" if self.unit else ""
        return f"{'pass' if self.passed else 'FAIL'} {self.name}: {self.value:.3g}{unit} (needs {side} {self.threshold:g}{unit})"

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "value": float(self.value), "threshold": float(self.threshold),
                "higher_is_better": self.higher_is_better, "unit": self.unit, "real_steps": int(self.real_steps),
                "passed": self.passed}


@dataclass(frozen=True)
class CheckThresholds:
    """Limits of the self-checks (m, success rates in [0, 1]).

    ``true_margin``: a check episode counts for ``success has a margin`` when its final distance
    and speed are below this fraction of the task's thresholds; ``min_margin_success``: the share of
    check episodes that must. The policies that passed every plain check episode and then missed on
    the final goals end just above the speed threshold: the margin asks the check episodes for room
    to spare (chosen on training seeds 0–19, docs/agents.md "Every seed")."""

    max_fit_error_m: float = 0.04
    min_model_success: float = 0.9
    min_true_success: float = 1.0
    max_filter_error_m: float = 0.008
    max_new_data_error_m: float = 0.04
    true_margin: float = 0.85
    min_margin_success: float = 0.9

    def __post_init__(self) -> None:
        for name in ("max_fit_error_m", "max_filter_error_m", "max_new_data_error_m"):
            object.__setattr__(self, name, check_real(getattr(self, name), name, "a finite length > 0 (m)",
                                                      minimum=0.0, strict=True))
        for name in ("min_model_success", "min_true_success", "min_margin_success"):
            object.__setattr__(self, name, check_real(getattr(self, name), name, "a success rate in [0, 1]",
                                                      minimum=0.0, maximum=1.0))
        object.__setattr__(self, "true_margin", check_real(self.true_margin, "true_margin", "a fraction in (0, 1]",
                                                           minimum=0.0, strict=True, maximum=1.0))


def fit_check(model: Any, Ys: Sequence[np.ndarray], Us: Sequence[np.ndarray],
              thresholds: CheckThresholds) -> Check:
    """``model fits its data``: open-loop error (m) on the episodes it was fitted on (no real steps)."""
    return Check("model fits its data", validation_error(model, Ys, Us), thresholds.max_fit_error_m, False, "m")


def in_model_check(eval_success: Sequence[float], thresholds: CheckThresholds) -> Check:
    """``policy succeeds in model``: the best validation success of its training (mean dynamics, no real steps)."""
    best = max(eval_success) if len(eval_success) else float("nan")
    return Check("policy succeeds in model", float(best), thresholds.min_model_success, True)


def true_checks(policy: Any, model: Any, task: Any, n_episodes: int, seed: int, thresholds: CheckThresholds,
                cloth: Any = None, first: int = 0) -> tuple[list[Check], EpisodeBatch]:
    """The checks on the cloth (:func:`cloth_checks`) of :func:`check_rollouts`' episodes; returns them and the episodes."""
    batch = check_rollouts(policy, model, task, n_episodes, seed, cloth, first)
    return cloth_checks(batch, model, task, thresholds), batch


def check_rollouts(policy: Any, model: Any, task: Any, n_episodes: int, seed: int, cloth: Any = None,
                   first: int = 0) -> EpisodeBatch:
    """``n_episodes`` true episodes of ``policy`` (through ``model``'s filter) to the evaluation goals
    ``first, …, first + n_episodes − 1`` of ``seed`` (:func:`agents.loop.evaluation.eval_goals`; a later
    check takes the goals after an earlier one's), on the cloth ``cloth`` (:class:`ClothConfig` or its fields)."""
    n_episodes = check_int(n_episodes, "n_episodes", minimum=1)
    first = check_int(first, "first", minimum=0)
    seeds, goals = eval_goals(task, seed, first + n_episodes)
    seeds, goals = seeds[first:], goals[first:]
    config = ClothConfig(**cloth) if isinstance(cloth, dict) else cloth
    env = LatentObservationWrapper(ClothDeadlineTransportEnv(task=task, config=config), model)
    try:
        return run_episodes(env, policy, seeds, goal_offsets=goals)
    finally:
        env.close()


def cloth_checks(batch: EpisodeBatch, model: Any, task: Any, thresholds: CheckThresholds) -> list[Check]:
    """The four checks on true check episodes ``batch``; every step of them is a real step, and the
    first check carries them all (``batch.n_steps``)."""
    return [Check("policy succeeds on cloth", float(np.mean(batch.success)), thresholds.min_true_success, True,
                  real_steps=batch.n_steps),
            Check("success has a margin", success_with_margin(batch, task, thresholds.true_margin),
                  thresholds.min_margin_success, True),
            Check("filter follows the cloth", float(np.nanmean(batch.reconstruction_error)),
                  thresholds.max_filter_error_m, False, "m"),
            Check("model predicts new data", validation_error(model, batch.Ys, batch.Us),
                  thresholds.max_new_data_error_m, False, "m")]


def thin_margin(checks: Sequence[Check]) -> bool:
    """Whether ``checks`` on the cloth all passed but not every check episode had the margin: the
    evidence is too little to tell a policy that never misses from one that misses one goal in five."""
    margin = next((c for c in checks if c.name == "success has a margin"), None)
    return margin is not None and passed(checks) and margin.value < 1.0


def success_with_margin(batch: EpisodeBatch, task: Any, margin: float) -> float:
    """Share of ``batch``'s episodes that succeeded with their final distance below ``margin`` ·
    ``task.success_threshold`` and final speed below ``margin`` · ``task.speed_threshold``."""
    wins = [bool(ok) and d < margin * task.success_threshold and v < margin * task.speed_threshold
            for ok, d, v in zip(batch.success, batch.final_distance, batch.final_speed)]
    return float(np.mean(wins))


def passed(checks: Sequence[Check]) -> bool:
    """Whether every check passed (an empty list passes nothing)."""
    return bool(checks) and all(check.passed for check in checks)


def verdict(checks: Sequence[Check]) -> str:
    """One sentence: ``"passed (6 checks)"`` or ``"FAILED: policy succeeds in model 0.00 (needs >= 0.5); …"``."""
    failed = [check for check in checks if not check.passed]
    if not checks:
        return "not checked"
    if not failed:
        return f"passed ({len(checks)} checks)"
    return "FAILED: " + "; ".join(check.sentence().removeprefix("FAIL ") for check in failed)
