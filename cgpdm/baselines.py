"""Yardstick models with the :class:`cgpdm.CGPDM` API, so studies, surrogates and agents can swap
them in (``from cgpdm import PCALinear`` or ``cgpdm.baselines.PCALinear``).

:class:`PCALinear`: principal component analysis to ``d`` latent dimensions and least-squares
linear latent dynamics ``x_{t+1} − x_t = A x_t + B u_t + c``, fit in closed form.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from cgpdm.data import TrainingData
from cgpdm.fitting import FitOptions
from cgpdm.pca import principal_axes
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

__all__ = ["PCALinear"]

_MODEL_CLASS = "PCALinear"
_PARAMETER_KEYS = ("Y_mean", "components", "X", "coef", "dynamics_var", "observation_var")


@register_model_class(_MODEL_CLASS)
class PCALinear(RolloutMixin):
    """PCA + least-squares linear dynamics, the same API as :class:`cgpdm.CGPDM`.

    Model (symbols as in the :mod:`cgpdm` glossary; ``V`` [D, d] the first ``d`` principal axes
    of the centred training data, orthonormal, sign as :func:`cgpdm.pca.principal_axes`):

    * latents ``x = Vᵀ (y − Y_mean)`` (the PCA scores, unscaled), decoding ``y = Y_mean + V x``;
    * dynamics ``x_{t+1} = x_t + Cᵀ [x_t; u_t; 1]`` with ``C = [A B c]ᵀ`` [d + E + 1, d] the
      least-squares fit of the training steps Δ (never across sequences; minimum-norm after
      equilibrating the input columns if they are rank-deficient, see ``_least_squares``);
    * ``dynamics`` variance: the residual variance of that regression per latent dimension,
      ``mean_t (Δ_t − Cᵀ x̃_t)²`` [d] (maximum-likelihood, no degrees-of-freedom correction),
      the same for every input;
    * ``decode`` variance: the PCA reconstruction residual per output, ``mean_t (y_t − Y_mean −
      V x_t)²`` [D], the same for every latent state; constant output columns (as in CGPDM)
      have zero loadings, mean = their training mean and variance 0.

    Args:
        latent_dim: ``d``, the number of principal components.
        seed: seeds the generator used by :meth:`rollout` sampling when no ``seed`` is given.
        device: torch device for all tensors.
        dtype: floating dtype (float64 recommended).
    """

    def __init__(self, latent_dim: int = 3, seed: int = 0, device: str | torch.device = "cpu",
                 dtype: torch.dtype = torch.float64) -> None:
        self.latent_dim = check_latent_dim(latent_dim)
        self.seed = check_seed(seed)
        self.device = check_device(device)
        self.dtype = check_dtype(dtype)
        self._generator = torch.Generator(device=self.device).manual_seed(self.seed)
        self.loss_history: list[float] = []  # no iterative fit: kept empty for API parity
        self.validation_history: list[tuple[int, float]] = []
        self.n_loss_evaluations = 0
        self._data: TrainingData | None = None
        self._fitted = False

    @property
    def n_iterations(self) -> int:
        """0: the fit is closed-form (API parity with :attr:`cgpdm.CGPDM.n_iterations`)."""
        return 0

    @property
    def Y_mean(self) -> np.ndarray:
        """[D] training mean (numpy), the offset of the decoding ``y = Y_mean + V x``."""
        self._require_data()
        return self._Y_mean.cpu().numpy()

    def _latents(self) -> torch.Tensor:
        return self.X

    def _training_steps(self) -> torch.Tensor:
        return self._Delta_train

    # ------------------------------------------------------------------ fitting

    def fit(self, Ys: Any, Us: Any = None, **options: Any) -> PCALinear:
        """Fit in closed form on ``P`` sequences: Ys [N_p, D], Us [N_p − 1, E] or [N_p, E] (last
        row unused), ``None`` for E = 0 — exactly the data :meth:`cgpdm.CGPDM.fit` takes.

        ``options`` are those of :class:`cgpdm.fitting.FitOptions`, validated the same way
        (TypeError for an unknown one), so the two models swap in for each other; only
        ``validation`` and ``validation_metric`` act here: with ``validation=(Ys_val, Us_val)``
        the open-loop error of the fitted model is recorded once in :attr:`validation_history`
        as ``(0, error)``. The optimiser options have no effect (nothing is iterated;
        ``callback`` is never called).

        Returns:
            ``self``.
        """
        opts = FitOptions.from_kwargs(options)
        if opts.preset is not None:
            raise ValueError(f"PCALinear.fit takes no preset (got {opts.preset!r}): it is fitted in closed form")
        data = self.prepare_training_data(Ys, Us)
        val = self._prepare_validation(opts.validation, data)
        self._fit_closed_form(data)
        self.validation_history = [] if val is None else [(0, self._validation_error(val, opts.validation_metric))]
        return self

    @torch.no_grad()
    def _fit_closed_form(self, data: TrainingData) -> None:
        """PCA of the training data, then the least-squares dynamics and both residual variances."""
        self._data = data
        Yc = data.Yc * data.active  # constant columns carry no signal: exactly zero loadings
        V = principal_axes(Yc, self.latent_dim)
        X = Yc @ V
        inputs, Delta = self._regression(X)
        coef = _least_squares(inputs, Delta)
        self._set_parameters(Y_mean=data.Y_mean, components=V, X=X, coef=coef,
                             dynamics_var=(Delta - inputs @ coef).square().mean(0),
                             observation_var=(Yc - X @ V.T).square().mean(0))

    def _regression(self, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``([x_t; u_t; 1] [N − P, d + E + 1], Δ [N − P, d])`` of latent trajectories X [N, d]."""
        data = self.data
        X_in = X[data.in_idx]
        ones = X.new_ones(X_in.shape[0], 1)
        return torch.cat([X_in, data.U_in, ones], dim=1), X[data.out_idx] - X_in

    def _set_parameters(self, **tensors: torch.Tensor) -> None:
        self._Y_mean = tensors["Y_mean"]
        self._components = tensors["components"]
        self.X = tensors["X"]
        self._coef = tensors["coef"]
        self._dynamics_var = tensors["dynamics_var"]
        self._observation_var = tensors["observation_var"]
        self._Delta_train = self.X[self.data.out_idx] - self.X[self.data.in_idx]
        self._fitted = True

    # ------------------------------------------------------------------ prediction

    @property
    def coefficients(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(A [d, d], B [d, E], c [d])`` of ``x_{t+1} − x_t = A x_t + B u_t + c`` (numpy)."""
        self._require_fitted()
        C = self._coef.cpu().numpy()
        d = self.latent_dim
        return C[:d].T.copy(), C[d:-1].T.copy(), C[-1].copy()

    @property
    def components(self) -> np.ndarray:
        """``V`` [D, d]: the principal axes (orthonormal columns), numpy."""
        self._require_fitted()
        return self._components.cpu().numpy()

    @torch.no_grad()
    def dynamics(self, x: ArrayLike, u: ArrayLike | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One batched step: x [B, d], u [B, E] (``None`` when E = 0) -> ``(mean [B, d], var [B, d])``
        torch; ``mean = x + A x + B u + c``, ``var`` the regression's residual variance."""
        self._require_fitted()
        x = self._as_matrix(x, "x", self.latent_dim)
        u = self._controls_for(u, x.shape[0])
        return self._dynamics_mean(x, u), self._dynamics_var.expand(x.shape[0], -1).clone()

    def _dynamics_mean(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return x + torch.cat([x, u, x.new_ones(x.shape[0], 1)], dim=1) @ self._coef

    @torch.no_grad()
    def decode(self, X: ArrayLike) -> tuple[torch.Tensor, torch.Tensor]:
        """Latents X [B, d] -> ``(mean [B, D], var [B, D])`` torch; ``mean = Y_mean + V x``,
        ``var`` the per-output PCA reconstruction residual (0 on constant columns)."""
        self._require_fitted()
        X = self._as_matrix(X, "X", self.latent_dim)
        return self._decode_mean(X), self._observation_var.expand(X.shape[0], -1).clone()

    def _decode_mean(self, X: torch.Tensor) -> torch.Tensor:
        return self._Y_mean + X @ self._components.T

    @torch.no_grad()
    def encode(self, Y: ArrayLike, x_prior: ArrayLike | None = None, prior_var: float | ArrayLike | None = None,
               use_variance: bool = False, n_starts: int = 1, max_iter: int = 100) -> torch.Tensor:
        """Latents of observations Y [B, D] -> [B, d] torch, in closed form.

        Without a prior: the least-squares projection ``x = Vᵀ (y − Y_mean)``. With ``x_prior``
        [B, d] and ``prior_var`` (a float, [d] or [B, d]; default: the per-dimension variance of
        the training steps Δ): the posterior mean under ``y ~ N(Y_mean + V x, σ² I)``, with ``σ²``
        the mean reconstruction residual over the varying outputs, and ``x ~ N(x_prior,
        prior_var)``: ``x = (v·Vᵀ(y − Y_mean) + σ²·x_prior) / (v + σ²)`` per dimension (V is
        orthonormal). ``use_variance``, ``n_starts`` and ``max_iter`` (CGPDM's solver options)
        are validated as there and otherwise unused: there is nothing to iterate.
        """
        self._require_fitted()
        check_encode_options(use_variance, n_starts, max_iter)
        Y_t = self._as_matrix(Y, "Y", self.observation_dim)
        prior = self._encode_prior(x_prior, prior_var, Y_t.shape[0])
        x = (Y_t - self._Y_mean) @ self._components
        if prior is None:
            return x
        mu, var = prior
        noise = self._observation_var[self.data.active].mean()
        return (var * x + noise * mu) / (var + noise)

    # ------------------------------------------------------------------ persistence

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the fitted model to one file, atomically (see :mod:`cgpdm.serialization`)."""
        self._require_fitted()
        tensors = {f"param.{k}": getattr(self, "X" if k == "X" else f"_{k}").detach().cpu()
                   for k in _PARAMETER_KEYS}
        tensors.update(data_tensors(self.data))
        config = {"model_class": _MODEL_CLASS, "latent_dim": self.latent_dim, "seed": self.seed,
                  "dtype": str(self.dtype).removeprefix("torch.")}
        history = {"validation_history": [[int(i), float(e)] for i, e in self.validation_history]}
        write_model(path, config, tensors, history)

    @classmethod
    def load(cls, path: str | os.PathLike[str], device: str | torch.device = "cpu") -> PCALinear:
        """Read a model written by :meth:`save`; it predicts bit-identically (the fitted tensors
        are stored, and checked against a refit of the stored training data, to
        :data:`cgpdm.persistence.CACHE_RTOL`).

        Raises:
            ValueError: corrupt, truncated, foreign or inconsistent file.
        """
        device = check_device(device)  # a bad argument is not a bad file
        body = read_model_payload(path, _MODEL_CLASS)
        with wrap_load_errors(path, _MODEL_CLASS):
            return cls._from_payload(body["config"], body["tensors"], body["history"], device)

    @classmethod
    def _from_payload(cls, config: dict[str, Any], tensors: dict[str, torch.Tensor], history: dict[str, Any],
                      device: str | torch.device) -> PCALinear:
        dtype = DTYPES[config["dtype"]]
        model = cls(latent_dim=config["latent_dim"], seed=config["seed"], device=device, dtype=dtype)
        refit = cls(latent_dim=model.latent_dim, device=model.device, dtype=dtype)
        refit._fit_closed_form(read_training_data(refit, tensors))
        stored = {}
        for key in _PARAMETER_KEYS:
            value = tensors[f"param.{key}"].to(device=model.device)
            expected = getattr(refit, "X" if key == "X" else f"_{key}")
            if value.shape != expected.shape or value.dtype != expected.dtype:
                raise ValueError(f"stored {key!r} has shape {tuple(value.shape)} and dtype {value.dtype}, "
                                 f"expected {tuple(expected.shape)} and {expected.dtype}")
            check_stored(value, f"stored {key!r}", dtype)
            check_close(value, expected, f"stored {key!r}", dtype, against="a refit of the stored training data")
            stored[key] = value
        model._data = refit.data
        model._set_parameters(**stored)
        model.validation_history = [(int(i), float(e)) for i, e in history["validation_history"]]
        return model


def _least_squares(Z: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """``argmin_C ‖Z C − targets‖`` for Z [M, p], targets [M, d] -> C [p, d], minimum-norm in
    column-equilibrated coordinates: each column of Z is divided by its RMS before the
    pseudo-inverse (torch's default cut-off, as numpy's ``lstsq(rcond=None)``), so latents and
    controls of very different scales (e.g. data in km and controls in mm) are not mistaken
    for a rank deficiency and the fit is equivariant to rescaling the data."""
    scale = Z.square().mean(0).sqrt()
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    return (torch.linalg.pinv(Z / scale) @ targets) / scale[:, None]


_CONTRACT: type[LatentDynamicsModel] = PCALinear  # checked by mypy: PCALinear satisfies the model contract
