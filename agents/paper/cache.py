"""The sweep's disk cache: one ``<key>.npz`` per finished fit, named by the SHA-256 of its
:class:`~agents.paper.experiments.FitSpec` (:meth:`FitSpec.key`), written atomically.

A cached fit is reused only when its file is readable (every member's CRC checked), holds the
same spec and the same model settings (:func:`agents.paper.experiments.model_fingerprint`: a fit
made under other library defaults is refitted) and arrays of the dtypes and shapes a fit of the
spec produces; anything else is a miss (refit), never an error.

The spec and result types and the model fingerprint are those of :mod:`agents.paper.experiments`,
which imports this module (and re-exports :class:`FitCache`): they are looked up there when used.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cloth_gym.utils import atomic_open, read_npz

if TYPE_CHECKING:
    from agents.paper.experiments import FitResult, FitSpec

__all__ = ["FitCache"]


class FitCache:
    """One ``<key>.npz`` per finished fit under ``directory`` (atomic writes; corrupt files are ignored)."""

    _ARRAYS = ("errors", "loss_history", "train_latents", "test_latents", "first_prediction")

    def __init__(self, directory: str | os.PathLike) -> None:
        self.directory = Path(directory)

    def path(self, spec: FitSpec) -> Path:
        return self.directory / f"{spec.key()}.npz"

    def load(self, spec: FitSpec) -> FitResult | None:
        """The cached result of ``spec``, or None (refit) if absent, unreadable (truncated, bit-flipped:
        :func:`cloth_gym.utils.read_npz` checks every member's CRC), for another spec or model
        settings, or holding arrays of the wrong dtype or shape for ``spec``."""
        from agents.paper import experiments  # (imports this module)

        path = self.path(spec)
        if not path.is_file():
            return None
        try:
            npz = read_npz(path)
            if str(npz["spec_json"]) != spec.to_json():
                return None
            if "model_fingerprint" in npz and str(npz["model_fingerprint"]) != experiments.model_fingerprint(spec):
                return None  # made under other model settings / library defaults
            arrays = {name: npz[name] for name in self._ARRAYS}
            wall = float(npz["wall_s"])
            cpu = float(npz["cpu_s"]) if "cpu_s" in npz else float("nan")
        except (ValueError, KeyError, TypeError):
            return None
        if not _cached_arrays_fit(spec, arrays):
            return None
        return experiments.FitResult(wall_s=wall, cached=True, cpu_s=cpu, **arrays)

    def save(self, spec: FitSpec, result: FitResult) -> Path:
        from agents.paper import experiments  # (imports this module)

        path = self.path(spec)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, spec_json=np.array(spec.to_json()), wall_s=np.float64(result.wall_s),
                            cpu_s=np.float64(result.cpu_s), model_fingerprint=np.array(experiments.model_fingerprint(spec)),
                            **{name: getattr(result, name) for name in self._ARRAYS})
        with atomic_open(path, "wb") as handle:
            handle.write(buffer.getvalue())
        return path


def _cached_arrays_fit(spec: FitSpec, arrays: dict[str, np.ndarray]) -> bool:
    """Whether cached arrays are real floats of the shapes a fit of ``spec`` produces."""
    if any(a.dtype.kind != "f" for a in arrays.values()):
        return False
    n_test = len(spec.test)
    return (arrays["errors"].shape == (n_test,) and arrays["loss_history"].ndim == 1
            and arrays["train_latents"].ndim == 3 and arrays["test_latents"].ndim == 3
            and arrays["test_latents"].shape[0] == n_test and arrays["first_prediction"].ndim == 2)
