"""The checked recipe: true episodes -> cloth model -> policy trained inside it -> self-checks -> repair.

:func:`run_recipe` is the LatentPolicy recipe (``initial_episodes`` of each kind, a held-edge
CGPDM of latent dimension ``latent_dims[0]``, :func:`agents.train_latent_policy`) with the
self-checks of :mod:`agents.loop.checks` after every step, and a repair when one fails:

1. fit the candidate model; ``model fits its data`` (free);
2. train the policy inside it; ``policy succeeds in model`` (free);
3. run it on ``check_episodes`` true episodes (real steps, counted): ``policy succeeds on cloth``
   (every check episode must succeed), ``success has a margin`` (nine in ten with room to spare:
   :class:`agents.loop.checks.CheckThresholds`), ``filter follows the cloth``, ``model predicts new data``;
   when they pass but some episode lacked the margin, on ``confirm_episodes`` more (counted), and the
   four checks judge all of them: ten episodes cannot tell a policy that never misses from one that
   misses one goal in five (it passes ten with probability 0.8^10 ≈ 0.11, twenty with 0.01).

The first candidate that passes all six is returned. Two repairs, chosen by which check failed:

- **a free check failed** (the model or the policy inside it): the next latent dimension of
  ``latent_dims`` is fitted on the same data. On training seeds 0–19 the policies that never
  succeed fail inside their own model too, and their models are bad optima of the hyperparameter
  fit (a fit that stops early with a decoder that ignores the latent, or a model in which no policy
  reaches the goals); the fit is deterministic per seed, so refitting the same model cannot help,
  and another latent dimension on the same data repaired every one (docs/agents.md, "Every seed").
- **a check on the cloth failed** (the policy exploits what the model gets wrong where it goes):
  the check episodes, the policy's own true episodes, are added to the data, the model is refitted
  (same latent dimension; a failed free check there moves on through ``latent_dims`` as above), a
  policy is trained in it and checked on ``check_episodes`` fresh goals; at most ``refits`` times. The policy is trained afresh (its own seed), not from the previous one:
  a refitted model's latent coordinates are new (its PCA start moves with the data), and the old
  policy trained on in it for 100 iterations succeeded in only 27 % of its goals on seed 19.
  Real steps go only where the model was wrong.

When none passes, the candidate with the highest true-check success is returned (keep-best, ties: the
higher success with a margin, then the one fitted on more true episodes; when no candidate got as far as the cloth, the one with the highest in-model success is checked there first)
and the result says ``failed`` in words.

Every true step counts in :attr:`RecipeResult.real_steps`: the first fitted episodes and every check episode.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

from agents.common.seeding import CONFIRMATION_SEED_OFFSET, SELECTION_SEED_OFFSET, policy_seed
from agents.control.latent_policy import LatentPolicy, LatentPolicyConfig, train_latent_policy
from agents.loop.checks import (
    CHECK_NAMES,
    Check,
    CheckThresholds,
    check_rollouts,
    cloth_checks,
    fit_check,
    in_model_check,
    passed,
    thin_margin,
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
CHECK_GOALS_PER_SEED = 97
"""Check goals a seed may use: :func:`agents.common.seeding.evaluation_env_seeds` of seeds 97 apart overlap."""


@dataclass(frozen=True)
class RecipeConfig:
    """Settings of :func:`run_recipe` (every random choice derives from ``seed``).

    ``episodes``: true episodes of each kind to fit on (oscillation law and noisy min-jerk);
    ``latent_dims``: the candidate models' latent dimensions, the recipe's first, then the repairs
    in order (one entry: checked, never repaired); ``check_episodes``: true episodes per check of a
    policy on the cloth; ``confirm_episodes``: more true episodes when a check passed with a thin
    margin (:func:`agents.loop.checks.thin_margin`), judged with the first ones (0: never; 10: on
    training seed 409 a policy passed ten check episodes, one without the margin, and scored 0.80); ``policy``: :class:`LatentPolicyConfig` fields (not ``seed``; default
    :data:`RECIPE_POLICY`);
    ``refits``: at most this many on-policy refits after a failed check on the cloth (3: on training
    seed 17 the third refit repaired what two had not, 0.82 -> 1.00, for 200 more real steps);
    ``cloth``: :class:`cloth_gym.sim.ClothConfig` fields of the true cloth."""

    episodes: int = 8
    latent_dims: tuple[int, ...] = (POLICY_LATENT_DIM, 4, 5)
    check_episodes: int = 10
    confirm_episodes: int = 10
    refits: int = 3
    max_iter: int = 150
    policy: dict[str, Any] = field(default_factory=lambda: dict(RECIPE_POLICY))
    thresholds: CheckThresholds = field(default_factory=CheckThresholds)
    seed: int = 0
    cloth: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, low in (("episodes", 1), ("check_episodes", 1), ("confirm_episodes", 0), ("refits", 0),
                          ("max_iter", 1), ("seed", 0)):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=low))
        dims = self.latent_dims
        if not isinstance(dims, (tuple, list)) or not dims:
            raise ValueError(f"latent_dims must be a non-empty sequence of latent dimensions >= 1, got {dims!r}")
        dims = tuple(check_int(d, "latent_dims", minimum=1) for d in dims)
        if len(set(dims)) != len(dims):
            raise ValueError(f"latent_dims must not repeat a dimension (the fit is deterministic), got {dims}")
        object.__setattr__(self, "latent_dims", dims)
        for name in ("check_episodes", "confirm_episodes"):
            most = getattr(self, name) * self.max_true_checks
            if most > CHECK_GOALS_PER_SEED:
                raise ValueError(f"{name} · (len(latent_dims) + refits) = {most} check goals; at most "
                                 f"{CHECK_GOALS_PER_SEED} (the goal streams of neighbouring seeds start there)")
        check_settings(self.policy, "policy", LatentPolicyConfig, owner="RecipeConfig")
        check_settings(self.cloth, "cloth", ClothConfig, owner="RecipeConfig")
        if not isinstance(self.thresholds, CheckThresholds):
            raise ValueError(f"thresholds must be a CheckThresholds, got {self.thresholds!r}")

    @property
    def max_true_checks(self) -> int:
        """The most check runs on the cloth: one per latent dimension and per refit."""
        return len(self.latent_dims) + self.refits


@dataclass
class Attempt:
    """One candidate: its model (latent dimension ``latent_dim``, fitted on ``fit_episodes`` true
    episodes), policy (None when the model failed its free check and no policy was trained), the
    checks run on it, the CPU seconds of its fit and training, ``refit``: how many on-policy refits
    its episodes include (0: the first data), ``check_data``: its true check episodes (None before they ran)
    and ``confirmed``: whether a thin margin made the recipe run ``confirm_episodes`` more of them."""

    latent_dim: int
    model: Any
    policy: LatentPolicy | None
    checks: list[Check]
    cpu_s: float
    fit_episodes: int = 0
    refit: int = 0
    check_data: EpisodeBatch | None = None
    confirmed: bool = False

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
                "fit_iterations": self.fit_iterations, "fit_episodes": self.fit_episodes, "refit": self.refit,
                "check_episodes": len(self.check_data.Us) if self.check_data is not None else 0,
                "confirmed": self.confirmed,
                "real_steps": self.real_steps, "cpu_s": self.cpu_s, "checks": [c.as_dict() for c in self.checks]}


@dataclass
class RecipeResult:
    """What :func:`run_recipe` returns: the chosen ``policy`` and its ``model``, the first fitted ``data``
    (the refits add their check episodes: :attr:`Attempt.check_data`), every :class:`Attempt` in order,
    the index ``chosen``, and ``status``: ``"passed"`` (the first candidate passed), ``"repaired"`` (a
    later one did) or ``"failed"`` (none did: the policy is the best one on its true checks, and it is
    not to be trusted)."""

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
            how = (f"refitted on {chosen.fit_episodes} true episodes (check episodes added), d = {chosen.latent_dim}"
                   if chosen.refit else f"refitted with d = {chosen.latent_dim}")
            return f"Self-check failed and repaired: {first}; {how}, which passed ({len(self.attempts)} candidates)"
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
    episodes = EpisodeBatch(Ys=list(data.Ys), Us=list(data.Us))  # grows by the check episodes of each refit
    attempts: list[Attempt] = []
    tried: list[int] = []  # latent dimensions fitted on the current episodes
    d, refit = config.latent_dims[0], 0
    while True:
        last = len(tried) == len(config.latent_dims) - 1
        attempt = _attempt(config, episodes, task, d, refit, attempts, progress,
                           train_anyway=last and refit == 0 and not any(a.policy for a in attempts))
        attempts.append(attempt)
        tried.append(d)
        if attempt.passed:
            break
        if attempt.check_data is not None:  # failed on the cloth: learn from the policy's own episodes
            if refit == config.refits:
                break
            refit, tried = refit + 1, []
            episodes.extend(EpisodeBatch(Ys=attempt.check_data.Ys, Us=attempt.check_data.Us))
            repair = f"refit {refit} with its {len(attempt.check_data.Us)} check episodes added"
        else:  # failed a free check: another latent dimension on the same episodes
            untried = [k for k in config.latent_dims if k not in tried]
            if not untried:
                break
            d = untried[0]
            repair = f"refit with d = {d}"
        LOGGER.warning("seed %d, d = %d: %s; repairing: %s", config.seed, attempt.latent_dim,
                       verdict(attempt.checks), repair)
    if not any(a.check_data is not None for a in attempts) and any(a.policy is not None for a in attempts):
        _true_check(config, task, attempts[_best(attempts)], attempts)  # nothing reached the cloth: check the best in the model
    chosen = _best(attempts)
    status = "failed" if not attempts[chosen].passed else ("passed" if chosen == 0 else "repaired")
    if status == "failed":
        LOGGER.warning("seed %d: no candidate passed its self-checks; kept d = %d: %s", config.seed,
                       attempts[chosen].latent_dim, verdict(attempts[chosen].checks))
    policy = attempts[chosen].policy
    assert policy is not None  # _best only picks attempts with a policy
    return RecipeResult(policy, attempts[chosen].model, data, attempts, chosen, status)


def _attempt(config: RecipeConfig, episodes: EpisodeBatch, task: Any, d: int, refit: int, earlier: list[Attempt],
             progress: bool, train_anyway: bool) -> Attempt:
    """Fit, train and check one candidate of latent dimension ``d`` on ``episodes`` (the policy's seed:
    ``config.seed`` on the first episodes, ``policy_seed(seed, refit)`` after refit ``refit``); stops at
    the first failed free check (a model that fails ``model fits its data`` gets no policy unless
    ``train_anyway``). Its check on the cloth takes the goals after those of the ``earlier`` attempts' checks."""
    start = time.process_time()
    model = fit_cloth_model(episodes.Ys, episodes.Us, latent_dim=d, max_iter=config.max_iter, seed=config.seed)
    checks = [fit_check(model, episodes.Ys, episodes.Us, config.thresholds)]
    n = len(episodes.Us)
    if not checks[0].passed and not train_anyway:
        return Attempt(d, model, None, checks, time.process_time() - start, n, refit)
    seed = config.seed if refit == 0 else policy_seed(config.seed, refit)
    policy, history = train_latent_policy(model, task, LatentPolicyConfig(**config.policy, seed=seed),
                                          progress=progress)
    checks.append(in_model_check(history.eval_success, config.thresholds))
    attempt = Attempt(d, model, policy, checks, time.process_time() - start, n, refit)
    if passed(checks) or train_anyway:
        _true_check(config, task, attempt, earlier)
    return attempt


