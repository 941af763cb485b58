"""The model-based loop: true episodes -> fit the cloth model -> plan in it -> judge on the true sim -> repeat.

Iteration 0 collects ``initial_episodes`` true-sim episodes with the paper's oscillation
controller (:mod:`cloth_gym.controls`) and ``initial_episodes`` scripted min-jerk transports
(with action noise); each iteration then

1. fits a :class:`agents.ClothModel` on all true episodes so far (fixed PCA latents: the fit is a
   deterministic function of the data, so a resumed run refits the same model),
2. measures the model's open-loop error on the episodes added since the last fit,
3. evaluates the agent — MPC over the model (:class:`agents.mpc.MPCPolicy`) through
   :class:`agents.wrappers.LatentObservationWrapper` — on ``eval_goals`` fixed seeded goals,
4. collects ``episodes_per_iter`` more true episodes with the agent plus Gaussian action noise,

and logs per iteration the true-sim mean return, final distance, success rate, the real steps so
far (every true-sim step counts: collection and evaluation), and the model error. The log
(``log.json``), the data (``episodes.npz``) and the model (``model.pt``) are written atomically
after every iteration; ``run_mbrl(..., resume=True)`` continues from them (same config; only
``iterations`` may grow).
"""

from __future__ import annotations

import dataclasses
import io
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from agents.baselines import MinJerkController
from agents.mpc import CEMPlanner, MPCPolicy
from agents.rollouts import EpisodeBatch, OpenLoop, collect_oscillation_episodes, run_episodes
from agents.wrappers import LatentObservationWrapper
from cloth_gym.envs import ClothDeadlineTransportEnv
from cloth_gym.tasks import DeadlineTransportTask, mean_node_distance
from cloth_gym.utils import atomic_open


def make_inner_model(kind: str = "cgpdm", latent_dim: int = 3, seed: int = 0) -> Any:
    """The inner latent model: ``"cgpdm"`` (advanced CGPDM, dynamics noise floor 1.0, the README's best
    cloth setting) or ``"pca"`` (:class:`cgpdm.baselines.PCALinear`)."""
    if kind == "cgpdm":
        from cgpdm import CGPDM

        return CGPDM(latent_dim, "advanced", dynamics_noise_floor=1.0, seed=seed)
    if kind == "pca":
        from cgpdm.baselines import PCALinear

        return PCALinear(latent_dim=latent_dim)
    raise ValueError(f"kind must be 'cgpdm' or 'pca', got {kind!r}")


def fit_cloth_model(Ys: list[np.ndarray], Us: list[np.ndarray], kind: str = "cgpdm", latent_dim: int = 3,
                    max_iter: int = 150, seed: int = 0) -> Any:
    """A :class:`agents.ClothModel` (held-edge frame) fitted on world-frame episodes ``Ys`` [T+1, D], ``Us`` [T, E]."""
    from agents.cloth_model import ClothModel

    model = ClothModel(make_inner_model(kind, latent_dim, seed), frame="held_edge")
    if kind == "cgpdm":
        return model.fit(Ys, Us, optimise_latents=False, max_iter=max_iter, progress=False)
    return model.fit(Ys, Us)


def open_loop_error(model: Any, batch: EpisodeBatch) -> float:
    """Mean node distance (m) between the episodes' meshes and the model's open-loop prediction from their controls."""
    if not batch.Us:
        return float("nan")
    errors = [float(np.mean(mean_node_distance(model.predict(U), Y))) for Y, U in zip(batch.Ys, batch.Us)]
    return float(np.mean(errors))


def initial_episodes(env: Any, n: int, seed: int, action_noise: float = 0.02) -> EpisodeBatch:
    """``n`` oscillation-law episodes and ``n`` noisy min-jerk transports to seeded goals on the true env."""
    data = collect_oscillation_episodes(env, n, seed=seed)
    task = env.unwrapped.task
    controller = MinJerkController(task.episode_steps, 0.4, float(env.action_space.high[0]))
    rng = np.random.default_rng(seed + 7919)
    for i in range(n):
        offset = task.sample_goal_offset(rng)
        data.extend(run_episodes(env, OpenLoop(controller.plan(offset)), [seed * 1000 + 500 + i],
                                 action_noise=action_noise, noise_seed=seed * 1000 + i, goal_offsets=[offset]))
    return data


def mpc_agent(model: Any, task: Any, n_samples: int = 96, n_iters: int = 3, variance_penalty: float = 0.0,
              seed: int = 0, terminal_steps: int = 3) -> MPCPolicy:
    """The model-based agent: CEM MPC over ``model`` re-planning every step (warm start: the min-jerk move;
    terminal cost over the last 3 steps, which measured better on the true sim than the last step alone)."""
    planner = CEMPlanner(model, task, horizon=task.episode_steps, n_samples=n_samples, n_iters=n_iters,
                         variance_penalty=variance_penalty, terminal_steps=terminal_steps, seed=seed)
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
    n_samples: int = 96
    n_iters: int = 3
    variance_penalty: float = 0.0
    seed: int = 0
    task: dict[str, Any] = dataclasses.field(default_factory=dict)  # DeadlineTransportTask kwargs


