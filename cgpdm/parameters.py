"""The CGPDM's trainable parameters (symbols: the :mod:`cgpdm` glossary).

:class:`GPDMParameters` is an ``nn.Module`` that declares and initialises, in its constructor,
the latent states ``X`` [N, d] (by PCA), ``log_w_y`` [D] (``ln w_y``), for the advanced
structure ``log_w_x`` [d] (``ln w_x``; naive: ``W_x = I`` is fixed), and the two kernels
``kernel_y`` (``k_y`` on [d] inputs) and ``kernel_x`` (``k_x`` on [d + E] inputs), all stored as
logarithms. :class:`cgpdm.CGPDM` registers these same objects under the same names (so its
``state_dict`` and ``named_parameters`` use the paper's names).

:class:`ParameterSet` is what the layers above read (both classes satisfy it); the functions
here act on any of them.
"""

from __future__ import annotations

import math
from typing import Protocol

import torch
from torch import nn

from cgpdm.data import TrainingData
from cgpdm.kernels import Kernel, Linear, Scale, SquaredExponential, Sum, WhiteNoise
from cgpdm.pca import principal_axes

__all__ = ["STRUCTURES", "GPDMParameters", "ParameterSet", "hyperparameters", "log_w_x", "n_hyperparameters",
           "pca_init", "pca_scores", "update_noise_floor"]

STRUCTURES = ("naive", "advanced")


class ParameterSet(Protocol):
    """The parameters of a CGPDM as the objective, the posterior and inference read them."""

    structure: str
    latent_dim: int
    X: nn.Parameter
    log_w_y: nn.Parameter
    log_w_x: nn.Parameter  # advanced only
    kernel_y: Sum
    kernel_x: Sum

    @property
    def noise_floor(self) -> float | None:
        """``r`` of the dynamics noise floor, or ``None``."""
        ...


def pca_scores(Yc: torch.Tensor, d: int) -> torch.Tensor:
    """First ``d`` principal-component scores of centred ``Yc`` [N, D], unscaled (what
    ``sklearn.decomposition.PCA(d).fit_transform`` gives, up to the sign of each axis)."""
    return (Yc @ principal_axes(Yc, d)).contiguous()


def pca_init(Yc: torch.Tensor, d: int) -> torch.Tensor:
    """First ``d`` principal-component scores of centred ``Yc`` [N, D], scaled so the first has
    unit standard deviation (relative PCA geometry kept); each axis' sign makes its largest-
    magnitude loading positive (deterministic)."""
    scores = Yc @ principal_axes(Yc, d)
    scale = scores[:, 0].std(unbiased=False).clamp_min(torch.finfo(Yc.dtype).tiny)
    return (scores / scale).contiguous()


