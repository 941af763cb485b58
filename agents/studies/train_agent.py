"""One agent trained in a cloth model, judged on the true sim and inside the model (``scripts/train_agent.py``).

    result = run_train_agent(TrainAgentConfig(algo="latent", goals=50, out_dir=Path("outputs/train_agent")))
    print(report_train_agent(result))
    write_train_agent(result)  # out_dir/train_agent_<algo>_<inner>.md / .csv

1. Unless a fitted model is given, collects ``train_episodes`` true deadline-transport episodes of each
   kind (the paper's oscillation law, noisy min-jerk moves) and fits a ClothModel (``inner``: ``"cgpdm"``
   or ``"pca"``; latent dimension ``latent_dim``, default :data:`agents.loop.mbrl.POLICY_LATENT_DIM` for
   ``algo="latent"``, else the paper's 3), saved as ``out_dir/model_<inner>.pt``;
2. trains ``algo="latent"`` (a :class:`agents.LatentPolicy`, back-propagation through the model for
   ``iterations``; its history in ``out_dir/training_history.csv``), or PPO / SAC in ``n_envs`` batched
   surrogate envs for ``steps`` steps (``noise``, ``bootstrap_deadline``, ``success_bonus`` shape their
   objective; SB3's logs in ``tensorboard_log`` and/or ``csv_log``; SB3's own ``out_dir/<algo>_<inner>.zip``);
   the agent is saved as ``out_dir/agent.pt`` (weights and settings, no pickle), where
   ``scripts/evaluate_agent.py`` reads it;
3. evaluates it on the true sim through the latent filter wrapper, beside the scripted min-jerk move and a
   random policy, on ``goals`` seeded goals that training never saw (evaluation seed
   ``seed + HELD_OUT_SEED_OFFSET``), and inside the model on the same goals (the reality gap).

Progress (what was fitted and trained, and in how many seconds) goes to ``echo``.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from agents.control.latent_policy import LatentPolicyConfig, TrainingHistory, train_latent_policy
from agents.control.policy_io import save_policy
from agents.control.sb3 import SB3Policy, train_in_surrogate
from agents.control.surrogate import NOISE_MODES
from agents.loop.evaluation import HELD_OUT_SEED_OFFSET, SCRIPTED, evaluate_on_true_sim, markdown_table, write_tables
from agents.loop.mbrl import POLICY_LATENT_DIM, initial_episodes
from agents.model.cloth_model import ClothModel
from agents.model.presets import fit_cloth_model
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask
from cloth_gym.utils import atomic_open, check_int, check_real, check_seed

ALGOS = ("latent", "ppo", "sac")
INNERS = ("cgpdm", "pca")


@dataclass(frozen=True)
class TrainAgentConfig:
    """Settings of :func:`run_train_agent` (the flags of ``scripts/train_agent.py``; see the module docstring).

    ``algo``: ``"latent"``, ``"ppo"`` or ``"sac"``; ``iterations``: LatentPolicy training iterations; ``steps``,
    ``noise`` (None: :mod:`agents.control.sb3`'s default), ``bootstrap_deadline``, ``success_bonus``,
    ``n_envs``, ``tensorboard_log``, ``csv_log``: the SB3 training; ``goals``: seeded true-sim evaluation
    goals; ``train_episodes``/``inner``/``latent_dim``: the fitted model (None: 3, or
    :data:`POLICY_LATENT_DIM` with ``algo="latent"``); ``deterministic_surrogate``: SB3 trains on the mean
    dynamics; ``seed``: every random choice (evaluation: ``seed + HELD_OUT_SEED_OFFSET``); ``out_dir``: files."""

    algo: str = "latent"
    iterations: int = LatentPolicyConfig.iterations
    steps: int = 300_000
    noise: str | None = None
    bootstrap_deadline: bool = True
    success_bonus: float = 0.0
    tensorboard_log: Path | None = None
    csv_log: Path | None = None
    n_envs: int = 512
    goals: int = 50
    train_episodes: int = 8
    inner: str = "cgpdm"
    latent_dim: int | None = None
    deterministic_surrogate: bool = False
    seed: int = 0
    out_dir: Path = Path("outputs/train_agent")

    def __post_init__(self) -> None:
        for name, choices in (("algo", ALGOS), ("inner", INNERS)):
            if getattr(self, name) not in choices:
                raise ValueError(f"{name} must be one of {list(choices)}, got {getattr(self, name)!r}")
        if self.noise is not None and self.noise not in NOISE_MODES:
            raise ValueError(f"noise must be one of {list(NOISE_MODES)} or None, got {self.noise!r}")
        object.__setattr__(self, "iterations", check_int(self.iterations, "iterations", minimum=0))
        for name in ("steps", "n_envs", "goals", "train_episodes"):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=1))
        if self.latent_dim is not None:
            object.__setattr__(self, "latent_dim", check_int(self.latent_dim, "latent_dim", minimum=1))
        object.__setattr__(self, "success_bonus", check_real(self.success_bonus, "success_bonus"))
        object.__setattr__(self, "seed", check_seed(self.seed))
        check_seed(self.seed + HELD_OUT_SEED_OFFSET, "seed + HELD_OUT_SEED_OFFSET")  # the evaluation seed
        for name in ("out_dir", "tensorboard_log", "csv_log"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, Path(getattr(self, name)))

    @property
    def fitted_latent_dim(self) -> int:
        """The latent dimension of a fitted model: ``latent_dim``, else the algorithm's default."""
        return self.latent_dim or (POLICY_LATENT_DIM if self.algo == "latent" else 3)


@dataclass
class TrainAgentResult:
    """The evaluation rows (:func:`agents.loop.evaluation.evaluate_on_true_sim`, the trained agent first) and
    the task they were judged on."""

    config: TrainAgentConfig
    rows: list[dict[str, Any]]
    task: DeadlineTransportTask


def fit_model(config: TrainAgentConfig, task: DeadlineTransportTask, echo: Callable[[str], None]) -> ClothModel:
    """The model of step 1, saved as ``out_dir/model_<inner>.pt``."""
    start = time.perf_counter()
    env = ClothDeadlineTransportEnv(task=task)
    data = initial_episodes(env, config.train_episodes, config.seed)
    env.close()
    model = fit_cloth_model(data.Ys, data.Us, kind=config.inner, latent_dim=config.fitted_latent_dim, seed=config.seed)
    model.save(config.out_dir / f"model_{config.inner}.pt")
    echo(f"fitted a {config.inner} ClothModel (d = {config.fitted_latent_dim}) on {len(data.Us)} true episodes "
         f"({data.n_steps} steps) in {time.perf_counter() - start:.0f} s")
    return model


def train_agent(model: ClothModel, task: DeadlineTransportTask, config: TrainAgentConfig,
                echo: Callable[[str], None]) -> tuple[Any, str]:
    """Step 2: the trained policy (saved as ``out_dir/agent.pt``) and its name in the table."""
    start = time.perf_counter()
    if config.algo == "latent":
        policy, history = train_latent_policy(model, task, LatentPolicyConfig(iterations=config.iterations,
                                                                              seed=config.seed), progress=True)
        echo(f"trained a LatentPolicy for {config.iterations} iterations in {time.perf_counter() - start:.0f} s "
             f"(best validation success in the model {max(history.eval_success):.2f})")
        policy.save(config.out_dir / "agent.pt")
        write_history(history, config.out_dir / "training_history.csv")
        return policy, f"LatentPolicy in the {config.inner} model"
    agent = train_in_surrogate(model, task, config.algo, config.steps, n_envs=config.n_envs,
                               stochastic=not config.deterministic_surrogate, seed=config.seed, progress=True,
                               noise=config.noise, bootstrap_deadline=config.bootstrap_deadline,
                               success_bonus=config.success_bonus, **sb3_logging(config.tensorboard_log, config.csv_log))
    echo(f"trained {config.algo.upper()} for {config.steps} surrogate steps in {time.perf_counter() - start:.0f} s")
    agent.save(config.out_dir / f"{config.algo}_{config.inner}.zip")  # SB3's own format (pickle: trusted use only)
    save_policy(agent, config.out_dir / "agent.pt")
    return SB3Policy(agent), f"{config.algo.upper()} in the {config.inner} surrogate"


def run_train_agent(config: TrainAgentConfig, model: ClothModel | None = None,
                    echo: Callable[[str], None] = print) -> TrainAgentResult:
    """Steps 1–3 on one torch thread (``model``: train in it instead of fitting one; ``echo``: progress lines)."""
    torch.set_num_threads(1)
    task = DeadlineTransportTask()
    if model is None:
        model = fit_model(config, task, echo)
    policy, name = train_agent(model, task, config, echo)
    rows = evaluate_on_true_sim({name: policy, "scripted min-jerk": SCRIPTED, "random": "random"}, model, task,
                                n_goals=config.goals, seed=config.seed + HELD_OUT_SEED_OFFSET, in_surrogate=True)
    return TrainAgentResult(config, rows, task)


def report_train_agent(result: TrainAgentResult) -> str:
    """The evaluation table (Markdown, :func:`agents.loop.evaluation.markdown_table`)."""
    return markdown_table(result.rows, result.task)


def write_train_agent(result: TrainAgentResult) -> tuple[Path, Path]:
    """``out_dir/train_agent_<algo>_<inner>.md`` (the report) and ``.csv`` (the rows), atomically."""
    config = result.config
    return write_tables(result.rows, result.task, config.out_dir / f"train_agent_{config.algo}_{config.inner}")


def sb3_logging(tensorboard_log: Path | None, csv_log: Path | None) -> dict[str, Any]:
    """SB3 keyword arguments for the requested logs (``tensorboard_log``; CSV through SB3's logger)."""
    kwargs: dict[str, Any] = {}
    if tensorboard_log is not None:
        kwargs["tensorboard_log"] = str(tensorboard_log)
    if csv_log is not None:
        kwargs["csv_log"] = csv_log
    return kwargs


def write_history(history: TrainingHistory, path: Path) -> Path:
    """The LatentPolicy's training loss per iteration and its validation points, as CSV (atomic)."""
    validation = dict(zip(history.eval_iteration, zip(history.eval_success, history.eval_cost)))
    with atomic_open(path, "w") as handle:
        writer = csv.writer(handle)
        writer.writerow(["iteration", "training_loss", "validation_success_in_model", "validation_cost_in_model"])
        for i in range(len(history.loss) + 1):
            success, cost = validation.get(i, ("", ""))
            writer.writerow([i, history.loss[i - 1] if i else "", success, cost])
    return path
