"""Composable covariance functions (GPyTorch style): each kernel is a small ``torch.nn.Module``
owning its log-parameterised hyperparameters; ``k1 + k2`` builds a :class:`Sum`.

Calling convention (the δ in the paper's kernels is a Kronecker delta of *indices*):

* ``kernel(X)`` — the training covariance ``K(X, X)`` [N, N], **including** white noise
  on the diagonal;
* ``kernel(X1, X2)`` — the cross-covariance [N1, N2] between distinct point sets,
  **without** noise (test points never share noise with training points, even if equal);
* ``kernel.diag(X)`` — ``k(x, x)`` [N] for each row, **including** noise, i.e. the prior
  variance of a *noisy observation* at ``x`` (the paper's ``k(x*, x*)`` in ``v(x*)``).

Inputs are [N, input_dim] tensors; all parameters are stored as ``log`` of a positive
quantity so that unconstrained optimisation keeps them positive.
"""

from __future__ import annotations

import math
from typing import cast

import torch
from torch import nn

__all__ = ["Kernel", "Linear", "Scale", "SquaredExponential", "Sum", "WhiteNoise"]


def _log_param(value: float | torch.Tensor, shape: tuple[int, ...]) -> nn.Parameter:
    value = torch.as_tensor(value, dtype=torch.float64)
    if bool((value <= 0).any()):
        raise ValueError(f"kernel hyperparameters must be positive, got {value}")
    return nn.Parameter(torch.log(value).expand(shape).clone())


