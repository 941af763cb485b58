"""The checked recipe: true episodes -> cloth model -> policy trained inside it -> self-checks -> repair.

:func:`run_recipe` is the LatentPolicy recipe (``initial_episodes`` of each kind, a held-edge
CGPDM of latent dimension ``latent_dims[0]``, :func:`agents.train_latent_policy`) with the
self-checks of :mod:`agents.loop.checks` after every step, and a repair when one fails:

1. fit the candidate model; ``model fits its data`` (free);
2. train the policy inside it; ``policy succeeds in model`` (free);
3. run it on ``check_episodes`` true episodes (real steps, counted): ``policy succeeds on cloth``,
   ``filter follows the cloth``, ``model predicts new data``.

The first candidate that passes all five is returned. When a check fails, the next candidate of
``latent_dims`` is fitted on the same data and checked the same way (the repair); when none passes,
the candidate with the highest true-check success is returned (keep-best; when no candidate got as far
as the cloth, the one with the highest in-model success is checked there first) and the result says
``failed`` in words. Why a new latent dimension and not more data or a policy restart: on training
seeds 0–19 the policies that never succeed fail inside their own model too, and their models are
bad optima of the hyperparameter fit (a fit that stops early with a decoder that ignores the latent,
or a model in which no policy reaches the goals); the fit is deterministic per seed, and refitting
in another latent dimension on the same data repaired every one (docs/agents.md, "Every seed").

Every true step counts in :attr:`RecipeResult.real_steps`: the fitted episodes and every check episode.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

from agents.common.seeding import SELECTION_SEED_OFFSET
from agents.control.latent_policy import LatentPolicy, LatentPolicyConfig, train_latent_policy
from agents.loop.checks import (
    CHECK_NAMES,
    Check,
    CheckThresholds,
    fit_check,
    in_model_check,
    passed,
    true_checks,
    verdict,
)
from agents.loop.mbrl import POLICY_LATENT_DIM, check_settings, initial_episodes
from agents.loop.rollouts import EpisodeBatch
from agents.model.presets import fit_cloth_model
from cloth_gym.envs import ClothDeadlineTransportEnv
from cloth_gym.sim import ClothConfig
from cloth_gym.tasks import DeadlineTransportTask
from cloth_gym.utils import check_int

RECIPE_POLICY = {"iterations": 400}
"""The recipe's :class:`LatentPolicyConfig` fields: twice the default training iterations. The
in-model success saturates early; the training goes on lowering the terminal distance and speed,
which buys margin on the true cloth, where the weakest seeds of the 200-iteration recipe failed
(docs/agents.md, "Every seed")."""
LOGGER = logging.getLogger("agents.recipe")


@dataclass(frozen=True)
class RecipeConfig:
    """Settings of :func:`run_recipe` (every random choice derives from ``seed``).

    ``episodes``: true episodes of each kind to fit on (oscillation law and noisy min-jerk);
    ``latent_dims``: the candidate models' latent dimensions, the recipe's first, then the repairs
    in order (one entry: checked, never repaired); ``check_episodes``: true episodes per check of a
    policy on the cloth; ``policy``: :class:`LatentPolicyConfig` fields (not ``seed``; default
    :data:`RECIPE_POLICY`);
    ``cloth``: :class:`cloth_gym.sim.ClothConfig` fields of the true cloth."""

    episodes: int = 8
    latent_dims: tuple[int, ...] = (POLICY_LATENT_DIM, 4, 5)
    check_episodes: int = 10
    max_iter: int = 150
    policy: dict[str, Any] = field(default_factory=lambda: dict(RECIPE_POLICY))
    thresholds: CheckThresholds = field(default_factory=CheckThresholds)
    seed: int = 0
    cloth: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, low in (("episodes", 1), ("check_episodes", 1), ("max_iter", 1), ("seed", 0)):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=low))
        dims = self.latent_dims
        if not isinstance(dims, (tuple, list)) or not dims:
            raise ValueError(f"latent_dims must be a non-empty sequence of latent dimensions >= 1, got {dims!r}")
        dims = tuple(check_int(d, "latent_dims", minimum=1) for d in dims)
        if len(set(dims)) != len(dims):
            raise ValueError(f"latent_dims must not repeat a dimension (the fit is deterministic), got {dims}")
        object.__setattr__(self, "latent_dims", dims)
        check_settings(self.policy, "policy", LatentPolicyConfig, owner="RecipeConfig")
        check_settings(self.cloth, "cloth", ClothConfig, owner="RecipeConfig")
        if not isinstance(self.thresholds, CheckThresholds):
            raise ValueError(f"thresholds must be a CheckThresholds, got {self.thresholds!r}")


@dataclass
class Attempt:
    """One candidate: its model (latent dimension ``latent_dim``), policy (None when the model failed
    its free check and no policy was trained), the checks run on it, and the CPU seconds of its
    fit and training."""

    latent_dim: int
    model: Any
    policy: LatentPolicy | None
    checks: list[Check]
    cpu_s: float

    @property
    def passed(self) -> bool:
        """Every check of :data:`CHECK_NAMES` ran and passed."""
        return passed(self.checks) and [c.name for c in self.checks] == list(CHECK_NAMES)

    @property
    def real_steps(self) -> int:
        return sum(check.real_steps for check in self.checks)

    def value(self, name: str) -> float:
        """The value of its check ``name`` (−1 when that check was not reached)."""
        return next((c.value for c in self.checks if c.name == name), -1.0)

    @property
    def true_success(self) -> float:
        """Success on its true check episodes (−1 when it never reached them)."""
        return self.value("policy succeeds on cloth")

    @property
    def fit_iterations(self) -> int:
        """L-BFGS iterations the model's fit ran before it stopped (−1 for a model without a loss history)."""
        history = getattr(getattr(self.model, "model", None), "loss_history", None)
        return len(history) - 1 if history else -1

    def summary(self) -> dict[str, Any]:
        return {"latent_dim": self.latent_dim, "passed": self.passed, "verdict": verdict(self.checks),
                "fit_iterations": self.fit_iterations,
                "real_steps": self.real_steps, "cpu_s": self.cpu_s, "checks": [c.as_dict() for c in self.checks]}


