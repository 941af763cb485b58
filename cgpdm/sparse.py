"""The CGPDM with a sparse variational approximation of both GPs (:class:`SparseCGPDM`): the same
model, parameters, objective shape and API as :class:`cgpdm.CGPDM`, for many training sequences.

Each of the two Gaussian terms of ``L_y + λ·L_x`` is replaced by its Titsias (2009) variational
bound with ``M`` inducing inputs (equations: :mod:`cgpdm.variational`), so an objective evaluation
costs O(N M²) time and O(N M) memory instead of O(N³) and O(N²); predictions use the optimal
variational (DTC) predictive. The exact model stays :class:`cgpdm.CGPDM` (the default).

Inducing inputs: ``M`` rows of the training inputs (X for the latent map, X̃ = [X, U] for the
dynamics) drawn by a seeded k-means++ on the PCA initialisation (:func:`cgpdm.variational.
select_inducing`; all rows when ``M`` ≥ their number, which makes the bound exact). By default
they are *tied* to those rows (``Z_y = X[idx_y]``, ``Z_x = X̃[idx_x]``) and so move with the
latents as X is optimised; ``learn_inducing=True`` makes them free parameters ``Z_y``, ``Z_x``
initialised there and optimised with everything else.
"""

from __future__ import annotations

import os
from typing import Any

import torch
from torch import nn

from cgpdm import linalg
from cgpdm.data import TrainingData
from cgpdm.inference import EncodeObjective, Prior, encode
from cgpdm.model import CGPDM, check_cache, stored_cache, stored_history
from cgpdm.parameters import GPDMParameters, ParameterSet
from cgpdm.persistence import (
    DTYPES,
    check_stored,
    data_tensors,
    read_model_payload,
    read_training_data,
    register_model_class,
    wrap_load_errors,
    write_model,
)
from cgpdm.posterior import ENCODER_RCOND, Posterior
from cgpdm.presets import Preset
from cgpdm.protocol import LatentDynamicsModel
from cgpdm.validation import ArrayLike, check_bool, check_device, check_encode_options, check_int
from cgpdm.variational import (
    SPARSE_CACHE_KEYS,
    SparsePosterior,
    noise_variance,
    select_inducing,
    sparse_decode,
    sparse_decode_mean,
    sparse_dynamics,
    sparse_dynamics_mean,
    sparse_loss_terms,
)

__all__ = ["SparseCGPDM"]

_MODEL_CLASS = "SparseCGPDM"
_INDEX_KEYS = ("inducing_index_y", "inducing_index_x")


