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
from cgpdm.prediction import CACHE_KEYS, cache_shapes
from cgpdm.serialization import read_payload, write_payload
from cgpdm.validation import TrainingData

if TYPE_CHECKING:
    from cgpdm.model import CGPDM

__all__ = ["DTYPES", "data_tensors", "load_cgpdm", "load_model", "model_class_of", "read_model_payload",
           "read_training_data", "save_cgpdm", "wrap_load_errors"]

DTYPES = {"float32": torch.float32, "float64": torch.float64}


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


def read_training_data(tensors: dict[str, torch.Tensor], device: torch.device) -> TrainingData:
    """Inverse of :func:`data_tensors`, on ``device``."""
    return TrainingData(Y=tensors["data.Y"].to(device), U=tensors["data.U"].to(device),
                        lengths=[int(n) for n in tensors["data.lengths"].tolist()])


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
    """:meth:`cgpdm.CGPDM.load`."""
    body = read_model_payload(path, "CGPDM")
    with wrap_load_errors(path, "CGPDM"):
        config, tensors = body["config"], body["tensors"]
        model = cls(latent_dim=config["latent_dim"], structure=config["structure"],
                    balance=config["balance"], dynamics_noise_floor=config.get("dynamics_noise_floor"),
                    seed=config["seed"], device=device, dtype=DTYPES[config["dtype"]])
        initialise(model, read_training_data(tensors, model.device))
        state = {k.removeprefix("param."): v for k, v in tensors.items() if k.startswith("param.")}
        model.load_state_dict(state, strict=True)
        update_noise_floor(model, model.X.detach()[model._out_idx] - model.X.detach()[model._in_idx],
                           log_w_x(model).detach())
        expected = cache_shapes(model)
        for key in CACHE_KEYS:
            cached = tensors[f"cache.{key}"].to(model.device)
            if cached.shape != expected[key]:
                raise ValueError(f"cached tensor {key!r} has shape {tuple(cached.shape)}")
            setattr(model, f"_{key}", cached)
        history = body["history"]
        model.loss_history = [float(v) for v in history["loss_history"]]
        model.validation_history = [(int(i), float(e)) for i, e in history["validation_history"]]
        model.n_loss_evaluations = int(history["n_loss_evaluations"])
    model._fitted = True
    return model


def load_model(path: str | os.PathLike, device: str | torch.device = "cpu") -> Any:
    """Read any model file of this package (``CGPDM`` or ``PCALinear``), by its class tag."""
    from cgpdm.baselines import PCALinear
    from cgpdm.model import CGPDM

    classes = {"CGPDM": CGPDM, "PCALinear": PCALinear}
    found = model_class_of(read_payload(path))
    if found not in classes:
        raise ValueError(f"{str(path)!r} holds an unknown model class {found!r}; known: {sorted(classes)}")
    return classes[found].load(path, device=device)
