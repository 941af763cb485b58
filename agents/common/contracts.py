"""The contracts the agents program against, as typing Protocols (static checks only).

* :class:`ClothModelLike`: what the controllers, surrogates and the loop use of a fitted cloth
  model, i.e. of :class:`agents.ClothModel` (``agents.model.cloth_model``): its sizes, start state,
  latent dynamics, decoder, encoder, batched rollout and persistence.
* :class:`TaskLike`: what the agents use of a task, the protocol :class:`cloth_gym.tasks.TransportTask`
  and :class:`cloth_gym.tasks.DeadlineTransportTask` share (goals, goal meshes, goal features, the
  per-step reward / success / termination). The deadline task's extras (``speed``,
  ``speed_threshold``, ``deadline_steps``, ``dt``) are used only after an ``isinstance`` check.

Neither is ``runtime_checkable``: the run-time checks stay where they are
(``agents.control.surrogate.load_model`` / ``check_task``). This module imports no other
``agents`` subpackage, so every subpackage may use it.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
import torch

__all__ = ["ArrayLike", "ClothModelLike", "RolloutLike", "TaskLike"]

ArrayLike = np.ndarray | torch.Tensor | Sequence[float]
"""Array inputs of a cloth model (as ``agents.model.cloth_model.ArrayLike``)."""

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)


class RolloutLike(Protocol):
    """A batched world-frame rollout (:class:`agents.ClothRollout`): latents ``X``, meshes ``Y`` (m)
    and the held-edge path ``ee`` (m), numpy."""

    @property
    def X(self) -> np.ndarray: ...

    @property
    def Y(self) -> np.ndarray: ...

    @property
    def ee(self) -> np.ndarray: ...


class ClothModelLike(Protocol):
    """A fitted latent dynamics model of the held cloth in world-frame meshes (:class:`agents.ClothModel`).

    Shapes: latent states ``x`` [B, d], controls ``u`` [B, E] (held-edge deltas, m), meshes [B, D]
    (D = 3·n_nodes, m), held edges ``ee`` [B, 3] (m).
    """

    @property
    def latent_dim(self) -> int:
        """d."""
        ...

    @property
    def control_dim(self) -> int:
        """E (2: ΔY, ΔZ; 3: ΔX, ΔY, ΔZ)."""
        ...

    @property
    def observation_dim(self) -> int:
        """D = 3·n_nodes."""
        ...

    @property
    def x0(self) -> np.ndarray:
        """[d] the initial latent state."""
        ...

    @property
    def ee0(self) -> np.ndarray:
        """[3] the default initial held-edge position, m."""
        ...

    @property
    def model(self) -> Any:
        """The inner latent model (CGPDM API), for latent-only rollouts."""
        ...

    def dynamics(self, x: ArrayLike, u: ArrayLike) -> tuple[torch.Tensor, torch.Tensor]:
        """One latent step: ``(mean [B, d], var [B, d])``."""
        ...

    def decode(self, X: ArrayLike, ee: ArrayLike) -> tuple[torch.Tensor, torch.Tensor]:
        """Latents [B, d] and held edges [B, 3] -> world meshes ``(mean [B, D], var [B, D])``."""
        ...

    def encode(self, Y: ArrayLike, ee: ArrayLike | None = None, x_prior: ArrayLike | None = None,
               prior_var: float | ArrayLike | None = None, **kwargs: Any) -> torch.Tensor:
        """World meshes [B, D] -> latents [B, d]."""
        ...

    def rollout(self, U: ArrayLike, x0: ArrayLike | None = None, ee0: ArrayLike | None = None,
                n_samples: int | None = None, seed: int | None = None) -> RolloutLike:
        """Batched open-loop trajectories for controls [B, T, E]."""
        ...

    def predict(self, U: ArrayLike, ee0: ArrayLike | None = None) -> np.ndarray:
        """Open-loop meshes [T+1, D] for controls [T, E] from ``x0``."""
        ...

    def held_edge_of(self, Y: ArrayLike) -> np.ndarray:
        """Held-edge positions [..., 3] of meshes [..., D]."""
        ...

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model to ``path``; returns the path."""
        ...


class TaskLike(Protocol):
    """A goal-offset cloth task (:class:`cloth_gym.tasks.TransportTask`, :class:`~cloth_gym.tasks.DeadlineTransportTask`).

    Meshes are ``[..., 3·n_nodes]`` or ``[..., n_nodes, 3]`` (m), numpy or torch (both arguments
    the same kind); goal offsets are (ΔY, ΔZ) [..., 2] (m).
    """

    @property
    def episode_steps(self) -> int:
        """Control steps of an episode."""
        ...

    @property
    def goal_dim(self) -> int:
        """k, the length of :meth:`goal_features`."""
        ...

    @property
    def goal_range(self) -> tuple[float, float]:
        """Half-widths of the (ΔY, ΔZ) goal box, m."""
        ...

    @property
    def success_threshold(self) -> float:
        """Mean node distance counted as at the goal, m."""
        ...

    def sample_goal_offset(self, rng: np.random.Generator) -> np.ndarray:
        """A goal offset [2] (m)."""
        ...

    def check_goal_offset(self, offset: Any) -> np.ndarray:
        """A user goal offset as [2] float64, or ValueError."""
        ...

    def goal_mesh(self, rest_mesh: ArrayT, offset: ArrayT) -> ArrayT:
        """The goal mesh: ``rest_mesh`` shifted by ``offset``."""
        ...

    def distance(self, achieved: ArrayT, desired: ArrayT) -> ArrayT:
        """Mean node distance [...], m."""
        ...

    def goal_features(self, offset: ArrayT, steps_left: ArrayT | float) -> ArrayT:
        """The goal part [..., k] of a latent observation."""
        ...

    def step_reward(self, achieved: ArrayT, desired: ArrayT, previous: ArrayT) -> ArrayT:
        """Reward [...] of one step (``previous``: the mesh one step before)."""
        ...

    def step_success(self, achieved: ArrayT, desired: ArrayT, previous: ArrayT) -> ArrayT:
        """Success [...] if this were the last step."""
        ...

    def terminated(self, achieved: ArrayT, desired: ArrayT, previous: ArrayT | None = None) -> ArrayT:
        """Early termination [...]."""
        ...
