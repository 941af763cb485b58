"""Judge controllers on the true sim on the same seeded goals: success, final distance and speed, mean ± 95 % CI.

    rows = evaluate_on_true_sim({"agent": policy, "min-jerk": ..., "random": ...}, model, task, n_goals=50)
    print(markdown_table(rows, task))

Latent policies (trained or planned in the surrogate) run through
:class:`agents.wrappers.LatentObservationWrapper`; the scripted min-jerk move runs open loop on the
raw env (:func:`scripted_policy`), so it needs no model.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path
from typing import Any

import numpy as np

from agents.baselines import MinJerkController, RandomPolicy
from agents.rollouts import EpisodeBatch, OpenLoop, run_episodes
from agents.stats import mean_ci
from agents.wrappers import LatentObservationWrapper
from cloth_gym.envs import ClothDeadlineTransportEnv
from cloth_gym.utils import atomic_open

SCRIPTED = "scripted"  # marker: run open loop on the raw env (policy needs no latent)


def eval_goals(task: Any, seed: int, n: int) -> tuple[list[int], list[np.ndarray]]:
    """The env seeds and goal offsets [2] (m) of ``n`` evaluation episodes (fixed by ``seed``)."""
    seeds = [10_000 + 97 * seed + i for i in range(n)]
    return seeds, [task.sample_goal_offset(np.random.default_rng(s)) for s in seeds]


class OnRawEnv:
    """Marks a policy that reads the raw true-env observation (e.g. SAC trained on the true sim)."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy


class ScriptedMinJerk(OpenLoop):
    """Open-loop min-jerk moves to a list of goals, one goal per episode (``reset()`` advances)."""

    def __init__(self, goals: list[np.ndarray], episode_steps: int, move_fraction: float = 0.3) -> None:
        super().__init__(np.zeros((1, 2)))
        self.goals, self.controller, self.i = goals, MinJerkController(episode_steps, move_fraction), -1

    def reset(self) -> None:
        self.i += 1
        self.U, self.t = self.controller.plan(self.goals[self.i]), 0


def summarize(name: str, batch: EpisodeBatch, wall_s: float) -> dict[str, Any]:
    """One table row: success rate, final distance (m), final speed (m/s) as mean ± 95 % CI, filter error."""
    succ, dist, speed = (mean_ci(np.asarray(v, dtype=float)) for v in
                         (batch.success, batch.final_distance, batch.final_speed))
    recon = np.asarray(batch.reconstruction_error, dtype=float)
    return {"controller": name, "success": succ.mean, "success_ci": succ.half_width,
            "final_distance_m": dist.mean, "final_distance_ci": dist.half_width,
            "final_speed_mps": speed.mean, "final_speed_ci": speed.half_width,
            "return": float(np.mean(batch.returns)),
            "filter_recon_error_m": float(np.nanmean(recon)) if np.isfinite(recon).any() else float("nan"),
            "episodes": len(batch.success), "wall_s": wall_s}


def evaluate_on_true_sim(policies: dict[str, Any], model: Any, task: Any, n_goals: int = 50, seed: int = 0,
                         progress: bool = True) -> list[dict[str, Any]]:
    """Each policy on the same ``n_goals`` seeded goals of the true deadline-transport env.

    ``policies`` maps a name to a latent policy (``obs -> meters`` on the latent layout), or to the
    string ``"scripted"`` (the open-loop min-jerk move, best duration 0.3 × deadline), ``"random"``, or
    an :class:`OnRawEnv` (a policy on the raw env's own observation). ``model`` may be None when no
    latent policy is given.
    """
    seeds, goals = eval_goals(task, seed, n_goals)
    env = ClothDeadlineTransportEnv(task=task)
    wrapped = LatentObservationWrapper(env, model) if model is not None else None
    rows = []
    try:
        for name, policy in policies.items():
            start = time.perf_counter()
            if isinstance(policy, str) and policy == SCRIPTED:
                batch = run_episodes(env, ScriptedMinJerk(goals, task.episode_steps), seeds, goal_offsets=goals,
                                     progress=name if progress else False)
            elif isinstance(policy, OnRawEnv):
                batch = run_episodes(env, policy.policy, seeds, goal_offsets=goals, progress=name if progress else False)
            elif isinstance(policy, str) and policy == "random":
                batch = run_episodes(env, RandomPolicy(seed=seed), seeds, goal_offsets=goals,
                                     progress=name if progress else False)
            else:
                if wrapped is None:
                    raise ValueError(f"policy {name!r} needs a model for the latent observations")
                batch = run_episodes(wrapped, policy, seeds, goal_offsets=goals, progress=name if progress else False)
            rows.append(summarize(name, batch, time.perf_counter() - start))
    finally:
        env.close()
    return rows


def markdown_table(rows: list[dict[str, Any]], task: Any) -> str:
    """The rows as a Markdown table with the task's success criterion in its caption."""
    min_y = getattr(task, "min_offset_y", 0.0)
    y_range = f"|ΔY| in [{min_y:g}, {task.goal_range[0]:g}] m" if min_y > 0 else f"±{task.goal_range[0]} m"
    caption = (f"Deadline transport on the true sim ({task.deadline_steps} steps, goals {y_range} × "
               f"±{task.goal_range[1]} m; success: distance < {task.success_threshold} m and mean node speed < "
               f"{task.speed_threshold} m/s at the last step); mean ± 95 % CI over {rows[0]['episodes']} goals")
    lines = [caption, "", "| controller | success rate | final distance (m) | final speed (m/s) | return | "
             "filter recon. error (m) | wall (s) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['controller']} | {r['success']:.2f} ± {r['success_ci']:.2f} | "
                     f"{r['final_distance_m']:.3f} ± {r['final_distance_ci']:.3f} | "
                     f"{r['final_speed_mps']:.3f} ± {r['final_speed_ci']:.3f} | {r['return']:.2f} | "
                     f"{r['filter_recon_error_m']:.4f} | {r['wall_s']:.0f} |")
    return "\n".join(lines) + "\n"


def write_tables(rows: list[dict[str, Any]], task: Any, stem: str | Path) -> tuple[Path, Path]:
    """``stem``.md and ``stem``.csv, atomically."""
    stem = Path(stem)
    md, csv_path = stem.with_suffix(".md"), stem.with_suffix(".csv")
    with atomic_open(md, "w") as fh:
        fh.write(markdown_table(rows, task))
    with atomic_open(csv_path, "w") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return md, csv_path
