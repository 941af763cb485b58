"""Principal axes of centred data, with a deterministic sign (shared by the CGPDM's latent
initialisation and the PCA + linear baseline)."""

from __future__ import annotations

import torch

__all__ = ["principal_axes"]


def principal_axes(Yc: torch.Tensor, d: int) -> torch.Tensor:
    """First ``d`` right singular vectors of centred ``Yc`` [N, D] as columns ``V`` [D, d]
    (orthonormal, by decreasing singular value); each axis' sign makes its largest-magnitude
    loading positive, so the result does not depend on the SVD's sign convention."""
    _, _, Vh = torch.linalg.svd(Yc, full_matrices=False)
    V = Vh[:d].T  # [D, d]
    pivot = V.abs().argmax(0)
    signs = torch.sign(V[pivot, torch.arange(V.shape[1], device=V.device)])
    return V * torch.where(signs == 0, torch.ones_like(signs), signs)
