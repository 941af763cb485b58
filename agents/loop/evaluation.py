"""Judge controllers on the true sim on the same seeded goals: success, final distance and speed, mean ± 95 % CI.

    rows = evaluate_on_true_sim({"agent": policy, "min-jerk": ..., "random": ...}, model, task, n_goals=50)
    print(markdown_table(rows, task))

Latent policies (trained or planned in the surrogate) run through
:class:`agents.control.wrappers.LatentObservationWrapper`; the scripted min-jerk move runs open loop on the
raw env (:func:`scripted_policy`), so it needs no model.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from agents.common import seeding
from agents.common.contracts import ClothModelLike, TaskLike
from agents.common.seeding import HELD_OUT_SEED_OFFSET as HELD_OUT_SEED_OFFSET
from agents.control.baselines import MinJerkController, RandomPolicy
from agents.control.surrogate import CGPDMSurrogateEnv
from agents.control.wrappers import LatentObservationWrapper
from agents.loop.rollouts import EpisodeBatch, OpenLoop, run_episodes
from agents.loop.stats import mean_ci
from cloth_gym.envs import ClothDeadlineTransportEnv
from cloth_gym.sim import ClothConfig
from cloth_gym.tasks import DeadlineTransportTask
from cloth_gym.utils import atomic_open, atomic_write_csv, check_bool, check_int, check_seed

SCRIPTED = "scripted"  # marker: run open loop on the raw env (policy needs no latent)




def eval_goals(task: TaskLike, seed: int, n: int) -> tuple[list[int], list[np.ndarray]]:
    """The env seeds and goal offsets [2] (m) of ``n`` evaluation episodes (fixed by ``seed``:
    :func:`agents.common.seeding.evaluation_env_seeds`, :func:`~agents.common.seeding.evaluation_goal_rng`)."""
    seeds = seeding.evaluation_env_seeds(seed, n)
    return seeds, [task.sample_goal_offset(seeding.evaluation_goal_rng(s)) for s in seeds]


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


def evaluate_on_true_sim(policies: dict[str, Any], model: ClothModelLike | str | Path | None, task: DeadlineTransportTask, n_goals: int = 50, seed: int = 0,
                         progress: bool = True, in_surrogate: bool = False, cloth: Any = None) -> list[dict[str, Any]]:
    """Each policy on the same ``n_goals`` seeded goals of the true deadline-transport env.

    ``policies`` maps a name to a latent policy (``obs -> meters`` on the latent layout), or to the
    string ``"scripted"`` (the open-loop min-jerk move, best duration 0.3 × deadline), ``"random"``, or
    an :class:`OnRawEnv` (a policy on the raw env's own observation). ``model`` may be None when no
    latent policy is given.

    ``in_surrogate=True`` adds the *reality-gap* columns: every policy that can run on the latent
    layout also runs on the same goals inside the learned model (:class:`agents.CGPDMSurrogateEnv`,
    mean dynamics), giving ``surrogate_success``, ``surrogate_final_distance_m`` and
    ``surrogate_final_speed_mps`` (NaN for :class:`OnRawEnv` policies, which need the true observation).
    ``cloth``: a :class:`cloth_gym.sim.ClothConfig` or a dict of its fields for the true env (default cloth).

    Every argument is checked before any episode runs (ValueError naming it).
    """
    _check_evaluation(policies, model, n_goals, seed, progress, in_surrogate, cloth)
    seeds, goals = eval_goals(task, seed, n_goals)
    if in_surrogate and model is None:
        raise ValueError("in_surrogate=True needs the model the surrogate runs")
    config = ClothConfig(**cloth) if isinstance(cloth, dict) else cloth
    env = ClothDeadlineTransportEnv(task=task, config=config)
    wrapped = LatentObservationWrapper(env, model) if model is not None else None
    surrogate = CGPDMSurrogateEnv(model, task) if in_surrogate else None
    rows = []
    try:
        for name, policy in policies.items():
            label = name if progress else False
            start = time.perf_counter()
            if not isinstance(policy, (str, OnRawEnv)) and wrapped is None:
                raise ValueError(f"policy {name!r} needs a model for the latent observations")
            true_env = env if isinstance(policy, (str, OnRawEnv)) else wrapped
            batch = run_episodes(true_env, _runnable(policy, goals, task, seed), seeds, goal_offsets=goals,
                                 progress=label)
            row = summarize(name, batch, time.perf_counter() - start)
            if surrogate is not None:
                row.update(_surrogate_columns(surrogate, policy, goals, task, seed, seeds))
            rows.append(row)
    finally:
        env.close()
    return rows


def _check_evaluation(policies: Any, model: Any, n_goals: Any, seed: Any, progress: Any, in_surrogate: Any,
                      cloth: Any) -> None:
    """:func:`evaluate_on_true_sim`'s arguments (ValueError naming the first bad one)."""
    check_int(n_goals, "n_goals", minimum=1)
    check_seed(seed, "seed")
    check_bool(progress, "progress")
    check_bool(in_surrogate, "in_surrogate")
    if not isinstance(policies, dict) or not policies:
        raise ValueError(f"policies must be a non-empty dict of name -> policy, got {policies!r}")
    for name, policy in policies.items():
        if not isinstance(name, str):
            raise ValueError(f"policies' names must be strings, got {name!r}")
        if isinstance(policy, str):
            if policy not in (SCRIPTED, "random"):
                raise ValueError(f"policy {name!r}: unknown policy name {policy!r}; use {SCRIPTED!r}, 'random' "
                                 "or a callable")
        elif not callable(policy.policy if isinstance(policy, OnRawEnv) else policy):
            raise ValueError(f"policy {name!r} must be a callable obs -> action, {SCRIPTED!r}, 'random' or an "
                             f"OnRawEnv, got {type(policy).__name__}")
        elif model is None and not isinstance(policy, OnRawEnv):
            raise ValueError(f"policy {name!r} needs a model for the latent observations")
    if cloth is not None and not isinstance(cloth, (dict, ClothConfig)):
        raise ValueError(f"cloth must be None, a ClothConfig or a dict of its fields, got {cloth!r}")
    if isinstance(cloth, dict):
        try:
            ClothConfig(**cloth)
        except TypeError as error:  # an unknown field
            raise ValueError(f"cloth: {error}") from None


def _runnable(policy: Any, goals: list[np.ndarray], task: TaskLike, seed: int) -> Any:
    """The callable behind a policy entry of :func:`evaluate_on_true_sim` (fresh state per call)."""
    if isinstance(policy, str) and policy == SCRIPTED:
        return ScriptedMinJerk(goals, task.episode_steps)
    if isinstance(policy, str) and policy == "random":
        return RandomPolicy(seed=seed)
    if isinstance(policy, str):
        raise ValueError(f"unknown policy name {policy!r}; use {SCRIPTED!r}, 'random' or a callable")
    return policy.policy if isinstance(policy, OnRawEnv) else policy


def _surrogate_columns(surrogate: CGPDMSurrogateEnv, policy: Any, goals: list[np.ndarray], task: TaskLike, seed: int,
                       seeds: list[int]) -> dict[str, float]:
    names = ("surrogate_success", "surrogate_final_distance_m", "surrogate_final_speed_mps")
    if isinstance(policy, OnRawEnv):
        return dict.fromkeys(names, float("nan"))
    batch = run_episodes(surrogate, _runnable(policy, goals, task, seed), seeds, goal_offsets=goals)
    return dict(zip(names, (float(np.mean(batch.success)), float(np.mean(batch.final_distance)),
                            float(np.mean(batch.final_speed)))))


def markdown_table(rows: list[dict[str, Any]], task: DeadlineTransportTask) -> str:
    """The rows as a Markdown table with the task's success criterion in its caption (ValueError for no rows)."""
    if not rows:
        raise ValueError("markdown_table needs at least one row (evaluate_on_true_sim returns one per policy)")
    min_y = getattr(task, "min_offset_y", 0.0)
    y_range = f"|ΔY| in [{min_y:g}, {task.goal_range[0]:g}] m" if min_y > 0 else f"±{task.goal_range[0]} m"
    caption = (f"Deadline transport on the true sim ({task.deadline_steps} steps, goals {y_range} × "
               f"±{task.goal_range[1]} m; success: distance < {task.success_threshold} m and mean node speed < "
               f"{task.speed_threshold} m/s at the last step); mean ± 95 % CI over {rows[0]['episodes']} goals")
    gap = any("surrogate_success" in r for r in rows)
    header = "| controller | success rate | final distance (m) | final speed (m/s) | return | "
    header += "in the surrogate: success / distance (m) / speed (m/s) | " if gap else ""
    header += "filter recon. error (m) | wall (s) |"
    lines = [caption, "", header, "|" + "---|" * header.count(" | ") + "---|"]
    if gap:
        lines[0] += ("; the surrogate column runs the same policy on the same goals inside the learned model "
                     "(mean dynamics): where it is far above the true sim, the policy learned the model's errors")
    for r in rows:
        line = (f"| {r['controller']} | {r['success']:.2f} ± {r['success_ci']:.2f} | "
                f"{r['final_distance_m']:.3f} ± {r['final_distance_ci']:.3f} | "
                f"{r['final_speed_mps']:.3f} ± {r['final_speed_ci']:.3f} | {r['return']:.2f} | ")
        if gap:
            line += (f"{r.get('surrogate_success', float('nan')):.2f} / "
                     f"{r.get('surrogate_final_distance_m', float('nan')):.3f} / "
                     f"{r.get('surrogate_final_speed_mps', float('nan')):.3f} | ")
        lines.append(line + f"{r['filter_recon_error_m']:.4f} | {r['wall_s']:.0f} |")
    return "\n".join(lines) + "\n"


def write_tables(rows: list[dict[str, Any]], task: DeadlineTransportTask, stem: str | Path) -> tuple[Path, Path]:
    """``stem``.md and ``stem``.csv, atomically."""
    stem = Path(stem)
    md, csv_path = stem.with_suffix(".md"), stem.with_suffix(".csv")
    with atomic_open(md, "w") as fh:
        fh.write(markdown_table(rows, task))
    atomic_write_csv(csv_path, rows)
    return md, csv_path


def save_policy_gif(policy: Any, model: ClothModelLike | str | Path, task: DeadlineTransportTask, name: str, path: str | Path, seed: int = 0) -> Path:
    """A real-time GIF of ``policy`` on the first evaluation goal of ``seed`` (:func:`eval_goals`) on the
    true cloth, through the latent filter: the goal mesh, time, distance, speed and the verdict
    (:func:`cloth_gym.plotting.save_episode_gif`). ``name`` titles it. Returns the path."""
    from cloth_gym.plotting import save_episode_gif

    seeds, goals = eval_goals(task, seed, 1)
    true_env = ClothDeadlineTransportEnv(task=task)
    env = LatentObservationWrapper(true_env, model)
    try:
        batch = run_episodes(env, policy, seeds, goal_offsets=goals)
        goal_mesh = np.asarray(true_env.goal, dtype=np.float64)  # the true env's goal of that episode
    finally:
        env.close()
    dy, dz = goals[0]
    title = f"{name}, true cloth: ΔY = {dy:+.2f} m, ΔZ = {dz:+.2f} m, settled by t = {task.deadline_steps * task.dt:g} s"
    detail = (f"distance {batch.final_distance[0]:.3f} m (< {task.success_threshold}), "
              f"speed {batch.final_speed[0]:.3f} m/s (< {task.speed_threshold})")
    return save_episode_gif(batch.Ys[0], path, dt=task.dt, goal_mesh=goal_mesh, title=title,
                            success=batch.success[0], verdict_detail=detail)
