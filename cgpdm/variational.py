"""Sparse variational approximation of both CGPDM GPs with ``M`` inducing inputs (Titsias 2009),
for fits with many sequences: every evaluation costs O(N M²) instead of the exact O(N³).

Symbols as in the :mod:`cgpdm` glossary; for one GP with training inputs ``X`` [N, ·] (the latent
map: X; the dynamics: X̃ = [X, U]), inducing inputs ``Z`` [M, ·], weighted targets ``B`` [N, c]
(``Y W_y`` or ``Δ W_x``), noise-free kernel ``k`` (everything of the kernel but its white noise,
the linear part of ``k_x`` included) and noise variance ``σ²``:

* ``K_zz = k(Z, Z)`` = ``L Lᵀ``; ``A = L⁻¹ K_zf / σ`` [M, N]; ``I + A Aᵀ = L_B L_Bᵀ`` [M, M];
  ``Q = K_fz K_zz⁻¹ K_zf = σ² AᵀA`` (the Nyström approximation of ``K_ff``);
* the bound (per output column, summed; the energy is minus the bound, constants dropped):

  ``E = c/2·ln|Q + σ²I| + ½·tr(Bᵀ(Q + σ²I)⁻¹B) + c/(2σ²)·tr(K_ff − Q) ≥ c/2·ln|K| + ½·tr(BᵀK⁻¹B)``

  with ``K = K_ff + σ²I`` the exact covariance, evaluated as
  ``ln|Q + σ²I| = N ln σ² + 2 Σ ln diag L_B``, ``tr(Bᵀ(Q + σ²I)⁻¹B) = ‖B‖²/σ² − ‖L_B⁻¹ A B‖²/σ²``,
  ``tr(K_ff − Q)/σ² = Σ k(x_n, x_n)/σ² − ‖A‖²``; so the sparse ``L_y`` and ``L_x`` are the exact
  terms with ``c/2·ln|K| + ½·tr(BᵀK⁻¹B)`` replaced by ``E`` (``− N ln|W|`` unchanged). With ``Z``
  equal to the training inputs, ``Q = K_ff`` and ``E`` is the exact term;
* the predictive (the optimal ``q(u)``, i.e. the DTC/variational predictive), with
  ``α = L⁻ᵀ L_B⁻ᵀ L_B⁻¹ A Y_c / σ`` [M, ·] (unweighted targets: ``W`` cancels in the mean):
  mean ``k(x*, Z) α``, variance ``k(x*, x*) − ‖L⁻¹ k(Z, x*)‖² + ‖L_B⁻¹ L⁻¹ k(Z, x*)‖²`` with
  ``k(x*, x*)`` including ``σ²`` (as the exact model's ``v``).

Only Cholesky factorisations and triangular solves (``K_zz`` with the jitter ladder of
:func:`cgpdm.linalg.cholesky`); :func:`select_inducing` picks the inducing rows by a seeded
k-means++ draw on the column-standardised inputs.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

from cgpdm import linalg
from cgpdm.data import TrainingData
from cgpdm.kernels import Sum, WhiteNoise
from cgpdm.parameters import ParameterSet, log_w_x, update_noise_floor

__all__ = ["SPARSE_CACHE_KEYS", "GPFactors", "SparsePosterior", "noise_variance", "select_inducing",
           "signal_diag", "sparse_decode", "sparse_decode_mean", "sparse_dynamics", "sparse_dynamics_mean",
           "sparse_loss_terms", "titsias_energy"]


def noise_variance(kernel: Sum) -> torch.Tensor:
    """``σ²`` (scalar tensor): the summed variance of the white-noise parts of ``kernel``."""
    noise = [k.variance for k in kernel.parts if isinstance(k, WhiteNoise)]
    if not noise:
        raise ValueError("the sparse approximation needs a kernel with a WhiteNoise part")
    total = noise[0]
    for v in noise[1:]:
        total = total + v
    return total


def signal_diag(kernel: Sum, X: torch.Tensor) -> torch.Tensor:
    """``k(x, x)`` [N] without the white noise."""
    parts = [k.diag(X) for k in kernel.parts if not isinstance(k, WhiteNoise)]
    if not parts:
        return X.new_zeros(X.shape[0])
    total = parts[0]
    for part in parts[1:]:
        total = total + part
    return total


@torch.no_grad()
def select_inducing(inputs: torch.Tensor, M: int, seed: int) -> torch.Tensor:
    """Indices [min(M, N)] (sorted, long) of ``M`` rows of ``inputs`` [N, ·]: seeded k-means++
    (D² sampling: each next row drawn with probability ∝ its squared distance to the rows
    chosen so far) on the inputs scaled to unit standard deviation per column; all rows when
    ``M ≥ N``. Stops early (fewer rows) if every remaining row duplicates a chosen one."""
    N = inputs.shape[0]
    if M >= N:
        return torch.arange(N, device=inputs.device)
    scale = inputs.std(0, unbiased=False)
    X = (inputs / torch.where(scale > 0, scale, torch.ones_like(scale))).cpu().to(torch.float64).numpy()
    rng = np.random.default_rng(seed)
    chosen = [int(rng.integers(N))]
    d2 = ((X - X[chosen[0]]) ** 2).sum(1)
    for _ in range(M - 1):
        cumulative = np.cumsum(d2)
        total = cumulative[-1]
        if not total > 0:
            break
        i = int(min(np.searchsorted(cumulative, rng.random() * total, side="right"), N - 1))
        chosen.append(i)
        d2 = np.minimum(d2, ((X - X[i]) ** 2).sum(1))
    return torch.tensor(sorted(set(chosen)), dtype=torch.long, device=inputs.device)


def _solve_upper_t(L: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """``L⁻ᵀ B`` for lower-triangular ``L`` (one triangular solve)."""
    return torch.linalg.solve_triangular(L.mT, B, upper=True)


def _factors(kernel: Sum, X: torch.Tensor, Z: torch.Tensor,
             name: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(σ², L, A, L_B)`` of the module docstring."""
    noise = noise_variance(kernel)
    L = linalg.cholesky(kernel.cross(Z, Z), f"K_zz of {name}")
    A = linalg.solve_lower(L, kernel.cross(Z, X)) / noise.sqrt()
    eye = torch.eye(Z.shape[0], dtype=X.dtype, device=X.device)
    L_B = linalg.cholesky(eye + A @ A.mT, f"I + A Aᵀ of {name}")
    return noise, L, A, L_B


