"""The Controlled Gaussian Process Dynamical Model (symbols: see the :mod:`cgpdm` glossary).

:class:`CGPDM` is a thin ``nn.Module`` that holds the parameters and composes the parts, each in
its own module (the way GPyTorch keeps model, likelihood, marginal likelihood and optimiser apart):

* :mod:`cgpdm.objective`: parameterisation (PCA latents, kernels) and ``L_y``, ``L_x``;
* :mod:`cgpdm.fitting`: the L-BFGS loop, cached closure, validation and early stopping;
* :mod:`cgpdm.prediction`: the predictive cache, ``dynamics``, ``decode``, ``predict``, ``rollout``;
* :mod:`cgpdm.inference`: ``encode`` (batched BFGS);
* :mod:`cgpdm.persistence`: ``save``/``load``;
* :mod:`cgpdm.validation`: the input checks shared with :class:`cgpdm.baselines.PCALinear`.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from cgpdm import fitting, inference, objective, persistence, prediction
from cgpdm.inference import EncodeObjective as _EncodeObjective  # noqa: F401  (historical name)
from cgpdm.objective import AUTO_NOISE_FLOOR
from cgpdm.prediction import RolloutMixin
from cgpdm.validation import (ArrayLike, ModelInputs, TrainingData, check_device, check_dtype, check_latent_dim,
                              check_seed)

__all__ = ["CGPDM", "STRUCTURES"]

STRUCTURES = ("naive", "advanced")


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
            ``balance=1.0`` the paper's exact objective. ``"auto"`` (default): ``None`` for both
            structures. Evidence on the drag-damped PyBullet cloth (``scripts/study_balance.py
            --cloth``, R = 90°, P = 10 × 101, 2 training sets, 150 L-BFGS iterations, final
            open-loop mean node distance, PCA + linear 0.205 m; ``docs/defaults_study.csv``):
            advanced, joint latents: 0.122 m without, 0.232 (r = 0.3), 0.214 (r = 1); fixed
            latents 0.134 / 0.136 / 0.150; naive, fixed latents: 0.154 without, 0.209 (r = 0.3),
            0.195 (r = 1); joint 0.342 / 0.275 / 0.266. D = 60 pendulum (learning-test protocol,
            3 training sets, fixed latents), naive CGPDM / PCA + linear RMSE: 0.16–0.21 without,
            0.30–0.32 with r = 0.3. (On the earlier undamped cloth r = 0.3 had helped naive with
            joint latents, 0.565 → 0.373 m; that cloth is gone.) The floor stays available for
            data where the dynamics GP interpolates its training transitions.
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
        if not isinstance(structure, str) or structure not in STRUCTURES:
            raise ValueError(f"structure must be one of {STRUCTURES}, got {structure!r}")
        if not _is_auto(balance) and not (_is_real(balance) and math.isfinite(balance) and balance > 0):
            raise ValueError(f"balance must be 'auto' or a positive finite float, got {balance!r}")
        if dynamics_noise_floor is not None and not _is_auto(dynamics_noise_floor) and (
            not _is_real(dynamics_noise_floor) or not math.isfinite(dynamics_noise_floor) or dynamics_noise_floor < 0
        ):
            raise ValueError(f"dynamics_noise_floor must be None, 'auto' or a non-negative finite float, "
                             f"got {dynamics_noise_floor!r}")
        check_dtype(dtype)
        self.latent_dim = int(latent_dim)
        self.structure = structure
        self.balance = "auto" if _is_auto(balance) else float(balance)
        self.dynamics_noise_floor = dynamics_noise_floor if dynamics_noise_floor is None \
            or _is_auto(dynamics_noise_floor) else float(dynamics_noise_floor)
        self.seed = check_seed(seed)
        self.device = check_device(device)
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
        """The numeric ``r`` of ``dynamics_noise_floor`` (``"auto"``: ``None`` for both structures)."""
        if self.dynamics_noise_floor == "auto":
            return AUTO_NOISE_FLOOR[self.structure]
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
                iterations, default λ = D/d, no floor, mean over training sets): drag-damped
                PyBullet cloth R = 90°, P = 10 × 101, mean node distance, PCA + linear 0.205 m
                (2 sets, ``docs/defaults_study.csv``): naive 0.342 m jointly → 0.154 m fixed;
                advanced 0.122 jointly → 0.134 fixed. Lifted pendulum D = 192 (2 sets, PCA +
                linear 0.034 m): naive 0.108 → 0.016; advanced 0.0079 → 0.0056. D = 60 pendulum
                (learning-test protocol, 5 sets, 100 iterations, RMSE, PCA + linear 0.075):
                advanced 0.035 → 0.0088. Advanced keeps joint optimisation, the paper's and the
                best on cloth.
            latent_warmup: the first ``latent_warmup`` of the ``max_iter`` iterations keep ``X``
                fixed (hyperparameters only); then L-BFGS restarts (fresh memory) over all
                parameters (also when the warm-up converges early). Ignored with
                ``optimise_latents=False``; ``0``: no warm-up. On cloth it lands between
                the two (advanced, r = 1, 50 of 150, 2 sets: 0.178 m vs 0.164 fixed, 0.242 joint).

        Returns:
            ``self``.
        """
        return fitting.fit(self, Ys, Us, max_iter=max_iter, tol=tol, validation=validation,
                           validation_every=validation_every, validation_metric=validation_metric, patience=patience,
                           callback=callback, progress=progress, history_size=history_size,
                           optimise_latents=optimise_latents, latent_warmup=latent_warmup)

    def loss_terms(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(L_y, L_x)`` at the current parameters, exactly the paper's equations (no balance):

        ``L_y = D/2·ln|K_y| + ½·tr(K_y⁻¹ Y W_y² Yᵀ) − N·ln|W_y|`` (Y centred by :attr:`Y_mean`),
        ``L_x = d/2·ln|K_x| + ½·tr(K_x⁻¹ Δ W_x² Δᵀ) − (N − P)·ln|W_x|``.

        The authors' public code subtracts ``2N·Σ ln w`` instead of ``N·ln|W| = N·Σ ln w``;
        this follows the equations. Constant output columns are excluded (``D`` counts the
        others). Differentiable w.r.t. ``X`` and all raw hyperparameters.
        """
        return objective.loss_terms(self)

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
        return objective.hyperparameters(self)

    def n_hyperparameters(self) -> tuple[int, int]:
        """``(len θ_y, len θ_x)``: trainable hyperparameter counts (latent states excluded).

        advanced: ``θ_y = D + d + 1``, ``θ_x = d + (d+E) + (d+E+1) + 1``; naive: ``D + 2``, ``4``.
        """
        return objective.n_hyperparameters(self)

    # ------------------------------------------------------------------ prediction

    def dynamics(self, x: ArrayLike, u: ArrayLike | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One batched dynamics step ``p(x⁺ | x, u) = N(μ_x, v_x·W_x⁻²)``.

        Args:
            x: [B, d] latent states.
            u: [B, E] controls (``None`` or [B, 0] when E = 0).

        Returns:
            ``(mean [B, d], var [B, d])`` torch tensors; ``mean = x + k_xᵀ K_x⁻¹ Δ`` and
            ``var = v_x / w_x²`` with ``v_x = k_x(x̃, x̃) − k_xᵀ K_x⁻¹ k_x`` including σ_x².
        """
        return prediction.dynamics(self, x, u)

    def decode(self, X: ArrayLike) -> tuple[torch.Tensor, torch.Tensor]:
        """Latent map ``p(y | x) = N(μ_y, v_y·W_y⁻²)`` for a batch of latent states.

        Args:
            X: [B, d] latent states.

        Returns:
            ``(mean [B, D], var [B, D])`` torch tensors; the mean includes :attr:`Y_mean`;
            ``v_y = k_y(x, x) − k_yᵀ K_y⁻¹ k_y`` includes the noise σ_y² (β₂⁻¹); constant
            output columns have mean = their training value and var = 0.
        """
        return prediction.decode(self, X)


    def _dynamics_mean(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return prediction.dynamics_mean(self, x, u)

    def _decode_mean(self, X: torch.Tensor) -> torch.Tensor:
        return prediction.decode_mean(self, X)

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
        return inference.encode(self, Y, x_prior, prior_var, use_variance, n_starts, max_iter)

    # ------------------------------------------------------------------ persistence

    def save(self, path: str | os.PathLike) -> None:
        """Write the fitted model to one file, atomically (see :mod:`cgpdm.serialization`)."""
        persistence.save_cgpdm(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike, device: str | torch.device = "cpu") -> CGPDM:
        """Read a model written by :meth:`save`; it predicts bit-identically (cached factors are stored).

        Raises:
            ValueError: corrupt, truncated, foreign or inconsistent file.
        """
        return persistence.load_cgpdm(cls, path, device)

    # ------------------------------------------------------------------ internals (delegates)

    def _initialise(self, data: TrainingData) -> None:
        """Store the data, PCA-initialise X and set up kernels and hyperparameters."""
        objective.initialise(self, data)

    def _update_noise_floor(self, Delta: torch.Tensor, log_w_x: torch.Tensor) -> None:
        objective.update_noise_floor(self, Delta, log_w_x)

    def _log_w_x(self) -> torch.Tensor:
        return objective.log_w_x(self)

    def _cache_shapes(self) -> dict[str, tuple[int, ...]]:
        return prediction.cache_shapes(self)

    def _refresh_cache(self) -> None:
        """Factorise K_y, K_x once and cache α = K⁻¹·targets for all predictions."""
        prediction.refresh_cache(self)


def _is_auto(value: object) -> bool:
    return isinstance(value, str) and value == "auto"


def _is_real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))
