"""Saving and loading models (one file each, atomic; the format is :mod:`cgpdm.serialization`).

* helpers shared by every model class (class tag, dtype, training data, stored-tensor checks,
  error wrapping), so every model file is read with the same checks; each class writes and
  reads its own parameters (:meth:`cgpdm.CGPDM.save`, :meth:`cgpdm.baselines.PCALinear.save`);
* :func:`register_model_class` and :func:`load_model`: read any model file of this package,
  dispatching on its class tag to the class registered for it.

``config["model_class"]`` names the class (``"CGPDM"``, ``"PCALinear"``); files written before
the tag existed are CGPDM files.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator
from typing import Any, Protocol, TypeVar

import torch

from cgpdm._version import __version__
from cgpdm.data import TrainingData
from cgpdm.serialization import read_payload, write_payload
from cgpdm.validation import check_device

__all__ = ["CACHE_RTOL", "DTYPES", "MODEL_CLASSES", "check_close", "check_stored", "data_tensors", "load_model",
           "model_class_of", "read_model_payload", "read_training_data", "register_model_class", "write_model",
           "wrap_load_errors"]


class _Loadable(Protocol):
    @classmethod
    def load(cls, path: str | os.PathLike[str], device: str | torch.device = "cpu") -> Any: ...


class _Preparer(Protocol):
    dtype: torch.dtype
    device: torch.device

    def prepare_training_data(self, Ys: Any, Us: Any) -> TrainingData: ...


_M = TypeVar("_M", bound=_Loadable)
#: Model classes by file tag (filled by :func:`register_model_class`).
MODEL_CLASSES: dict[str, Any] = {}

DTYPES = {"float32": torch.float32, "float64": torch.float64}
#: Relative tolerance of a stored cache against one recomputed from the stored parameters
#: (loose enough for another device's rounding, tight enough to catch any real change).
CACHE_RTOL = {torch.float64: 1e-6, torch.float32: 1e-2}


def model_class_of(body: dict[str, Any]) -> str | None:
    """The class tag of a payload read by :func:`cgpdm.serialization.read_payload`."""
    config = body["config"]
    found = config.get("model_class", "CGPDM") if isinstance(config, dict) else None
    return found if isinstance(found, str) else None  # a corrupt tag (list, number, ...) is no class


def read_model_payload(path: str | os.PathLike[str], expected: str) -> dict[str, Any]:
    """Read ``path`` and check that it holds an ``expected`` model (ValueError otherwise)."""
    body = read_payload(path)
    found = model_class_of(body)
    if found != expected:
        raise ValueError(f"{str(path)!r} holds a {found!r} model, not a {expected}")
    return body


@contextlib.contextmanager
def wrap_load_errors(path: str | os.PathLike[str], class_name: str) -> Iterator[None]:
    """Report anything that goes wrong while rebuilding a model from a file as a ValueError
    naming the file (a malformed file raises KeyError, TypeError, ... deep inside)."""
    try:
        yield
    except ValueError as exc:
        raise ValueError(f"{str(path)!r} is an inconsistent {class_name} model file: {exc}") from exc
    except (KeyError, TypeError, RuntimeError, AttributeError, IndexError) as exc:
        raise ValueError(f"{str(path)!r} is an inconsistent {class_name} model file: "
                         f"{type(exc).__name__}: {exc}") from exc


def data_tensors(data: TrainingData) -> dict[str, torch.Tensor]:
    """The training data as file tensors ``data.Y`` [N, D], ``data.U`` [N, E], ``data.lengths`` [P]."""
    return {"data.Y": data.Y.cpu(), "data.U": data.U.cpu(),
            "data.lengths": torch.tensor(data.lengths, dtype=torch.int64)}


def write_model(path: str | os.PathLike[str], config: dict[str, Any], tensors: dict[str, torch.Tensor],
                history: dict[str, Any]) -> None:
    """Write one model file: ``config`` must carry ``"model_class"``; the library version is added."""
    write_payload(path, {"library_version": __version__, "config": config, "tensors": tensors, "history": history})


def read_training_data(model: _Preparer, tensors: dict[str, torch.Tensor]) -> TrainingData:
    """Inverse of :func:`data_tensors` for ``model`` (its dtype and device), validated exactly as
    ``model.fit`` validates its data; ValueError if the lengths do not split the data rows."""
    Y, U, lengths = tensors["data.Y"], tensors["data.U"], tensors["data.lengths"]
    if lengths.ndim != 1 or lengths.dtype != torch.int64 or Y.ndim != 2 or U.ndim != 2:
        raise ValueError(f"training data has shapes Y {tuple(Y.shape)}, U {tuple(U.shape)}, lengths "
                         f"{tuple(lengths.shape)} ({lengths.dtype}); expected [N, D], [N, E], [P] int64")
    sizes = [int(n) for n in lengths.tolist()]
    if not sizes or min(sizes) < 2 or sum(sizes) != Y.shape[0] or U.shape[0] != Y.shape[0]:
        raise ValueError(f"sequence lengths {sizes} do not split the training data ({Y.shape[0]} rows of Y, "
                         f"{U.shape[0]} of U) into sequences of at least 2 rows")
    for name, value in (("Y", Y), ("U", U)):
        check_stored(value, f"training data {name}", model.dtype)
    return model.prepare_training_data(list(torch.split(Y.to(model.device), sizes)),
                                        list(torch.split(U.to(model.device), sizes)))


def check_stored(value: torch.Tensor, what: str, dtype: torch.dtype) -> torch.Tensor:
    """A stored floating tensor: of the model's dtype and finite (ValueError naming ``what``)."""
    if value.dtype != dtype:
        raise ValueError(f"{what} has dtype {value.dtype}, expected {dtype}")
    if not bool(torch.isfinite(value).all()):
        raise ValueError(f"{what} contains NaN or inf")
    return value


def check_close(stored: torch.Tensor, recomputed: torch.Tensor, what: str, dtype: torch.dtype,
                against: str = "the stored parameters") -> None:
    """``stored`` equals ``recomputed`` to ``CACHE_RTOL[dtype]`` × its largest entry."""
    scale = max(float(recomputed.abs().max()) if recomputed.numel() else 0.0, torch.finfo(dtype).tiny)
    error = float((stored - recomputed).abs().max()) if stored.numel() else 0.0
    if not error <= CACHE_RTOL[dtype] * scale:
        raise ValueError(f"{what} does not match {against} (max deviation {error:.3g}, "
                         f"relative {error / scale:.3g})")


def register_model_class(tag: str) -> Callable[[type[_M]], type[_M]]:
    """Class decorator: files whose ``config["model_class"]`` is ``tag`` are read by
    ``cls.load(path, device=...)`` in :func:`load_model` (each model class registers itself, so
    this module imports none of them)."""

    def register(cls: type[_M]) -> type[_M]:
        if MODEL_CLASSES.get(tag, cls) is not cls:
            raise ValueError(f"model class tag {tag!r} is already registered to {MODEL_CLASSES[tag].__qualname__}")
        MODEL_CLASSES[tag] = cls
        return cls

    return register


def load_model(path: str | os.PathLike[str], device: str | torch.device = "cpu") -> Any:
    """Read any model file of this package (``CGPDM`` or ``PCALinear``), by its class tag."""
    check_device(device)
    found = model_class_of(read_payload(path))
    if found not in MODEL_CLASSES:
        raise ValueError(f"{str(path)!r} holds an unknown model class {found!r}; known: {sorted(MODEL_CLASSES)}")
    return MODEL_CLASSES[found].load(path, device=device)
