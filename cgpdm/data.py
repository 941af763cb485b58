"""Training data, prepared once per fit, and the checks of every array argument of a model.

* :class:`TrainingData`: the concatenated training sequences and everything derived from them
  alone (sequence bounds, the step indices of Δ, the centred outputs and which outputs vary);
  frozen, built by :meth:`TrainingData.prepare` after the inputs are checked.
* :class:`ModelInputs`: the mixin of :class:`cgpdm.CGPDM` and :class:`cgpdm.baselines.PCALinear`
  that checks arrays (shape, finiteness, magnitude) and exposes the training-data properties
  (``observation_dim``, ``control_dim``, ``x0``, ...), so both models accept the same inputs.

Symbols as in the :mod:`cgpdm` glossary.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from cgpdm.validation import ArrayLike, check_magnitude, is_boolean, is_complex, output_scales

__all__ = ["ModelInputs", "Sequences", "TrainingData", "ValidationData"]

#: Checked ragged sequences: (Y list [N_p, D], U list [N_p, E]; U's last row zero-padded).
Sequences = tuple[list[torch.Tensor], list[torch.Tensor]]
#: ``fit(validation=...)`` after checking, or ``None``.
ValidationData = Sequences | None


@dataclass(frozen=True, eq=False)
class TrainingData:
    """Concatenated training sequences and what derives from them alone (torch, one device).

    Attributes:
        Y: [N, D] raw observations.
        U: [N, E] controls; row t of a sequence drives t → t + 1, its last row is unused.
        lengths: ``(N_1, …, N_P)``.
        bounds: ``((start, end), …)`` row range of each sequence in ``Y``.
        in_idx, out_idx: [N − P] long, rows t and t + 1 of every step within a sequence (Δ's rows).
        U_in: [N − P, E] the controls of those steps, ``U[in_idx]``.
        Y_mean: [D] column means of ``Y``; ``Yc = Y − Y_mean`` [N, D].
        std: [D] column standard deviations of ``Yc``; ``active`` [D] bool, the columns that vary
            (:func:`cgpdm.validation.output_scales`).
    """

    Y: torch.Tensor
    U: torch.Tensor
    lengths: tuple[int, ...]
    bounds: tuple[tuple[int, int], ...]
    in_idx: torch.Tensor
    out_idx: torch.Tensor
    U_in: torch.Tensor
    Y_mean: torch.Tensor
    Yc: torch.Tensor
    std: torch.Tensor
    active: torch.Tensor

    @classmethod
    def prepare(cls, Y: torch.Tensor, U: torch.Tensor, lengths: Sequence[int]) -> TrainingData:
        """Derive everything from checked ``Y`` [N, D], ``U`` [N, E] and the sequence lengths;
        ValueError if every output column is constant."""
        ends = np.cumsum(list(lengths)).tolist()
        bounds = tuple(zip([0] + ends[:-1], ends))
        steps = [t for (s, e) in bounds for t in range(s, e - 1)]
        in_idx = torch.tensor(steps, dtype=torch.long, device=Y.device)
        Y_mean = Y.mean(0)
        Yc = Y - Y_mean
        std, active = output_scales(Yc)
        return cls(Y=Y, U=U, lengths=tuple(int(n) for n in lengths), bounds=bounds, in_idx=in_idx,
                   out_idx=in_idx + 1, U_in=U[in_idx], Y_mean=Y_mean, Yc=Yc, std=std, active=active)

    @property
    def starts(self) -> list[int]:
        """First row of each sequence."""
        return [s for s, _ in self.bounds]


class ModelInputs:
    """Shape/finiteness checks of every public argument and the training-data properties.

    A model class sets ``latent_dim``, ``dtype``, ``device``, ``_data`` (``None`` until fitted)
    and ``_fitted``, and implements :meth:`_latents` (training latents X [N, d]) and
    :meth:`_training_steps` (their steps Δ [N − P, d]).
    """

    latent_dim: int
    dtype: torch.dtype
    device: torch.device
    _data: TrainingData | None
    _fitted: bool

    def _latents(self) -> torch.Tensor:  # pragma: no cover - implemented by each model
        raise NotImplementedError

    def _training_steps(self) -> torch.Tensor:  # pragma: no cover - implemented by each model
        raise NotImplementedError

    @property
    def data(self) -> TrainingData:
        """The :class:`TrainingData` of the last fit (RuntimeError before any)."""
        if self._data is None:
            raise RuntimeError("the model has no training data yet: call fit(Ys, Us) first")
        return self._data

    @property
    def observation_dim(self) -> int:
        """``D``."""
        return int(self.data.Y.shape[1])

    @property
    def control_dim(self) -> int:
        """``E`` (0 for plain GPDM)."""
        return int(self.data.U.shape[1])

    @property
    def sequence_lengths(self) -> list[int]:
        """``[N_1, …, N_P]`` of the training sequences."""
        return list(self.data.lengths)

    @property
    def latent_trajectories(self) -> list[np.ndarray]:
        """Training latent states per sequence, a list of [N_p, d] numpy arrays."""
        X = self._latents().detach().cpu().numpy()
        return [X[s:e].copy() for s, e in self.data.bounds]

    @property
    def x0(self) -> np.ndarray:
        """[d] mean of the training sequences' initial latent states (numpy)."""
        return self._x0_tensor().cpu().numpy()

    @property
    def Y_mean(self) -> np.ndarray:
        """[D] training mean subtracted from ``Y`` before the zero-mean GPs (numpy)."""
        return self.data.Y_mean.cpu().numpy()

    def prepare_training_data(self, Ys: Any, Us: Any) -> TrainingData:
        """Check training sequences exactly as ``fit`` does (Ys [N_p, D], Us [N_p − 1, E] or
        [N_p, E] or ``None``; ValueError/TypeError naming the argument) and prepare them once as
        :class:`TrainingData` (nothing on the model changes)."""
        Y_list, U_list = self._prepare_sequences(Ys, Us, "Ys", "Us")
        D = Y_list[0].shape[1]
        if self.latent_dim > D:
            raise ValueError(f"latent_dim = {self.latent_dim} exceeds the observation dimension D = {D}")
        Y, U = torch.cat(Y_list), torch.cat(U_list)
        if self.latent_dim > Y.shape[0]:
            raise ValueError(f"latent_dim = {self.latent_dim} exceeds the number of training rows "
                             f"N = {Y.shape[0]} (PCA gives at most N latent dimensions)")
        check_magnitude(Y - Y.mean(0), "Ys", "the variation of the observations about their mean")
        check_magnitude(U, "Us", "the controls")
        return TrainingData.prepare(Y, U, [y.shape[0] for y in Y_list])

    def _encode_prior(self, x_prior: ArrayLike | None, prior_var: float | ArrayLike | None,
                      B: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        """``encode``'s Gaussian prior as ``(mean [B, d], var [B, d])`` or ``None``; the default
        variance is the per-dimension variance of the training steps Δ."""
        if x_prior is None:
            if prior_var is not None:
                raise ValueError("prior_var given without x_prior")
            return None
        mu = self._as_matrix(x_prior, "x_prior", self.latent_dim)
        if mu.shape[0] != B:
            raise ValueError(f"x_prior must have {B} rows like Y, got {mu.shape[0]}")
        if prior_var is None:
            var = self._training_steps().var(0, unbiased=False).clamp_min(1e-12).expand(B, -1)
        else:
            var = self._as_tensor(prior_var, "prior_var", bounded=False)
            if var.ndim > 2 or not all(n in (1, m) for n, m in zip(var.shape[::-1], (self.latent_dim, B))):
                raise ValueError(f"prior_var must be a float, [d={self.latent_dim}] or [B={B}, d], "
                                 f"got shape {tuple(var.shape)}")
            var = var.expand(B, self.latent_dim)
            if not bool((var > 0).all()):
                raise ValueError("prior_var must be positive")
        return mu, var

    def _prepare_validation(self, validation: Any, data: TrainingData) -> ValidationData:
        """``fit(validation=(Ys_val, Us_val))`` checked against the training data (or ``None``)."""
        if validation is None:
            return None
        if not (isinstance(validation, (tuple, list)) and len(validation) == 2):
            raise ValueError("validation must be a pair (Ys_val, Us_val)")
        return self._prepare_sequences(validation[0], validation[1], "validation Ys", "validation Us",
                                       expect_D=int(data.Y.shape[1]), expect_E=int(data.U.shape[1]))

    def _prepare_sequences(self, Ys: Any, Us: Any, y_name: str, u_name: str, expect_D: int | None = None,
                           expect_E: int | None = None) -> Sequences:
        """Validate ragged sequences -> (Y list [N_p, D], U list [N_p, E]; U's last row zero-padded)."""
        if isinstance(Ys, (np.ndarray, torch.Tensor)) and np.ndim(Ys) == 2:
            raise ValueError(f"{y_name} must be a list of [N_p, D] arrays; got one 2-D array (wrap it in a list)")
        if not isinstance(Ys, (Sequence, np.ndarray, torch.Tensor)) or isinstance(Ys, str) or len(Ys) == 0:
            raise ValueError(f"{y_name} must be a non-empty list of [N_p, D] arrays")
        if Us is not None and not isinstance(Us, (Sequence, np.ndarray, torch.Tensor)):
            raise ValueError(f"{u_name} must be None or a list with one [N_p - 1, E] array per sequence, "
                             f"got {type(Us).__name__}")
        if Us is not None and (isinstance(Us, str) or len(Us) != len(Ys)):
            raise ValueError(f"{u_name} must be None or a list with one array per sequence "
                             f"({len(Ys)}), got {len(Us) if not isinstance(Us, str) else Us!r}")
        Y_list: list[torch.Tensor] = []
        U_list: list[torch.Tensor] = []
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

    def _as_tensor(self, value: ArrayLike | float, name: str, bounded: bool = True) -> torch.Tensor:
        """``value`` as a real tensor of the model's dtype and device; TypeError for non-numeric
        or complex input, ValueError for NaN/inf or (``bounded``) entries so large that their
        squares overflow (see :func:`check_magnitude`), all naming ``name``."""
        if is_complex(value):
            raise TypeError(f"{name} must be real-valued, got a complex array (its imaginary part "
                            f"would be lost)")
        if is_boolean(value):
            raise TypeError(f"{name} must be a numeric array, got booleans (True is not a number here)")
        try:
            tensor = torch.as_tensor(value, dtype=self.dtype, device=self.device)
        except (TypeError, ValueError, RuntimeError, OverflowError) as exc:
            raise TypeError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
        if not bool(torch.isfinite(tensor).all()):
            raise ValueError(f"{name} contains NaN or inf")
        if bounded:
            check_magnitude(tensor, name, "the values", lower=False)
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

    def _require_data(self) -> TrainingData:
        """:attr:`data`, or RuntimeError before a fit."""
        return self.data

    def _x0_tensor(self) -> torch.Tensor:
        starts = torch.tensor(self.data.starts, device=self.device)
        return self._latents().detach()[starts].mean(0)

    def _require_fitted(self) -> None:
        if not self._fitted:
            raise RuntimeError("the model is not fitted yet: call fit(Ys, Us) first")
