"""The Controlled Gaussian Process Dynamical Model (symbols: see the :mod:`cgpdm` glossary).

:class:`CGPDM` is a thin ``nn.Module`` over the layers of this package: it checks its inputs
(:mod:`cgpdm.data`), creates its :class:`~cgpdm.parameters.GPDMParameters` from the prepared
training data, minimises :mod:`cgpdm.objective` with :mod:`cgpdm.fitting`, caches a
:class:`~cgpdm.posterior.Posterior` for prediction, encodes with :mod:`cgpdm.inference`, rolls out
with :class:`~cgpdm.rollout.RolloutMixin` and saves/loads through :mod:`cgpdm.persistence`.
"""

from __future__ import annotations

import math
import numbers
import os
from typing import Any, TypeGuard

import numpy as np
import torch
from torch import nn

from cgpdm import inference
from cgpdm.data import TrainingData, ValidationData
from cgpdm.fitting import FitHistory, FitOptions, Problem, optimise
from cgpdm.inference import EncodeObjective, Prior
from cgpdm.kernels import Sum
from cgpdm.objective import balance_value, loss_terms, noise_floor_value
from cgpdm.parameters import (
    STRUCTURES,
    GPDMParameters,
    hyperparameters,
    n_hyperparameters,
)
from cgpdm.persistence import (
    DTYPES,
    check_close,
    check_stored,
    data_tensors,
    read_model_payload,
    read_training_data,
    register_model_class,
    wrap_load_errors,
    write_model,
)
from cgpdm.posterior import (
    CACHE_KEYS,
    Posterior,
    decode,
    decode_mean,
    dynamics,
    dynamics_mean,
)
from cgpdm.presets import Preset
from cgpdm.protocol import LatentDynamicsModel
from cgpdm.rollout import RolloutMixin
from cgpdm.validation import (
    ArrayLike,
    check_device,
    check_dtype,
    check_encode_options,
    check_latent_dim,
    check_seed,
)

__all__ = ["CGPDM", "STRUCTURES"]

_MODEL_CLASS = "CGPDM"