@dataclass
class RecipeResult:
    """What :func:`run_recipe` returns: the chosen ``policy`` and its ``model``, the fitted ``data``,
    every :class:`Attempt` in order, the index ``chosen``, and ``status``: ``"passed"`` (the first
    candidate passed), ``"repaired"`` (a later one did) or ``"failed"`` (none did: the policy is the
    best one on its true checks, and it is not to be trusted)."""

    policy: LatentPolicy
    model: Any
    data: EpisodeBatch
    attempts: list[Attempt]
    chosen: int
    status: str

    @property
    def real_steps(self) -> int:
        """Every true step: the fitted episodes and every check episode of every attempt."""
        return self.data.n_steps + sum(attempt.real_steps for attempt in self.attempts)

    @property
    def flagged(self) -> bool:
        """Whether a self-check failed on the first candidate (the recipe alone would have shipped it)."""
        return not self.attempts[0].passed

    def verdict(self) -> str:
        """The run's verdict in plain words (one line)."""
        chosen = self.attempts[self.chosen]
        if self.status == "passed":
            return f"Self-check passed: d = {chosen.latent_dim}, {verdict(chosen.checks)}"
        first = f"d = {self.attempts[0].latent_dim} {verdict(self.attempts[0].checks)}"
        if self.status == "repaired":
            return (f"Self-check failed and repaired: {first}; refitted with d = {chosen.latent_dim}, which passed "
                    f"({len(self.attempts)} candidates)")
        return (f"SELF-CHECK FAILED — do not trust this policy: no candidate passed ({first}); kept the best on its "
                f"true checks, d = {chosen.latent_dim}: {verdict(chosen.checks)}")

    def summary(self) -> dict[str, Any]:
        """JSON-ready: status, verdict, real steps and every attempt's checks."""
        return {"status": self.status, "verdict": self.verdict(), "flagged": self.flagged,
                "real_steps": self.real_steps, "data_real_steps": self.data.n_steps, "chosen": self.chosen,
                "attempts": [attempt.summary() for attempt in self.attempts]}


