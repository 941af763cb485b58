"""The :class:`~agents.model.cloth_model.ClothModel` file format: one payload file (as ``cgpdm``'s)
holding a config, a few tensors and the inner model's own file, with a SHA-256 digest over every part.

* :func:`register_inner_model` and the registry of inner classes a file may name;
* :func:`write_model_file` (the parts -> one atomic file) and :func:`read_model_file` (the file ->
  the checked parts, handed to a ``restore`` callable that builds the model);
* :func:`digest` and :func:`check_file_parts`: what a file's parts must be.

Version 2 (:data:`FILE_VERSION`): per-sequence starts, the mean held edge and a digest over every part.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch

from agents.model.frames import FRAMES, check_held_nodes
from cgpdm.serialization import read_payload, write_payload
from cgpdm.validation import check_device

__all__ = ["CONFIG_TYPES", "FILE_KIND", "FILE_VERSION", "REQUIRED_METHODS", "TENSOR_DTYPES", "check_file_parts",
           "digest", "inner_registry", "read_model_file", "register_inner_model", "write_model_file"]

FILE_KIND = "agents.ClothModel"
FILE_VERSION = 2  # 2: per-sequence starts, the mean held edge and a digest over every part
CONFIG_TYPES = {"kind": str, "kind_version": int, "frame": str, "held_nodes": list, "inner_class": str,
                "observation_dim": int, "control_dim": int, "side": float, "ee0_spread": float, "digest": str}
TENSOR_DTYPES = {"ee0": torch.float64, "held_offsets": torch.float64, "train_starts": torch.float64,
                 "edge_mean": torch.float64, "inner_file": torch.uint8}
REQUIRED_METHODS = ("fit", "predict", "rollout", "decode", "encode", "dynamics", "save", "load")
_INNER_REGISTRY: dict[str, type[Any]] = {}

_ModelT = TypeVar("_ModelT")


def register_inner_model(cls: type[Any], name: str | None = None) -> type[Any]:
    """Make ``cls`` (a class with the CGPDM API and ``save``/classmethod ``load``) loadable as the
    inner model of a saved :class:`ClothModel`, under ``name`` (default ``cls.__name__``).
    Returns ``cls`` (usable as a decorator)."""
    if not isinstance(cls, type):
        raise TypeError(f"cls must be a class, got {type(cls).__name__}")
    missing = [m for m in REQUIRED_METHODS if not callable(getattr(cls, m, None))]
    if missing:
        raise TypeError(f"{cls.__name__} lacks the CGPDM API methods {missing}")
    _INNER_REGISTRY[name or cls.__name__] = cls
    return cls


def inner_registry() -> dict[str, type[Any]]:
    """Known inner classes: ``CGPDM``, ``PCALinear`` (when :mod:`cgpdm.baselines` provides it) and
    any registered with :func:`register_inner_model`."""
    from cgpdm import CGPDM

    _INNER_REGISTRY.setdefault("CGPDM", CGPDM)
    if "PCALinear" not in _INNER_REGISTRY:
        try:
            from cgpdm.baselines import PCALinear
        except ImportError:
            pass
        else:
            _INNER_REGISTRY["PCALinear"] = PCALinear
    return _INNER_REGISTRY


def write_model_file(path: str | os.PathLike, inner: Any, *, frame: str, held_nodes: tuple[int, ...],
                     observation_dim: int, control_dim: int, side: float, ee0_spread: float, ee0: np.ndarray,
                     held_offsets: np.ndarray, train_starts: np.ndarray, edge_mean: np.ndarray) -> Path:
    """Write a fitted model's parts and the inner model (its own file's bytes, with its class name) to
    one file, atomically, with a SHA-256 digest over every part. Returns the path."""
    name = next((n for n, cls in inner_registry().items() if type(inner) is cls), None)
    if name is None:
        raise ValueError(f"the inner model class {type(inner).__name__} is not registered; "
                         "call agents.model.cloth_model.register_inner_model(cls) first")
    with tempfile.TemporaryDirectory() as tmp:
        inner_path = Path(tmp) / "inner.pt"
        inner.save(inner_path)
        inner_bytes = inner_path.read_bytes()
    from cgpdm import __version__

    config = {"kind": FILE_KIND, "kind_version": FILE_VERSION, "frame": frame,
              "held_nodes": list(held_nodes), "inner_class": name, "observation_dim": observation_dim,
              "control_dim": control_dim, "side": side, "ee0_spread": ee0_spread}
    tensors = {"ee0": torch.from_numpy(ee0.copy()), "held_offsets": torch.from_numpy(held_offsets.copy()),
               "train_starts": torch.from_numpy(train_starts.copy()),
               "edge_mean": torch.from_numpy(edge_mean.copy()),
               "inner_file": torch.frombuffer(bytearray(inner_bytes), dtype=torch.uint8)}
    config["digest"] = digest(config, tensors)
    return write_payload(path, {"library_version": __version__, "config": config, "tensors": tensors,
                                "history": {}})


def read_model_file(path: str | os.PathLike, device: str | torch.device,
                    restore: Callable[[Any, dict[str, Any], dict[str, torch.Tensor]], _ModelT]) -> _ModelT:
    """Read a file written by :func:`write_model_file`: check ``device`` (first), the file's kind and
    version, every config field and tensor (:func:`check_file_parts`), load the inner model of the
    named class on ``device`` and return ``restore(inner, config, tensors)``.

    Raises:
        FileNotFoundError: no file at ``path``.
        TypeError / ValueError: ``device`` is not a device (naming ``device``).
        ValueError: corrupt, foreign or inconsistent file (what ``restore`` raises as KeyError,
            TypeError, ValueError or OSError included), or an unknown inner class (each naming the file).
    """
    device = check_device(device)
    body = read_payload(path)
    config, tensors = body["config"], body["tensors"]
    where = f"{str(path)!r}"
    if not isinstance(config, dict) or config.get("kind") != FILE_KIND:
        raise ValueError(f"{where} is not a ClothModel file (a bare inner-model file? load it with its class)")
    if config.get("kind_version") != FILE_VERSION:
        raise ValueError(f"{where} has ClothModel file version {config.get('kind_version')!r}; "
                         f"this library reads {FILE_VERSION} (save the model again)")
    try:
        check_file_parts(config, tensors)
        inner_cls = inner_registry().get(config["inner_class"])
        if inner_cls is None:
            raise ValueError(f"unknown inner model class {config['inner_class']!r}; known: {sorted(inner_registry())}")
        with tempfile.TemporaryDirectory() as tmp:
            inner_path = Path(tmp) / "inner.pt"
            inner_path.write_bytes(tensors["inner_file"].numpy().tobytes())
            accepts_device = "device" in inspect.signature(inner_cls.load).parameters
            inner = inner_cls.load(inner_path, device=device) if accepts_device else inner_cls.load(inner_path)
        return restore(inner, config, tensors)
    except (KeyError, TypeError, ValueError, OSError) as exc:
        raise ValueError(f"{where} is an inconsistent ClothModel file: {type(exc).__name__}: {exc}") from exc


def digest(config: dict[str, Any], tensors: dict[str, torch.Tensor]) -> str:
    """SHA-256 over the config (without ``digest``, canonical JSON) and every tensor's name, dtype, shape and bytes."""
    h = hashlib.sha256(json.dumps({k: v for k, v in config.items() if k != "digest"}, sort_keys=True).encode())
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def check_file_parts(config: dict[str, Any], tensors: Any) -> None:
    """Every config field and tensor of a ClothModel file has its type, dtype, shape and range, and
    the digest matches (ValueError naming the field otherwise)."""
    if set(config) != set(CONFIG_TYPES):
        raise ValueError(f"config fields {sorted(config)} differ from {sorted(CONFIG_TYPES)}")
    for key, kind in CONFIG_TYPES.items():
        if type(config[key]) is not kind:
            raise ValueError(f"config {key} must be a {kind.__name__}, got {config[key]!r}")
    if config["frame"] not in FRAMES:
        raise ValueError(f"config frame must be one of {FRAMES}, got {config['frame']!r}")
    check_held_nodes(config["held_nodes"])
    if not isinstance(tensors, dict) or set(tensors) != set(TENSOR_DTYPES):
        raise ValueError(f"tensors must be {sorted(TENSOR_DTYPES)}")
    for key, dtype in TENSOR_DTYPES.items():
        t = tensors[key]
        if not isinstance(t, torch.Tensor) or t.dtype != dtype:
            raise ValueError(f"tensor {key} must be {dtype}")
        if dtype == torch.float64 and not torch.isfinite(t).all():
            raise ValueError(f"tensor {key} is not finite")
    shapes = {"ee0": (3,), "edge_mean": (3,)}
    for key, shape in shapes.items():
        if tuple(tensors[key].shape) != shape:
            raise ValueError(f"tensor {key} has shape {tuple(tensors[key].shape)}, expected {shape}")
    if tensors["train_starts"].ndim != 2 or tensors["train_starts"].shape[0] < 1 or tensors["train_starts"].shape[1] != 3:
        raise ValueError(f"tensor train_starts has shape {tuple(tensors['train_starts'].shape)}, expected [P >= 1, 3]")
    if tensors["inner_file"].ndim != 1:
        raise ValueError("tensor inner_file must be 1-D bytes")
    if config["digest"] != digest(config, tensors):
        raise ValueError("its parts do not match their digest (a field, tensor or the inner model was changed)")