class GPDMParameters(nn.Module):
    """``X``, ``ln w_y``, ``ln w_x`` (advanced) and both kernels, initialised from ``data``.

    Args:
        data: the prepared training data (its dtype and device are used).
        latent_dim: ``d``.
        structure: ``"advanced"`` (ARD kernels with linear+bias term, trainable ``W_x``) or
            ``"naive"`` (isotropic kernels, ``W_x = I``).
        noise_floor: ``r`` of the dynamics noise floor ``σ_x² ≥ r·s`` (naive ``α₄⁻¹ ≥ r·s``), or
            ``None`` for none; kept as :attr:`noise_floor` for :func:`update_noise_floor`.
        init: ``"default"`` (below) or ``"reference"`` (advanced only; the authors' code): ``X``
            the unscaled PCA scores (:func:`pca_scores`), ``w_y = w_x = 1``, ``λ_y = λ_x = 1``,
            ``φ = 1``, ``σ_y = σ_x = 1`` above their floors.
        noise_floors: ``(σ_y,min², σ_x,min²)``, absolute lower bounds of the two white-noise
            variances (``σ² = floor + exp(raw)``; advanced only; 0: none). Not combinable with
            ``noise_floor``.

    Initialisation: ``X`` the PCA scores (:func:`pca_init`); ``w_y = 1 / std`` per varying output
    (1 on constant ones); advanced: lengthscales ``λ = √2·std`` of each input column, ``φ = 0.3 /
    std`` (bias 0.3), ``σ² = 10⁻²`` (+ floor), ``w_x = 1 / std(Δ)``; naive: ``β₁ = α₂ = 1``,
    ``β₂⁻¹ = 10⁻²``, ``α₁ = mean Δ²``, ``α₃ = 0.1·α₁ / mean ‖x̃‖²``, ``α₄⁻¹ = (floor + 10⁻²)·α₁``.
    """

    X: nn.Parameter
    log_w_y: nn.Parameter
    log_w_x: nn.Parameter
    kernel_y: Sum
    kernel_x: Sum

    def __init__(self, data: TrainingData, latent_dim: int, structure: str, noise_floor: float | None,
                 init: str = "default", noise_floors: tuple[float, float] = (0.0, 0.0)) -> None:
        super().__init__()
        if structure not in STRUCTURES:
            raise ValueError(f"structure must be one of {STRUCTURES}, got {structure!r}")
        if init not in ("default", "reference"):
            raise ValueError(f"init must be 'default' or 'reference', got {init!r}")
        if (init == "reference" or any(noise_floors)) and structure != "advanced":
            raise ValueError("init='reference' and absolute noise floors apply to the advanced structure only")
        if any(noise_floors) and noise_floor is not None:
            raise ValueError("absolute noise floors and the relative dynamics noise floor cannot be combined")
        self.structure = structure
        self.latent_dim = d = int(latent_dim)
        self.noise_floor = noise_floor
        dtype, device = data.Y.dtype, data.Y.device
        E = data.U.shape[1]
        if init == "reference":
            X = pca_scores(data.Yc, d)
            self.X = nn.Parameter(X)
            self.log_w_y = nn.Parameter(torch.zeros_like(data.std))
            self.kernel_y, self.kernel_x = _reference_kernels(d, E, noise_floors)
            self.log_w_x = nn.Parameter(torch.zeros(d, dtype=dtype, device=device))
            self.kernel_y.to(device=device, dtype=dtype)
            self.kernel_x.to(device=device, dtype=dtype)
            return
        X = pca_init(data.Yc, d)
        self.X = nn.Parameter(X)
        w_y = torch.where(data.active, 1.0 / data.std.clamp_min(torch.finfo(dtype).tiny), torch.ones_like(data.std))
        self.log_w_y = nn.Parameter(torch.log(w_y))
        Delta = X[data.out_idx] - X[data.in_idx]
        X_tilde = torch.cat([X[data.in_idx], data.U_in], dim=1)
        col_std = X_tilde.std(0, unbiased=False)
        col_std = torch.where(col_std > 0, col_std, torch.ones_like(col_std))
        floor = noise_floor or 0.0  # × s at initialisation (1 after whitening); updated by the objective
        if structure == "advanced":
            self.kernel_y, self.kernel_x = _advanced_kernels(d, E, col_std, floor, noise_floors)
            delta_std = Delta.std(0, unbiased=False).clamp_min(1e-12)
            self.log_w_x = nn.Parameter(torch.log(1.0 / delta_std))
        else:
            self.kernel_y, self.kernel_x = _naive_kernels(d, E, Delta, X_tilde, floor)
        if noise_floor is not None:
            update_noise_floor(self, Delta, log_w_x(self).detach())
        self.kernel_y.to(device=device, dtype=dtype)
        self.kernel_x.to(device=device, dtype=dtype)


def log_w_x(params: ParameterSet) -> torch.Tensor:
    """``ln w_x`` [d]: the trained parameter (advanced) or zeros (naive, ``W_x = I``)."""
    if params.structure == "advanced":
        return params.log_w_x
    return torch.zeros(params.latent_dim, dtype=params.X.dtype, device=params.X.device)


def update_noise_floor(params: ParameterSet, Delta: torch.Tensor, log_w: torch.Tensor) -> None:
    """Set the dynamics noise floor ``r·s`` of ``kernel_x``'s white noise from the steps
    Δ [N − P, d] and ``ln w_x`` [d], ``s`` the geometric mean over j of mean_t (Δ_tj w_x,j)²;
    a no-op without a floor."""
    if params.noise_floor is None:
        return
    second_moment = (Delta * log_w.exp()).square().mean(0).clamp_min(torch.finfo(Delta.dtype).tiny)
    noise = params.kernel_x.parts[-1]
    assert isinstance(noise, WhiteNoise)
    noise.floor = params.noise_floor * second_moment.log().mean().exp()  # type: ignore[assignment]


