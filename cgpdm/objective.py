"""The CGPDM's training objective, exactly the paper's negative log-likelihood terms (symbols:
the :mod:`cgpdm` glossary):

``L_y = D/2·ln|K_y| + ½·tr(K_y⁻¹ Y W_y² Yᵀ) − N·ln|W_y|`` (Y centred, constant columns excluded),
``L_x = d/2·ln|K_x| + ½·tr(K_x⁻¹ Δ W_x² Δᵀ) − (N − P)·ln|W_x|``.

:func:`loss_terms` evaluates both from a :class:`cgpdm.parameters.ParameterSet` and its
:class:`cgpdm.data.TrainingData`; :func:`balance_value` is the ``λ`` of ``L_y + λ·L_x``.
"""

from __future__ import annotations

import torch

from cgpdm import linalg
from cgpdm.data import TrainingData
from cgpdm.parameters import ParameterSet, log_w_x, update_noise_floor

__all__ = ["AUTO_NOISE_FLOOR", "balance_value", "loss_terms", "noise_floor_value"]

#: ``dynamics_noise_floor="auto"`` per structure: no floor for either (the paper's model).
AUTO_NOISE_FLOOR: dict[str, float | None] = {"naive": None, "advanced": None}


def noise_floor_value(dynamics_noise_floor: float | str | None, structure: str) -> float | None:
    """The numeric ``r`` of a ``dynamics_noise_floor`` option (``"auto"``: :data:`AUTO_NOISE_FLOOR`)."""
    if dynamics_noise_floor == "auto":
        return AUTO_NOISE_FLOOR[structure]
    assert not isinstance(dynamics_noise_floor, str)
    return dynamics_noise_floor


def balance_value(balance: float | str, data: TrainingData, latent_dim: int) -> float:
    """``λ``: ``balance`` itself, or for ``"auto"`` ``D / d`` with ``D`` the varying outputs."""
    if balance == "auto":
        return float(data.active.sum().item()) / latent_dim
    return float(balance)


def loss_terms(params: ParameterSet, data: TrainingData) -> tuple[torch.Tensor, torch.Tensor]:
    """``(L_y, L_x)`` at the current parameters (scalars, no balance), differentiable w.r.t.
    ``X`` and all raw hyperparameters. Also sets the dynamics noise floor for these ``X``,
    ``W_x`` (:func:`cgpdm.parameters.update_noise_floor`)."""
    X = params.X
    log_w_y = params.log_w_y[data.active]
    Yw = data.Yc[:, data.active] * log_w_y.exp()
    L_y = (linalg.gaussian_energy(params.kernel_y(X), Yw, Yw.shape[1], "K_y")
           - X.shape[0] * log_w_y.sum())
    X_in = X[data.in_idx]
    Delta = X[data.out_idx] - X_in
    log_w = log_w_x(params)
    update_noise_floor(params, Delta, log_w)
    K_x = params.kernel_x(torch.cat([X_in, data.U_in], dim=1))
    L_x = (linalg.gaussian_energy(K_x, Delta * log_w.exp(), params.latent_dim, "K_x")
           - Delta.shape[0] * log_w.sum())
    return L_y, L_x
