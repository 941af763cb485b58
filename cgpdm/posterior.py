"""The CGPDM's predictive equations (the :mod:`cgpdm` glossary, "Prediction") from a cache of
factors computed once after a fit.

:class:`Posterior` holds the lower Cholesky factors of ``K_y`` [N, N] and ``K_x`` [N − P, N − P],
``α_y = K_y⁻¹ Y_c`` [N, D], ``α_x = K_x⁻¹ Δ`` [N − P, d], the training steps Δ and dynamics
inputs X̃, and a least-squares linear map ``Y_c → X`` [D, d] (one of ``encode``'s warm starts);
these are also what a model file stores (:data:`CACHE_KEYS`). The functions evaluate the
predictive mean and variance of the dynamics and of the latent map for batches of states.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from cgpdm import linalg
from cgpdm.data import TrainingData
from cgpdm.parameters import ParameterSet, log_w_x, update_noise_floor

__all__ = ["CACHE_KEYS", "DECODE_CHUNK_ELEMENTS", "Posterior", "decode", "decode_mean", "dynamics", "dynamics_mean"]

ENCODER_RCOND = 1e-9  # singular values below this × the largest are dropped by the linear encoder
DECODE_CHUNK_ELEMENTS = 1 << 20  # rows × N per decoding chunk (≈ 8 MB of kernel in float64)


@dataclass(frozen=True, eq=False)
class Posterior:
    """Factors of a fitted CGPDM (shapes for N rows, P sequences, D outputs, d latents, E controls)."""

    L_y: torch.Tensor  # [N, N] lower Cholesky factor of K_y
    alpha_y: torch.Tensor  # [N, D] K_y⁻¹ Y_c
    L_x: torch.Tensor  # [N − P, N − P] lower Cholesky factor of K_x
    alpha_x: torch.Tensor  # [N − P, d] K_x⁻¹ Δ
    Delta_train: torch.Tensor  # [N − P, d] latent steps Δ
    X_tilde_train: torch.Tensor  # [N − P, d + E] dynamics inputs X̃ = [x_t; u_t]
    linear_encoder: torch.Tensor  # [D, d] least-squares map Y_c -> X

    @classmethod
    @torch.no_grad()
    def compute(cls, params: ParameterSet, data: TrainingData) -> Posterior:
        """Factorise ``K_y``, ``K_x`` at the current parameters (Cholesky with the jitter ladder of
        :func:`cgpdm.linalg.cholesky`) and solve for ``α``; sets the dynamics noise floor too."""
        X = params.X.detach()
        L_y = linalg.cholesky(params.kernel_y(X), "K_y")
        alpha_y = linalg.cholesky_solve(L_y, data.Yc)
        X_in = X[data.in_idx]
        Delta = X[data.out_idx] - X_in
        update_noise_floor(params, Delta, log_w_x(params).detach())
        X_tilde = torch.cat([X_in, data.U_in], dim=1)
        L_x = linalg.cholesky(params.kernel_x(X_tilde), "K_x")
        alpha_x = linalg.cholesky_solve(L_x, Delta)
        # SVD-based with a relative cutoff: Y_c is often rank-deficient (N < D, constant held-corner
        # columns), and a rank decided at machine precision flips with BLAS rounding.
        encoder = torch.linalg.lstsq(data.Yc, X, rcond=ENCODER_RCOND, driver="gelsd").solution
        return cls(L_y=L_y, alpha_y=alpha_y, L_x=L_x, alpha_x=alpha_x, Delta_train=Delta, X_tilde_train=X_tilde,
                   linear_encoder=encoder)

    @staticmethod
    def shapes(data: TrainingData, latent_dim: int) -> dict[str, tuple[int, ...]]:
        """Expected shape of each factor for ``data`` and ``d = latent_dim``."""
        N, D = data.Y.shape
        M, d, E = data.in_idx.numel(), latent_dim, data.U.shape[1]
        return {"L_y": (N, N), "alpha_y": (N, D), "L_x": (M, M), "alpha_x": (M, d),
                "Delta_train": (M, d), "X_tilde_train": (M, d + E), "linear_encoder": (D, d)}

    def tensors(self) -> dict[str, torch.Tensor]:
        """The factors by name (:data:`CACHE_KEYS`)."""
        return {key: getattr(self, key) for key in CACHE_KEYS}


#: The names of the :class:`Posterior` factors, in the order a model file stores them.
CACHE_KEYS = tuple(f.name for f in fields(Posterior))


@torch.no_grad()
def dynamics(params: ParameterSet, post: Posterior, x: torch.Tensor,
             u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """x [B, d], u [B, E] -> ``(μ_x = x + k_xᵀ K_x⁻¹ Δ [B, d], v_x·W_x⁻² [B, d])``, ``v_x``
    including σ_x²."""
    x_tilde = torch.cat([x, u], dim=1)
    k = params.kernel_x.cross(x_tilde, post.X_tilde_train)  # [B, N − P]
    mean = x + k @ post.alpha_x
    v = params.kernel_x.diag(x_tilde) - linalg.solve_lower(post.L_x, k.T).square().sum(0)
    return mean, v.clamp_min(0.0)[:, None] * torch.exp(-2.0 * log_w_x(params).detach())


def dynamics_mean(params: ParameterSet, post: Posterior, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Mean step only: x [B, d], u [B, E] -> x + k_xᵀ K_x⁻¹ Δ [B, d] (fused, no kernel matrix)."""
    x_tilde = torch.cat([x, u], dim=1)
    return x + params.kernel_x.cross_matmul(x_tilde, post.X_tilde_train, post.alpha_x)


@torch.no_grad()
def decode(params: ParameterSet, data: TrainingData, post: Posterior,
           X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """X [B, d] -> ``(μ_y = Y_mean + k_yᵀ K_y⁻¹ Y_c [B, D], v_y·W_y⁻² [B, D])``, ``v_y``
    including σ_y²; constant output columns have variance 0."""
    k = params.kernel_y.cross(X, params.X.detach())
    mean = data.Y_mean + k @ post.alpha_y
    v = params.kernel_y.diag(X) - linalg.solve_lower(post.L_y, k.T).square().sum(0)
    var = v.clamp_min(0.0)[:, None] * torch.exp(-2.0 * params.log_w_y.detach())
    return mean, var * data.active


@torch.no_grad()
def decode_mean(params: ParameterSet, data: TrainingData, post: Posterior, X: torch.Tensor) -> torch.Tensor:
    """X [n, d] -> decoder mean [n, D], in chunks of :data:`DECODE_CHUNK_ELEMENTS` kernel entries."""
    chunk = max(1, DECODE_CHUNK_ELEMENTS // max(1, params.X.shape[0]))
    X_train = params.X.detach()
    parts = [data.Y_mean + params.kernel_y.cross_matmul(X[i:i + chunk], X_train, post.alpha_y)
             for i in range(0, X.shape[0], chunk)]
    return torch.cat(parts, dim=0) if parts else X.new_empty(0, data.Y_mean.shape[0])