class Kernel(nn.Module):
    """Base class: subclasses implement :meth:`cross` and :meth:`diag`; noise-type kernels
    also override :meth:`train_cov`."""

    def forward(self, X1: torch.Tensor, X2: torch.Tensor | None = None) -> torch.Tensor:
        """Training covariance [N, N] (``X2 is None``, noise included) or cross-covariance [N1, N2]."""
        if X2 is None:
            return self.train_cov(X1)
        return self.cross(X1, X2)

    def train_cov(self, X: torch.Tensor) -> torch.Tensor:
        """``K(X, X)`` [N, N] with the Kronecker-delta noise terms on the diagonal."""
        return self.cross(X, X)

    def cross(self, X1: torch.Tensor, X2: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        raise NotImplementedError

    def diag(self, X: torch.Tensor) -> torch.Tensor:  # pragma: no cover
        """``k(x, x)`` [N] per row of ``X``, noise included."""
        raise NotImplementedError

    def cross_matmul(self, X1: torch.Tensor, X2: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        """``K(X1, X2) @ M`` [N1, m] for ``M`` [N2, m]; kernels with structure override it
        (e.g. :class:`Linear` multiplies through its features and never forms ``K``)."""
        return self.cross(X1, X2) @ M

    def __add__(self, other: Kernel) -> Sum:
        if not isinstance(other, Kernel):
            return NotImplemented
        left = list(self.kernels) if isinstance(self, Sum) else [self]
        right = list(other.kernels) if isinstance(other, Sum) else [other]
        return Sum(*left, *right)

    def n_hyperparameters(self) -> int:
        """Number of scalar trainable hyperparameters."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)


def _se_cross(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """``exp(−‖a − b‖²)`` [N1, N2] for pre-scaled inputs, as ``exp(2aᵀb − ‖a‖² − ‖b‖²)``.

    Built in place (one broadcast subtraction, one ``addmm_``, one ``exp_``): the kernel
    matrix is the largest tensor of every rollout step, so each saved pass counts. Rounding
    can leave exponents ~1e-16 above 0 on coincident points; that is harmless, so no clamp.
    """
    K = (-A.square().sum(-1))[:, None] - B.square().sum(-1)[None, :]
    return K.addmm_(A, B.T, alpha=2.0).exp_()


class SquaredExponential(Kernel):
    """Unit-amplitude squared-exponential kernel, in the paper's two conventions.

    * ``ard=False`` (naive, GPDM convention): ``exp(−β/2 ‖x − x′‖²)`` with one precision
      ``β`` (parameter ``log_precision``). This is the paper's β₁ in k_y′ and α₂ in k_x′.
    * ``ard=True`` (advanced, the paper's convention **without** the ½):
      ``exp(−Σ_i (x_i − x′_i)² / λ_i²) = exp(−‖x − x′‖²_{Λ⁻¹})``, ``Λ⁻¹ = diag(λ⁻²)``,
      one lengthscale per input dimension (parameter ``log_lengthscale``). Compared with the
      usual ``exp(−r²/(2ℓ²))`` this is the reparameterisation ``λ = √2·ℓ``.

    Args:
        input_dim: number of input columns.
        ard: one lengthscale per input (True) or one isotropic precision (False).
        lengthscale: initial λ (ARD; scalar or [input_dim]).
        precision: initial β (isotropic).
    """

    def __init__(
        self,
        input_dim: int,
        ard: bool = True,
        lengthscale: float | torch.Tensor = 1.0,
        precision: float = 1.0,
    ) -> None:
        super().__init__()
        self.input_dim = int(input_dim)
        self.ard = bool(ard)
        if self.ard:
            self.log_lengthscale = _log_param(lengthscale, (self.input_dim,))
        else:
            self.log_precision = _log_param(precision, ())

    @property
    def lengthscale(self) -> torch.Tensor:
        """λ [input_dim] (ARD only)."""
        return self.log_lengthscale.exp()

    @property
    def precision(self) -> torch.Tensor:
        """β (isotropic only)."""
        return self.log_precision.exp()

    def _scaled(self, X: torch.Tensor) -> torch.Tensor:
        # Scale inputs so that the kernel is exp(−‖x_s − x_s′‖²) in both conventions.
        if self.ard:
            return X * torch.exp(-self.log_lengthscale)
        return X * torch.exp(0.5 * self.log_precision - 0.5 * math.log(2.0))

    def cross(self, X1: torch.Tensor, X2: torch.Tensor) -> torch.Tensor:
        return _se_cross(self._scaled(X1), self._scaled(X2))

    def diag(self, X: torch.Tensor) -> torch.Tensor:
        return X.new_ones(X.shape[0])


class Linear(Kernel):
    """Linear kernel, in the paper's two forms.

    * ``ard=False, bias=False`` (naive): ``α x̃ᵀx̃′`` with one variance ``α`` (``log_variance``);
      the paper's α₃.
    * ``ard=True, bias=True`` (advanced): ``[x̃ᵀ, 1] Φ [x̃′ᵀ, 1]ᵀ`` with
      ``Φ = diag(φ₁², …, φ_{input_dim+1}²)`` (``log_phi``, the last entry weighs the bias).

    Args:
        input_dim: number of input columns.
        ard: per-input weights φ (True) or one variance (False).
        bias: append a constant 1 to the inputs (ARD form only).
        phi: initial φ (ARD; scalar or [input_dim + bias]).
        variance: initial α (isotropic).
    """

    def __init__(
        self,
        input_dim: int,
        ard: bool = True,
        bias: bool = True,
        phi: float | torch.Tensor = 1.0,
        variance: float = 1.0,
    ) -> None:
        super().__init__()
        self.input_dim = int(input_dim)
        self.ard = bool(ard)
        self.bias = bool(bias)
        if self.ard:
            self.log_phi = _log_param(phi, (self.input_dim + int(self.bias),))
        else:
            if self.bias:
                raise ValueError("Linear(ard=False) has no bias term (the paper's α₃ x̃ᵀx̃′)")
            self.log_variance = _log_param(variance, ())

    @property
    def phi(self) -> torch.Tensor:
        """φ [input_dim + bias] (ARD only); Φ = diag(φ²)."""
        return self.log_phi.exp()

    @property
    def variance(self) -> torch.Tensor:
        """α (isotropic only)."""
        return self.log_variance.exp()

    def _features(self, X: torch.Tensor) -> torch.Tensor:
        if not self.ard:
            return X * torch.exp(0.5 * self.log_variance)
        phi = self.log_phi.exp()
        weighted = X * phi[: self.input_dim]
        if self.bias:
            weighted = torch.cat([weighted, phi[self.input_dim :].expand(X.shape[0], 1)], dim=1)
        return weighted

    def cross(self, X1: torch.Tensor, X2: torch.Tensor) -> torch.Tensor:
        return self._features(X1) @ self._features(X2).T

    def diag(self, X: torch.Tensor) -> torch.Tensor:
        return self._features(X).square().sum(-1)

    def cross_matmul(self, X1: torch.Tensor, X2: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        return self._features(X1) @ (self._features(X2).T @ M)


class WhiteNoise(Kernel):
    """``σ² δ_ij`` — Kronecker delta of training indices.

    Contributes to :meth:`train_cov` and :meth:`diag` only; cross-covariances are zero.
    The naive kernels' ``β₂⁻¹`` / ``α₄⁻¹`` and the advanced ``σ_y²`` / ``σ_x²`` are all this
    variance. Parameterised as ``σ² = floor + exp(log_variance)``: with the default
    ``floor = 0`` ``log_variance`` is ln σ²; a positive ``floor`` is a hard lower bound on
    σ² (not a trained parameter; :class:`cgpdm.CGPDM` may set it to a scalar tensor that
    depends on other parameters, see its ``dynamics_noise_floor``).

    Args:
        variance: initial σ² (must exceed ``floor``).
        floor: lower bound of σ² (≥ 0).
    """

    def __init__(self, variance: float = 1e-2, floor: float = 0.0) -> None:
        super().__init__()
        if not (isinstance(floor, (int, float)) and math.isfinite(floor) and floor >= 0):
            raise ValueError(f"floor must be a non-negative finite float, got {floor!r}")
        if not float(variance) > floor:
            raise ValueError(f"variance must be positive and exceed floor = {floor}, got {variance!r}")
        self.floor = float(floor)
        self.log_variance = _log_param(float(variance) - self.floor, ())

    @property
    def variance(self) -> torch.Tensor:
        return self.log_variance.exp() + self.floor

    def train_cov(self, X: torch.Tensor) -> torch.Tensor:
        return torch.diag_embed(self.variance.expand(X.shape[0]).to(X))

    def cross(self, X1: torch.Tensor, X2: torch.Tensor) -> torch.Tensor:
        return X1.new_zeros(X1.shape[0], X2.shape[0])

    def diag(self, X: torch.Tensor) -> torch.Tensor:
        return self.variance.expand(X.shape[0]).to(X)

    def cross_matmul(self, X1: torch.Tensor, X2: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        return X1.new_zeros(X1.shape[0], M.shape[1])


class Scale(Kernel):
    """``s · k(x, x′)`` with a trainable amplitude ``s`` (``log_variance``); the naive α₁."""

    def __init__(self, base: Kernel, variance: float = 1.0) -> None:
        super().__init__()
        self.base = base
        self.log_variance = _log_param(variance, ())

    @property
    def variance(self) -> torch.Tensor:
        return self.log_variance.exp()

    def train_cov(self, X: torch.Tensor) -> torch.Tensor:
        return self.variance * self.base.train_cov(X)

    def cross(self, X1: torch.Tensor, X2: torch.Tensor) -> torch.Tensor:
        return self.variance * self.base.cross(X1, X2)

    def diag(self, X: torch.Tensor) -> torch.Tensor:
        return self.variance * self.base.diag(X)

    def cross_matmul(self, X1: torch.Tensor, X2: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        return self.variance * self.base.cross_matmul(X1, X2, M)


class Sum(Kernel):
    """``k₁ + k₂ + …``; build with ``+``. Components are in :attr:`kernels`."""

    def __init__(self, *kernels: Kernel) -> None:
        super().__init__()
        if not kernels:
            raise ValueError("Sum needs at least one kernel")
        self.kernels = nn.ModuleList(kernels)

    @property
    def parts(self) -> list[Kernel]:
        """The summed kernels (the modules of :attr:`kernels`, typed)."""
        return cast("list[Kernel]", list(self.kernels))

    def train_cov(self, X: torch.Tensor) -> torch.Tensor:
        # White-noise components go onto the diagonal of the others' sum (no dense N×N eye).
        noise = [k for k in self.parts if isinstance(k, WhiteNoise)]
        dense = [k for k in self.parts if not isinstance(k, WhiteNoise)]
        if not dense:
            return sum(k.train_cov(X) for k in noise)  # type: ignore[return-value]
        K = dense[0].train_cov(X)
        for k in dense[1:]:
            K = K + k.train_cov(X)
        if noise:
            if len(dense) == 1:
                K = K.clone()  # the single component's output may be saved for its backward
            for k in noise:
                K.diagonal().add_(k.variance)
        return K

    def cross(self, X1: torch.Tensor, X2: torch.Tensor) -> torch.Tensor:
        parts = [k.cross(X1, X2) for k in self.parts if not isinstance(k, WhiteNoise)]
        if not parts:
            return X1.new_zeros(X1.shape[0], X2.shape[0])
        K = parts[0]
        for part in parts[1:]:
            K = K + part
        return K

    def diag(self, X: torch.Tensor) -> torch.Tensor:
        return sum(k.diag(X) for k in self.parts)  # type: ignore[return-value]

    def cross_matmul(self, X1: torch.Tensor, X2: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        parts = [k.cross_matmul(X1, X2, M) for k in self.parts if not isinstance(k, WhiteNoise)]
        if not parts:
            return X1.new_zeros(X1.shape[0], M.shape[1])
        out = parts[0]
        for part in parts[1:]:
            out = out + part
        return out

    def __getitem__(self, index: int) -> Kernel:
        return self.parts[index]
