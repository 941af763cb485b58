"""Argument checks shared by every model of this package (the bottom of the :mod:`cgpdm` stack:
it imports no other cgpdm module), so that all models accept and refuse the same inputs.

Each ``check_*`` function returns the checked value in its canonical type or raises a
ValueError/TypeError naming the argument. Array inputs are checked by
:class:`cgpdm.data.ModelInputs`, which builds on these.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["VALIDATION_METRICS", "ArrayLike", "check_bool", "check_device", "check_dtype", "check_encode_options",
           "check_int", "check_latent_dim", "check_magnitude", "check_seed", "is_boolean", "is_complex",
           "output_scales"]

ArrayLike = np.ndarray | torch.Tensor
CONSTANT_OUTPUT_RTOL = 1e-9  # output columns with std below this × max std carry no signal
MAX_SEED = 2**63 - 1
VALIDATION_METRICS = ("auto", "rmse", "node_distance")  # cgpdm.metrics.prediction_error


def check_latent_dim(latent_dim: object) -> int:
    """``latent_dim`` as an int ≥ 1, else ValueError naming it."""
    return check_int(latent_dim, "latent_dim", minimum=1)


def check_dtype(dtype: object) -> torch.dtype:
    """``dtype`` as torch.float32 or torch.float64, else ValueError naming it."""
    if dtype not in (torch.float32, torch.float64):
        raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype!r}")
    assert isinstance(dtype, torch.dtype)
    return dtype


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


def is_complex(value: Any) -> bool:
    """Whether ``value`` (tensor, scalar or array-like) holds complex numbers."""
    if isinstance(value, torch.Tensor):
        return value.is_complex()
    if isinstance(value, (complex, np.complexfloating)):
        return True
    try:
        return bool(np.iscomplexobj(value))
    except (TypeError, ValueError):
        return False


def is_boolean(value: Any, depth: int = 0) -> bool:
    """Whether ``value`` is or holds booleans: a bool, a bool array or tensor, or a (nested) list or
    tuple with one (torch and numpy would silently read True as 1.0)."""
    if isinstance(value, (bool, np.bool_)):
        return True
    if isinstance(value, torch.Tensor):
        return value.dtype == torch.bool
    if isinstance(value, np.ndarray):
        return value.dtype == np.bool_
    if isinstance(value, (list, tuple)) and depth < 32:
        return any(is_boolean(item, depth + 1) for item in value)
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
