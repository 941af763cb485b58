"""Saving and loading models (one file each, atomic; the format is :mod:`cgpdm.serialization`).

* :func:`save_cgpdm` / :func:`load_cgpdm`: a :class:`cgpdm.CGPDM` (parameters, the cached
  predictive tensors :data:`cgpdm.prediction.CACHE_KEYS`, training data, fit history);
* helpers shared with :class:`cgpdm.baselines.PCALinear` (class tag, dtype, training data,
  error wrapping), so every model file is read with the same checks;
* :func:`load_model`: read any model file of this package, dispatching on its class tag.

``config["model_class"]`` names the class (``"CGPDM"``, ``"PCALinear"``); files written before
the tag existed are CGPDM files.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import torch

from cgpdm.objective import initialise, log_w_x, update_noise_floor
from cgpdm.prediction import CACHE_KEYS, cache_shapes, refresh_cache
from cgpdm.serialization import read_payload, write_payload
from cgpdm.validation import TrainingData, check_device

if TYPE_CHECKING:
    from cgpdm.model import CGPDM

__all__ = ["DTYPES", "data_tensors", "load_cgpdm", "load_model", "model_class_of", "read_model_payload",
           "read_training_data", "save_cgpdm", "wrap_load_errors", "check_close", "check_stored",
           "CACHE_RTOL"]

DTYPES = {"float32": torch.float32, "float64": torch.float64}
#: Relative tolerance of a stored cache against one recomputed from the stored parameters
#: (loose enough for another device's rounding, tight enough to catch any real change).
CACHE_RTOL = {torch.float64: 1e-6, torch.float32: 1e-2}


def model_class_of(body: dict[str, Any]) -> str | None:
    """The class tag of a payload read by :func:`cgpdm.serialization.read_payload`."""
    config = body["config"]
    return config.get("model_class", "CGPDM") if isinstance(config, dict) else None


def read_model_payload(path: str | os.PathLike, expected: str) -> dict[str, Any]:
    """Read ``path`` and check that it holds an ``expected`` model (ValueError otherwise)."""
    body = read_payload(path)
    found = model_class_of(body)
    if found != expected:
        raise ValueError(f"{str(path)!r} holds a {found!r} model, not a {expected}")
    return body


@contextlib.contextmanager
def wrap_load_errors(path: str | os.PathLike, class_name: str) -> Iterator[None]:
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


def read_training_data(model: Any, tensors: dict[str, torch.Tensor]) -> TrainingData:
    """Inverse of :func:`data_tensors` for ``model`` (its dtype and device), validated exactly as
    ``model.fit`` validates its data; ValueError if the lengths do not split the data rows."""
    Y, U, lengths = tensors["data.Y"], tensors["data.U"], tensors["data.lengths"]
    if lengths.ndim != 1 or lengths.dtype != torch.int64 or Y.ndim != 2 or U.ndim != 2:
        raise ValueError(f"training data has shapes Y {tuple(Y.shape)}, U {tuple(U.shape)}, lengths "
                         f"{tuple(lengths.shape)} ({lengths.dtype}); expected [N, D], [N, E], [P] int64")
    lengths = [int(n) for n in lengths.tolist()]
    if not lengths or min(lengths) < 2 or sum(lengths) != Y.shape[0] or U.shape[0] != Y.shape[0]:
        raise ValueError(f"sequence lengths {lengths} do not split the training data ({Y.shape[0]} rows of Y, "
                         f"{U.shape[0]} of U) into sequences of at least 2 rows")
    for name, value in (("Y", Y), ("U", U)):
        check_stored(value, f"training data {name}", model.dtype)
    return model._prepare_training_data(list(torch.split(Y.to(model.device), lengths)),
                                        list(torch.split(U.to(model.device), lengths)))


def save_cgpdm(model: CGPDM, path: str | os.PathLike) -> None:
    """:meth:`cgpdm.CGPDM.save`."""
    model._require_fitted()
    from cgpdm import __version__

    tensors = {f"param.{k}": v.detach().cpu() for k, v in model.state_dict().items()}
    tensors.update({f"cache.{k}": getattr(model, f"_{k}").detach().cpu() for k in CACHE_KEYS})
    tensors.update(data_tensors(model._data))
    config = {"model_class": "CGPDM", "latent_dim": model.latent_dim, "structure": model.structure,
              "balance": model.balance, "dynamics_noise_floor": model.dynamics_noise_floor,
              "seed": model.seed, "dtype": str(model.dtype).removeprefix("torch.")}
    history = {"loss_history": [float(v) for v in model.loss_history],
               "validation_history": [[int(i), float(e)] for i, e in model.validation_history],
               "n_loss_evaluations": int(model.n_loss_evaluations)}
    write_payload(path, {"library_version": __version__, "config": config, "tensors": tensors,
                         "history": history})


def load_cgpdm(cls: type[CGPDM], path: str | os.PathLike, device: str | torch.device = "cpu") -> CGPDM:
    """:meth:`cgpdm.CGPDM.load`: rebuild the model, then check the file against itself — the
    training data as :meth:`~cgpdm.CGPDM.fit` would, every parameter and cached tensor finite
    and of the right shape and dtype, and the cache equal to one recomputed from the parameters
    (to :data:`CACHE_RTOL`); the stored cache is then used, so predictions are bit-identical."""
    device = check_device(device)  # a bad argument is not a bad file
    body = read_model_payload(path, "CGPDM")
    with wrap_load_errors(path, "CGPDM"):
        config, tensors = body["config"], body["tensors"]
        model = cls(latent_dim=config["latent_dim"], structure=config["structure"],
                    balance=config["balance"], dynamics_noise_floor=config.get("dynamics_noise_floor"),
                    seed=config["seed"], device=device, dtype=DTYPES[config["dtype"]])
        initialise(model, read_training_data(model, tensors))
        state = {k.removeprefix("param."): v for k, v in tensors.items() if k.startswith("param.")}
        for key, value in state.items():
            check_stored(value, f"parameter {key!r}", model.dtype)
        model.load_state_dict(state, strict=True)
        stored = {}
        expected = cache_shapes(model)
        for key in CACHE_KEYS:
            cached = tensors[f"cache.{key}"].to(model.device)
            if cached.shape != expected[key]:
                raise ValueError(f"cached tensor {key!r} has shape {tuple(cached.shape)}, expected {expected[key]}")
            stored[key] = check_stored(cached, f"cached tensor {key!r}", model.dtype)
        refresh_cache(model)  # from the stored parameters
        for key in CACHE_KEYS:
            recomputed = getattr(model, f"_{key}")
            if key == "linear_encoder":
                # A least-squares solution is not unique when Y is rank-deficient (N < D, constant
                # columns): compare what it computes on the training data, which is unique.
                check_close(model._Yc @ stored[key], model._Yc @ recomputed, f"cached tensor {key!r}",
                            model.dtype)
            else:
                check_close(stored[key], recomputed, f"cached tensor {key!r}", model.dtype)
            setattr(model, f"_{key}", stored[key])
        history = body["history"]
        model.loss_history = [float(v) for v in history["loss_history"]]
        model.validation_history = [(int(i), float(e)) for i, e in history["validation_history"]]
        model.n_loss_evaluations = int(history["n_loss_evaluations"])
    model._fitted = True
    return model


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


def load_model(path: str | os.PathLike, device: str | torch.device = "cpu") -> Any:
    """Read any model file of this package (``CGPDM`` or ``PCALinear``), by its class tag."""
    from cgpdm.baselines import PCALinear
    from cgpdm.model import CGPDM

    check_device(device)
    classes = {"CGPDM": CGPDM, "PCALinear": PCALinear}
    found = model_class_of(read_payload(path))
    if found not in classes:
        raise ValueError(f"{str(path)!r} holds an unknown model class {found!r}; known: {sorted(classes)}")
    return classes[found].load(path, device=device)
