"""Input validation and training-data bookkeeping shared by :class:`cgpdm.CGPDM` and
:class:`cgpdm.baselines.PCALinear` (one place, so both models accept and refuse the same inputs).

A model class mixes in :class:`ModelInputs` and provides ``latent_dim``, ``dtype``, ``device``,
``X`` (training latents [N, d], tensor), ``_Y_mean`` [D] and ``_fitted``; :meth:`fit` stores a
:class:`TrainingData` as ``self._data``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["ArrayLike", "ModelInputs", "TrainingData", "check_bool", "check_device", "check_dtype",
           "check_encode_options", "check_fit_options", "check_int", "check_latent_dim", "check_magnitude",
           "check_seed", "output_scales"]

ArrayLike = np.ndarray | torch.Tensor
CONSTANT_OUTPUT_RTOL = 1e-9  # output columns with std below this × max std carry no signal
MAX_SEED = 2**63 - 1
VALIDATION_METRICS = ("auto", "rmse", "node_distance")  # cgpdm.metrics.prediction_error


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
        data = TrainingData(Y=torch.cat(Y_list), U=torch.cat(U_list), lengths=[y.shape[0] for y in Y_list])
        if self.latent_dim > data.Y.shape[0]:
            raise ValueError(f"latent_dim = {self.latent_dim} exceeds the number of training rows "
                             f"N = {data.Y.shape[0]} (PCA gives at most N latent dimensions)")
        check_magnitude(data.Y - data.Y.mean(0), "Ys", "the variation of the observations about their mean")
        check_magnitude(data.U, "Us", "the controls")
        return data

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
            var = self._as_tensor(prior_var, "prior_var", bounded=False)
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
        if Us is not None and not isinstance(Us, (Sequence, np.ndarray, torch.Tensor)):
            raise ValueError(f"{u_name} must be None or a list with one [N_p - 1, E] array per sequence, "
                             f"got {type(Us).__name__}")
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

    def _as_tensor(self, value: ArrayLike | float, name: str, bounded: bool = True) -> torch.Tensor:
        """``value`` as a real tensor of the model's dtype and device; TypeError for non-numeric
        or complex input, ValueError for NaN/inf or (``bounded``) entries so large that their
        squares overflow (see :func:`check_magnitude`), all naming ``name``."""
        if _is_complex(value):
            raise TypeError(f"{name} must be real-valued, got a complex array (its imaginary part "
                            f"would be lost)")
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
    return check_int(latent_dim, "latent_dim", minimum=1)


def check_dtype(dtype: object) -> torch.dtype:
    """``dtype`` as torch.float32 or torch.float64, else ValueError naming it."""
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype!r}")
    return dtype  # type: ignore[return-value]


def check_fit_options(max_iter: object, tol: object, validation_every: object, optimise_latents: object,
                      latent_warmup: object, history_size: object = 100, patience: object = None,
                      progress: object = True, callback: object = None, validation_metric: object = "auto") -> None:
    """The optimiser options of ``fit`` (shared so a baseline accepts exactly what CGPDM accepts);
    ValueError/TypeError naming the option."""
    check_int(max_iter, "max_iter", minimum=0)
    if isinstance(tol, bool) or not isinstance(tol, numbers.Real) or not (math.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol must be a non-negative finite float, got {tol!r}")
    check_int(validation_every, "validation_every", minimum=1)
    if not (isinstance(optimise_latents, (bool, np.bool_)) or optimise_latents == "auto"):
        raise TypeError(f"optimise_latents must be a bool or 'auto', got {optimise_latents!r}")
    check_int(latent_warmup, "latent_warmup", minimum=0)
    check_int(history_size, "history_size", minimum=1)
    if patience is not None:
        check_int(patience, "patience", minimum=1)
    check_bool(progress, "progress")
    if callback is not None and not callable(callback):
        raise TypeError(f"callback must be callable or None, got {callback!r}")
    if validation_metric not in VALIDATION_METRICS:
        raise ValueError(f"validation_metric must be one of {VALIDATION_METRICS}, got {validation_metric!r}")


def check_int(value: object, name: str, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an int (Python or numpy integer, not bool) within the bounds, else ValueError
    naming ``name``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) \
            or (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        bounds = "" if minimum is None and maximum is None else \
            f" in [{'-inf' if minimum is None else minimum}, {'inf' if maximum is None else maximum}]"
        raise ValueError(f"{name} must be an int{bounds}, got {value!r}")
    return int(value)


def check_bool(value: object, name: str) -> bool:
    """``value`` as a bool (Python or numpy), else TypeError naming ``name``."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be a bool, got {value!r}")
    return bool(value)


