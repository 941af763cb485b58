"""The CGPDM's parameterisation and training objective (symbols: the :mod:`cgpdm` glossary).

* :func:`initialise`: PCA latents ``X``, output scales ``W_y``, the structure's kernels
  ``k_y``, ``k_x`` and (advanced) ``W_x``, set on the model as ``nn.Parameter``s;
* :func:`loss_terms`: ``(L_y, L_x)``, exactly the paper's negative log-likelihood terms;
* :func:`update_noise_floor`: the optional dynamics noise floor ``σ_x² ≥ r·s``;
* :func:`hyperparameters`, :func:`n_hyperparameters`: natural-scale views and counts.

Functions take the :class:`cgpdm.CGPDM` they act on (GPyTorch keeps the marginal likelihood
apart from the model the same way).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import nn

from cgpdm import linalg
from cgpdm.kernels import Linear, Scale, SquaredExponential, WhiteNoise
from cgpdm.pca import principal_axes
from cgpdm.validation import TrainingData, output_scales

if TYPE_CHECKING:
    from cgpdm.model import CGPDM

__all__ = ["AUTO_NOISE_FLOOR", "hyperparameters", "initialise", "log_w_x", "loss_terms", "n_hyperparameters",
           "pca_init", "update_noise_floor"]

# dynamics_noise_floor="auto": chosen on PyBullet cloth and the D = 60 pendulum (CGPDM docstring).
# "auto": no floor for either structure since the drag-damped cloth (CGPDM docstring has the evidence).
AUTO_NOISE_FLOOR: dict[str, float | None] = {"naive": None, "advanced": None}


def initialise(model: CGPDM, data: TrainingData) -> None:
    """Store the data, PCA-initialise X and set up kernels and hyperparameters."""
    model._data = data
    d, E = model.latent_dim, data.U.shape[1]
    model._in_idx, model._out_idx = model._step_indices()
    model._U_in = data.U[model._in_idx]
    model._Y_mean = data.Y.mean(0)
    model._Yc = data.Y - model._Y_mean
    std, model._active = output_scales(model._Yc)
    X = pca_init(model._Yc, d)
    model.X = nn.Parameter(X)
    w_y = torch.where(model._active, 1.0 / std.clamp_min(torch.finfo(model.dtype).tiny), torch.ones_like(std))
    model.log_w_y = nn.Parameter(torch.log(w_y))
    Delta = X[model._out_idx] - X[model._in_idx]
    X_tilde = torch.cat([X[model._in_idx], model._U_in], dim=1)
    col_std = X_tilde.std(0, unbiased=False)
    col_std = torch.where(col_std > 0, col_std, torch.ones_like(col_std))
    floor = model.dynamics_noise_floor_value or 0.0  # × s at initialisation (1 after whitening); updated
    if model.structure == "advanced":
        # λ = √2·std of each input column: unit lengthscale in the ½ convention per column.
        model.kernel_y = SquaredExponential(d, ard=True, lengthscale=math.sqrt(2.0) * col_std[:d].cpu()) \
            + WhiteNoise(variance=1e-2)
        model.kernel_x = SquaredExponential(d + E, ard=True, lengthscale=math.sqrt(2.0) * col_std.cpu()) \
            + Linear(d + E, ard=True, bias=True, phi=0.3 * torch.cat([1.0 / col_std, col_std.new_ones(1)]).cpu()) \
            + WhiteNoise(variance=floor + 1e-2, floor=floor)
        delta_std = Delta.std(0, unbiased=False).clamp_min(1e-12)
        model.log_w_x = nn.Parameter(torch.log(1.0 / delta_std))
    else:
        delta_var = max(float(Delta.square().mean()), 1e-12)
        mean_sq_norm = max(float(X_tilde.square().sum(1).mean()), 1e-12)
        model.kernel_y = SquaredExponential(d, ard=False, precision=1.0) + WhiteNoise(variance=1e-2)
        model.kernel_x = Scale(SquaredExponential(d + E, ard=False, precision=1.0), variance=delta_var) \
            + Linear(d + E, ard=False, bias=False, variance=0.1 * delta_var / mean_sq_norm) \
            + WhiteNoise(variance=(floor + 1e-2) * delta_var, floor=floor * delta_var)
    if model.dynamics_noise_floor_value is not None:
        update_noise_floor(model, Delta, log_w_x(model).detach())
    model.kernel_y.to(device=model.device, dtype=model.dtype)
    model.kernel_x.to(device=model.device, dtype=model.dtype)


def pca_init(Yc: torch.Tensor, d: int) -> torch.Tensor:
    """First ``d`` principal-component scores of centred ``Yc`` [N, D], scaled so the first has
    unit standard deviation (relative PCA geometry kept); each axis' sign makes its largest-
    magnitude loading positive (deterministic)."""
    scores = Yc @ principal_axes(Yc, d)
    scale = scores[:, 0].std(unbiased=False).clamp_min(torch.finfo(Yc.dtype).tiny)
    return (scores / scale).contiguous()


def loss_terms(model: CGPDM) -> tuple[torch.Tensor, torch.Tensor]:
    """``(L_y, L_x)`` at the current parameters, exactly the paper's equations (no balance):

    ``L_y = D/2·ln|K_y| + ½·tr(K_y⁻¹ Y W_y² Yᵀ) − N·ln|W_y|`` (Y centred by :attr:`Y_mean`),
    ``L_x = d/2·ln|K_x| + ½·tr(K_x⁻¹ Δ W_x² Δᵀ) − (N − P)·ln|W_x|``.

    The authors' public code subtracts ``2N·Σ ln w`` instead of ``N·ln|W| = N·Σ ln w``;
    this follows the equations. Constant output columns are excluded (``D`` counts the
    others). Differentiable w.r.t. ``X`` and all raw hyperparameters.
    """
    model._require_data()
    X = model.X
    log_w_y = model.log_w_y[model._active]
    Yw = model._Yc[:, model._active] * log_w_y.exp()
    L_y = (linalg.gaussian_energy(model.kernel_y(X), Yw, Yw.shape[1], "K_y")
           - X.shape[0] * log_w_y.sum())
    X_in = X[model._in_idx]
    Delta = X[model._out_idx] - X_in
    log_w = log_w_x(model)
    update_noise_floor(model, Delta, log_w)
    K_x = model.kernel_x(torch.cat([X_in, model._U_in], dim=1))
    L_x = (linalg.gaussian_energy(K_x, Delta * log_w.exp(), model.latent_dim, "K_x")
           - Delta.shape[0] * log_w.sum())
    return L_y, L_x

def update_noise_floor(model: CGPDM, Delta: torch.Tensor, log_w_x: torch.Tensor) -> None:
    """Set the dynamics noise floor ``r·s`` (see ``dynamics_noise_floor``) from the steps
    Δ [N − P, d] and ``ln w_x`` [d]; a no-op without a floor."""
    if model.dynamics_noise_floor_value is None:
        return
    second_moment = (Delta * log_w_x.exp()).square().mean(0).clamp_min(torch.finfo(model.dtype).tiny)
    model.kernel_x.kernels[-1].floor = model.dynamics_noise_floor_value * second_moment.log().mean().exp()


def log_w_x(model: CGPDM) -> torch.Tensor:
    """``ln w_x`` [d]: the trained parameter (advanced) or zeros (naive, ``W_x = I``)."""
    if model.structure == "advanced":
        return model.log_w_x
    return torch.zeros(model.latent_dim, dtype=model.dtype, device=model.device)


def hyperparameters(model: CGPDM) -> dict[str, torch.Tensor]:
    """Natural-scale hyperparameters under the paper's names (detached tensors).

    advanced: ``w_y`` [D], ``lambda_y`` [d], ``sigma_y``, ``w_x`` [d], ``lambda_x`` [d+E],
    ``phi`` [d+E+1], ``sigma_x``; naive: ``w_y`` [D], ``beta1``, ``beta2``, ``alpha1``,
    ``alpha2``, ``alpha3``, ``alpha4`` (``W_x = I`` is fixed).
    """
    model._require_data()
    ky, kx = model.kernel_y.kernels, model.kernel_x.kernels
    out: dict[str, torch.Tensor] = {"w_y": model.log_w_y.exp()}
    if model.structure == "advanced":
        out.update(lambda_y=ky[0].lengthscale, sigma_y=ky[1].variance.sqrt(), w_x=model.log_w_x.exp(),
                   lambda_x=kx[0].lengthscale, phi=kx[1].phi, sigma_x=kx[2].variance.sqrt())
    else:
        out.update(beta1=ky[0].precision, beta2=1.0 / ky[1].variance, alpha1=kx[0].variance,
                   alpha2=kx[0].base.precision, alpha3=kx[1].variance, alpha4=1.0 / kx[2].variance)
    return {k: v.detach().clone() for k, v in out.items()}

def n_hyperparameters(model: CGPDM) -> tuple[int, int]:
    """``(len θ_y, len θ_x)``: trainable hyperparameter counts (latent states excluded).

    advanced: ``θ_y = D + d + 1``, ``θ_x = d + (d+E) + (d+E+1) + 1``; naive: ``D + 2``, ``4``.
    """
    model._require_data()
    theta_y = model.log_w_y.numel() + model.kernel_y.n_hyperparameters()
    theta_x = model.kernel_x.n_hyperparameters()
    if model.structure == "advanced":
        theta_x += model.log_w_x.numel()
    return theta_y, theta_x