def _true_check(config: RecipeConfig, task: Any, attempt: Attempt, earlier: list[Attempt]) -> None:
    """Run the checks on the cloth for ``attempt``: its policy on ``check_episodes`` true episodes to the
    check goals after those of the ``earlier`` attempts; when they pass with a thin margin, on
    ``confirm_episodes`` more to the confirmation goals after theirs, and the checks judge all of them."""
    checked = sum(a.check_data is not None for a in earlier)
    batch = check_rollouts(attempt.policy, attempt.model, task, config.check_episodes,
                           config.seed + SELECTION_SEED_OFFSET, config.cloth, first=checked * config.check_episodes)
    checks = cloth_checks(batch, attempt.model, task, config.thresholds)
    if config.confirm_episodes and thin_margin(checks):
        confirmed = sum(a.confirmed for a in earlier)
        batch.extend(check_rollouts(attempt.policy, attempt.model, task, config.confirm_episodes,
                                    config.seed + CONFIRMATION_SEED_OFFSET, config.cloth,
                                    first=confirmed * config.confirm_episodes))
        checks = cloth_checks(batch, attempt.model, task, config.thresholds)
        attempt.confirmed = True
    attempt.checks.extend(checks)
    attempt.check_data = batch


def _best(attempts: list[Attempt]) -> int:
    """The passing attempt, else the one with a policy and the highest true-check success, then the
    highest success with a margin, then the most true episodes fitted (a later refit: more of the
    policy's own episodes), then the highest in-model success, then the first."""
    for i, attempt in enumerate(attempts):
        if attempt.passed:
            return i
    with_policy = [i for i, a in enumerate(attempts) if a.policy is not None]
    return max(with_policy, key=lambda i: (attempts[i].true_success, attempts[i].value("success has a margin"),
                                           attempts[i].fit_episodes, attempts[i].value("policy succeeds in model"), -i))
