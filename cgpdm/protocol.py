"""The contract every latent dynamics model of this package satisfies (:class:`cgpdm.CGPDM`,
:class:`cgpdm.baselines.PCALinear`), and that code built on them (e.g. ``agents``) may rely on.

Shapes: ``D`` outputs, ``d`` latents, ``E`` controls, batch ``B``, horizon ``T``, samples ``S``.
"""

from __future__ import annotations

import os
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

__all__ = ["LatentDynamicsModel"]


@runtime_checkable
class LatentDynamicsModel(Protocol):
    """A fitted-from-sequences model with a latent state, one-step dynamics and a decoder."""

    latent_dim: int  # d
    seed: int
    dtype: torch.dtype
    device: torch.device

    @property
    def observation_dim(self) -> int:
        """``D`` (after :meth:`fit`)."""
        ...

    @property
    def control_dim(self) -> int:
        """``E`` (after :meth:`fit`; 0 for no controls)."""
        ...

    @property
    def x0(self) -> np.ndarray:
        """[d] mean initial latent state of the training sequences."""
        ...

    @property
    def Y_mean(self) -> np.ndarray:
        """[D] training mean of the observations."""
        ...

    @property
    def latent_trajectories(self) -> list[np.ndarray]:
        """Training latents per sequence, [N_p, d] each."""
        ...

    @property
    def n_iterations(self) -> int:
        """Optimiser iterations of the last fit (0 for a closed-form fit)."""
        ...

    @property
    def loss_history(self) -> list[float]:
        """Objective before and after each optimiser iteration (empty for a closed-form fit)."""
        ...

    @property
    def validation_history(self) -> list[tuple[int, float]]:
        """``(iteration, error)`` per validation check of the last fit."""
        ...

    def fit(self, Ys: Any, Us: Any = None, **options: Any) -> Any:
        """Fit on ``P`` sequences Ys [N_p, D], Us [N_p − 1, E] or [N_p, E] (``None``: E = 0);
        ``options``: :class:`cgpdm.fitting.FitOptions`. Returns the model."""
        ...

    def dynamics(self, x: Any, u: Any = None) -> tuple[torch.Tensor, torch.Tensor]:
        """x [B, d], u [B, E] -> next-state ``(mean [B, d], var [B, d])``."""
        ...

    def decode(self, X: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """X [B, d] -> observation ``(mean [B, D], var [B, D])``."""
        ...

    def encode(self, Y: Any, x_prior: Any = None, prior_var: Any = None, use_variance: bool = False,
               n_starts: int = 1, max_iter: int = 100) -> torch.Tensor:
        """Y [B, D] (optional Gaussian prior on x) -> latents [B, d]."""
        ...

    def predict(self, U: Any, return_var: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Open-loop mean from ``x0``: U [T, E] -> Y [T + 1, D] (and its variance)."""
        ...

    def rollout(self, U: Any, x0: Any = None, n_samples: int | None = None, seed: int | None = None,
                return_Y: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """U [B, T, E] -> ``(X [B, T+1, d], Y [B, T+1, D])``, or with ``n_samples = S``
        ``(X [B, S, T+1, d], Y [B, S, T+1, D])``; ``Y`` is ``None`` if not ``return_Y``."""
        ...

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the fitted model to one file (read back by ``load`` or :func:`cgpdm.load_model`)."""
        ...

    @classmethod
    def load(cls, path: str | os.PathLike[str], device: str | torch.device = "cpu") -> Any:
        """Read a file written by :meth:`save`."""
        ...
