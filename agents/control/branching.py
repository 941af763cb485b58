"""Real latent states to start surrogate episodes from (MBPO-style branched rollouts).

A policy trained only on episodes that start at the model's initial state learns the states the
model *predicts*; on the true cloth it meets the states the filter *estimates*, which drift from
those. :func:`branch_starts` turns recorded true episodes into starting points: step ``t`` of each
episode, filtered under the model as :class:`agents.control.wrappers.LatentObservationWrapper`
does live (:func:`agents.control.wrappers.filter_latents`), with that episode's goal and the ``t``
control steps already taken. :func:`agents.train_latent_policy` with ``starts=`` and
``LatentPolicyConfig.branch_fraction > 0`` runs that fraction of every training batch from such
states to the task's deadline, inside the model.

Only goal-directed episodes make sense here (the goal is the one the real episode pursued):
policy and min-jerk episodes, not the oscillation-law ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.common.contracts import ClothModelLike
from agents.control.surrogate import check_task, load_model
from agents.control.wrappers import filter_latents
from cloth_gym.tasks import Task
from cloth_gym.utils import check_int


@dataclass(frozen=True)
class BranchStarts:
    """n real starting points: latents ``X`` [n, d], held edges ``ee`` [n, 3] (m), goal ``offsets``
    [n, 2] (m) and ``steps_done`` [n] (control steps of the episode already taken, ≥ 0)."""

    X: torch.Tensor
    ee: torch.Tensor
    offsets: torch.Tensor
    steps_done: torch.Tensor

    def __post_init__(self) -> None:
        names = ("X", "ee", "offsets", "steps_done")
        values = [torch.as_tensor(getattr(self, name)) for name in names]
        n = values[0].shape[0] if values[0].ndim == 2 else -1
        widths = (None, 3, 2)
        for name, value, width in zip(names[:3], values[:3], widths):
            if value.ndim != 2 or value.shape[0] != n or (width is not None and value.shape[1] != width) \
                    or not bool(torch.isfinite(value.double()).all()):
                raise ValueError(f"BranchStarts.{name} must be finite [n, {width or 'd'}] with one row per start, "
                                 f"got shape {tuple(value.shape)}")
            object.__setattr__(self, name, value.to(torch.float64))
        steps = values[3]
        if steps.shape != (n,) or steps.is_floating_point() or bool((steps < 0).any()):
            raise ValueError(f"BranchStarts.steps_done must be integers >= 0 of shape [{n}], got {tuple(steps.shape)}")
        object.__setattr__(self, "steps_done", steps.to(torch.int64))

    def __len__(self) -> int:
        return int(self.X.shape[0])

    def rows(self, index: Any) -> BranchStarts:
        """The starts at ``index`` (an integer array or tensor)."""
        index = torch.as_tensor(index, dtype=torch.int64)
        return BranchStarts(self.X[index], self.ee[index], self.offsets[index], self.steps_done[index])


def branch_starts(model: ClothModelLike | str | Path, Ys: Sequence[Any], Us: Sequence[Any], goals: Sequence[Any], task: Task | None = None,
                  last_start: int | None = None) -> BranchStarts:
    """Every step ``t <= last_start`` of each recorded episode as a :class:`BranchStarts` row.

    Args:
        model: fitted :class:`agents.ClothModel` (or a path): the latents are filtered under it.
        Ys, Us: per episode the world-frame meshes [T+1, D] and applied controls [T, E] (m), e.g.
            :class:`agents.loop.rollouts.EpisodeBatch` ``Ys``/``Us``.
        goals: per episode the goal offset [2] (m) it pursued (``EpisodeBatch.goals``).
        task: the task (default :class:`cloth_gym.tasks.DeadlineTransportTask`); episodes must have
            ``task.episode_steps`` steps.
        last_start: the latest ``t`` kept (default ``task.episode_steps - 1``).
    """
    model, task = load_model(model), check_task(task)
    T = int(task.episode_steps)
    last = T - 1 if last_start is None else check_int(last_start, "last_start", minimum=0)
    if not (len(Ys) == len(Us) == len(goals)) or len(Ys) == 0:
        raise ValueError(f"Ys, Us and goals need one entry per episode (at least one), got {len(Ys)}, {len(Us)}, "
                         f"{len(goals)}")
    X, ee, offsets, steps = [], [], [], []
    for i, (Y, U, goal) in enumerate(zip(Ys, Us, goals)):
        if np.shape(U)[0] != T:
            raise ValueError(f"episode {i} has {np.shape(U)[0]} steps; the task's episodes have {T}")
        latents = filter_latents(model, Y, U)
        keep = np.arange(min(last, T - 1) + 1)
        X.append(latents[keep])
        ee.append(model.held_edge_of(np.asarray(Y, dtype=np.float64)[keep]))
        offsets.append(np.repeat(np.asarray(goal, dtype=np.float64).reshape(1, 2), keep.size, axis=0))
        steps.append(keep)
    return BranchStarts(torch.as_tensor(np.concatenate(X)), torch.as_tensor(np.concatenate(ee)),
                        torch.as_tensor(np.concatenate(offsets)), torch.as_tensor(np.concatenate(steps)))