@register_model_class(_MODEL_CLASS)
class SparseCGPDM(CGPDM):
    """:class:`cgpdm.CGPDM` with ``M`` inducing inputs per GP (a variational bound, O(N M²)).

    Args:
        latent_dim, structure, balance, dynamics_noise_floor, seed, device, dtype: as
            :class:`cgpdm.CGPDM`.
        inducing: ``M`` ≥ 1, the number of inducing inputs of each GP (at most the number of its
            training inputs: N for the latent map, N − P for the dynamics; more means all, and
            then the fit is the exact one up to rounding). ValueError otherwise.
        learn_inducing: optimise the inducing inputs as free parameters (``Z_y`` [M_y, d],
            ``Z_x`` [M_x, d + E]) instead of tying them to the selected training rows.

    After :meth:`fit`: everything of :class:`cgpdm.CGPDM` but :attr:`posterior` (there is no
    exact posterior); the predictive cache is :attr:`sparse_posterior`, the selected rows are the
    buffers ``inducing_index_y`` [M_y] (rows of X) and ``inducing_index_x`` [M_x] (rows of X̃,
    i.e. of Δ), and :meth:`inducing_inputs` gives the current ``(Z_y, Z_x)``.
    """

    inducing_index_y: torch.Tensor
    inducing_index_x: torch.Tensor
    Z_y: nn.Parameter
    Z_x: nn.Parameter

    def __init__(
        self,
        latent_dim: int = 3,
        structure: str = "advanced",
        balance: float | str = "auto",
        dynamics_noise_floor: float | str | None = "auto",
        seed: int = 0,
        device: str | torch.device = "cpu",
        dtype: torch.dtype = torch.float64,
        *,
        inducing: int = 200,
        learn_inducing: bool = False,
    ) -> None:
        super().__init__(latent_dim=latent_dim, structure=structure, balance=balance,
                         dynamics_noise_floor=dynamics_noise_floor, seed=seed, device=device, dtype=dtype)
        self.inducing = check_int(inducing, "inducing (the number of inducing inputs per GP)", minimum=1)
        self.learn_inducing = check_bool(learn_inducing, "learn_inducing")
        self._sparse: SparsePosterior | None = None

    # ------------------------------------------------------------------ inducing inputs

    @property
    def posterior(self) -> Posterior:
        """Not available: a SparseCGPDM has no exact posterior (see :attr:`sparse_posterior`)."""
        raise RuntimeError("a SparseCGPDM has no exact posterior: see sparse_posterior")

    @property
    def sparse_posterior(self) -> SparsePosterior:
        """The predictive cache (:class:`cgpdm.variational.SparsePosterior`) of the fitted model."""
        if self._sparse is None:
            raise RuntimeError("the model is not fitted yet: call fit(Ys, Us) first")
        return self._sparse

    @property
    def n_inducing(self) -> tuple[int, int]:
        """``(M_y, M_x)``: the inducing inputs of the latent map and of the dynamics."""
        self._require_data()
        return int(self.inducing_index_y.numel()), int(self.inducing_index_x.numel())

    def _check_preset(self, preset: Preset | None) -> None:
        """A SparseCGPDM takes no preset (its file format does not store one)."""
        if preset is not None:
            raise ValueError(f"SparseCGPDM.fit takes no preset (got {preset.name!r}); presets apply to CGPDM")

    def _adopt(self, params: GPDMParameters) -> None:
        """Register the parameters, then select the inducing rows on their (PCA) latents."""
        super()._adopt(params)
        data = self.data
        X = self.X.detach()
        X_tilde = torch.cat([X[data.in_idx], data.U_in], dim=1)
        self._set_inducing(select_inducing(X, self.inducing, self.seed),
                           select_inducing(X_tilde, self.inducing, self.seed))

    def _set_inducing(self, index_y: torch.Tensor, index_x: torch.Tensor) -> None:
        self.register_buffer("inducing_index_y", index_y.to(self.device))
        self.register_buffer("inducing_index_x", index_x.to(self.device))
        if self.learn_inducing:
            Z_y, Z_x = self._tied_inputs()
            self.register_parameter("Z_y", nn.Parameter(Z_y.detach().clone()))
            self.register_parameter("Z_x", nn.Parameter(Z_x.detach().clone()))

    def _tied_inputs(self) -> tuple[torch.Tensor, torch.Tensor]:
        data = self.data
        rows = data.in_idx[self.inducing_index_x]
        return self.X[self.inducing_index_y], torch.cat([self.X[rows], data.U_in[self.inducing_index_x]], dim=1)

    def inducing_inputs(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Z_y [M_y, d], Z_x [M_x, d + E])`` at the current parameters (differentiable)."""
        self._require_data()
        if self.learn_inducing:
            return self.Z_y, self.Z_x
        return self._tied_inputs()

    # ------------------------------------------------------------------ objective and cache

    def loss_terms(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(L_y, L_x)`` with each Gaussian term replaced by its Titsias bound (see
        :func:`cgpdm.variational.sparse_loss_terms`): upper bounds on the exact
        :meth:`cgpdm.CGPDM.loss_terms` at the same parameters, equal when all rows are inducing."""
        Z_y, Z_x = self.inducing_inputs()
        return sparse_loss_terms(self, self.data, Z_y, Z_x)

    def _refresh_cache(self) -> None:
        Z_y, Z_x = self.inducing_inputs()
        self._sparse = SparsePosterior.compute(self, self.data, Z_y, Z_x, ENCODER_RCOND)
        self._fitted = True

    def _training_steps(self) -> torch.Tensor:
        return self.sparse_posterior.Delta_train

    # ------------------------------------------------------------------ prediction

    def dynamics(self, x: ArrayLike, u: ArrayLike | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``p(x⁺ | x, u) ≈ N(x + k_x(x̃, Z_x) α_x, v_x·W_x⁻²)``, the variational predictive
        (:mod:`cgpdm.variational`); x [B, d], u [B, E] -> ``(mean [B, d], var [B, d])``."""
        self._require_fitted()
        x_t = self._as_matrix(x, "x", self.latent_dim)
        return sparse_dynamics(self, self.sparse_posterior, x_t, self._controls_for(u, x_t.shape[0]))

    def decode(self, X: ArrayLike) -> tuple[torch.Tensor, torch.Tensor]:
        """``p(y | x) ≈ N(Y_mean + k_y(x, Z_y) α_y, v_y·W_y⁻²)``; X [B, d] -> ``(mean [B, D], var [B, D])``."""
        self._require_fitted()
        return sparse_decode(self, self.data, self.sparse_posterior, self._as_matrix(X, "X", self.latent_dim))

    def _dynamics_mean(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return sparse_dynamics_mean(self, self.sparse_posterior, x, u)

    def _decode_mean(self, X: torch.Tensor) -> torch.Tensor:
        return sparse_decode_mean(self, self.data, self.sparse_posterior, X)

    def encode(self, Y: ArrayLike, x_prior: ArrayLike | None = None, prior_var: float | ArrayLike | None = None,
               use_variance: bool = False, n_starts: int = 1, max_iter: int = 100) -> torch.Tensor:
        """As :meth:`cgpdm.CGPDM.encode`, with the variational decoder mean (and variance)."""
        self._require_fitted()
        check_encode_options(use_variance, n_starts, max_iter)
        Y_t = self._as_matrix(Y, "Y", self.observation_dim)
        prior = self._encode_prior(x_prior, prior_var, Y_t.shape[0])
        return encode(self, self.data, self.sparse_posterior, Y_t, prior, use_variance, n_starts, max_iter,
                      objective_class=_SparseEncodeObjective)

    # ------------------------------------------------------------------ persistence

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the fitted model (parameters, inducing rows and inputs, cache, data) atomically."""
        self._require_fitted()
        tensors = {f"param.{k}": v.detach().cpu() for k, v in self.state_dict().items()}
        tensors.update({f"cache.{k}": v.detach().cpu() for k, v in self.sparse_posterior.tensors().items()})
        tensors.update(data_tensors(self.data))
        config = {"model_class": _MODEL_CLASS, "latent_dim": self.latent_dim, "structure": self.structure,
                  "balance": self.balance, "dynamics_noise_floor": self.dynamics_noise_floor,
                  "seed": self.seed, "dtype": str(self.dtype).removeprefix("torch."),
                  "inducing": self.inducing, "learn_inducing": self.learn_inducing}
        history = {"loss_history": [float(v) for v in self.loss_history],
                   "validation_history": [[int(i), float(e)] for i, e in self.validation_history],
                   "n_loss_evaluations": int(self.n_loss_evaluations)}
        write_model(path, config, tensors, history)

    @classmethod
    def load(cls, path: str | os.PathLike[str], device: str | torch.device = "cpu") -> SparseCGPDM:
        """Read a model written by :meth:`save` (checked like :meth:`cgpdm.CGPDM.load`); it predicts
        bit-identically (the cache is stored). ValueError for a corrupt or inconsistent file."""
        device = check_device(device)
        body = read_model_payload(path, _MODEL_CLASS)
        with wrap_load_errors(path, _MODEL_CLASS):
            model = cls._from_sparse_payload(body["config"], body["tensors"], body["history"], device)
        model._fitted = True
        return model

    @classmethod
    def _from_sparse_payload(cls, config: dict[str, Any], tensors: dict[str, torch.Tensor],
                             history: dict[str, Any], device: torch.device) -> SparseCGPDM:
        model = cls(latent_dim=config["latent_dim"], structure=config["structure"], balance=config["balance"],
                    dynamics_noise_floor=config.get("dynamics_noise_floor"), seed=config["seed"], device=device,
                    dtype=DTYPES[config["dtype"]], inducing=config["inducing"],
                    learn_inducing=config["learn_inducing"])
        data = read_training_data(model, tensors)
        model._data = data
        CGPDM._adopt(model, GPDMParameters(data, model.latent_dim, model.structure, model.noise_floor))
        state = {k.removeprefix("param."): v.to(device) for k, v in tensors.items() if k.startswith("param.")}
        limits = {"inducing_index_y": data.Y.shape[0], "inducing_index_x": data.in_idx.numel()}
        for key in _INDEX_KEYS:
            index = state[key]
            if index.dtype != torch.int64 or index.ndim != 1 or not 1 <= index.numel() <= limits[key] or \
                    int(index.min()) < 0 or int(index.max()) >= limits[key] or index.unique().numel() != index.numel():
                raise ValueError(f"{key} must be distinct int64 row indices below {limits[key]}")
            _check_inducing_count(index, model.inducing, limits[key], key)
        model._set_inducing(state["inducing_index_y"], state["inducing_index_x"])
        for key, value in state.items():
            if key not in _INDEX_KEYS:
                check_stored(value, f"parameter {key!r}", model.dtype)
        model.load_state_dict(state, strict=True)
        M_y, M_x = model.n_inducing
        shapes = SparsePosterior.shapes(data, model.latent_dim, M_y, M_x)
        stored = stored_cache(tensors, shapes, device, model.dtype, SPARSE_CACHE_KEYS)
        model._refresh_cache()  # from the stored parameters
        check_cache(stored, model.sparse_posterior.tensors(), data, model.dtype, SPARSE_CACHE_KEYS)
        model._sparse = SparsePosterior(**stored)
        model.history = stored_history(history)
        return model


def _check_inducing_count(index: torch.Tensor, inducing: int, rows: int, key: str) -> None:
    """The stored rows are what a fit with the file's ``inducing`` selects (:func:`select_inducing`):
    sorted, at most ``min(inducing, rows)``, and all ``rows`` when ``inducing >= rows``."""
    if index.numel() > 1 and not bool((index[1:] > index[:-1]).all()):
        raise ValueError(f"{key} must be sorted (as select_inducing returns them)")
    if index.numel() > min(inducing, rows) or (inducing >= rows and index.numel() != rows):
        raise ValueError(f"{key} holds {index.numel()} rows, but the file's settings (inducing = {inducing}, "
                         f"{rows} training rows) select {min(inducing, rows)}")


class _SparseEncodeObjective(EncodeObjective):
    """:class:`cgpdm.inference.EncodeObjective` with the variational decoder mean and variance."""

    def __init__(self, params: ParameterSet, data: TrainingData, post: SparsePosterior, Y: torch.Tensor,
                 prior: Prior, use_variance: bool = False) -> None:
        active = data.active
        self.kernel_y = params.kernel_y
        self.gp = post.y
        self.use_variance = bool(use_variance)
        self.w = params.log_w_y.detach().exp()[active]
        self.Yc = (Y - data.Y_mean)[:, active]
        self.alpha = post.alpha_y[:, active]
        self.n_out = int(active.sum())
        self.prior = prior
        self.X_train = post.Z_y
        self.noise_var = noise_variance(params.kernel_y).detach()

    def predictive(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        mean = self.kernel_y.cross(x, self.X_train) @ self.alpha
        if not self.use_variance:
            return mean, None
        half = linalg.solve_lower(self.gp.L, self.kernel_y.cross(self.gp.Z, x))
        return mean, (self.kernel_y.diag(x) - half.square().sum(0)
                      + linalg.solve_lower(self.gp.L_B, half).square().sum(0)).clamp_min(1e-300)


_CONTRACT: type[LatentDynamicsModel] = SparseCGPDM  # checked by mypy: SparseCGPDM satisfies the model contract
