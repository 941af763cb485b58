"""The model-based loop: true episodes -> fit the cloth model -> plan in it -> judge on the true sim -> repeat.

Iteration 0 collects ``initial_episodes`` true-sim episodes with the paper's oscillation
controller (:mod:`cloth_gym.controls`) and ``initial_episodes`` scripted min-jerk transports
(with action noise); each iteration then

1. fits a :class:`agents.ClothModel` on all true episodes so far (fixed PCA latents: the fit is a
   deterministic function of the data, so a resumed run refits the same model),
2. measures the model's open-loop error on the episodes added since the last fit,
3. builds the agent and evaluates it through :class:`agents.control.wrappers.LatentObservationWrapper` on
   ``eval_goals`` fixed seeded goals. ``agent="mpc"``: CEM MPC over the model
   (:class:`agents.control.mpc.MPCPolicy`); ``agent="policy"``: a :class:`agents.LatentPolicy` trained inside
   the model (:func:`agents.train_latent_policy`) — from scratch in the first iteration, then the
   SAME policy trained further in each refitted model (``policy_refine_iterations``), so the loop
   runs the policy that will be deployed, with no planning at run time; with
   ``policy={"branch_fraction": f}`` that share of its training episodes starts at the real latent
   states of the goal-directed episodes so far (:func:`goal_directed_starts`),
4. collects ``episodes_per_iter`` more true episodes with the agent plus Gaussian action noise.

**Keep-best** (``keep_best=True``, the default; policy route): the newly trained policy is judged on the
evaluation goals first; when it scores lower than the deployed one (success rate, then final
distance), the deployed policy and its model stay deployed (they collect the iteration's episodes,
and the next iteration trains on from them), so the loop never deploys a worse policy on its own
evidence. The log says which policy each iteration deploys (``deployed_iteration``, ``verdict`` in
words) and what the new one scored (``candidate_*``); its success columns are the deployed policy's.

The loop logs per iteration the true-sim mean return, final distance, success rate, ``real_steps`` (the
true steps the models are fitted on: the initial and the collected episodes, and the evaluation
episodes only with ``fit_on_evaluation=True``), ``all_true_steps`` (every true-sim step so far,
evaluation included) and the model error. The evaluation episodes judge the agent; they are not
fitted on by default: fitted on (``fit_on_evaluation=True``, the behaviour before it was an option),
the policy's noise-free episodes on the same evaluation goals left models in which a fresh policy
failed even inside the model (docs/agents.md, "The loop").

Checkpoint: after every iteration the config, the log, the episodes, the deployed model (and the policy of
``agent="policy"``) are written as ONE file, ``checkpoint.npz`` (one atomic write: an interrupted run leaves the previous iteration's
checkpoint whole), read back without pickle (``allow_pickle=False``; the model through
:meth:`agents.ClothModel.load`, ``weights_only``). ``run_mbrl(..., resume=True)`` continues from it
(same config; only ``iterations`` may grow) after checking its parts against each other (episode
count, real-step count, the model's mesh and control sizes); a missing, corrupt or inconsistent
checkpoint is a ValueError naming it. ``log.json``, ``episodes.npz``, ``model.pt`` (and ``policy.pt``) are written
next to it as readable exports of the same state; nothing reads them back (:func:`load_checkpoint`
is the way in). The format lives in :mod:`agents.loop.checkpoint`; this module re-exports
``CHECKPOINT``, :func:`load_checkpoint` and :func:`checkpoint_policy`.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from agents.common import seeding
from agents.common.contracts import ClothModelLike
from agents.control.baselines import MinJerkController
from agents.control.branching import BranchStarts, branch_starts
from agents.control.latent_policy import LatentPolicy, LatentPolicyConfig, train_latent_policy
from agents.control.mpc import CEMPlanner, MPCPolicy
from agents.control.wrappers import LatentObservationWrapper
from agents.loop.checkpoint import CHECKPOINT as CHECKPOINT  # re-exported: scripts and tests import it from here
from agents.loop.checkpoint import checkpoint_policy as checkpoint_policy
from agents.loop.checkpoint import load_checkpoint as load_checkpoint
from agents.loop.checkpoint import load_state as _load_state
from agents.loop.checkpoint import save_state as _save_state
from agents.loop.checkpoint import stored_config
from agents.loop.rollouts import MAX_ACTION_NOISE, EpisodeBatch, OpenLoop, collect_oscillation_episodes, run_episodes
from agents.model.cloth_model import ClothModel
from agents.model.presets import KINDS as MODEL_KINDS
from agents.model.presets import fit_cloth_model as fit_cloth_model  # re-exported: scripts import it from here
from agents.model.presets import make_inner_model as make_inner_model
from cgpdm.metrics import open_loop_error as cgpdm_open_loop_error
from cloth_gym.envs import ClothDeadlineTransportEnv
from cloth_gym.sim import ClothConfig
from cloth_gym.tasks import DeadlineTransportTask, Task, mean_node_distance
from cloth_gym.utils import (
    check_bool,
    check_int,
    check_path,
    check_real,
    check_seed,
    show_progress,
)

POLICY_LATENT_DIM = 6
"""Latent dimension of the cloth models that latent policies are trained in (the paper's d = 3 is
``fit_cloth_model``'s default). Chosen on the true sim by ``scripts/policy_study.py`` (docs/policy_study.md):
policies trained in d = 3 models fail the far goals on one side that the d = 4-6 models get right."""


def open_loop_error(model: ClothModelLike, batch: EpisodeBatch) -> float:
    """Mean node distance (m) between the episodes' meshes and the model's open-loop prediction from their controls.

    The loop's "model error on the new episodes": :func:`cgpdm.metrics.open_loop_error` (the code
    base's one open-loop error) with this loop's metric. Its three uses differ in the last bit, so each
    keeps its own (the published logs use this one):

    * here: ``model.predict(U)`` from the model's own start (``ClothModel.ee0``, the training
      starts' mean), per episode the mean over steps of the per-step mean node distance
      (``cloth_gym.tasks.mean_node_distance``), then the mean over episodes; NaN for no
      episodes; no input checks;
    * :func:`agents.model.selection.validation_error`: starts each sequence at its own held edge
      (``ee0=held_edge_of(Y[0])``), uses ``U[:N_p - 1]``, one mean over steps and nodes at once
      (``cgpdm.metrics.mean_node_distance``; equal to this in exact arithmetic, not always in the
      last bit), checks its inputs;
    * :func:`agents.paper.experiments.trajectory_errors`: per trajectory (an array, no mean over
      trajectories) of already predicted meshes; the paper's batched rollout from ``model.x0`` is
      ``agents.paper.experiments._rollout``.
    """
    if not batch.Us:
        return float("nan")
    return cgpdm_open_loop_error(model.predict, batch.Ys, batch.Us,
                                 lambda Y, Y_hat: float(np.mean(mean_node_distance(Y_hat, Y))))


def initial_episodes(env: Any, n: int, seed: int, action_noise: float = 0.02,
                     balanced_sides: bool = False) -> EpisodeBatch:
    """``n`` oscillation-law episodes and ``n`` noisy min-jerk transports to seeded goals on the true env.

    ``balanced_sides``: the min-jerk goals alternate between +ΔY and −ΔY (their |ΔY| and ΔZ as drawn),
    so that both sides of the transport are in the data whatever the seed; otherwise each side is a
    coin flip per goal (with 8 goals, all but at most one land on the same side in 7 % of the seeds)."""
    if not isinstance(balanced_sides, bool):
        raise TypeError(f"balanced_sides must be a bool, got {type(balanced_sides).__name__}")
    data = collect_oscillation_episodes(env, n, seed=seed)
    task = env.unwrapped.task
    controller = MinJerkController(task.episode_steps, 0.4, float(env.action_space.high[0]))
    rng = seeding.min_jerk_goal_rng(seed)
    for i in range(n):
        offset = task.sample_goal_offset(rng)
        if balanced_sides:
            offset[0] = abs(offset[0]) * (1.0 if i % 2 == 0 else -1.0)
        data.extend(run_episodes(env, OpenLoop(controller.plan(offset)), [seeding.min_jerk_episode_seed(seed, i)],
                                 action_noise=action_noise, noise_seed=seeding.min_jerk_noise_seed(seed, i), goal_offsets=[offset]))
    return data


def mpc_agent(model: ClothModelLike | str | Path, task: Task, n_samples: int = 64, n_iters: int = 3, variance_penalty: float = 0.0,
              seed: int = 0, terminal_steps: int = 3, warm_iters: int = 1, warm_std: float = 0.003,
              knot_steps: int = 5, rollout: str | None = None) -> MPCPolicy:
    """The model-based agent: CEM MPC over ``model`` re-planning every step, horizon = the deadline.

    The first plan starts from the min-jerk move with ``n_iters`` iterations; every later plan
    from the previous one shifted by a step, with ``warm_iters`` iterations and sampling std
    ``warm_std`` (m per step); perturbations drawn every ``knot_steps`` steps; terminal cost over
    the last ``terminal_steps`` steps (measured better on the true sim than the last step alone).
    ``rollout`` (default ``"linear"``, or ``"exact"`` when ``variance_penalty > 0``): see
    :class:`agents.control.mpc.CEMPlanner`. The defaults are the fastest setting of
    ``scripts/bench_mpc.py`` (docs/bench_mpc.md) that reached 0.90 success on 50 true-sim goals."""
    rollout = rollout or ("exact" if variance_penalty > 0 else "linear")
    planner = CEMPlanner(model, task, horizon=task.episode_steps, n_samples=n_samples, n_iters=n_iters,
                         variance_penalty=variance_penalty, terminal_steps=terminal_steps, seed=seed,
                         warm_iters=warm_iters, warm_std=warm_std, knot_steps=knot_steps, rollout=rollout)
    return MPCPolicy(planner)


@dataclass
class MBRLConfig:
    """Settings of :func:`run_mbrl` (all random choices derive from ``seed``)."""

    iterations: int = 3
    initial_episodes: int = 6
    episodes_per_iter: int = 4
    eval_goals: int = 10
    action_noise: float = 0.02  # m, std of the exploration noise
    model_kind: str = "cgpdm"
    latent_dim: int = 3
    max_iter: int = 150
    n_samples: int = 64  # CEM samples, as mpc_agent
    n_iters: int = 3
    variance_penalty: float = 0.0
    seed: int = 0
    task: dict[str, Any] = dataclasses.field(default_factory=dict)  # DeadlineTransportTask kwargs
    agent: str = "mpc"  # "mpc" (plan in the model every step) or "policy" (a LatentPolicy trained in it)
    policy: dict[str, Any] = dataclasses.field(default_factory=dict)  # LatentPolicyConfig kwargs (no seed)
    policy_refine_iterations: int = 100  # training iterations per refit after the first
    policy_warm_start: bool = True  # False: a fresh policy in every refit (policy["iterations"] each)
    fit_on_evaluation: bool = False  # True: the evaluation episodes are fitted on too (and counted in real_steps)
    keep_best: bool = True  # policy route: never deploy a policy that scores lower than the deployed one
    cloth: dict[str, Any] = dataclasses.field(default_factory=dict)  # ClothConfig fields of the true env (default cloth)

    def __post_init__(self) -> None:
        """Every field checked before any real step or file (ValueError naming the field); the
        values are kept as given (a numpy integer stays one: the checkpoint's config is compared as JSON)."""
        if not isinstance(self.agent, str) or self.agent not in AGENTS:
            raise ValueError(f"agent must be one of {AGENTS}, got {self.agent!r}")
        if not isinstance(self.model_kind, str) or self.model_kind not in MODEL_KINDS:
            raise ValueError(f"model_kind must be one of {MODEL_KINDS}, got {self.model_kind!r}")
        for name, (low, high) in _COUNT_RANGES.items():
            check_int(getattr(self, name), name, minimum=low, maximum=high)
        check_seed(self.seed, "seed")
        check_real(self.action_noise, "action_noise", f"a finite std in [0, {MAX_ACTION_NOISE}] m",
                   minimum=0.0, maximum=MAX_ACTION_NOISE)
        check_real(self.variance_penalty, "variance_penalty", "a finite number >= 0", minimum=0.0)
        for name in ("policy_warm_start", "fit_on_evaluation", "keep_best"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        for name, cls in (("task", DeadlineTransportTask), ("policy", LatentPolicyConfig), ("cloth", ClothConfig)):
            check_settings(getattr(self, name), name, cls)


AGENTS = ("mpc", "policy")
MAX_COUNT = 1_000_000  # episodes, goals, iterations, samples: beyond, a run does not end (or fit in memory)
# (minimum, maximum) of each count field of MBRLConfig.
_COUNT_RANGES = {"iterations": (1, MAX_COUNT), "initial_episodes": (1, MAX_COUNT), "episodes_per_iter": (0, MAX_COUNT),
                 "eval_goals": (1, MAX_COUNT), "latent_dim": (1, 64), "max_iter": (0, MAX_COUNT),
                 "n_samples": (1, MAX_COUNT), "n_iters": (1, MAX_COUNT), "policy_refine_iterations": (0, MAX_COUNT)}


def check_settings(settings: Any, name: str, cls: type, owner: str = "MBRLConfig") -> None:
    """``settings``: a dict of ``cls``'s keyword arguments that ``cls`` accepts (ValueError naming ``name``);
    a :class:`LatentPolicyConfig` dict may not set ``seed`` (it derives from ``owner``'s seed)."""
    if not isinstance(settings, dict) or not all(isinstance(key, str) for key in settings):
        raise ValueError(f"{name} must be a dict of {cls.__name__} fields, got {settings!r}")
    if cls is LatentPolicyConfig and "seed" in settings:
        raise ValueError(f"{name} must not set 'seed': the policy's seeds derive from {owner}.seed")
    known = {f.name for f in dataclasses.fields(cls)} - ({"seed"} if cls is LatentPolicyConfig else set())
    unknown = sorted(set(settings) - known)
    if unknown:
        raise ValueError(f"{name}: {unknown} are not {cls.__name__} fields (known: {sorted(known)})")
    try:
        cls(**settings)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name}: {error}") from None


def policy_config(config: MBRLConfig, iteration: int) -> LatentPolicyConfig:
    """The :class:`LatentPolicyConfig` of ``iteration`` (its own seed: :func:`agents.common.seeding.policy_seed`)."""
    seed = seeding.policy_seed(config.seed, iteration)
    settings = dict(config.policy)
    if iteration > 0 and config.policy_warm_start:
        settings["iterations"] = config.policy_refine_iterations
    return LatentPolicyConfig(**settings, seed=seed)


def goal_directed_starts(model: ClothModelLike | str | Path, data: EpisodeBatch, n_oscillation: int,
                         task: Task | None) -> BranchStarts:
    """Branch starts (:func:`agents.control.branching.branch_starts`) from every goal-directed episode
    of the loop's ``data``: all but the first ``n_oscillation`` (the oscillation-law episodes of
    :func:`initial_episodes`, whose goals they do not pursue), filtered under ``model``."""
    return branch_starts(model, data.Ys[n_oscillation:], data.Us[n_oscillation:], data.goals[n_oscillation:], task)


def eval_seeds(seed: int, n: int) -> list[int]:
    """The fixed evaluation goals' env seeds (:func:`agents.common.seeding.evaluation_env_seeds`, as
    :func:`agents.loop.evaluation.eval_goals`)."""
    return seeding.evaluation_env_seeds(seed, n)


def run_mbrl(config: MBRLConfig, out_dir: str | Path, resume: bool = False,
             agent_factory: Callable[[Any, Any], Any] | None = None, progress: bool = True) -> list[dict[str, Any]]:
    """Run (or resume) the loop; returns the per-iteration log (also in ``out_dir/log.json``).

    ``agent_factory(model, task) -> policy`` replaces the agent of ``config.agent`` (e.g. an SB3
    agent trained in the surrogate, see :mod:`agents.control.sb3`).
    """
    check_run_arguments(config, out_dir, resume, progress)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    task = DeadlineTransportTask(**config.task)
    env = ClothDeadlineTransportEnv(task=task, config=ClothConfig(**config.cloth))
    policy: LatentPolicy | None = None

    def build_agent(model: ClothModel, iteration: int, data: EpisodeBatch) -> Any:
        nonlocal policy
        if agent_factory is not None:
            return agent_factory(model, task)
        if config.agent == "mpc":
            return mpc_agent(model, task, config.n_samples, config.n_iters, config.variance_penalty, config.seed)
        start = policy if config.policy_warm_start else None
        settings = policy_config(config, iteration)
        starts = goal_directed_starts(model, data, config.initial_episodes, task) if settings.branch_fraction > 0 else None
        policy, _ = train_latent_policy(model, task, settings, policy=start, starts=starts)
        return policy

    try:
        log, data, previous_model = _load_state(out, config) if resume else ([], None, None)
        if log and config.agent == "policy" and agent_factory is None:
            policy = checkpoint_policy(out)
        if data is None:
            data = initial_episodes(env, config.initial_episodes, config.seed, config.action_noise)
        keeps_best = config.keep_best and config.agent == "policy" and agent_factory is None
        bar = tqdm(range(len(log), config.iterations), desc="MBRL iterations", disable=not show_progress(progress))
        for it in bar:
            # (a policy exists only once a model was fitted or loaded, so previous_model is then set)
            deployed = (policy.copy(), previous_model) if keeps_best and policy is not None \
                and previous_model is not None else None
            start = time.perf_counter()
            steps_before = data.n_steps
            model_error = float("nan")
            if log:  # the previous model on the episodes added since it was fitted
                n_fit = log[-1]["n_fit_episodes"]
                new = EpisodeBatch(Ys=data.Ys[n_fit:], Us=data.Us[n_fit:])
                model_error = open_loop_error(previous_model, new) if previous_model is not None else float("nan")
            n_fit_episodes = len(data.Us)
            model = fit_cloth_model(data.Ys, data.Us, config.model_kind, config.latent_dim, config.max_iter,
                                    config.seed)
            wrapped = LatentObservationWrapper(env, model)
            agent = build_agent(model, it, data)
            evaluation = run_episodes(wrapped, agent, eval_seeds(config.seed, config.eval_goals),
                                      progress="true-sim evaluation" if progress else False)
            candidate = _scores(evaluation.summary())
            scores, kept_from = candidate, None
            if deployed is not None and log and _rank(log[-1]) > _rank(candidate):
                policy, model = deployed
                agent, wrapped = policy, LatentObservationWrapper(env, model)
                scores, kept_from = {key: log[-1][key] for key in candidate}, log[-1].get("deployed_iteration", it - 1)
            if config.fit_on_evaluation:
                data.extend(evaluation)
            new = run_episodes(wrapped, agent, seeding.collection_episode_seeds(config.seed, it, config.episodes_per_iter),
                               action_noise=config.action_noise,
                               noise_seed=seeding.collection_noise_seed(config.seed, it))
            data.extend(new)
            real_steps = data.n_steps  # the steps the models are fitted on
            all_steps = (log[-1]["all_true_steps"] if log else steps_before) + evaluation.n_steps + new.n_steps
            log.append({
                "iteration": it, **scores, "deployed_iteration": it if kept_from is None else kept_from,
                **{f"candidate_{key}": value for key, value in candidate.items()},
                "verdict": _deployment_verdict(it, candidate, kept_from, scores, config.eval_goals),
                "real_steps": int(real_steps), "eval_steps": evaluation.n_steps, "all_true_steps": int(all_steps),
                "model_error_new_episodes": model_error,
                "filter_reconstruction_error": float(np.nanmean(evaluation.reconstruction_error)),
                "n_fit_episodes": n_fit_episodes, "wall_s": time.perf_counter() - start,
            })
            _save_state(out, config, log, data, model, policy if agent is policy else None)
            previous_model = model
            bar.set_postfix(success=f"{scores['success_rate']:.2f}", steps=real_steps)
        return log
    finally:
        env.close()


def _scores(summary: dict[str, float]) -> dict[str, float]:
    """The log's evaluation columns of an :meth:`EpisodeBatch.summary`."""
    return {"true_return": summary["return"], "final_distance": summary["final_distance"],
            "final_speed": summary["final_speed"], "success_rate": summary["success_rate"]}


def _rank(scores: dict[str, Any]) -> tuple[float, float]:
    """Keep-best order on the evaluation goals: success rate, then the smaller final distance."""
    return float(scores["success_rate"]), -float(scores["final_distance"])


def _deployment_verdict(it: int, candidate: dict[str, float], kept_from: int | None, scores: dict[str, Any],
                        n_goals: int) -> str:
    """The log's plain-words line on which policy this iteration deploys, and why."""
    new = f"success {candidate['success_rate']:.2f} on the {n_goals} evaluation goals"
    if kept_from is None:
        return f"deployed iteration {it}'s policy ({new})"
    return (f"kept iteration {kept_from}'s policy (success {scores['success_rate']:.2f}): iteration {it}'s scored "
            f"lower ({new})")


def check_run_arguments(config: Any, out_dir: Any, resume: Any, progress: Any) -> None:
    """:func:`run_mbrl`'s arguments, before any real step or file: ValueError/TypeError naming the
    argument. ``resume=True`` needs a checkpoint in ``out_dir`` (an empty or mistyped folder is not
    started fresh); without ``resume``, a checkpoint of another config in ``out_dir`` is refused
    (never overwritten); one of the same config is run again from scratch."""
    if not isinstance(config, MBRLConfig):
        raise TypeError(f"config must be an MBRLConfig, got {type(config).__name__}")
    check_bool(resume, "resume")
    check_bool(progress, "progress")
    out = check_path(out_dir, "out_dir")
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir {str(out)!r} exists and is not a folder")
    path = out / CHECKPOINT
    if resume:
        if not path.is_file():
            raise ValueError(f"resume: {str(out)!r} holds no {CHECKPOINT} (nothing to resume: a new or mistyped "
                             "out_dir?); run without resume to start there")
        return
    if path.exists():
        stored = stored_config(path)
        wanted = json.loads(json.dumps(dataclasses.asdict(config)))
        if stored != wanted:
            differing = sorted(k for k in set(stored) | set(wanted) if stored.get(k) != wanted.get(k))
            raise ValueError(f"out_dir {str(out)!r} holds the checkpoint of another run (config differs in "
                             f"{differing}); resume=True continues it (only iterations may grow), or use a new out_dir")