def eval_seeds(seed: int, n: int) -> list[int]:
    """The fixed evaluation goals' env seeds (as :func:`agents.evaluation.eval_goals`)."""
    return [10_000 + 97 * seed + i for i in range(n)]


def run_mbrl(config: MBRLConfig, out_dir: str | Path, resume: bool = False,
             agent_factory: Callable[[Any, Any], Any] | None = None, progress: bool = True) -> list[dict[str, Any]]:
    """Run (or resume) the loop; returns the per-iteration log (also in ``out_dir/log.json``).

    ``agent_factory(model, task) -> policy`` replaces the MPC agent (e.g. an SB3 agent trained in
    the surrogate, see :mod:`agents.sb3`).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    task = DeadlineTransportTask(**config.task)
    env = ClothDeadlineTransportEnv(task=task)
    factory = agent_factory or (lambda m, t: mpc_agent(m, t, config.n_samples, config.n_iters,
                                                       config.variance_penalty, config.seed))
    try:
        log, data = _load_state(out, config) if resume else ([], None)
        if data is None:
            data = initial_episodes(env, config.initial_episodes, config.seed, config.action_noise)
        bar = tqdm(range(len(log), config.iterations), desc="MBRL iterations", disable=not progress)
        previous_model = None
        if log:  # resuming: the last model, or (if its file does not load) the same deterministic refit
            previous_model = _try_load_model(out)
            if previous_model is None:
                n_fit = log[-1]["n_fit_episodes"]
                previous_model = fit_cloth_model(data.Ys[:n_fit], data.Us[:n_fit], config.model_kind,
                                                 config.latent_dim, config.max_iter, config.seed)
        for it in bar:
            start = time.perf_counter()
            model_error = float("nan")
            if log:  # the previous model on the episodes added since it was fitted
                n_fit = log[-1]["n_fit_episodes"]
                new = EpisodeBatch(Ys=data.Ys[n_fit:], Us=data.Us[n_fit:])
                model_error = open_loop_error(previous_model, new) if previous_model is not None else float("nan")
            n_fit_episodes = len(data.Us)
            model = fit_cloth_model(data.Ys, data.Us, config.model_kind, config.latent_dim, config.max_iter,
                                    config.seed)
            wrapped = LatentObservationWrapper(env, model)
            agent = factory(model, task)
            evaluation = run_episodes(wrapped, agent, eval_seeds(config.seed, config.eval_goals),
                                      progress="true-sim evaluation" if progress else False)
            data.extend(evaluation)
            new = run_episodes(wrapped, agent, [20_000 + 1000 * config.seed + 50 * it + i
                                                for i in range(config.episodes_per_iter)],
                               action_noise=config.action_noise, noise_seed=config.seed * 100 + it)
            data.extend(new)
            real_steps = data.n_steps  # every true-sim step so far (collection and evaluation) is in data
            summary = evaluation.summary()
            log.append({
                "iteration": it, "true_return": summary["return"], "final_distance": summary["final_distance"],
                "final_speed": summary["final_speed"], "success_rate": summary["success_rate"],
                "real_steps": int(real_steps), "eval_steps": evaluation.n_steps,
                "model_error_new_episodes": model_error,
                "filter_reconstruction_error": float(np.nanmean(evaluation.reconstruction_error)),
                "n_fit_episodes": n_fit_episodes, "wall_s": time.perf_counter() - start,
            })
            model.save(out / "model.pt")
            _save_state(out, config, log, data)
            previous_model = model
            bar.set_postfix(success=f"{summary['success_rate']:.2f}", steps=real_steps)
        return log
    finally:
        env.close()


def _try_load_model(out: Path) -> Any:
    from agents.cloth_model import ClothModel

    try:
        return ClothModel.load(out / "model.pt")
    except (OSError, ValueError):
        return None


def _save_state(out: Path, config: MBRLConfig, log: list[dict[str, Any]], data: EpisodeBatch) -> None:
    with atomic_open(out / "log.json", "w") as fh:
        json.dump({"config": dataclasses.asdict(config), "log": log}, fh, indent=1)
    buffer = io.BytesIO()
    np.savez_compressed(buffer, **{f"Y{i}": Y for i, Y in enumerate(data.Ys)},
                        **{f"U{i}": U for i, U in enumerate(data.Us)}, n=np.array(len(data.Us)))
    with atomic_open(out / "episodes.npz", "wb") as fh:
        fh.write(buffer.getvalue())


def _load_state(out: Path, config: MBRLConfig) -> tuple[list[dict[str, Any]], EpisodeBatch | None]:
    log_path, data_path = out / "log.json", out / "episodes.npz"
    if not (log_path.exists() and data_path.exists()):
        return [], None
    stored = json.loads(log_path.read_text())
    wanted = json.loads(json.dumps(dataclasses.asdict(config)))
    if {k: v for k, v in stored["config"].items() if k != "iterations"} != \
            {k: v for k, v in wanted.items() if k != "iterations"}:
        raise ValueError(f"resume: {log_path} was written with a different config; use a new out_dir")
    with np.load(data_path) as raw:
        n = int(raw["n"])
        data = EpisodeBatch(Ys=[raw[f"Y{i}"] for i in range(n)], Us=[raw[f"U{i}"] for i in range(n)])
    return stored["log"], data