def check_seed(seed: object, name: str = "seed") -> int:
    """A generator seed: an int in [0, 2⁶³ − 1]."""
    return check_int(seed, name, minimum=0, maximum=MAX_SEED)


def check_device(device: object) -> torch.device:
    """``device`` as a usable ``torch.device``: TypeError if it is not a str/torch.device,
    ValueError (naming ``device``) if torch does not know it or it is not available here."""
    if not isinstance(device, (str, torch.device)):
        raise TypeError(f"device must be a str or torch.device, got {type(device).__name__} {device!r}")
    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError, TypeError) as exc:
        raise ValueError(f"device {device!r} is not a torch device: {exc}") from exc
    try:
        torch.empty(1, device=dev)
        torch.Generator(device=dev)
    except (RuntimeError, AssertionError, ValueError) as exc:
        raise ValueError(f"device {device!r} is not available on this machine "
                         f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})") from exc
    return dev


def check_magnitude(values: torch.Tensor, name: str, what: str, lower: bool = True) -> None:
    """Refuse data whose squares under- or overflow the dtype (the GP and PCA math square it):
    ValueError naming ``name`` unless the largest ``|value|`` is 0 or lies in [tiny^0.4, max^0.4]
    (float64: about 1e-123 … 1e123; float32: 2e-15 … 3e15); ``lower=False`` checks the upper
    bound only."""
    if values.numel() == 0:
        return
    finfo = torch.finfo(values.dtype)
    largest = float(values.abs().max())
    if largest == 0.0:
        return
    low, high = finfo.tiny ** 0.4, finfo.max ** 0.4
    if largest > high or (lower and largest < low):
        where = f"outside [{low:.1e}, {high:.1e}]" if lower else f"above {high:.1e}"
        raise ValueError(f"{name}: {what} reach magnitude {largest:.3g}, {where}, where "
                         f"{str(values.dtype).removeprefix('torch.')} squares are representable; "
                         f"rescale them (e.g. change units)")


def _is_complex(value: object) -> bool:
    if isinstance(value, torch.Tensor):
        return value.is_complex()
    if isinstance(value, (complex, np.complexfloating)):
        return True
    try:
        return bool(np.iscomplexobj(value))
    except (TypeError, ValueError):
        return False


def check_encode_options(use_variance: object, n_starts: object, max_iter: object) -> None:
    """``encode``'s solver options: a bool and two ints (``n_starts`` ≥ 1, ``max_iter`` ≥ 0)."""
    check_bool(use_variance, "use_variance")
    check_int(n_starts, "n_starts", minimum=1)
    check_int(max_iter, "max_iter", minimum=0)


def output_scales(Yc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(std [D], active [D] bool)`` of centred training data ``Yc`` [N, D]: the per-column
    standard deviation and which columns vary (std > ``CONSTANT_OUTPUT_RTOL`` × the largest);
    ValueError if none does."""
    std = Yc.std(0, unbiased=False)
    active = std > CONSTANT_OUTPUT_RTOL * std.max()
    if not bool(active.any()):
        raise ValueError("Ys are constant: every output column has zero variance")
    return std, active
