"""The Controlled Gaussian Process Dynamical Model (symbols: see the :mod:`cgpdm` glossary)."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from cgpdm import linalg
from cgpdm.kernels import Linear, Scale, SquaredExponential, WhiteNoise
from cgpdm.pca import principal_axes
from cgpdm.prediction import RolloutMixin
from cgpdm.serialization import read_payload, write_payload
from cgpdm.validation import (ArrayLike, ModelInputs, TrainingData, check_dtype, check_encode_options, check_fit_options, check_latent_dim,
                             output_scales)

__all__ = ["CGPDM"]

STRUCTURES = ("naive", "advanced")
# dynamics_noise_floor="auto": chosen on PyBullet cloth and the D = 60 pendulum (CGPDM docstring).
_AUTO_NOISE_FLOOR: dict[str, float | None] = {"naive": 0.3, "advanced": None}
# fit(optimise_latents="auto"): chosen on PyBullet cloth, the lifted and the D = 60 pendulum (fit docstring).
_AUTO_OPTIMISE_LATENTS: dict[str, bool] = {"naive": False, "advanced": True}
_ENCODE_CANDIDATES = 8  # nearest training latents scored by encode's objective for its best start
_DECODE_CHUNK_ELEMENTS = 1 << 20  # rows × N per decoding chunk (≈ 8 MB of kernel in float64)


class CGPDM(ModelInputs, RolloutMixin, nn.Module):
    """Controlled GPDM: latent map ``y = g(x) + n_y`` and dynamics ``x⁺ − x = h(x, u) + n_x``.

    Args:
        latent_dim: ``d``, the latent dimension.
        structure: ``"advanced"`` (ARD kernels with linear+bias term, trainable ``W_x``) or
            ``"naive"`` (isotropic GPDM kernels, ``W_x = I``); see :mod:`cgpdm` for the kernels.
        balance: ``λ`` in the training objective ``L_y + λ·L_x``; ``"auto"`` means ``λ = D/d``
            (Wang, Fleet & Hertzmann 2008, with ``D`` the number of non-constant outputs);
            ``1.0`` is the paper's unbalanced MAP objective.
        dynamics_noise_floor: ``r``, a lower bound on the dynamics noise relative to the size
            of the (whitened) latent steps: ``σ_x² ≥ r·s`` (naive: ``α₄⁻¹ ≥ r·s``) with
            ``s = (Π_j mean_t (Δ_tj·w_x,j)²)^{1/d}``, the geometric mean over latent dimensions
            of the second moment of the GP targets ``Δ·W_x`` (naive: ``W_x = I``). Implemented
            as the reparameterisation ``σ_x² = r·s(X, W_x) + exp(raw)``, differentiable in
            ``X`` and ``W_x`` (a fixed absolute floor is defeated: the fit inflates ``W_x``
            by 10–50× and the floor becomes negligible). The objective stays ``L_y + λ·L_x``
            (no extra term); only the noise parameterisation changes. Without a floor the
            dynamics GP can interpolate the training transitions (σ_x → 0) and generalise
            poorly to unseen controls. ``None``: no bound, the paper's model; with
            ``balance=1.0`` the paper's exact objective. ``"auto"`` (default): ``r = 0.3`` for
            naive, ``None`` for advanced. Evidence (final open-loop error after 150 L-BFGS
            iterations, mean over 3 training sets; PyBullet cloth R = 90°, P = 10 × 101, mean
            node distance, PCA + linear 0.133 m): naive, λ = D/d: 0.565 m without, 0.373 m with
            r = 0.3 (better on each set); naive, λ = 1: 0.461 → 0.386 (r = 0.3), 0.523 (r = 1);
            advanced, λ = D/d: 0.228 without, 0.227 (r = 1), 0.220 (r = 3), 0.249 (r = 10,
            2 sets), i.e. no gain. D = 60 pendulum (learning-test protocol, 3 sets),
            CGPDM / PCA + linear RMSE: naive 0.355 → 0.227 (r = 0.3); advanced 0.379 →
            0.295 (r = 1), 0.430 (r = 3). Advanced stays unbounded since the cloth gain is nil
            with joint latent optimisation (these runs); with ``fit(optimise_latents=False)``
            r = 1 is what makes fixed latents work on cloth (see :meth:`fit`).
        seed: seeds the generator used by :meth:`rollout` sampling when no ``seed`` is given.
        device: torch device for all tensors (``"cpu"``, ``"cuda"``, ...).
        dtype: floating dtype of the GP math (float64 recommended).
    """

    def __init__(
        self,
        latent_dim: int = 3,
        structure: str = "advanced",
        balance: float | str = "auto",
        dynamics_noise_floor: float | str | None = "auto",
        seed: int = 0,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__()
        latent_dim = check_latent_dim(latent_dim)
        if structure not in STRUCTURES:
            raise ValueError(f"structure must be one of {STRUCTURES}, got {structure!r}")
        if balance != "auto" and not (
            isinstance(balance, (int, float)) and math.isfinite(balance) and balance > 0
        ):
            raise ValueError(f"balance must be 'auto' or a positive finite float, got {balance!r}")
        if dynamics_noise_floor not in (None, "auto") and (
            isinstance(dynamics_noise_floor, bool) or not isinstance(dynamics_noise_floor, (int, float))
            or not math.isfinite(dynamics_noise_floor) or dynamics_noise_floor < 0
        ):
            raise ValueError(f"dynamics_noise_floor must be None, 'auto' or a non-negative finite float, "
                             f"got {dynamics_noise_floor!r}")
        check_dtype(dtype)
        self.latent_dim = int(latent_dim)
        self.structure = structure
        self.balance = balance
        self.dynamics_noise_floor = dynamics_noise_floor if dynamics_noise_floor in (None, "auto") \
            else float(dynamics_noise_floor)
        self.seed = int(seed)
        self.device = torch.device(device)
        self.dtype = dtype
        self._generator = torch.Generator(device=self.device).manual_seed(self.seed)
        self.loss_history: list[float] = []
        self.validation_history: list[tuple[int, float]] = []
        self.n_loss_evaluations = 0
        self._fitted = False

    # ------------------------------------------------------------------ properties

    @property
    def balance_value(self) -> float:
        """The numeric ``λ`` used in ``L_y + λ·L_x``."""
        self._require_data()
        if self.balance == "auto":
            return float(self._active.sum().item()) / self.latent_dim
        return float(self.balance)

    @property
    def dynamics_noise_floor_value(self) -> float | None:
        """The numeric ``r`` of ``dynamics_noise_floor`` (``"auto"``: naive 0.3, advanced ``None``)."""
        if self.dynamics_noise_floor == "auto":
            return _AUTO_NOISE_FLOOR[self.structure]
        return self.dynamics_noise_floor

    # ------------------------------------------------------------------ fitting

    def fit(
        self,
        Ys: Sequence[ArrayLike],
        Us: Sequence[ArrayLike] | None = None,
        *,
        max_iter: int = 200,
        tol: float = 1e-9,
        validation: tuple[Sequence[ArrayLike], Sequence[ArrayLike] | None] | None = None,
        validation_every: int = 10,
        validation_metric: str = "auto",
        patience: int | None = None,
        callback: Callable[[int, CGPDM], Any] | None = None,
        progress: bool = True,
        history_size: int = 100,
        optimise_latents: bool | str = "auto",
        latent_warmup: int = 0,
    ) -> CGPDM:
        """Initialise ``X`` by PCA and minimise ``L_y + λ·L_x`` with L-BFGS (strong Wolfe).

        Args:
            Ys: ``P`` observation sequences, each [N_p, D] (N_p ≥ 2; lengths may differ).
            Us: ``P`` control sequences, each [N_p − 1, E] or [N_p, E] (last row unused);
                ``None`` for plain GPDM (E = 0).
            max_iter: L-BFGS iterations (0: initialise only).
            tol: stop when the relative objective decrease of an iteration is ≤ ``tol``.
            validation: optional ``(Ys_val, Us_val)``; every ``validation_every`` iterations
                the open-loop prediction error (``validation_metric``, see
                :func:`cgpdm.metrics.prediction_error`) from :attr:`x0` is recorded in
                :attr:`validation_history` and the best parameters are restored at the end.
            patience: with ``validation``, stop after this many checks without improvement
                (``None``: run to ``max_iter``/``tol`` and keep the best).
            callback: ``callback(iteration, model)`` after each iteration (caches are fresh).
            progress: show a tqdm bar with the loss.
            history_size: L-BFGS memory.
            optimise_latents: ``True`` (the paper): minimise over ``X`` and all hyperparameters
                jointly. ``False``: keep ``X`` at its PCA initialisation and minimise the same
                ``L_y + λ·L_x`` over the hyperparameters only (fewer variables, same objective).
                ``"auto"`` (default): ``False`` for naive, ``True`` for advanced (``True`` for
                both when ``latent_warmup > 0``). Evidence (final open-loop error after 150 L-BFGS
                iterations unless noted, default λ = D/d, mean over training sets):
                PyBullet cloth R = 90°, P = 10 × 101, mean node distance, PCA + linear 0.131 m
                (4 sets): naive (r = 0.3) 0.357 m jointly → 0.161 m fixed (better on 4/4);
                advanced, r = None: 0.224 → 0.587 (fixed latents need a floor), r = 1:
                0.211 → 0.162 (4/4). Lifted pendulum D = 192 (2 sets, PCA + linear 0.034 m):
                naive 0.108 → 0.016; advanced r = None 0.0079 → 0.0056. D = 60 pendulum
                (learning-test protocol, 5 sets, 100 iterations, RMSE, PCA + linear 0.075):
                naive (r = 0.3) 0.0176 → 0.0247 (worse, still 3× better than the baseline);
                advanced r = None 0.035 → 0.0088, r = 1: 0.023 → 0.038. Advanced keeps
                joint optimisation because fixed latents only help it on cloth together with
                ``dynamics_noise_floor=1.0``, which is worse on the pendulum; for cloth use
                ``optimise_latents=False`` with ``CGPDM(..., dynamics_noise_floor=1.0)``.
            latent_warmup: the first ``latent_warmup`` of the ``max_iter`` iterations keep ``X``
                fixed (hyperparameters only); then L-BFGS restarts (fresh memory) over all
                parameters (also when the warm-up converges early). Ignored with
                ``optimise_latents=False``; ``0``: no warm-up. On cloth it lands between
                the two (advanced, r = 1, 50 of 150, 2 sets: 0.178 m vs 0.164 fixed, 0.242 joint).

        Returns:
            ``self``.
        """
        check_fit_options(max_iter, tol, validation_every, optimise_latents, latent_warmup)
        data = self._prepare_training_data(Ys, Us)
        val = self._prepare_validation(validation, data)
        self._initialise(data)
        self.loss_history = []
        self.validation_history = []
        self.n_loss_evaluations = 0
        self._refresh_cache()
        if max_iter > 0:
            if optimise_latents == "auto":
                optimise_latents = latent_warmup > 0 or _AUTO_OPTIMISE_LATENTS[self.structure]
            frozen_iterations = max_iter if not optimise_latents else min(int(latent_warmup), max_iter)
            try:
                self._optimise(max_iter, tol, val, validation_every, validation_metric, patience, callback,
                               progress, history_size, frozen_iterations)
            finally:
                self.X.requires_grad_(True)
        self._refresh_cache()
        return self

    def _make_lbfgs(self, history_size: int, latents: bool) -> tuple[torch.optim.LBFGS, Callable[[], torch.Tensor]]:
        """A fresh L-BFGS and its objective closure over all parameters (``latents``) or all but ``X``."""
        self.X.requires_grad_(latents)  # frozen X: no gradient is computed for it either
        params = [p for p in self.parameters() if p.requires_grad]
        optimizer = torch.optim.LBFGS(params, lr=1.0, max_iter=1, max_eval=25, history_size=history_size,
                                      tolerance_grad=0.0, tolerance_change=0.0, line_search_fn="strong_wolfe")
        return optimizer, self._make_cached_closure(params)

    def _optimise(self, max_iter, tol, val, validation_every, metric, patience, callback, progress,
                  history_size, frozen_iterations: int = 0) -> None:
        optimizer, closure = self._make_lbfgs(history_size, latents=frozen_iterations == 0)
        best = (math.inf, None)
        checks_without_gain = 0
        previous = float(closure())
        self.loss_history.append(previous)
        bar = tqdm(total=max_iter, desc=f"CGPDM fit ({self.structure})", disable=not progress, leave=False)
        try:
            for iteration in range(1, max_iter + 1):
                if iteration == frozen_iterations + 1 and frozen_iterations > 0:
                    optimizer, closure = self._make_lbfgs(history_size, latents=True)  # warm-up over
                optimizer.step(closure)
                current = float(closure())
                self.loss_history.append(current)
                bar.update(1)
                bar.set_postfix(loss=f"{current:.6g}")
                if callback is not None or (val is not None and iteration % validation_every == 0):
                    self._refresh_cache()
                if val is not None and iteration % validation_every == 0:
                    error = self._validation_error(val, metric)
                    self.validation_history.append((iteration, error))
                    if error < best[0]:
                        best = (error, {k: v.detach().clone() for k, v in self.state_dict().items()})
                        checks_without_gain = 0
                    else:
                        checks_without_gain += 1
                if callback is not None:
                    callback(iteration, self)
                converged = previous - current <= tol * max(abs(previous), abs(current), 1.0)
                previous = current
                if converged and iteration <= frozen_iterations < max_iter:
                    converged = False  # the warm-up converged: go on with the joint phase
                    frozen_iterations = iteration
                if converged or (patience is not None and checks_without_gain >= patience):
                    break
        finally:
            bar.close()
        if val is not None:
            last_iteration = len(self.loss_history) - 1
            if not self.validation_history or self.validation_history[-1][0] != last_iteration:
                self._refresh_cache()
                error = self._validation_error(val, metric)
                self.validation_history.append((last_iteration, error))
                if error < best[0]:
                    best = (error, None)  # the final parameters are the best: keep them
            if best[1] is not None:
                self.load_state_dict(best[1])

    def _make_cached_closure(self, params: list[nn.Parameter]) -> Callable[[], torch.Tensor]:
        """Objective closure that reuses the last evaluation when the parameters have not moved
        (L-BFGS re-evaluates the accepted line-search point at the start of each step)."""
        cache: dict[str, Any] = {}

        def closure() -> torch.Tensor:
            key = [p.detach() for p in params]
            if cache and all(torch.equal(a, b) for a, b in zip(key, cache["params"])):
                for p, g in zip(params, cache["grads"]):
                    p.grad = g.clone()
                return cache["loss"]
            for p in params:
                p.grad = None
            self.n_loss_evaluations += 1
            try:
                L_y, L_x = self.loss_terms()
            except linalg.CholeskyError:
                if not cache:
                    raise  # the starting point itself is invalid
                # A line-search trial so far out that a kernel matrix is numerically singular:
                # report a much worse (finite: torch's cubic interpolation breaks on inf) value so
                # that the strong-Wolfe search backtracks.
                for p in params:
                    p.grad = torch.zeros_like(p)
                last = cache["loss"]
                return last + 1e3 * (1.0 + last.abs())
            loss = L_y + self.balance_value * L_x
            loss.backward()
            cache.update(params=[k.clone() for k in key], grads=[p.grad.clone() for p in params],
                         loss=loss.detach())
            return loss.detach()

        return closure

    def loss_terms(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(L_y, L_x)`` at the current parameters, exactly the paper's equations (no balance):

        ``L_y = D/2·ln|K_y| + ½·tr(K_y⁻¹ Y W_y² Yᵀ) − N·ln|W_y|`` (Y centred by :attr:`Y_mean`),
        ``L_x = d/2·ln|K_x| + ½·tr(K_x⁻¹ Δ W_x² Δᵀ) − (N − P)·ln|W_x|``.

        The authors' public code subtracts ``2N·Σ ln w`` instead of ``N·ln|W| = N·Σ ln w``;
        this follows the equations. Constant output columns are excluded (``D`` counts the
        others). Differentiable w.r.t. ``X`` and all raw hyperparameters.
        """
        self._require_data()
        X = self.X
        log_w_y = self.log_w_y[self._active]
        Yw = self._Yc[:, self._active] * log_w_y.exp()
        L_y = (linalg.gaussian_energy(self.kernel_y(X), Yw, Yw.shape[1], "K_y")
               - X.shape[0] * log_w_y.sum())
        X_in = X[self._in_idx]
        Delta = X[self._out_idx] - X_in
        log_w_x = self._log_w_x()
        self._update_noise_floor(Delta, log_w_x)
        K_x = self.kernel_x(torch.cat([X_in, self._U_in], dim=1))
        L_x = (linalg.gaussian_energy(K_x, Delta * log_w_x.exp(), self.latent_dim, "K_x")
               - Delta.shape[0] * log_w_x.sum())
        return L_y, L_x

    def loss(self) -> torch.Tensor:
        """The optimised objective ``L_y + λ·L_x`` (scalar, differentiable)."""
        L_y, L_x = self.loss_terms()
        return L_y + self.balance_value * L_x

    def forward(self) -> torch.Tensor:
        """``model()`` is :meth:`loss` (so ``torch.func.functional_call`` can evaluate it)."""
        return self.loss()

    # ------------------------------------------------------------------ hyperparameters

    def hyperparameters(self) -> dict[str, torch.Tensor]:
        """Natural-scale hyperparameters under the paper's names (detached tensors).

        advanced: ``w_y`` [D], ``lambda_y`` [d], ``sigma_y``, ``w_x`` [d], ``lambda_x`` [d+E],
        ``phi`` [d+E+1], ``sigma_x``; naive: ``w_y`` [D], ``beta1``, ``beta2``, ``alpha1``,
        ``alpha2``, ``alpha3``, ``alpha4`` (``W_x = I`` is fixed).
        """
        self._require_data()
        ky, kx = self.kernel_y.kernels, self.kernel_x.kernels
        out: dict[str, torch.Tensor] = {"w_y": self.log_w_y.exp()}
        if self.structure == "advanced":
            out.update(lambda_y=ky[0].lengthscale, sigma_y=ky[1].variance.sqrt(), w_x=self.log_w_x.exp(),
                       lambda_x=kx[0].lengthscale, phi=kx[1].phi, sigma_x=kx[2].variance.sqrt())
        else:
            out.update(beta1=ky[0].precision, beta2=1.0 / ky[1].variance, alpha1=kx[0].variance,
                       alpha2=kx[0].base.precision, alpha3=kx[1].variance, alpha4=1.0 / kx[2].variance)
        return {k: v.detach().clone() for k, v in out.items()}

    def n_hyperparameters(self) -> tuple[int, int]:
        """``(len θ_y, len θ_x)``: trainable hyperparameter counts (latent states excluded).

        advanced: ``θ_y = D + d + 1``, ``θ_x = d + (d+E) + (d+E+1) + 1``; naive: ``D + 2``, ``4``.
        """
        self._require_data()
        theta_y = self.log_w_y.numel() + self.kernel_y.n_hyperparameters()
        theta_x = self.kernel_x.n_hyperparameters()
        if self.structure == "advanced":
            theta_x += self.log_w_x.numel()
        return theta_y, theta_x

    # ------------------------------------------------------------------ prediction

    @torch.no_grad()
    def dynamics(self, x: ArrayLike, u: ArrayLike | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One batched dynamics step ``p(x⁺ | x, u) = N(μ_x, v_x·W_x⁻²)``.

        Args:
            x: [B, d] latent states.
            u: [B, E] controls (``None`` or [B, 0] when E = 0).

        Returns:
            ``(mean [B, d], var [B, d])`` torch tensors; ``mean = x + k_xᵀ K_x⁻¹ Δ`` and
            ``var = v_x / w_x²`` with ``v_x = k_x(x̃, x̃) − k_xᵀ K_x⁻¹ k_x`` including σ_x².
        """
        self._require_fitted()
        x = self._as_matrix(x, "x", self.latent_dim)
        u = self._controls_for(u, x.shape[0])
        x_tilde = torch.cat([x, u], dim=1)
        k = self.kernel_x.cross(x_tilde, self._X_tilde_train)  # [B, N − P]
        mean = x + k @ self._alpha_x
        v = self.kernel_x.diag(x_tilde) - linalg.solve_lower(self._L_x, k.T).square().sum(0)
        return mean, v.clamp_min(0.0)[:, None] * torch.exp(-2.0 * self._log_w_x().detach())

    @torch.no_grad()
    def decode(self, X: ArrayLike) -> tuple[torch.Tensor, torch.Tensor]:
        """Latent map ``p(y | x) = N(μ_y, v_y·W_y⁻²)`` for a batch of latent states.

        Args:
            X: [B, d] latent states.

        Returns:
            ``(mean [B, D], var [B, D])`` torch tensors; the mean includes :attr:`Y_mean`;
            ``v_y = k_y(x, x) − k_yᵀ K_y⁻¹ k_y`` includes the noise σ_y² (β₂⁻¹); constant
            output columns have mean = their training value and var = 0.
        """
        self._require_fitted()
        X = self._as_matrix(X, "X", self.latent_dim)
        k = self.kernel_y.cross(X, self.X.detach())
        mean = self._Y_mean + k @ self._alpha_y
        v = self.kernel_y.diag(X) - linalg.solve_lower(self._L_y, k.T).square().sum(0)
        var = v.clamp_min(0.0)[:, None] * torch.exp(-2.0 * self.log_w_y.detach())
        return mean, var * self._active


    def _dynamics_mean(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        x_tilde = torch.cat([x, u], dim=1)
        return x + self.kernel_x.cross_matmul(x_tilde, self._X_tilde_train, self._alpha_x)

    @torch.no_grad()
    def _decode_mean(self, X: torch.Tensor) -> torch.Tensor:
        """[n, d] -> decoder mean [n, D], in chunks to bound the kernel's memory."""
        chunk = max(1, _DECODE_CHUNK_ELEMENTS // max(1, self.X.shape[0]))
        X_train = self.X.detach()
        parts = [self._Y_mean + self.kernel_y.cross_matmul(X[i:i + chunk], X_train, self._alpha_y)
                 for i in range(0, X.shape[0], chunk)]
        return torch.cat(parts, dim=0) if parts else X.new_empty(0, self._Y_mean.shape[0])

    # ------------------------------------------------------------------ encoding

    def encode(
        self,
        Y: ArrayLike,
        x_prior: ArrayLike | None = None,
        prior_var: float | ArrayLike | None = None,
        use_variance: bool = False,
        n_starts: int = 1,
        max_iter: int = 100,
    ) -> torch.Tensor:
        """Latent states of observations: ``argmin_x ½‖(y − μ_y(x)) W_y‖²/σ_y² [− ln N(x; x_prior, prior_var)]``.

        That is the MAP latent under the observation model ``y ~ N(μ_y(x), σ_y² W_y⁻²)``
        (the GP mean as the latent map, its noise level as the likelihood width), optionally
        with a Gaussian prior, e.g. the dynamics prediction from the previous step. Each row is
        an independent problem, solved jointly by a vectorised BFGS with per-row Armijo
        backtracking from several warm starts (training latents whose observations are nearest
        to ``y`` in the ``W_y``-weighted norm, and ``x_prior``); the best optimum is kept.

        Args:
            Y: [B, D] observations.
            x_prior: optional [B, d] prior means (e.g. the dynamics prediction).
            prior_var: prior variance, a float, [d] or [B, d] (e.g. the dynamics variance);
                default: the per-dimension variance of the training steps Δ.
            use_variance: ``True`` maximises the full GP predictive density ``ln p(y | x)``
                with its ``x``-dependent variance ``v_y(x)`` instead. Not the default: for
                noisy or unseen observations (residual² > D·v_y) that objective *rewards*
                moving away from the training latents, where ``v_y`` grows, and the
                encoding runs off towards the mean pose. (On held-out noisy pendulum
                meshes, D = 60: decode(encode(y)) RMSE 0.052 with it vs 0.011 without.)
            n_starts: warm starts per row from the training data: the latent of the nearest
                training observation in each of the ``n_starts`` nearest training sequences.
                More starts are always used: a least-squares linear encoding of ``y``, the
                best-scoring (by this objective) of the latents of the 8 nearest training
                observations, and ``x_prior`` if given. The best optimum is returned; each
                start costs one more optimisation, and more starts help only for observations
                far from the data.
            max_iter: BFGS iterations.

        Returns:
            [B, d] torch tensor.
        """
        self._require_fitted()
        check_encode_options(use_variance, n_starts, max_iter)
        Y_t = self._as_matrix(Y, "Y", self.observation_dim)
        B = Y_t.shape[0]
        prior = self._encode_prior(x_prior, prior_var, B)
        starts, candidates = self._warm_starts(Y_t, n_starts)  # [B, K, d], [B, k, d]
        k = candidates.shape[1]
        scorer = _EncodeObjective(self, Y_t.repeat_interleave(k, 0), None if prior is None else
                                  (prior[0].repeat_interleave(k, 0), prior[1].repeat_interleave(k, 0)), use_variance)
        with torch.no_grad():
            scored = scorer(candidates.reshape(B * k, self.latent_dim)).reshape(B, k).argmin(dim=1)
        starts = torch.cat([candidates[torch.arange(B, device=self.device), scored][:, None], starts], dim=1)
        if prior is not None:
            starts = torch.cat([prior[0][:, None], starts], dim=1)
        K = starts.shape[1]
        repeated = None if prior is None else (prior[0].repeat_interleave(K, 0), prior[1].repeat_interleave(K, 0))
        objective = _EncodeObjective(self, Y_t.repeat_interleave(K, 0), repeated, use_variance)
        X_all = _batched_bfgs(objective, starts.reshape(B * K, self.latent_dim), max_iter=max_iter)
        with torch.no_grad():
            best = objective(X_all).reshape(B, K).argmin(dim=1)
        return X_all.reshape(B, K, self.latent_dim)[torch.arange(B, device=self.device), best]

    @torch.no_grad()
    def _warm_starts(self, Y: torch.Tensor, n_starts: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(starts [B, K, d], candidates [B, k, d])``: the starts are the linear encoding and the
        training latents whose observations are nearest to each row of ``Y`` (``W_y``-weighted),
        at most one per training sequence so that they are diverse; the candidates are the latents
        of the ``k = _ENCODE_CANDIDATES`` nearest training observations overall, for
        :meth:`encode` to score with its objective (the nearest in ``Y`` is not always the best
        start: a local minimum on ~1 % of held-out meshes)."""
        w = self.log_w_y.detach().exp() * self._active
        dist = torch.cdist((Y - self._Y_mean) * w, self._Yc * w)  # [B, N]
        best_per_seq = torch.stack([dist[:, s:e].argmin(dim=1) + s for s, e in self._bounds()], dim=1)
        seq_dist = dist.gather(1, best_per_seq)  # [B, P]
        K = min(n_starts, seq_dist.shape[1])
        order = seq_dist.topk(K, dim=1, largest=False).indices
        linear = ((Y - self._Y_mean) @ self._linear_encoder)[:, None]  # reaches off-manifold latents
        nearest = dist.topk(min(_ENCODE_CANDIDATES, dist.shape[1]), dim=1, largest=False).indices
        X_train = self.X.detach()
        return torch.cat([linear, X_train[best_per_seq.gather(1, order)]], dim=1), X_train[nearest]

    # ------------------------------------------------------------------ persistence

    def save(self, path: str | os.PathLike) -> None:
        """Write the fitted model to one file, atomically (see :mod:`cgpdm.serialization`)."""
        self._require_fitted()
        from cgpdm import __version__

        tensors = {f"param.{k}": v.detach().cpu() for k, v in self.state_dict().items()}
        tensors.update({f"cache.{k}": getattr(self, f"_{k}").detach().cpu() for k in _CACHE_KEYS})
        tensors.update({"data.Y": self._data.Y.cpu(), "data.U": self._data.U.cpu(),
                        "data.lengths": torch.tensor(self._data.lengths, dtype=torch.int64)})
        config = {"model_class": "CGPDM", "latent_dim": self.latent_dim, "structure": self.structure,
                  "balance": self.balance, "dynamics_noise_floor": self.dynamics_noise_floor,
                  "seed": self.seed, "dtype": str(self.dtype).removeprefix("torch.")}
        history = {"loss_history": [float(v) for v in self.loss_history],
                   "validation_history": [[int(i), float(e)] for i, e in self.validation_history],
                   "n_loss_evaluations": int(self.n_loss_evaluations)}
        write_payload(path, {"library_version": __version__, "config": config, "tensors": tensors,
                             "history": history})

    @classmethod
    def load(cls, path: str | os.PathLike, device: str | torch.device = "cpu") -> CGPDM:
        """Read a model written by :meth:`save`; it predicts bit-identically (cached factors are stored).

        Raises:
            ValueError: corrupt, truncated, foreign or inconsistent file.
        """
        body = read_payload(path)
        found = body["config"].get("model_class", "CGPDM") if isinstance(body["config"], dict) else None
        if found != "CGPDM":
            raise ValueError(f"{str(path)!r} holds a {found!r} model, not a CGPDM")
        try:
            config, tensors = body["config"], body["tensors"]
            dtype = {"float32": torch.float32, "float64": torch.float64}[config["dtype"]]
            model = cls(latent_dim=config["latent_dim"], structure=config["structure"],
                        balance=config["balance"], dynamics_noise_floor=config.get("dynamics_noise_floor"),
                        seed=config["seed"], device=device, dtype=dtype)
            data = TrainingData(Y=tensors["data.Y"].to(model.device), U=tensors["data.U"].to(model.device),
                                 lengths=[int(n) for n in tensors["data.lengths"].tolist()])
            model._initialise(data)
            state = {k.removeprefix("param."): v for k, v in tensors.items() if k.startswith("param.")}
            model.load_state_dict(state, strict=True)
            model._update_noise_floor(model.X.detach()[model._out_idx] - model.X.detach()[model._in_idx],
                                      model._log_w_x().detach())
            expected = model._cache_shapes()
            for key in _CACHE_KEYS:
                cached = tensors[f"cache.{key}"].to(model.device)
                if cached.shape != expected[key]:
                    raise ValueError(f"cached tensor {key!r} has shape {tuple(cached.shape)}")
                setattr(model, f"_{key}", cached)
            history = body["history"]
            model.loss_history = [float(v) for v in history["loss_history"]]
            model.validation_history = [(int(i), float(e)) for i, e in history["validation_history"]]
            model.n_loss_evaluations = int(history["n_loss_evaluations"])
        except ValueError as exc:
            raise ValueError(f"{str(path)!r} is an inconsistent CGPDM model file: {exc}") from exc
        except (KeyError, TypeError, RuntimeError, AttributeError) as exc:
            raise ValueError(f"{str(path)!r} is an inconsistent CGPDM model file: "
                             f"{type(exc).__name__}: {exc}") from exc
        model._fitted = True
        return model


    # ------------------------------------------------------------------ internals: initialisation

    def _initialise(self, data: TrainingData) -> None:
        """Store the data, PCA-initialise X and set up kernels and hyperparameters."""
        self._data = data
        d, E = self.latent_dim, data.U.shape[1]
        in_idx = [t for (s, e) in self._bounds() for t in range(s, e - 1)]
        self._in_idx = torch.tensor(in_idx, dtype=torch.long, device=self.device)
        self._out_idx = self._in_idx + 1
        self._U_in = data.U[self._in_idx]
        self._Y_mean = data.Y.mean(0)
        self._Yc = data.Y - self._Y_mean
        std, self._active = output_scales(self._Yc)
        X = _pca_init(self._Yc, d)
        self.X = nn.Parameter(X)
        w_y = torch.where(self._active, 1.0 / std.clamp_min(torch.finfo(self.dtype).tiny), torch.ones_like(std))
        self.log_w_y = nn.Parameter(torch.log(w_y))
        Delta = X[self._out_idx] - X[self._in_idx]
        X_tilde = torch.cat([X[self._in_idx], self._U_in], dim=1)
        col_std = X_tilde.std(0, unbiased=False)
        col_std = torch.where(col_std > 0, col_std, torch.ones_like(col_std))
        floor = self.dynamics_noise_floor_value or 0.0  # × s at initialisation (1 after whitening); updated
        if self.structure == "advanced":
            # λ = √2·std of each input column: unit lengthscale in the ½ convention per column.
            self.kernel_y = SquaredExponential(d, ard=True, lengthscale=math.sqrt(2.0) * col_std[:d].cpu()) \
                + WhiteNoise(variance=1e-2)
            self.kernel_x = SquaredExponential(d + E, ard=True, lengthscale=math.sqrt(2.0) * col_std.cpu()) \
                + Linear(d + E, ard=True, bias=True, phi=0.3 * torch.cat([1.0 / col_std, col_std.new_ones(1)]).cpu()) \
                + WhiteNoise(variance=floor + 1e-2, floor=floor)
            delta_std = Delta.std(0, unbiased=False).clamp_min(1e-12)
            self.log_w_x = nn.Parameter(torch.log(1.0 / delta_std))
        else:
            delta_var = max(float(Delta.square().mean()), 1e-12)
            mean_sq_norm = max(float(X_tilde.square().sum(1).mean()), 1e-12)
            self.kernel_y = SquaredExponential(d, ard=False, precision=1.0) + WhiteNoise(variance=1e-2)
            self.kernel_x = Scale(SquaredExponential(d + E, ard=False, precision=1.0), variance=delta_var) \
                + Linear(d + E, ard=False, bias=False, variance=0.1 * delta_var / mean_sq_norm) \
                + WhiteNoise(variance=(floor + 1e-2) * delta_var, floor=floor * delta_var)
        if self.dynamics_noise_floor_value is not None:
            self._update_noise_floor(Delta, self._log_w_x().detach())
        self.kernel_y.to(device=self.device, dtype=self.dtype)
        self.kernel_x.to(device=self.device, dtype=self.dtype)

    def _cache_shapes(self) -> dict[str, tuple[int, ...]]:
        N, D = self._data.Y.shape
        M, d, E = self._in_idx.numel(), self.latent_dim, self._data.U.shape[1]
        return {"L_y": (N, N), "alpha_y": (N, D), "L_x": (M, M), "alpha_x": (M, d),
                "Delta_train": (M, d), "X_tilde_train": (M, d + E), "linear_encoder": (D, d)}

    def _update_noise_floor(self, Delta: torch.Tensor, log_w_x: torch.Tensor) -> None:
        """Set the dynamics noise floor ``r·s`` (see ``dynamics_noise_floor``) from the steps
        Δ [N − P, d] and ``ln w_x`` [d]; a no-op without a floor."""
        if self.dynamics_noise_floor_value is None:
            return
        second_moment = (Delta * log_w_x.exp()).square().mean(0).clamp_min(torch.finfo(self.dtype).tiny)
        self.kernel_x.kernels[-1].floor = self.dynamics_noise_floor_value * second_moment.log().mean().exp()

    def _log_w_x(self) -> torch.Tensor:
        if self.structure == "advanced":
            return self.log_w_x
        return torch.zeros(self.latent_dim, dtype=self.dtype, device=self.device)

    @torch.no_grad()
    def _refresh_cache(self) -> None:
        """Factorise K_y, K_x once and cache α = K⁻¹·targets for all predictions."""
        X = self.X.detach()
        self._L_y = linalg.cholesky(self.kernel_y(X), "K_y")
        self._alpha_y = linalg.cholesky_solve(self._L_y, self._Yc)
        X_in = X[self._in_idx]
        self._Delta_train = X[self._out_idx] - X_in
        self._update_noise_floor(self._Delta_train, self._log_w_x().detach())
        self._X_tilde_train = torch.cat([X_in, self._U_in], dim=1)
        self._L_x = linalg.cholesky(self.kernel_x(self._X_tilde_train), "K_x")
        self._alpha_x = linalg.cholesky_solve(self._L_x, self._Delta_train)
        # Least-squares linear map Y_c -> X: one of encode's warm starts.
        self._linear_encoder = torch.linalg.lstsq(self._Yc, X).solution
        self._fitted = True



_CACHE_KEYS = ("L_y", "alpha_y", "L_x", "alpha_x", "Delta_train", "X_tilde_train", "linear_encoder")


def _pca_init(Yc: torch.Tensor, d: int) -> torch.Tensor:
    """First ``d`` principal-component scores of centred ``Yc`` [N, D], scaled so the first has
    unit standard deviation (relative PCA geometry kept); each axis' sign makes its largest-
    magnitude loading positive (deterministic)."""
    scores = Yc @ principal_axes(Yc, d)
    scale = scores[:, 0].std(unbiased=False).clamp_min(torch.finfo(Yc.dtype).tiny)
    return (scores / scale).contiguous()


class _EncodeObjective:
    """Per-row negative log posterior ``−ln p(y_b | x_b) − ln N(x_b; μ_b, Σ_b)`` (constants dropped);
    ``p(y | x)`` is ``N(μ_y(x), σ_y² W_y⁻²)``, or the full predictive with ``v_y(x)`` if ``use_variance``."""

    def __init__(self, model: CGPDM, Y: torch.Tensor, prior: tuple[torch.Tensor, torch.Tensor] | None,
                 use_variance: bool = False):
        self.model = model
        self.use_variance = bool(use_variance)
        active = model._active
        self.w = model.log_w_y.detach().exp()[active]
        self.Yc = (Y - model._Y_mean)[:, active]
        self.alpha = model._alpha_y[:, active]
        self.n_out = int(active.sum())
        self.prior = prior
        self.X_train = model.X.detach()
        x = self.X_train[:1]  # σ_y²: the variance of an observation given a noise-free latent map
        self.noise_var = (model.kernel_y.diag(x) - model.kernel_y.cross(x, x).diagonal())[0]

    def __call__(self, x: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        """x [B', d] (rows ``rows`` of the batch, default all) -> objective [B']."""
        m = self.model
        k = m.kernel_y.cross(x, self.X_train)
        mean = k @ self.alpha
        Yc = self.Yc if rows is None else self.Yc[rows]
        residual = 0.5 * ((Yc - mean) * self.w).square().sum(1)
        if self.use_variance:
            v = (m.kernel_y.diag(x) - linalg.solve_lower(m._L_y, k.T).square().sum(0)).clamp_min(1e-300)
            f = residual / v + 0.5 * self.n_out * torch.log(v)
        else:
            f = residual / self.noise_var
        if self.prior is not None:
            mu, var = self.prior if rows is None else (self.prior[0][rows], self.prior[1][rows])
            f = f + 0.5 * ((x - mu).square() / var).sum(1)
        return f


def _value_and_grad(f: _EncodeObjective, x: torch.Tensor, rows: torch.Tensor | None = None):
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        value = f(x, rows)
        (grad,) = torch.autograd.grad(value.sum(), x)  # rows are independent: ∂Σf/∂x_b = ∇f_b
    return value.detach(), grad


def _batched_bfgs(f: _EncodeObjective, x: torch.Tensor, max_iter: int = 100, gtol: float = 1e-9,
                  ftol: float = 1e-13, max_backtracks: int = 20) -> torch.Tensor:
    """Minimise independent objectives ``f(x)[b]`` over rows ``x[b]`` [B, d] with dense BFGS per row
    (d is small) and per-row Armijo backtracking; all rows are evaluated in one batch. A row stops
    when its gradient is ≤ ``gtol·(1 + |f|)``, its objective changes by ≤ ``ftol·(1 + |f|)``, or
    its line search fails (no decrease representable)."""
    B, d = x.shape
    eye = torch.eye(d, dtype=x.dtype, device=x.device)
    H = eye.repeat(B, 1, 1)
    fx, g = _value_and_grad(f, x)
    first = torch.ones(B, dtype=torch.bool, device=x.device)
    active = g.abs().amax(1) > gtol * (1.0 + fx.abs())
    for _ in range(max_iter):
        if not bool(active.any()):
            break
        rows = active.nonzero().squeeze(1)
        xa, fa, ga, Ha = x[rows], fx[rows], g[rows], H[rows]
        p = -(Ha @ ga[:, :, None]).squeeze(2)
        slope = (p * ga).sum(1)
        uphill = slope >= 0
        p = torch.where(uphill[:, None], -ga, p)
        slope = torch.where(uphill, -(ga * ga).sum(1), slope)
        # First step of a row: at most unit length in latent units (the gradient's scale is arbitrary).
        step = torch.where(first[rows], torch.clamp(1.0 / p.norm(dim=1).clamp_min(1e-300), max=1.0),
                           torch.ones_like(fa))
        accepted = torch.zeros_like(uphill)
        x_new, f_new = xa.clone(), fa.clone()
        for _ in range(max_backtracks):
            todo = (~accepted).nonzero().squeeze(1)
            trial = xa[todo] + step[todo, None] * p[todo]
            with torch.no_grad():
                f_trial = f(trial, rows[todo])
            ok = torch.isfinite(f_trial) & (f_trial <= fa[todo] + 1e-4 * step[todo] * slope[todo])
            x_new[todo[ok]], f_new[todo[ok]] = trial[ok], f_trial[ok]
            accepted[todo[ok]] = True
            if bool(accepted.all()):
                break
            step[todo[~ok]] *= 0.5
        _, g_new = _value_and_grad(f, x_new, rows)
        s, y = x_new - xa, g_new - ga
        sy = (s * y).sum(1)
        good = accepted & (sy > 1e-12 * s.norm(dim=1) * y.norm(dim=1))
        # Nocedal & Wright (6.20): scale H before the first update, then the BFGS update.
        Ha = torch.where((first[rows] & good)[:, None, None],
                         (sy / (y * y).sum(1).clamp_min(1e-300))[:, None, None] * eye, Ha)
        rho = 1.0 / torch.where(good, sy, torch.ones_like(sy))
        left = eye - rho[:, None, None] * s[:, :, None] * y[:, None, :]
        H_upd = left @ Ha @ left.transpose(1, 2) + rho[:, None, None] * s[:, :, None] * s[:, None, :]
        Ha = torch.where(good[:, None, None], H_upd, Ha)
        x[rows], fx[rows], g[rows], H[rows] = x_new, f_new, g_new, Ha
        first[rows] = first[rows] & ~good
        still = accepted & (g_new.abs().amax(1) > gtol * (1.0 + f_new.abs())) & \
            ((fa - f_new).abs() > ftol * (1.0 + fa.abs()))
        active[rows] = still
    return x.detach()
