"""Open-loop prediction shared by every latent dynamics model of this package.

:class:`RolloutMixin` implements :meth:`~RolloutMixin.predict` and :meth:`~RolloutMixin.rollout`
on top of four methods of the model class: ``dynamics(x, u) -> (mean, var)`` and
``_dynamics_mean(x, u) -> mean`` (one latent step, [B, d], [B, E] -> [B, d]),
``decode(X) -> (mean, var)`` and ``_decode_mean(X) -> mean`` ([n, d] -> [n, D]), so that
:class:`cgpdm.CGPDM` and :class:`cgpdm.baselines.PCALinear` return the same shapes.

The CGPDM's GP predictive equations (the :mod:`cgpdm` glossary, "Prediction") live here too:
:func:`refresh_cache` factorises ``K_y``, ``K_x`` once after a fit and caches
``α = K⁻¹·targets`` (the tensors of :data:`CACHE_KEYS`, also what a model file stores);
:func:`dynamics`, :func:`decode` and their fused mean-only forms use that cache.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from cgpdm import linalg
from cgpdm.metrics import prediction_error
from cgpdm.objective import log_w_x, update_noise_floor
from cgpdm.validation import ArrayLike, check_bool, check_int, check_seed

if TYPE_CHECKING:
    from cgpdm.model import CGPDM

__all__ = ["CACHE_KEYS", "RolloutMixin", "cache_shapes", "decode", "decode_mean", "dynamics", "dynamics_mean",
           "refresh_cache"]

#: The cached predictive tensors (attributes ``_<key>`` of a fitted CGPDM, stored in its model file).
_ENCODER_RCOND = 1e-9  # singular values below this × the largest are dropped by the linear encoder
CACHE_KEYS = ("L_y", "alpha_y", "L_x", "alpha_x", "Delta_train", "X_tilde_train", "linear_encoder")
DECODE_CHUNK_ELEMENTS = 1 << 20  # rows × N per decoding chunk (≈ 8 MB of kernel in float64)


class RolloutMixin:
    """Mean and sampled open-loop trajectories from a model's ``dynamics`` and ``decode``."""

    def predict(self, U: ArrayLike, return_var: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Open-loop mean prediction from :attr:`x0` under controls ``U``.

        Args:
            U: [T, E] controls (a [T, 0] array when E = 0).
            return_var: also return the variance of :meth:`decode` (CGPDM: ``v_y·W_y⁻²``) along
                the mean latent trajectory (latent uncertainty is not propagated; use :meth:`rollout` with
                ``n_samples`` for that).

        Returns:
            ``Y_hat`` [T + 1, D] (numpy), and ``Y_var`` [T + 1, D] if ``return_var``.
        """
        self._require_fitted()
        check_bool(return_var, "return_var")
        U_t = self._as_tensor(U, "U")
        if U_t.ndim != 2 or U_t.shape[1] != self.control_dim:
            raise ValueError(f"U must have shape [T, E={self.control_dim}], got {tuple(U_t.shape)}")
        X = self._rollout_latent(self._x0_tensor()[None], U_t[None], sample=False, generator=None)[0]
        mean, var = self.decode(X)
        if return_var:
            return mean.cpu().numpy(), var.cpu().numpy()
        return mean.cpu().numpy()

    def rollout(
        self,
        U: ArrayLike,
        x0: ArrayLike | None = None,
        n_samples: int | None = None,
        seed: int | None = None,
        return_Y: bool = True,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Batched open-loop trajectories (vectorised over the batch, one loop over time).

        Args:
            U: [B, T, E] controls.
            x0: initial latent state, [d] (shared) or [B, d]; default :attr:`x0`.
            n_samples: ``None`` for mean propagation ``x_{t+1} = μ_x(x_t, u_t)``; an int ``S``
                draws ``x_{t+1} ~ N(mean, var)`` of :meth:`dynamics` (CGPDM: ``N(μ_x, v_x·W_x⁻²)``)
                for ``S`` samples per control sequence.
            seed: seed for the samples (``None``: the model's generator, seeded at construction).
            return_Y: decode the latent trajectories (``False`` skips it: latent-only, faster).

        Returns:
            ``(X, Y)`` numpy arrays. Mean propagation: ``X`` [B, T+1, d], ``Y`` [B, T+1, D].
            Sampling: ``X`` [B, S, T+1, d], ``Y`` [B, S, T+1, D]. ``Y`` is the decoder mean at
            each latent state (no observation noise added); ``None`` if not ``return_Y``.
        """
        self._require_fitted()
        check_bool(return_Y, "return_Y")
        if seed is not None:
            check_seed(seed)
        U_t = self._as_tensor(U, "U")
        if U_t.ndim != 3 or U_t.shape[2] != self.control_dim:
            raise ValueError(f"U must have shape [B, T, E={self.control_dim}], got {tuple(U_t.shape)}")
        B, T = U_t.shape[0], U_t.shape[1]
        X0 = self._initial_states(x0, B)
        if n_samples is None:
            X = self._rollout_latent(X0, U_t, sample=False, generator=None)
            lead: tuple[int, ...] = (B,)
        else:
            check_int(n_samples, "n_samples", minimum=1)
            generator = self._generator if seed is None else \
                torch.Generator(device=self.device).manual_seed(int(seed))
            X = self._rollout_latent(X0.repeat_interleave(n_samples, 0), U_t.repeat_interleave(n_samples, 0),
                                     sample=True, generator=generator)
            lead = (B, int(n_samples))
        Y = self._decode_mean(X.reshape(-1, self.latent_dim)).reshape(*lead, T + 1, self.observation_dim) \
            if return_Y else None
        X_np = X.reshape(*lead, T + 1, self.latent_dim).cpu().numpy()
        return X_np, (Y.cpu().numpy() if Y is not None else None)

    @torch.no_grad()
    def _rollout_latent(self, X0: torch.Tensor, U: torch.Tensor, sample: bool,
                        generator: torch.Generator | None) -> torch.Tensor:
        """[M, d], [M, T, E] -> latent trajectories [M, T + 1, d] (torch)."""
        M, T = U.shape[0], U.shape[1]
        out = X0.new_empty(M, T + 1, self.latent_dim)
        out[:, 0] = X0
        x = X0
        for t in range(T):
            if sample:
                mean, var = self.dynamics(x, U[:, t])
                noise = torch.randn(mean.shape, generator=generator, dtype=self.dtype, device=self.device)
                x = mean + var.sqrt() * noise
            else:
                x = self._dynamics_mean(x, U[:, t])
            out[:, t + 1] = x
        return out

    def _validation_error(self, val: tuple[list[torch.Tensor], list[torch.Tensor]], metric: str) -> float:
        """Open-loop error on validation sequences (padded to a common horizon, one batched rollout)."""
        Y_list, U_list = val
        T = max(y.shape[0] for y in Y_list) - 1
        U = torch.zeros(len(U_list), T, self.control_dim, dtype=self.dtype, device=self.device)
        for i, u in enumerate(U_list):
            U[i, : u.shape[0] - 1] = u[:-1]
        _, Y_hat = self.rollout(U)
        true = np.concatenate([y.cpu().numpy() for y in Y_list])
        pred = np.concatenate([Y_hat[i, : y.shape[0]] for i, y in enumerate(Y_list)])
        return prediction_error(true, pred, metric)


@torch.no_grad()
def refresh_cache(model: CGPDM) -> None:
    """Factorise K_y, K_x once and cache α = K⁻¹·targets for all predictions."""
    X = model.X.detach()
    model._L_y = linalg.cholesky(model.kernel_y(X), "K_y")
    model._alpha_y = linalg.cholesky_solve(model._L_y, model._Yc)
    X_in = X[model._in_idx]
    model._Delta_train = X[model._out_idx] - X_in
    update_noise_floor(model, model._Delta_train, log_w_x(model).detach())
    model._X_tilde_train = torch.cat([X_in, model._U_in], dim=1)
    model._L_x = linalg.cholesky(model.kernel_x(model._X_tilde_train), "K_x")
    model._alpha_x = linalg.cholesky_solve(model._L_x, model._Delta_train)
    # Least-squares linear map Y_c -> X: one of encode's warm starts. SVD-based with a relative
    # cutoff: Y_c is often rank-deficient (N < D, constant held-corner columns), and a rank
    # decided at machine precision flips with BLAS rounding (threads, processes).
    model._linear_encoder = torch.linalg.lstsq(model._Yc, X, rcond=_ENCODER_RCOND, driver="gelsd").solution
    model._fitted = True



def cache_shapes(model: CGPDM) -> dict[str, tuple[int, ...]]:
    """Expected shape of each cached tensor of :data:`CACHE_KEYS` for the model's data."""
    N, D = model._data.Y.shape
    M, d, E = model._in_idx.numel(), model.latent_dim, model._data.U.shape[1]
    return {"L_y": (N, N), "alpha_y": (N, D), "L_x": (M, M), "alpha_x": (M, d),
            "Delta_train": (M, d), "X_tilde_train": (M, d + E), "linear_encoder": (D, d)}



@torch.no_grad()
def dynamics(model: CGPDM, x: ArrayLike, u: ArrayLike | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """:meth:`cgpdm.CGPDM.dynamics`: x [B, d], u [B, E] -> ``(μ_x [B, d], v_x·W_x⁻² [B, d])``."""
    model._require_fitted()
    x = model._as_matrix(x, "x", model.latent_dim)
    u = model._controls_for(u, x.shape[0])
    x_tilde = torch.cat([x, u], dim=1)
    k = model.kernel_x.cross(x_tilde, model._X_tilde_train)  # [B, N − P]
    mean = x + k @ model._alpha_x
    v = model.kernel_x.diag(x_tilde) - linalg.solve_lower(model._L_x, k.T).square().sum(0)
    return mean, v.clamp_min(0.0)[:, None] * torch.exp(-2.0 * log_w_x(model).detach())



def dynamics_mean(model: CGPDM, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Mean step only, validated tensors x [B, d], u [B, E] -> x + k_xᵀ K_x⁻¹ Δ [B, d] (fused)."""
    x_tilde = torch.cat([x, u], dim=1)
    return x + model.kernel_x.cross_matmul(x_tilde, model._X_tilde_train, model._alpha_x)



@torch.no_grad()
def decode(model: CGPDM, X: ArrayLike) -> tuple[torch.Tensor, torch.Tensor]:
    """:meth:`cgpdm.CGPDM.decode`: X [B, d] -> ``(μ_y [B, D], v_y·W_y⁻² [B, D])``."""
    model._require_fitted()
    X = model._as_matrix(X, "X", model.latent_dim)
    k = model.kernel_y.cross(X, model.X.detach())
    mean = model._Y_mean + k @ model._alpha_y
    v = model.kernel_y.diag(X) - linalg.solve_lower(model._L_y, k.T).square().sum(0)
    var = v.clamp_min(0.0)[:, None] * torch.exp(-2.0 * model.log_w_y.detach())
    return mean, var * model._active



@torch.no_grad()
def decode_mean(model: CGPDM, X: torch.Tensor) -> torch.Tensor:
    """[n, d] -> decoder mean [n, D], in chunks to bound the kernel's memory."""
    chunk = max(1, DECODE_CHUNK_ELEMENTS // max(1, model.X.shape[0]))
    X_train = model.X.detach()
    parts = [model._Y_mean + model.kernel_y.cross_matmul(X[i:i + chunk], X_train, model._alpha_y)
             for i in range(0, X.shape[0], chunk)]
    return torch.cat(parts, dim=0) if parts else X.new_empty(0, model._Y_mean.shape[0])
