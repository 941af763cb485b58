"""Choose among trained policies on a few true episodes: the real steps buy a decision the model cannot make.

Policies trained in different models (e.g. latent dimensions) all look perfect inside their own
model, yet differ on the true cloth. :func:`choose_on_true_episodes` runs every candidate on the same
``n_episodes`` seeded true goals (:func:`agents.loop.evaluation.eval_goals` of
``seed + SELECTION_SEED_OFFSET``: goals no training data and no held-out evaluation of the scripts use)
and returns the best one with every candidate's scores. Every step it takes is a real step: count
``n_candidates × n_episodes × episode_steps`` in the budget.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from agents.common.contracts import TaskLike
from agents.common.seeding import SELECTION_SEED_OFFSET
from agents.loop.evaluation import evaluate_on_true_sim
from cloth_gym.tasks import DeadlineTransportTask
from cloth_gym.utils import check_int


def selection_margin(row: dict[str, Any], task: TaskLike) -> float:
    """Tie-break score of a candidate (lower is better): final distance / success threshold, plus final
    speed / speed threshold on deadline tasks (the terms of the training objective), means over episodes."""
    margin = float(row["final_distance_m"]) / float(task.success_threshold)
    if hasattr(task, "speed_threshold"):
        margin += float(row["final_speed_mps"]) / float(task.speed_threshold)
    return margin


def choose_on_true_episodes(candidates: Mapping[str, tuple[Any, Any]], task: DeadlineTransportTask, n_episodes: int = 10,
                            seed: int = 0, cloth: Any = None, progress: bool = False
                            ) -> tuple[str, list[dict[str, Any]]]:
    """The best of ``candidates`` on ``n_episodes`` true episodes.

    Args:
        candidates: name -> ``(policy, model)``: a latent policy and the fitted model whose filter
            gives it its observations (see :func:`agents.evaluate_on_true_sim`).
        task: the task (its ``is_success`` judges; its thresholds break ties).
        n_episodes: true episodes per candidate, on the same goals for every candidate.
        seed: the run's seed (the goals are those of ``seed + SELECTION_SEED_OFFSET``).
        cloth: the true cloth (a :class:`cloth_gym.sim.ClothConfig` or a dict of its fields; default cloth).
        progress: tqdm bars per candidate.

    Returns:
        ``(name, rows)``: the chosen name (highest success, then lowest :func:`selection_margin`,
        then first given) and one :func:`agents.evaluate_on_true_sim` row per candidate, in the
        given order, with ``selection_margin`` and ``real_steps`` (the true steps it took) added.

    Raises:
        ValueError: no candidates, or ``n_episodes`` < 1.
    """
    n_episodes = check_int(n_episodes, "n_episodes", minimum=1)
    if not candidates:
        raise ValueError("choose_on_true_episodes needs at least one candidate")
    rows = []
    for name, (policy, model) in candidates.items():
        row = evaluate_on_true_sim({name: policy}, model, task, n_goals=n_episodes,
                                   seed=int(seed) + SELECTION_SEED_OFFSET, progress=progress, cloth=cloth)[0]
        row["selection_margin"] = selection_margin(row, task)
        row["real_steps"] = n_episodes * int(task.episode_steps)
        rows.append(row)
    best = min(range(len(rows)), key=lambda i: (-rows[i]["success"], rows[i]["selection_margin"], i))
    return rows[best]["controller"], rows
