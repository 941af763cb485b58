"""Dense linear algebra for the GP likelihoods: Cholesky factors and triangular solves only.

Library code never forms ``K⁻¹`` or calls a dense solver on ``K``; every use of ``K⁻¹``
goes through the lower Cholesky factor ``L`` (``K = L Lᵀ``).
"""

from __future__ import annotations

from typing import Any

import torch

__all__ = [
    "CholeskyError",
    "gaussian_energy",
    "JITTER_LADDER",
    "cholesky",
    "cholesky_solve",
    "inv_quad",
    "logdet_from_cholesky",
    "solve_lower",
]

#: Jitter added to the diagonal, relative to the mean diagonal entry, tried in this order
#: after a plain factorisation fails.
JITTER_LADDER: tuple[float, ...] = (1e-10, 1e-8, 1e-6, 1e-4)


class CholeskyError(ValueError):
    """A covariance matrix is not positive definite even after the jitter ladder."""


def cholesky(K: torch.Tensor, name: str = "K") -> torch.Tensor:
    """Lower Cholesky factor ``L`` of a symmetric positive-definite matrix, ``K = L Lᵀ``.

    Args:
        K: [N, N] covariance matrix.
        name: the matrix's name, used in the error message (e.g. ``"K_y"``).

    Returns:
        [N, N] lower-triangular factor. If ``K`` is numerically indefinite, jitter
        ``j · mean(diag K) · I`` is added for ``j`` in :data:`JITTER_LADDER` until the
        factorisation succeeds (differentiable: the jitter is a constant shift).

    Raises:
        CholeskyError: the matrix is not finite or stays indefinite at the largest jitter.
    """
    if K.ndim != 2 or K.shape[0] != K.shape[1]:
        raise ValueError(f"{name} must be a square matrix, got shape {tuple(K.shape)}")
    L, info = torch.linalg.cholesky_ex(K)
    if int(info) == 0:
        return L
    if not bool(torch.isfinite(K).all()):
        raise CholeskyError(f"{name} [{K.shape[0]}x{K.shape[0]}] contains NaN or inf entries")
    scale = K.diagonal().mean().detach().abs().clamp_min(torch.finfo(K.dtype).tiny)
    eye = torch.eye(K.shape[0], dtype=K.dtype, device=K.device)
    for jitter in JITTER_LADDER:
        L, info = torch.linalg.cholesky_ex(K + (jitter * scale) * eye)
        if int(info) == 0:
            return L
    raise CholeskyError(
        f"{name} [{K.shape[0]}x{K.shape[0]}] is not positive definite even with jitter "
        f"{JITTER_LADDER[-1]:g} x mean diagonal ({float(scale):.3g}); the hyperparameters have "
        "probably diverged (e.g. noise variance -> 0 with duplicated inputs)"
    )


def solve_lower(L: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """``L⁻¹ B`` for lower-triangular ``L`` [N, N] and ``B`` [N, M] (one triangular solve)."""
    return torch.linalg.solve_triangular(L, B, upper=False)


def cholesky_solve(L: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """``K⁻¹ B`` given the lower factor ``L`` of ``K`` and ``B`` [N, M] (two triangular solves)."""
    return torch.cholesky_solve(B, L, upper=False)


def logdet_from_cholesky(L: torch.Tensor) -> torch.Tensor:
    """``ln|K| = 2 Σ ln L_ii`` (scalar) from the lower factor ``L`` of ``K``."""
    return 2.0 * torch.log(L.diagonal()).sum()


def inv_quad(L: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """``tr(Bᵀ K⁻¹ B) = ‖L⁻¹ B‖²_F`` (scalar) from the lower factor ``L`` of ``K``, ``B`` [N, M]."""
    return solve_lower(L, B).square().sum()


def gaussian_energy(K: torch.Tensor, B: torch.Tensor, c: float, name: str = "K") -> torch.Tensor:
    """``c/2·ln|K| + ½·tr(Bᵀ K⁻¹ B)`` (scalar) with one Cholesky factorisation and an analytic
    gradient — the shape of both CGPDM loss terms (``K`` [N, N] symmetric, ``B`` [N, M]).

    Gradients: ``∂/∂K = ½(c·K⁻¹ − A Aᵀ)`` and ``∂/∂B = A`` with ``A = K⁻¹B``. The first needs
    the entries of ``K⁻¹`` themselves (it *is* the derivative of ``ln|K|``); they are formed
    from the Cholesky factor (LAPACK ``potri`` via ``torch.cholesky_inverse``), never by
    inverting ``K``, and only in the backward pass, instead of differentiating through the
    factorisation. Not twice differentiable.
    """
    return _GaussianEnergy.apply(K, B, float(c), name)


class _GaussianEnergy(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, K: torch.Tensor, B: torch.Tensor, c: float, name: str) -> torch.Tensor:
        L = cholesky(K, name)
        half = solve_lower(L, B)
        ctx.save_for_backward(L, half)
        ctx.c = c
        return 0.5 * c * logdet_from_cholesky(L) + 0.5 * half.square().sum()

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, None, None]:
        L, half = ctx.saved_tensors
        A = torch.linalg.solve_triangular(L.mT, half, upper=True)  # K⁻¹B
        grad_K = torch.cholesky_inverse(L).mul_(0.5 * ctx.c).sub_(A @ A.mT, alpha=0.5)
        return grad * grad_K, grad * A, None, None