def collect_recipe_data(config: RecipeConfig, task: Any = None) -> EpisodeBatch:
    """The recipe's training episodes on the true cloth (:func:`agents.initial_episodes` of ``config.seed``)."""
    task = task or DeadlineTransportTask()
    env = ClothDeadlineTransportEnv(task=task, config=ClothConfig(**config.cloth))
    try:
        return initial_episodes(env, config.episodes, config.seed)
    finally:
        env.close()


def run_recipe(config: RecipeConfig | None = None, data: EpisodeBatch | None = None, task: Any = None,
               progress: bool = False) -> RecipeResult:
    """The checked recipe (see the module docstring).

    Args:
        config: :class:`RecipeConfig` (default settings).
        data: the training episodes, if already collected (their steps are counted as real steps);
            default :func:`collect_recipe_data`.
        task: the deadline task (default :class:`cloth_gym.tasks.DeadlineTransportTask`).
        progress: tqdm bars of the policy training.

    The check episodes go to the evaluation goals of ``seed + SELECTION_SEED_OFFSET``: goals that no
    training episode and no held-out evaluation of the scripts uses. A failed check is also logged
    (logger ``agents.recipe``, WARNING).
    """
    config = config or RecipeConfig()
    task = task or DeadlineTransportTask()
    data = data if data is not None else collect_recipe_data(config, task)
    attempts: list[Attempt] = []
    for i, d in enumerate(config.latent_dims):
        last = i == len(config.latent_dims) - 1
        attempt = _attempt(config, data, task, d, train_anyway=last and not any(a.policy for a in attempts),
                           progress=progress)
        attempts.append(attempt)
        if attempt.passed:
            break
        LOGGER.warning("seed %d, d = %d: %s%s", config.seed, d, verdict(attempt.checks),
                       "" if last else f"; repairing: refit with d = {config.latent_dims[i + 1]}")
    if not any(a.true_success >= 0 for a in attempts) and any(a.policy is not None for a in attempts):
        _true_check(config, task, attempts[_best(attempts)])  # nothing reached the cloth: check the best in the model
    chosen = _best(attempts)
    status = "failed" if not attempts[chosen].passed else ("passed" if chosen == 0 else "repaired")
    policy = attempts[chosen].policy
    assert policy is not None  # _best only picks attempts with a policy
    return RecipeResult(policy, attempts[chosen].model, data, attempts, chosen, status)


def _attempt(config: RecipeConfig, data: EpisodeBatch, task: Any, d: int, train_anyway: bool,
             progress: bool) -> Attempt:
    """Fit, train and check one candidate of latent dimension ``d``; stops at the first failed free check
    (a model that fails ``model fits its data`` gets no policy unless ``train_anyway``)."""
    start = time.process_time()
    model = fit_cloth_model(data.Ys, data.Us, latent_dim=d, max_iter=config.max_iter, seed=config.seed)
    checks = [fit_check(model, data.Ys, data.Us, config.thresholds)]
    if not checks[0].passed and not train_anyway:
        return Attempt(d, model, None, checks, time.process_time() - start)
    policy, history = train_latent_policy(model, task, LatentPolicyConfig(**config.policy, seed=config.seed),
                                          progress=progress)
    checks.append(in_model_check(history.eval_success, config.thresholds))
    attempt = Attempt(d, model, policy, checks, time.process_time() - start)
    if passed(checks) or train_anyway:
        _true_check(config, task, attempt)
    return attempt


def _true_check(config: RecipeConfig, task: Any, attempt: Attempt) -> None:
    """Run the three checks on the cloth for ``attempt`` (its policy on ``check_episodes`` true episodes)."""
    on_cloth, _ = true_checks(attempt.policy, attempt.model, task, config.check_episodes,
                              config.seed + SELECTION_SEED_OFFSET, config.thresholds, config.cloth)
    attempt.checks.extend(on_cloth)


def _best(attempts: list[Attempt]) -> int:
    """The passing attempt, else the one with a policy and the highest true-check success (then the
    highest in-model success, then the first)."""
    for i, attempt in enumerate(attempts):
        if attempt.passed:
            return i
    with_policy = [i for i, a in enumerate(attempts) if a.policy is not None]
    return max(with_policy, key=lambda i: (attempts[i].true_success, attempts[i].value("policy succeeds in model"), -i))