def titsias_energy(kernel: Sum, X: torch.Tensor, Z: torch.Tensor, B: torch.Tensor, c: float,
                   name: str = "K") -> torch.Tensor:
    """``E`` of the module docstring (scalar, differentiable in everything): the negative Titsias
    bound of ``c/2·ln|K| + ½·tr(BᵀK⁻¹B)`` with ``K = kernel(X)``, inducing inputs ``Z`` [M, ·],
    ``B`` [N, m]; ``c`` counts the output columns (``m`` in the bound; the CGPDM's D or d)."""
    noise, _, A, L_B = _factors(kernel, X, Z, name)
    N = X.shape[0]
    C = linalg.solve_lower(L_B, A @ B)  # σ · (the c of the module docstring)
    logdet = N * torch.log(noise) + linalg.logdet_from_cholesky(L_B)
    quad = (B.square().sum() - C.square().sum()) / noise
    trace = signal_diag(kernel, X).sum() / noise - A.square().sum()
    return 0.5 * c * logdet + 0.5 * quad + 0.5 * c * trace


def sparse_loss_terms(params: ParameterSet, data: TrainingData, Z_y: torch.Tensor,
                      Z_x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(L_y, L_x)`` of :func:`cgpdm.objective.loss_terms` with each GP's Gaussian term replaced
    by its bound :func:`titsias_energy` (inducing inputs ``Z_y`` [M_y, d], ``Z_x`` [M_x, d + E]);
    an upper bound on each exact term, equal when the inducing inputs are the training inputs."""
    X = params.X
    log_w_y = params.log_w_y[data.active]
    Yw = data.Yc[:, data.active] * log_w_y.exp()
    L_y = titsias_energy(params.kernel_y, X, Z_y, Yw, Yw.shape[1], "K_y") - X.shape[0] * log_w_y.sum()
    X_in = X[data.in_idx]
    Delta = X[data.out_idx] - X_in
    log_w = log_w_x(params)
    update_noise_floor(params, Delta, log_w)
    X_tilde = torch.cat([X_in, data.U_in], dim=1)
    L_x = (titsias_energy(params.kernel_x, X_tilde, Z_x, Delta * log_w.exp(), params.latent_dim, "K_x")
           - Delta.shape[0] * log_w.sum())
    return L_y, L_x


@dataclass(frozen=True, eq=False)
class GPFactors:
    """The predictive factors of one sparse GP (``M`` inducing inputs, ``m`` outputs)."""

    Z: torch.Tensor  # [M, ·] inducing inputs
    L: torch.Tensor  # [M, M] lower Cholesky factor of K_zz
    L_B: torch.Tensor  # [M, M] lower Cholesky factor of I + A Aᵀ
    alpha: torch.Tensor  # [M, m] L⁻ᵀ L_B⁻ᵀ L_B⁻¹ A T / σ for the unweighted targets T

    @classmethod
    def compute(cls, kernel: Sum, X: torch.Tensor, Z: torch.Tensor, T: torch.Tensor, name: str) -> GPFactors:
        noise, L, A, L_B = _factors(kernel, X, Z, name)
        C = linalg.solve_lower(L_B, A @ T) / noise.sqrt()
        alpha = _solve_upper_t(L, _solve_upper_t(L_B, C))
        return cls(Z=Z, L=L, L_B=L_B, alpha=alpha)

    def mean(self, kernel: Sum, x: torch.Tensor) -> torch.Tensor:
        """``k(x, Z) α`` [B, m] (fused where the kernel allows)."""
        return kernel.cross_matmul(x, self.Z, self.alpha)

    def variance(self, kernel: Sum, x: torch.Tensor) -> torch.Tensor:
        """``k(x, x) − ‖L⁻¹ k(Z, x)‖² + ‖L_B⁻¹ L⁻¹ k(Z, x)‖²`` [B], noise included, clamped at 0."""
        half = linalg.solve_lower(self.L, kernel.cross(self.Z, x))
        v = kernel.diag(x) - half.square().sum(0) + linalg.solve_lower(self.L_B, half).square().sum(0)
        return v.clamp_min(0.0)


@dataclass(frozen=True, eq=False)
class SparsePosterior:
    """The cache of a fitted :class:`cgpdm.sparse.SparseCGPDM` (what its files store)."""

    Z_y: torch.Tensor  # [M_y, d]
    L_zy: torch.Tensor  # [M_y, M_y]
    LB_y: torch.Tensor  # [M_y, M_y]
    alpha_y: torch.Tensor  # [M_y, D]
    Z_x: torch.Tensor  # [M_x, d + E]
    L_zx: torch.Tensor  # [M_x, M_x]
    LB_x: torch.Tensor  # [M_x, M_x]
    alpha_x: torch.Tensor  # [M_x, d]
    Delta_train: torch.Tensor  # [N − P, d] latent steps Δ
    linear_encoder: torch.Tensor  # [D, d] least-squares map Y_c -> X (an encode warm start)

    @classmethod
    @torch.no_grad()
    def compute(cls, params: ParameterSet, data: TrainingData, Z_y: torch.Tensor, Z_x: torch.Tensor,
                encoder_rcond: float) -> SparsePosterior:
        X = params.X.detach()
        y = GPFactors.compute(params.kernel_y, X, Z_y.detach(), data.Yc, "K_y")
        X_in = X[data.in_idx]
        Delta = X[data.out_idx] - X_in
        update_noise_floor(params, Delta, log_w_x(params).detach())
        x = GPFactors.compute(params.kernel_x, torch.cat([X_in, data.U_in], dim=1), Z_x.detach(), Delta, "K_x")
        encoder = torch.linalg.lstsq(data.Yc, X, rcond=encoder_rcond, driver="gelsd").solution
        return cls(Z_y=y.Z, L_zy=y.L, LB_y=y.L_B, alpha_y=y.alpha, Z_x=x.Z, L_zx=x.L, LB_x=x.L_B, alpha_x=x.alpha,
                   Delta_train=Delta, linear_encoder=encoder)

    @property
    def y(self) -> GPFactors:
        return GPFactors(Z=self.Z_y, L=self.L_zy, L_B=self.LB_y, alpha=self.alpha_y)

    @property
    def x(self) -> GPFactors:
        return GPFactors(Z=self.Z_x, L=self.L_zx, L_B=self.LB_x, alpha=self.alpha_x)

    @staticmethod
    def shapes(data: TrainingData, latent_dim: int, M_y: int, M_x: int) -> dict[str, tuple[int, ...]]:
        """Expected shape of each factor."""
        D, d, E = data.Y.shape[1], latent_dim, data.U.shape[1]
        return {"Z_y": (M_y, d), "L_zy": (M_y, M_y), "LB_y": (M_y, M_y), "alpha_y": (M_y, D),
                "Z_x": (M_x, d + E), "L_zx": (M_x, M_x), "LB_x": (M_x, M_x), "alpha_x": (M_x, d),
                "Delta_train": (data.in_idx.numel(), d), "linear_encoder": (D, d)}

    def tensors(self) -> dict[str, torch.Tensor]:
        return {key: getattr(self, key) for key in SPARSE_CACHE_KEYS}


#: The names of the :class:`SparsePosterior` factors.
SPARSE_CACHE_KEYS = tuple(f.name for f in fields(SparsePosterior))


@torch.no_grad()
def sparse_dynamics(params: ParameterSet, post: SparsePosterior, x: torch.Tensor,
                    u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """x [B, d], u [B, E] -> ``(x + k_x(x̃, Z_x) α_x [B, d], v_x·W_x⁻² [B, d])``."""
    x_tilde = torch.cat([x, u], dim=1)
    gp = post.x
    mean = x + gp.mean(params.kernel_x, x_tilde)
    return mean, gp.variance(params.kernel_x, x_tilde)[:, None] * torch.exp(-2.0 * log_w_x(params).detach())


@torch.no_grad()
def sparse_dynamics_mean(params: ParameterSet, post: SparsePosterior, x: torch.Tensor,
                         u: torch.Tensor) -> torch.Tensor:
    return x + post.x.mean(params.kernel_x, torch.cat([x, u], dim=1))


@torch.no_grad()
def sparse_decode(params: ParameterSet, data: TrainingData, post: SparsePosterior,
                  X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """X [B, d] -> ``(Y_mean + k_y(x, Z_y) α_y [B, D], v_y·W_y⁻² [B, D])``; constant columns var 0."""
    gp = post.y
    mean = data.Y_mean + gp.mean(params.kernel_y, X)
    var = gp.variance(params.kernel_y, X)[:, None] * torch.exp(-2.0 * params.log_w_y.detach())
    return mean, var * data.active


@torch.no_grad()
def sparse_decode_mean(params: ParameterSet, data: TrainingData, post: SparsePosterior,
                       X: torch.Tensor, chunk_elements: int = 1 << 20) -> torch.Tensor:
    """X [n, d] -> decoder mean [n, D], in chunks of ``chunk_elements`` kernel entries."""
    chunk = max(1, chunk_elements // max(1, post.Z_y.shape[0]))
    parts = [data.Y_mean + post.y.mean(params.kernel_y, X[i:i + chunk]) for i in range(0, X.shape[0], chunk)]
    return torch.cat(parts, dim=0) if parts else X.new_empty(0, data.Y_mean.shape[0])

