"""Single-file persistence for :class:`cgpdm.CGPDM`.

The file is ``torch.save`` of a plain dict (tensors, lists, str, int, float, bool, None only),
read back with ``torch.load(weights_only=True)``, so loading never executes pickled code::

    {"format": "cgpdm", "format_version": 1, "library_version": str,
     "config": {...}, "tensors": {name: Tensor}, "history": {...}}

Writes are atomic: a temporary file in the target directory, then ``os.replace``.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch

__all__ = ["FORMAT_TAG", "FORMAT_VERSION", "read_payload", "write_payload"]

FORMAT_TAG = "cgpdm"
FORMAT_VERSION = 1
_REQUIRED_KEYS = ("format", "format_version", "library_version", "config", "tensors", "history")


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_payload(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Atomically write ``payload`` (with the format tag added) to ``path``; returns the path."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"path {str(path)!r} is a directory, expected a file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {"format": FORMAT_TAG, "format_version": FORMAT_VERSION, **payload}
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            torch.save(body, handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_current_umask())  # mkstemp creates 0600 files; honour the umask
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_payload(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read and check a file written by :func:`write_payload`.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: the file is corrupt, truncated, not a CGPDM file, or of an unknown version.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no CGPDM model file at {str(path)!r}")
    try:
        body = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt zip/pickle data
        raise ValueError(
            f"{str(path)!r} is not a readable CGPDM model file (corrupt, truncated or foreign): "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    if not isinstance(body, dict) or body.get("format") != FORMAT_TAG:
        raise ValueError(f"{str(path)!r} is not a CGPDM model file (missing format tag {FORMAT_TAG!r})")
    if body.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{str(path)!r} has CGPDM file format version {body.get('format_version')!r}; "
            f"this library reads version {FORMAT_VERSION}"
        )
    missing = [key for key in _REQUIRED_KEYS if key not in body]
    if missing:
        raise ValueError(f"{str(path)!r} is an incomplete CGPDM model file (missing {missing})")
    if not isinstance(body["tensors"], dict) or not all(
        isinstance(v, torch.Tensor) for v in body["tensors"].values()
    ):
        raise ValueError(f"{str(path)!r} is a malformed CGPDM model file ('tensors' must map names to tensors)")
    return body