@register_model_class(_MODEL_CLASS)
class CGPDM(RolloutMixin, nn.Module):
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
            ``X`` and ``W_x``, so the bound scales with ``W_x``. The objective stays
            ``L_y + λ·L_x`` (no extra term); only the noise parameterisation changes. It stops
            the dynamics GP from interpolating its training transitions (σ_x → 0). ``None``: no
            bound, the paper's model (with ``balance=1.0`` the paper's exact objective).
            ``"auto"`` (default): :data:`cgpdm.objective.AUTO_NOISE_FLOOR` (``None`` for both).
        seed: seeds the generator used by :meth:`rollout` sampling when no ``seed`` is given.
        device: torch device for all tensors (``"cpu"``, ``"cuda"``, ...).
        dtype: floating dtype of the GP math (float64 recommended).

    After :meth:`fit`: :attr:`history` (:class:`cgpdm.fitting.FitHistory`: ``loss_history`` has
    ``n_iterations + 1`` entries, the objective before the first L-BFGS iteration and after each),
    the trainable parameters (``X`` [N, d], ``log_w_y`` [D], advanced ``log_w_x`` [d],
    ``kernel_y``, ``kernel_x``, created by :class:`~cgpdm.parameters.GPDMParameters` and
    registered here under those names) and the predictive cache :attr:`posterior`.
    """

    X: nn.Parameter
    log_w_y: nn.Parameter
    log_w_x: nn.Parameter
    kernel_y: Sum
    kernel_x: Sum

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
        self.balance: float | str = "auto" if _is_auto(balance) else float(balance)
        self.dynamics_noise_floor: float | str | None = dynamics_noise_floor if dynamics_noise_floor is None \
            or _is_auto(dynamics_noise_floor) else float(dynamics_noise_floor)
        self.seed = check_seed(seed)
        self.device = check_device(device)
        self.dtype = dtype
        self._generator = torch.Generator(device=self.device).manual_seed(self.seed)
        self.history = FitHistory()
        self._data: TrainingData | None = None
        self._posterior: Posterior | None = None
        self._preset: Preset | None = None
        self._fitted = False

    # ------------------------------------------------------------------ properties

    @property
    def posterior(self) -> Posterior:
        """The predictive cache (:class:`~cgpdm.posterior.Posterior`) of the fitted model."""
        if self._posterior is None:
            raise RuntimeError("the model is not fitted yet: call fit(Ys, Us) first")
        return self._posterior

    @property
    def loss_history(self) -> list[float]:
        """The objective before the first L-BFGS iteration and after each (``n_iterations + 1`` values)."""
        return self.history.loss

    @property
    def validation_history(self) -> list[tuple[int, float]]:
        """``(iteration, error)`` per validation check of the last fit."""
        return self.history.validation

    @property
    def n_loss_evaluations(self) -> int:
        """Objective evaluations of the last fit (with gradient; line-search trials included)."""
        return self.history.n_evaluations

    @property
    def n_iterations(self) -> int:
        """Optimiser steps of the last fit: ``len(loss_history) − 1`` (0 before any); each step is
        one L-BFGS iteration unless ``fit(step_iterations=k)`` (then see :attr:`n_lbfgs_iterations`)."""
        return self.history.iterations

    @property
    def n_lbfgs_iterations(self) -> int:
        """L-BFGS iterations of the last fit over all its steps (torch's ``n_iter``)."""
        return self.history.lbfgs_iterations

    @property
    def preset(self) -> Preset | None:
        """The :class:`cgpdm.presets.Preset` of the last fit (``fit(preset=...)``), ``None`` without one."""
        return self._preset

    @property
    def balance_value(self) -> float:
        """The numeric ``λ`` used in ``L_y + λ·L_x`` (the preset's, if the last fit's preset sets one)."""
        if self._preset is not None and self._preset.balance is not None:
            return self._preset.balance
        return balance_value(self.balance, self.data, self.latent_dim)

    @property
    def dynamics_noise_floor_value(self) -> float | None:
        """The numeric ``r`` of ``dynamics_noise_floor`` (``"auto"``: ``None`` for both structures)."""
        return noise_floor_value(self.dynamics_noise_floor, self.structure)

    @property
    def noise_floor(self) -> float | None:
        """:attr:`dynamics_noise_floor_value` (the name of :class:`~cgpdm.parameters.ParameterSet`)."""
        return self.dynamics_noise_floor_value

    def _adopt(self, params: GPDMParameters) -> None:
        """Register the parameters and kernels of ``params`` on this module under their names."""
        for name, parameter in params.named_parameters(recurse=False):
            self.register_parameter(name, parameter)
        for name, module in params.named_children():
            self.add_module(name, module)

    def _latents(self) -> torch.Tensor:
        return self.X

    def _training_steps(self) -> torch.Tensor:
        return self.posterior.Delta_train

    # ------------------------------------------------------------------ fitting

    def fit(self, Ys: Any, Us: Any = None, **options: Any) -> CGPDM:
        """Initialise ``X`` by PCA and minimise ``L_y + λ·L_x`` with L-BFGS (strong Wolfe).

        Args:
            Ys: ``P`` observation sequences, each [N_p, D] (N_p ≥ 2; lengths may differ).
            Us: ``P`` control sequences, each [N_p − 1, E] or [N_p, E] (last row unused);
                ``None`` for plain GPDM (E = 0).
            **options: the keyword options of :class:`cgpdm.fitting.FitOptions` (``max_iter``,
                ``tol``, ``validation``, ``validation_every``, ``validation_metric``, ``patience``,
                ``callback``, ``progress``, ``history_size``, ``optimise_latents``,
                ``latent_warmup``, ``lr``, ``step_iterations``, ``max_eval``, ``tolerance_grad``,
                ``tolerance_change``, ``preset``); TypeError for any other.
                ``preset="reference"`` reproduces the authors' public training code
                (:data:`cgpdm.presets.REFERENCE`: its initialisation, noise floors, ``λ = 1`` and
                L-BFGS schedule; the options given with it override its optimiser options);
                ValueError for an unknown name, or a preset that does not fit the model
                (``"reference"``: advanced structure, no ``dynamics_noise_floor``).

        Returns:
            ``self``; :attr:`loss_history` then has :attr:`n_iterations` + 1 entries.

        A fit that raises (bad input, a ``callback`` that raises, an interrupt) leaves the model
        as it was before the call: its previous fit (or none) with its parameters and history.
        """
        opts = FitOptions.from_kwargs(options)
        data = self.prepare_training_data(Ys, Us)
        val = self._prepare_validation(opts.validation, data)
        before = self._snapshot()
        try:
            self._fit_prepared(data, val, opts)
        except BaseException:
            self._restore(before)
            raise
        return self

    def _check_preset(self, preset: Preset | None) -> None:
        """ValueError if ``preset`` cannot apply to this model."""
        if preset is None:
            return
        if self.structure not in preset.structures:
            raise ValueError(f"preset {preset.name!r} applies to structure(s) {list(preset.structures)}, "
                             f"not {self.structure!r}")
        if preset.noise_std_floors is not None and self.noise_floor is not None:
            raise ValueError(f"preset {preset.name!r} sets absolute noise floors: construct the model with "
                             f"dynamics_noise_floor=None (or 'auto'), not {self.dynamics_noise_floor!r}")

    def _make_parameters(self, data: TrainingData, preset: Preset | None) -> GPDMParameters:
        if preset is None:
            return GPDMParameters(data, self.latent_dim, self.structure, self.noise_floor)
        return GPDMParameters(data, self.latent_dim, self.structure, self.noise_floor, init=preset.init,
                              noise_floors=preset.noise_floors)

    def _fit_prepared(self, data: TrainingData, val: ValidationData, opts: FitOptions) -> None:
        preset = opts.resolved_preset
        self._check_preset(preset)
        self._data = data
        self._preset = preset
        self._adopt(self._make_parameters(data, preset))
        self.history = FitHistory()
        self._refresh_cache()
        if opts.max_iter > 0:
            try:
                optimise(self._problem(opts, val), opts, self.history, opts.frozen_iterations(self.structure),
                         desc=f"CGPDM fit ({self.structure})")
            finally:
                self.X.requires_grad_(True)
        self._refresh_cache()

    def _snapshot(self) -> dict[str, Any]:
        """The attributes a fit replaces (a fit registers new parameter objects and never changes
        the previous ones in place, so shallow copies of the registries suffice)."""
        state = dict(self.__dict__)
        for registry in ("_parameters", "_buffers", "_modules"):
            state[registry] = dict(state[registry])
        return state

    def _restore(self, state: dict[str, Any]) -> None:
        for registry in ("_parameters", "_buffers", "_modules"):
            current = self.__dict__[registry]
            current.clear()
            current.update(state[registry])
        self.__dict__.update({k: v for k, v in state.items() if k not in ("_parameters", "_buffers", "_modules")})
        for name in set(self.__dict__) - set(state):
            del self.__dict__[name]

    def _problem(self, opts: FitOptions, val: ValidationData) -> Problem:
        """The fit as :func:`cgpdm.fitting.optimise` sees it."""
        callback, metric = opts.callback, opts.validation_metric
        return Problem(module=self, latents=self.X, loss=self.loss, refresh=self._refresh_cache,
                       validation_error=None if val is None else lambda: self._validation_error(val, metric),
                       callback=None if callback is None else lambda iteration: callback(iteration, self))

    def _refresh_cache(self) -> None:
        """Factorise K_y, K_x once and cache the predictive factors."""
        self._posterior = Posterior.compute(self, self.data)
        self._fitted = True

    def loss_terms(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(L_y, L_x)`` at the current parameters, exactly the paper's equations (no balance):

        ``L_y = D/2·ln|K_y| + ½·tr(K_y⁻¹ Y W_y² Yᵀ) − N·ln|W_y|`` (Y centred by :attr:`Y_mean`),
        ``L_x = d/2·ln|K_x| + ½·tr(K_x⁻¹ Δ W_x² Δᵀ) − (N − P)·ln|W_x|``.

        The authors' public code subtracts ``2N·Σ ln w`` instead of ``N·ln|W| = N·Σ ln w``;
        this follows the equations. Constant output columns are excluded (``D`` counts the
        others). Differentiable w.r.t. ``X`` and all raw hyperparameters.
        """
        return loss_terms(self, self.data)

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
        return hyperparameters(self)

    def n_hyperparameters(self) -> tuple[int, int]:
        """``(len θ_y, len θ_x)``: trainable hyperparameter counts (latent states excluded).

        advanced: ``θ_y = D + d + 1``, ``θ_x = d + (d+E) + (d+E+1) + 1``; naive: ``D + 2``, ``4``.
        """
        self._require_data()
        return n_hyperparameters(self)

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
        self._require_fitted()
        x_t = self._as_matrix(x, "x", self.latent_dim)
        return dynamics(self, self.posterior, x_t, self._controls_for(u, x_t.shape[0]))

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
        return decode(self, self.data, self.posterior, self._as_matrix(X, "X", self.latent_dim))

    def _dynamics_mean(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return dynamics_mean(self, self.posterior, x, u)

    def _decode_mean(self, X: torch.Tensor) -> torch.Tensor:
        return decode_mean(self, self.data, self.posterior, X)

    # ------------------------------------------------------------------ encoding

    def encode(self, Y: ArrayLike, x_prior: ArrayLike | None = None, prior_var: float | ArrayLike | None = None,
               use_variance: bool = False, n_starts: int = 1, max_iter: int = 100) -> torch.Tensor:
        """Latent states of observations: ``argmin_x ½‖(y − μ_y(x)) W_y‖²/σ_y² [− ln N(x; x_prior, prior_var)]``.

        That is the MAP latent under the observation model ``y ~ N(μ_y(x), σ_y² W_y⁻²)``
        (the GP mean as the latent map, its noise level as the likelihood width), optionally
        with a Gaussian prior, e.g. the dynamics prediction from the previous step. Each row is
        an independent problem, solved jointly by a vectorised BFGS with per-row Armijo
        backtracking from several warm starts; the best optimum is kept.

        Args:
            Y: [B, D] observations.
            x_prior: optional [B, d] prior means (e.g. the dynamics prediction).
            prior_var: prior variance, a float, [d] or [B, d] (e.g. the dynamics variance);
                default: the per-dimension variance of the training steps Δ.
            use_variance: ``True`` maximises the full GP predictive density ``ln p(y | x)``
                with its ``x``-dependent variance ``v_y(x)`` instead. For observations far from
                the training data (residual² > D·v_y) that objective rewards moving away from
                the training latents, where ``v_y`` grows.
            n_starts: warm starts per row from the training data: the latent of the nearest
                training observation (``W_y``-weighted) in each of the ``n_starts`` nearest
                training sequences. Always added: a least-squares linear encoding of ``y``, the
                best-scoring (by this objective) of the latents of the
                :data:`cgpdm.inference.ENCODE_CANDIDATES` nearest training observations, and
                ``x_prior`` if given. Each start costs one more optimisation.
            max_iter: BFGS iterations.

        Returns:
            [B, d] torch tensor.
        """
        self._require_fitted()
        check_encode_options(use_variance, n_starts, max_iter)
        Y_t = self._as_matrix(Y, "Y", self.observation_dim)
        prior = self._encode_prior(x_prior, prior_var, Y_t.shape[0])
        return inference.encode(self, self.data, self.posterior, Y_t, prior, use_variance, n_starts, max_iter)

    # ------------------------------------------------------------------ persistence

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the fitted model to one file, atomically (see :mod:`cgpdm.serialization`)."""
        self._require_fitted()
        tensors = {f"param.{k}": v.detach().cpu() for k, v in self.state_dict().items()}
        tensors.update({f"cache.{k}": v.detach().cpu() for k, v in self.posterior.tensors().items()})
        tensors.update(data_tensors(self.data))
        config = {"model_class": _MODEL_CLASS, "latent_dim": self.latent_dim, "structure": self.structure,
                  "balance": self.balance, "dynamics_noise_floor": self.dynamics_noise_floor,
                  "seed": self.seed, "dtype": str(self.dtype).removeprefix("torch.")}
        if self._preset is not None:
            config["preset"] = self._preset.model_config()
        history = {"loss_history": [float(v) for v in self.loss_history],
                   "validation_history": [[int(i), float(e)] for i, e in self.validation_history],
                   "n_loss_evaluations": int(self.n_loss_evaluations),
                   "n_lbfgs_iterations": int(self.history.lbfgs_iterations)}
        write_model(path, config, tensors, history)

    @classmethod
    def load(cls, path: str | os.PathLike[str], device: str | torch.device = "cpu") -> CGPDM:
        """Read a model written by :meth:`save`; it predicts bit-identically (the cache is stored).

        The file is checked against itself: the training data as :meth:`fit` would, every
        parameter and cached tensor finite and of the right shape and dtype, and the cache equal
        to one recomputed from the parameters (to :data:`cgpdm.persistence.CACHE_RTOL`).

        Raises:
            ValueError: corrupt, truncated, foreign or inconsistent file.
        """
        device = check_device(device)  # a bad argument is not a bad file
        body = read_model_payload(path, _MODEL_CLASS)
        with wrap_load_errors(path, _MODEL_CLASS):
            model = cls._from_payload(body["config"], body["tensors"], body["history"], device)
        model._fitted = True
        return model

    @classmethod
    def _from_payload(cls, config: dict[str, Any], tensors: dict[str, torch.Tensor], history: dict[str, Any],
                      device: torch.device) -> CGPDM:
        model = cls(latent_dim=config["latent_dim"], structure=config["structure"], balance=config["balance"],
                    dynamics_noise_floor=config.get("dynamics_noise_floor"), seed=config["seed"], device=device,
                    dtype=DTYPES[config["dtype"]])
        data = read_training_data(model, tensors)
        model._data = data
        preset = config.get("preset")
        model._preset = None if preset is None else Preset.from_model_config(preset)
        model._check_preset(model._preset)
        model._adopt(model._make_parameters(data, model._preset))
        state = {k.removeprefix("param."): v for k, v in tensors.items() if k.startswith("param.")}
        for key, value in state.items():
            check_stored(value, f"parameter {key!r}", model.dtype)
        model.load_state_dict(state, strict=True)
        stored = stored_cache(tensors, Posterior.shapes(data, model.latent_dim), model.device, model.dtype)
        model._refresh_cache()  # from the stored parameters
        check_cache(stored, model.posterior.tensors(), data, model.dtype)
        model._posterior = Posterior(**stored)
        model.history = stored_history(history)
        return model


def _EncodeObjective(model: CGPDM, Y: torch.Tensor, prior: Prior, use_variance: bool = False) -> EncodeObjective:
    """:class:`cgpdm.inference.EncodeObjective` of a fitted model (the historical name)."""
    return EncodeObjective(model, model.data, model.posterior, Y, prior, use_variance)


def stored_history(history: dict[str, Any]) -> FitHistory:
    """The :class:`~cgpdm.fitting.FitHistory` of a model file's ``history`` part."""
    loss = [float(v) for v in history["loss_history"]]
    return FitHistory(loss=loss, validation=[(int(i), float(e)) for i, e in history["validation_history"]],
                      n_evaluations=int(history["n_loss_evaluations"]),
                      lbfgs_iterations=int(history.get("n_lbfgs_iterations", max(len(loss) - 1, 0))))


def stored_cache(tensors: dict[str, torch.Tensor], shapes: dict[str, tuple[int, ...]], device: torch.device,
                 dtype: torch.dtype, keys: tuple[str, ...] = CACHE_KEYS) -> dict[str, torch.Tensor]:
    """The file's cached factors ``keys``, each of the expected shape, dtype and finite."""
    stored = {}
    for key in keys:
        cached = tensors[f"cache.{key}"].to(device)
        if cached.shape != shapes[key]:
            raise ValueError(f"cached tensor {key!r} has shape {tuple(cached.shape)}, expected {shapes[key]}")
        stored[key] = check_stored(cached, f"cached tensor {key!r}", dtype)
    return stored


def check_cache(stored: dict[str, torch.Tensor], recomputed: dict[str, torch.Tensor], data: TrainingData,
                dtype: torch.dtype, keys: tuple[str, ...] = CACHE_KEYS) -> None:
    """The stored factors ``keys`` equal those recomputed from the stored parameters (to ``CACHE_RTOL``)."""
    for key in keys:
        if key == "linear_encoder":
            # A least-squares solution is not unique when Y is rank-deficient (N < D, constant
            # columns): compare what it computes on the training data, which is unique.
            check_close(data.Yc @ stored[key], data.Yc @ recomputed[key], f"cached tensor {key!r}", dtype)
        else:
            check_close(stored[key], recomputed[key], f"cached tensor {key!r}", dtype)


def _is_auto(value: object) -> bool:
    return isinstance(value, str) and value == "auto"


def _is_real(value: object) -> TypeGuard[float]:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


_CONTRACT: type[LatentDynamicsModel] = CGPDM  # checked by mypy: CGPDM satisfies the model contract
