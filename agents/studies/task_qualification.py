"""Does the cloth's dynamics decide the deadline-transport task? Scripted min-jerk vs a model-based planner.

    result = run_task_qualification(TaskQualificationConfig(goals=50))
    print(report_task_qualification(result))
    write_task_qualification(result, Path("outputs/qualify_task"))

On the same seeded goals of ``cloth_gym/ClothDeadlineTransport-v1`` (with ``task``, any
:class:`cloth_gym.DeadlineTransportTask`) it measures the success rate of

1. the scripted smooth controller (:class:`agents.control.baselines.MinJerkController`) for several move
   durations (``fractions`` of the deadline), open loop on the true sim;
2. a seeded random policy;
3. (unless ``skip_planner``) CEM MPC over a CGPDM :class:`agents.ClothModel` fitted on ``train_episodes``
   true episodes of each kind, re-planning every step from the filtered latent of
   :class:`agents.control.wrappers.LatentObservationWrapper` on the true sim (also reporting the filter's
   reconstruction error), and the same planner inside the surrogate.

A task qualifies when the best min-jerk duration succeeds on < 50 % of the goals and the planner on the
true sim on > 80 %. Besides the table, :func:`write_task_qualification` writes every episode's final
distance and speed (``qualify_task_goals.csv``) and a sweep of the success thresholds over those finals
(``qualify_task_sweep.md``, :func:`threshold_sweep`: which (distance, speed) thresholds would qualify; the
planner's behaviour was optimised for the configured thresholds, so its column is indicative off them).
The command line is ``scripts/qualify_task.py``.
"""

from __future__ import annotations

import csv
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.control.baselines import RandomPolicy
from agents.control.surrogate import CGPDMSurrogateEnv
from agents.control.wrappers import LatentObservationWrapper
from agents.loop.evaluation import ScriptedMinJerk, markdown_table, summarize, write_tables
from agents.loop.mbrl import eval_seeds, initial_episodes, mpc_agent
from agents.loop.rollouts import EpisodeBatch, run_episodes
from agents.model.presets import fit_cloth_model
from cloth_gym import ClothDeadlineTransportEnv, DeadlineTransportTask
from cloth_gym.utils import atomic_open, check_int, check_real, check_seed

SWEEP_DISTANCES = (0.03, 0.04, 0.05, 0.06)  # m
SWEEP_SPEEDS = (0.04, 0.06, 0.08, 0.10, 0.12)  # m/s
TRUE_SIM_PLANNER = "CEM MPC on the true sim"
SURROGATE_PLANNER = "CEM MPC inside the surrogate (not the true sim)"


@dataclass(frozen=True)
class TaskQualificationConfig:
    """Settings of :func:`run_task_qualification` (the flags of ``scripts/qualify_task.py``).

    ``goals``: seeded goals per controller; ``seed``: base seed of every random choice; ``fractions``: min-jerk
    move durations as fractions of the deadline, in (0, 1]; ``train_episodes``: true episodes of each kind
    the model is fitted on; ``n_samples``/``n_iters``/``terminal_steps``: the CEM planner (samples per
    iteration, iterations per plan, steps its terminal cost averages); ``task``: the task judged;
    ``skip_planner``: only the scripted and random controllers."""

    goals: int = 50
    seed: int = 0
    fractions: tuple[float, ...] = (0.3, 0.5, 0.7)
    train_episodes: int = 8
    n_samples: int = 384
    n_iters: int = 3
    terminal_steps: int = 3
    task: DeadlineTransportTask = field(default_factory=DeadlineTransportTask)
    skip_planner: bool = False

    def __post_init__(self) -> None:
        for name in ("goals", "train_episodes", "n_samples", "n_iters", "terminal_steps"):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=1))
        object.__setattr__(self, "seed", check_seed(self.seed))
        fractions = tuple(check_real(f, "fractions", minimum=0.0, strict=True, maximum=1.0) for f in self.fractions)
        if not fractions:
            raise ValueError("fractions must hold at least one move duration")
        object.__setattr__(self, "fractions", fractions)


@dataclass
class TaskQualificationResult:
    """One row per controller (:func:`agents.loop.evaluation.summarize`, in run order), every controller's
    episodes (by name) and the names of the scripted ones."""

    config: TaskQualificationConfig
    rows: list[dict[str, Any]] = field(default_factory=list)
    batches: dict[str, EpisodeBatch] = field(default_factory=dict)
    scripted: list[str] = field(default_factory=list)

    def record(self, name: str, batch: EpisodeBatch, start: float) -> dict[str, Any]:
        """Add a controller's episodes and its row (wall time since ``start``, a ``time.perf_counter``)."""
        self.batches[name] = batch
        self.rows.append(summarize(name, batch, time.perf_counter() - start))
        return self.rows[-1]