def hyperparameters(params: ParameterSet) -> dict[str, torch.Tensor]:
    """Natural-scale hyperparameters under the paper's names (detached copies).

    advanced: ``w_y`` [D], ``lambda_y`` [d], ``sigma_y``, ``w_x`` [d], ``lambda_x`` [d+E],
    ``phi`` [d+E+1], ``sigma_x``; naive: ``w_y`` [D], ``beta1``, ``beta2``, ``alpha1``,
    ``alpha2``, ``alpha3``, ``alpha4``.
    """
    ky, kx = params.kernel_y.parts, params.kernel_x.parts
    out: dict[str, torch.Tensor] = {"w_y": params.log_w_y.exp()}
    if params.structure == "advanced":
        out.update(lambda_y=_get(ky[0], "lengthscale"), sigma_y=_get(ky[1], "variance").sqrt(),
                   w_x=params.log_w_x.exp(), lambda_x=_get(kx[0], "lengthscale"), phi=_get(kx[1], "phi"),
                   sigma_x=_get(kx[2], "variance").sqrt())
    else:
        base = kx[0].base if isinstance(kx[0], Scale) else kx[0]
        out.update(beta1=_get(ky[0], "precision"), beta2=1.0 / _get(ky[1], "variance"),
                   alpha1=_get(kx[0], "variance"), alpha2=_get(base, "precision"),
                   alpha3=_get(kx[1], "variance"), alpha4=1.0 / _get(kx[2], "variance"))
    return {k: v.detach().clone() for k, v in out.items()}


def n_hyperparameters(params: ParameterSet) -> tuple[int, int]:
    """``(len θ_y, len θ_x)``: advanced ``(D + d + 1, d + (d+E) + (d+E+1) + 1)``; naive ``(D + 2, 4)``."""
    theta_y = params.log_w_y.numel() + params.kernel_y.n_hyperparameters()
    theta_x = params.kernel_x.n_hyperparameters()
    if params.structure == "advanced":
        theta_x += params.log_w_x.numel()
    return theta_y, theta_x


def _get(kernel: Kernel, name: str) -> torch.Tensor:
    value = getattr(kernel, name)
    assert isinstance(value, torch.Tensor)
    return value


def _advanced_kernels(d: int, E: int, col_std: torch.Tensor, floor: float,
                      noise_floors: tuple[float, float] = (0.0, 0.0)) -> tuple[Sum, Sum]:
    """ARD ``k_y`` and ``k_x`` (SE + linear with bias + white noise), λ = √2·std of each input
    column: unit lengthscale in the ½ convention per column; ``σ² = floor + 10⁻²``."""
    floor_y, floor_x = float(noise_floors[0]), float(noise_floors[1]) + floor
    kernel_y = SquaredExponential(d, ard=True, lengthscale=math.sqrt(2.0) * col_std[:d].cpu()) \
        + WhiteNoise(variance=floor_y + 1e-2, floor=floor_y)
    kernel_x = SquaredExponential(d + E, ard=True, lengthscale=math.sqrt(2.0) * col_std.cpu()) \
        + Linear(d + E, ard=True, bias=True, phi=0.3 * torch.cat([1.0 / col_std, col_std.new_ones(1)]).cpu()) \
        + WhiteNoise(variance=floor_x + 1e-2, floor=floor_x)
    return kernel_y, kernel_x


def _reference_kernels(d: int, E: int, noise_floors: tuple[float, float]) -> tuple[Sum, Sum]:
    """The advanced kernels with every parameter at 1: ``λ = 1``, ``φ = 1``, ``exp(raw σ²) = 1``
    above the noise floors (the reference implementation's initialisation)."""
    floor_y, floor_x = float(noise_floors[0]), float(noise_floors[1])
    kernel_y = SquaredExponential(d, ard=True, lengthscale=1.0) + WhiteNoise(variance=floor_y + 1.0, floor=floor_y)
    kernel_x = SquaredExponential(d + E, ard=True, lengthscale=1.0) + Linear(d + E, ard=True, bias=True, phi=1.0) \
        + WhiteNoise(variance=floor_x + 1.0, floor=floor_x)
    return kernel_y, kernel_x


def _naive_kernels(d: int, E: int, Delta: torch.Tensor, X_tilde: torch.Tensor, floor: float) -> tuple[Sum, Sum]:
    """Isotropic ``k_y = exp(−β₁/2 r²) + β₂⁻¹δ`` and ``k_x = α₁ exp(−α₂/2 r²) + α₃ x̃ᵀx̃′ + α₄⁻¹δ``,
    scaled by the second moments of Δ and x̃."""
    delta_var = max(float(Delta.square().mean()), 1e-12)
    mean_sq_norm = max(float(X_tilde.square().sum(1).mean()), 1e-12)
    kernel_y = SquaredExponential(d, ard=False, precision=1.0) + WhiteNoise(variance=1e-2)
    kernel_x = Scale(SquaredExponential(d + E, ard=False, precision=1.0), variance=delta_var) \
        + Linear(d + E, ard=False, bias=False, variance=0.1 * delta_var / mean_sq_norm) \
        + WhiteNoise(variance=(floor + 1e-2) * delta_var, floor=floor * delta_var)
    return kernel_y, kernel_x
