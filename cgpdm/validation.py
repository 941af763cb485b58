"""Input validation and training-data bookkeeping shared by :class:`cgpdm.CGPDM` and
:class:`cgpdm.baselines.PCALinear` (one place, so both models accept and refuse the same inputs).

A model class mixes in :class:`ModelInputs` and provides ``latent_dim``, ``dtype``, ``device``,
``X`` (training latents [N, d], tensor), ``_Y_mean`` [D] and ``_fitted``; :meth:`fit` stores a
:class:`TrainingData` as ``self._data``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["ArrayLike", "ModelInputs", "TrainingData", "check_dtype", "check_encode_options", "check_fit_options", "check_latent_dim",
           "output_scales"]

ArrayLike = np.ndarray | torch.Tensor
CONSTANT_OUTPUT_RTOL = 1e-9  # output columns with std below this × max std carry no signal


@dataclass
class TrainingData:
    """Concatenated training sequences (torch, on the model's device)."""

    Y: torch.Tensor  # [N, D] raw observations
    U: torch.Tensor  # [N, E] controls, row t of a sequence drives t -> t + 1; last row unused
    lengths: list[int]  # N_p per sequence


class ModelInputs:
    """Shape/finiteness checks of every public argument and the training-data properties."""

    @property
    def observation_dim(self) -> int:
        """``D``."""
        self._require_data()
        return self._data.Y.shape[1]

    @property
    def control_dim(self) -> int:
        """``E`` (0 for plain GPDM)."""
        self._require_data()
        return self._data.U.shape[1]

    @property
    def sequence_lengths(self) -> list[int]:
        """``[N_1, …, N_P]`` of the training sequences."""
        self._require_data()
        return list(self._data.lengths)

    @property
    def latent_trajectories(self) -> list[np.ndarray]:
        """Training latent states per sequence, a list of [N_p, d] numpy arrays."""
        self._require_data()
        X = self.X.detach().cpu().numpy()
        return [X[s:e].copy() for s, e in self._bounds()]

    @property
    def x0(self) -> np.ndarray:
        """[d] mean of the training sequences' initial latent states (numpy)."""
        return self._x0_tensor().cpu().numpy()

    @property
    def Y_mean(self) -> np.ndarray:
        """[D] training mean subtracted from ``Y`` before the zero-mean GPs (numpy)."""
        self._require_data()
        return self._Y_mean.cpu().numpy()


    def _prepare_training_data(self, Ys, Us) -> TrainingData:
        Y_list, U_list = self._prepare_sequences(Ys, Us, "Ys", "Us")
        D = Y_list[0].shape[1]
        if self.latent_dim > D:
            raise ValueError(f"latent_dim = {self.latent_dim} exceeds the observation dimension D = {D}")
        return TrainingData(Y=torch.cat(Y_list), U=torch.cat(U_list), lengths=[y.shape[0] for y in Y_list])

    def _encode_prior(self, x_prior: ArrayLike | None, prior_var: float | ArrayLike | None,
                      B: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        """``encode``'s Gaussian prior as ``(mean [B, d], var [B, d])`` or ``None``; the default
        variance is the per-dimension variance of the training steps ``self._Delta_train``."""
        if x_prior is None:
            if prior_var is not None:
                raise ValueError("prior_var given without x_prior")
            return None
        mu = self._as_matrix(x_prior, "x_prior", self.latent_dim)
        if mu.shape[0] != B:
            raise ValueError(f"x_prior must have {B} rows like Y, got {mu.shape[0]}")
        if prior_var is None:
            var = self._Delta_train.var(0, unbiased=False).clamp_min(1e-12).expand(B, -1)
        else:
            var = self._as_tensor(prior_var, "prior_var")
            if var.ndim > 2 or not all(n in (1, m) for n, m in zip(var.shape[::-1], (self.latent_dim, B))):
                raise ValueError(f"prior_var must be a float, [d={self.latent_dim}] or [B={B}, d], "
                                 f"got shape {tuple(var.shape)}")
            var = var.expand(B, self.latent_dim)
            if not bool((var > 0).all()):
                raise ValueError("prior_var must be positive")
        return mu, var

    def _prepare_validation(self, validation, data: TrainingData):
        """``fit(validation=(Ys_val, Us_val))`` checked against the training data (or ``None``)."""
        if validation is None:
            return None
        if not (isinstance(validation, (tuple, list)) and len(validation) == 2):
            raise ValueError("validation must be a pair (Ys_val, Us_val)")
        return self._prepare_sequences(validation[0], validation[1], "validation Ys", "validation Us",
                                       expect_D=data.Y.shape[1], expect_E=data.U.shape[1])

    def _prepare_sequences(self, Ys, Us, y_name: str, u_name: str, expect_D: int | None = None,
                           expect_E: int | None = None) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Validate ragged sequences -> (Y list [N_p, D], U list [N_p, E]; U's last row zero-padded)."""
        if isinstance(Ys, (np.ndarray, torch.Tensor)) and np.ndim(Ys) == 2:
            raise ValueError(f"{y_name} must be a list of [N_p, D] arrays; got one 2-D array (wrap it in a list)")
        if not isinstance(Ys, (Sequence, np.ndarray, torch.Tensor)) or isinstance(Ys, str) or len(Ys) == 0:
            raise ValueError(f"{y_name} must be a non-empty list of [N_p, D] arrays")
        if Us is not None and (isinstance(Us, str) or len(Us) != len(Ys)):
            raise ValueError(f"{u_name} must be None or a list with one array per sequence "
                             f"({len(Ys)}), got {len(Us) if not isinstance(Us, str) else Us!r}")
        Y_list, U_list = [], []
        for p in range(len(Ys)):
            Y = self._as_tensor(Ys[p], f"{y_name}[{p}]")
            if Y.ndim != 2:
                raise ValueError(f"{y_name}[{p}] must be 2-D [N_p, D], got shape {tuple(Y.shape)}")
            if Y.shape[0] < 2:
                raise ValueError(f"{y_name}[{p}] has {Y.shape[0]} time steps; each sequence needs at least 2")
            D = expect_D if expect_D is not None else Y_list[0].shape[1] if Y_list else Y.shape[1]
            if Y.shape[1] != D or D == 0:
                raise ValueError(f"{y_name}[{p}] has D = {Y.shape[1]} columns, expected {D}"
                                 + (" (as in the training data)" if expect_D is not None else f" (as {y_name}[0])"))
            N_p = Y.shape[0]
            if Us is None:
                if expect_E:
                    raise ValueError(f"{u_name} is None but the model has E = {expect_E} controls")
                U = Y.new_zeros(N_p, 0)
            else:
                U = self._as_tensor(Us[p], f"{u_name}[{p}]")
                if U.ndim != 2:
                    raise ValueError(f"{u_name}[{p}] must be 2-D [N_p - 1, E] or [N_p, E], got shape {tuple(U.shape)}")
                if U.shape[0] not in (N_p - 1, N_p):
                    raise ValueError(f"{u_name}[{p}] has {U.shape[0]} rows but {y_name}[{p}] has N_p = {N_p}; "
                                     f"expected {N_p - 1} or {N_p}")
                E = expect_E if expect_E is not None else U_list[0].shape[1] if U_list else U.shape[1]
                if U.shape[1] != E:
                    raise ValueError(f"{u_name}[{p}] has E = {U.shape[1]} columns, expected {E}")
                if U.shape[0] == N_p - 1:
                    U = torch.cat([U, U.new_zeros(1, U.shape[1])])
            Y_list.append(Y)
            U_list.append(U)
        return Y_list, U_list

    def _as_tensor(self, value: ArrayLike | float, name: str) -> torch.Tensor:
        try:
            tensor = torch.as_tensor(value, dtype=self.dtype, device=self.device)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise TypeError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
        if not bool(torch.isfinite(tensor).all()):
            raise ValueError(f"{name} contains NaN or inf")
        return tensor

    def _as_matrix(self, value: ArrayLike, name: str, columns: int) -> torch.Tensor:
        tensor = self._as_tensor(value, name)
        if tensor.ndim != 2 or tensor.shape[1] != columns:
            raise ValueError(f"{name} must have shape [B, {columns}], got {tuple(tensor.shape)}")
        return tensor

    def _controls_for(self, u: ArrayLike | None, B: int) -> torch.Tensor:
        if u is None:
            if self.control_dim:
                raise ValueError(f"u is required: the model has E = {self.control_dim} controls")
            return torch.zeros(B, 0, dtype=self.dtype, device=self.device)
        u = self._as_matrix(u, "u", self.control_dim)
        if u.shape[0] != B:
            raise ValueError(f"u must have {B} rows like x, got {u.shape[0]}")
        return u

    def _initial_states(self, x0: ArrayLike | None, B: int) -> torch.Tensor:
        if x0 is None:
            return self._x0_tensor().expand(B, -1).clone()
        x0_t = self._as_tensor(x0, "x0")
        if x0_t.shape == (self.latent_dim,):
            return x0_t.expand(B, -1).clone()
        if x0_t.shape != (B, self.latent_dim):
            raise ValueError(f"x0 must have shape [d={self.latent_dim}] or [B={B}, d], got {tuple(x0_t.shape)}")
        return x0_t

    def _step_indices(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(in_idx, out_idx)`` [N − P] long: rows t and t + 1 of every step within a sequence."""
        in_idx = [t for (s, e) in self._bounds() for t in range(s, e - 1)]
        in_idx = torch.tensor(in_idx, dtype=torch.long, device=self.device)
        return in_idx, in_idx + 1

    def _bounds(self) -> list[tuple[int, int]]:
        ends = np.cumsum(self._data.lengths).tolist()
        return list(zip([0] + ends[:-1], ends))

    def _x0_tensor(self) -> torch.Tensor:
        self._require_data()
        starts = torch.tensor([s for s, _ in self._bounds()], device=self.device)
        return self.X.detach()[starts].mean(0)

    def _require_data(self) -> None:
        if not hasattr(self, "_data"):
            raise RuntimeError("the model has no training data yet: call fit(Ys, Us) first")

    def _require_fitted(self) -> None:
        if not self._fitted:
            raise RuntimeError("the model is not fitted yet: call fit(Ys, Us) first")


def check_latent_dim(latent_dim: object) -> int:
    """``latent_dim`` as an int ≥ 1, else ValueError naming it."""
    if isinstance(latent_dim, bool) or not isinstance(latent_dim, (int, np.integer)) or latent_dim < 1:
        raise ValueError(f"latent_dim must be a positive int, got {latent_dim!r}")
    return int(latent_dim)


def check_dtype(dtype: object) -> torch.dtype:
    """``dtype`` as torch.float32 or torch.float64, else ValueError naming it."""
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype!r}")
    return dtype  # type: ignore[return-value]


def check_fit_options(max_iter: object, tol: object, validation_every: object, optimise_latents: object,
                      latent_warmup: object) -> None:
    """The optimiser options of ``fit`` (shared so a baseline accepts exactly what CGPDM accepts)."""
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
        raise ValueError(f"max_iter must be a non-negative int, got {max_iter!r}")
    if not (isinstance(tol, (int, float)) and tol >= 0):
        raise ValueError(f"tol must be a non-negative float, got {tol!r}")
    if validation_every < 1:
        raise ValueError(f"validation_every must be ≥ 1, got {validation_every!r}")
    if not (isinstance(optimise_latents, (bool, np.bool_)) or optimise_latents == "auto"):
        raise TypeError(f"optimise_latents must be a bool or 'auto', got {optimise_latents!r}")
    if isinstance(latent_warmup, bool) or not isinstance(latent_warmup, (int, np.integer)) \
            or latent_warmup < 0:
        raise ValueError(f"latent_warmup must be a non-negative int, got {latent_warmup!r}")


def check_encode_options(use_variance: object, n_starts: object, max_iter: object) -> None:
    """``encode``'s solver options: a bool and two ints (``n_starts`` ≥ 1, ``max_iter`` ≥ 0)."""
    if not isinstance(use_variance, (bool, np.bool_)):
        raise TypeError(f"use_variance must be a bool, got {use_variance!r}")
    if isinstance(n_starts, bool) or not isinstance(n_starts, (int, np.integer)) or n_starts < 1:
        raise ValueError(f"n_starts must be a positive int, got {n_starts!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
        raise ValueError(f"max_iter must be a non-negative int, got {max_iter!r}")


def output_scales(Yc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(std [D], active [D] bool)`` of centred training data ``Yc`` [N, D]: the per-column
    standard deviation and which columns vary (std > ``CONSTANT_OUTPUT_RTOL`` × the largest);
    ValueError if none does."""
    std = Yc.std(0, unbiased=False)
    active = std > CONSTANT_OUTPUT_RTOL * std.max()
    if not bool(active.any()):
        raise ValueError("Ys are constant: every output column has zero variance")
    return std, active