def run_task_qualification(config: TaskQualificationConfig,
                           echo: Callable[[str], None] = print) -> TaskQualificationResult:
    """Every controller on the same goals; each row (and the model fit's time) goes to ``echo`` as it is done."""
    task = config.task
    env = ClothDeadlineTransportEnv(task=task)
    seeds = eval_seeds(config.seed, config.goals)
    goals = [task.sample_goal_offset(np.random.default_rng(s)) for s in seeds]
    result = TaskQualificationResult(config)

    def run(name: str, env: Any, policy: Any, progress: str) -> dict[str, Any]:
        start = time.perf_counter()
        row = result.record(name, run_episodes(env, policy, seeds, goal_offsets=goals, progress=progress), start)
        echo(str(row))
        return row

    for fraction in config.fractions:
        name = f"min-jerk, move = {fraction:g} × deadline"
        result.scripted.append(name)
        run(name, env, ScriptedMinJerk(goals, task.episode_steps, fraction), f"min-jerk {fraction:g}")
    run("random", env, RandomPolicy(seed=config.seed), "random")
    if not config.skip_planner:
        start = time.perf_counter()
        data = initial_episodes(env, config.train_episodes, config.seed)
        model = fit_cloth_model(data.Ys, data.Us, seed=config.seed)
        echo(f"model fitted on {len(data.Us)} true episodes ({data.n_steps} steps) in "
             f"{time.perf_counter() - start:.0f} s")
        agent = mpc_agent(model, task, config.n_samples, config.n_iters, seed=config.seed,
                          terminal_steps=config.terminal_steps)
        row = run(TRUE_SIM_PLANNER, LatentObservationWrapper(env, model), agent, "MPC on the true sim")
        row["controller"] = f"{TRUE_SIM_PLANNER} (CGPDM, {data.n_steps} true steps)"
        run(SURROGATE_PLANNER, CGPDMSurrogateEnv(model, task=task), agent, "MPC in the surrogate")
    return result


def threshold_sweep(batches: dict[str, EpisodeBatch], scripted: list[str]) -> str:
    """Markdown: success of the best scripted controller and of the true-sim planner under other thresholds."""
    lines = ["Success rates re-scored from the recorded final distance and speed under other thresholds "
             "(best min-jerk duration | CEM MPC on the true sim; ✓ = qualifies: < 0.50 and > 0.80)", "",
             "| distance < (m) | " + " | ".join(f"speed < {s:g} m/s" for s in SWEEP_SPEEDS) + " |",
             "|---|" + "---|" * len(SWEEP_SPEEDS)]
    planner = batches.get(TRUE_SIM_PLANNER)

    def rate(batch: EpisodeBatch, dist: float, speed: float) -> float:
        return float(np.mean((np.asarray(batch.final_distance) < dist) & (np.asarray(batch.final_speed) < speed)))

    for dist in SWEEP_DISTANCES:
        cells = []
        for speed in SWEEP_SPEEDS:
            best = max(rate(batches[name], dist, speed) for name in scripted)
            if planner is None:
                cells.append(f"{best:.2f} \\| –")
                continue
            mpc = rate(planner, dist, speed)
            cells.append(f"{best:.2f} \\| {mpc:.2f}{' ✓' if best < 0.5 and mpc > 0.8 else ''}")
        lines.append(f"| {dist:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def report_task_qualification(result: TaskQualificationResult) -> str:
    """The controllers' table (:func:`agents.loop.evaluation.markdown_table`), a blank line, the threshold sweep."""
    return markdown_table(result.rows, result.config.task) + "\n" + threshold_sweep(result.batches, result.scripted)


def write_goal_csv(batches: dict[str, EpisodeBatch], path: Path) -> None:
    """Every episode's goal, final distance and speed and success, one row per (controller, goal), atomically."""
    with atomic_open(path, "w") as fh:
        writer = csv.writer(fh)
        writer.writerow(["controller", "goal_dy_m", "goal_dz_m", "final_distance_m", "final_speed_mps", "success"])
        for name, batch in batches.items():
            for goal, dist, speed, ok in zip(batch.goals, batch.final_distance, batch.final_speed, batch.success):
                writer.writerow([name, f"{goal[0]:.4f}", f"{goal[1]:.4f}", f"{dist:.5f}", f"{speed:.5f}", int(ok)])


def write_task_qualification(result: TaskQualificationResult, out_dir: Path) -> list[Path]:
    """``qualify_task.md``/``.csv`` (the rows), ``qualify_task_goals.csv`` (:func:`write_goal_csv`) and
    ``qualify_task_sweep.md`` (:func:`threshold_sweep`) under ``out_dir``, atomically; their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    md, table_csv = write_tables(result.rows, result.config.task, out_dir / "qualify_task")
    write_goal_csv(result.batches, out_dir / "qualify_task_goals.csv")
    with atomic_open(out_dir / "qualify_task_sweep.md", "w") as fh:
        fh.write(threshold_sweep(result.batches, result.scripted))
    return [md, table_csv, out_dir / "qualify_task_goals.csv", out_dir / "qualify_task_sweep.md"]
