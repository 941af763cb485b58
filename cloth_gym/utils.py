"""Shared helpers: atomic file writes and argument checks.

Atomic file writes: write to a temporary file in the target folder, then ``os.replace``.
A reader (or a crash half-way) never sees a partially written file: the target either
keeps its old content or gets the complete new one. Argument checks: the validators every
public entry point of cloth_gym uses, raising ValueError/TypeError that name the argument
and the expected form.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import numbers
import os
import tempfile
import zipfile
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np


@contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file next to ``path`` for writing; on success it replaces ``path``.

    ``mode`` is ``"wb"`` (binary) or ``"w"`` (UTF-8 text, ``\\n`` line endings). Parent
    folders are created. On any exception the temporary file is removed and ``path`` is
    left untouched. A ``path`` that is a folder is a ValueError (before anything is written).
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"mode must be 'wb' or 'w', got {mode!r}")
    target = check_path(path, "path")
    if target.is_dir():
        raise ValueError(f"path {str(target)!r} is a folder, not a file")
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        text_kwargs: dict[str, Any] = {"encoding": "utf-8", "newline": "\n"} if mode == "w" else {}
        with os.fdopen(fd, mode, **text_kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())  # the content is on disk before the rename makes it visible
        os.chmod(tmp_name, 0o666 & ~_current_umask())  # mkstemp creates 0600 files
        os.replace(tmp_name, target)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise


def atomic_write_csv(path: str | os.PathLike, rows: Sequence[Mapping[str, Any]]) -> Path:
    """``rows`` (dicts, the first one's keys as the header) as a CSV file at ``path``, atomically
    (:func:`atomic_open`); returns the path."""
    with atomic_open(path, "w") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return Path(path)


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# ----------------------------------------------------------------------------- argument checks
# Shared by every public entry point of cloth_gym, so that bad input is reported as what it is
# (the argument's name and the expected form), never as numpy's "could not convert string to
# float" or Python's "too many values to unpack".


def as_real_array(value: Any, name: str, expected: str, *, finite: bool = True) -> np.ndarray:
    """``value`` as a float64 array, or ValueError naming ``name`` and the ``expected`` form.

    Accepts real numbers, (nested) sequences of them, numpy arrays and array-likes (e.g. CPU
    torch tensors) of integers or floats. Refuses strings, bytes, booleans, None, complex
    values (even with a zero imaginary part: the imaginary part is never dropped silently),
    ragged nesting, non-numeric objects and, with ``finite``, NaN/inf (also after widening
    to float64, e.g. an integer too large for a float).
    """
    if isinstance(value, (str, bytes, bytearray)) or value is None:
        raise ValueError(f"{name} must be {expected}, got {_shown(value)}")
    if isinstance(value, (list, tuple)) and _holds_bool(value):  # numpy would turn [False, 0.1] into [0.0, 0.1]
        raise ValueError(f"{name} must be {expected}, got {_shown(value)} (booleans are not numbers here)")
    try:
        with np.errstate(all="ignore"):
            array = np.asarray(value)
    except Exception:  # ragged nesting, tensors that refuse conversion, broken __array__
        raise ValueError(f"{name} must be {expected}, got {_shown(value)}") from None
    if array.dtype.kind == "O":
        array = _object_array_as_float(array, name, expected, value)
    if array.dtype.kind == "c":
        raise ValueError(f"{name} must be {expected} (real, not complex), got {_shown(value)}")
    if array.dtype.kind not in "iuf":
        raise ValueError(f"{name} must be {expected}, got {_shown(value)} (dtype {array.dtype})")
    with np.errstate(all="ignore"):
        array = array.astype(np.float64)
    if finite and not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite ({expected}), got {_shown(value)}")
    return array


def check_real(
    value: Any, name: str, expected: str = "a finite number", *, minimum: float | None = None,
    strict: bool = False, maximum: float | None = None,
) -> float:
    """A finite real scalar as float (no bool, str, complex, NaN); ValueError naming ``name``.

    ``minimum``: lower bound (exclusive if ``strict``); ``maximum``: inclusive upper bound;
    ``expected`` describes the form (and unit).
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.integer, np.floating)):
        raise ValueError(f"{name} must be {expected}, got {_shown(value)}")
    try:
        number = float(value)
    except (OverflowError, ValueError):
        raise ValueError(f"{name} must be {expected}, got {_shown(value)}") from None
    if not math.isfinite(number) or (
        minimum is not None and (number <= minimum if strict else number < minimum)
    ) or (maximum is not None and number > maximum):
        raise ValueError(f"{name} must be {expected}, got {_shown(value)}")
    return number


def check_int(value: Any, name: str, minimum: int | None = None, expected: str | None = None,
              maximum: int | None = None) -> int:
    """An integer (Python or numpy, not bool, not a float) in [``minimum``, ``maximum``] as int;
    ValueError naming ``name``."""
    form = expected or _int_form(minimum, maximum)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, np.integer)):
        raise ValueError(f"{name} must be {form}, got {_shown(value)}")
    number = int(value)  # exact for every Integral, so the bounds compare as before
    if (minimum is not None and number < minimum) or (maximum is not None and number > maximum):
        raise ValueError(f"{name} must be {form}, got {_shown(value)}")
    return number


def _int_form(minimum: int | None, maximum: int | None) -> str:
    if maximum is None:
        return "an integer" if minimum is None else f"an integer >= {minimum}"
    return f"an integer <= {maximum}" if minimum is None else f"an integer in [{minimum}, {maximum}]"


MAX_SEED = 2**63 - 1
"""Largest seed any entry point takes (every seed is an integer in [0, 2⁶³ − 1], the range of
``cgpdm``'s seeds and of a torch generator's; beyond it torch and the models refuse it)."""


def check_seed(value: Any, name: str = "seed") -> int:
    """A seed: an integer (not bool) in [0, :data:`MAX_SEED`]; ValueError naming ``name``."""
    return check_int(value, name, minimum=0, maximum=MAX_SEED, expected="an integer in [0, 2**63 - 1]")


def check_bool(value: Any, name: str) -> bool:
    """A Python or numpy bool as bool (not 0/1, not a string); ValueError naming ``name``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be a bool (True or False), got {_shown(value)}")
    return bool(value)


def check_action(value: Any, shape: tuple[int, ...], name: str = "action") -> np.ndarray:
    """An env action (or a batch of them) as a finite float64 array of exactly ``shape``; ValueError
    naming ``name`` for complex, string, boolean, ragged or non-finite input (:func:`as_real_array`)
    or another shape (never broadcast or reinterpreted: 3 action rows for 4 envs are refused)."""
    action = as_real_array(value, name, f"a finite real array of shape {list(shape)}")
    if action.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {list(shape)}, got {list(action.shape)}")
    return action


def cli_int(minimum: int, expected: str | None = None) -> Callable[[str], int]:
    """An argparse ``type=`` for integer flags >= ``minimum`` (:func:`cloth_gym.cli.integer`): a zero or
    negative count is refused when the flag is parsed (argparse names the flag), never replaced by a
    default or found after a run. ``expected`` replaces the message for a value below ``minimum``."""
    import argparse

    from cloth_gym.cli import integer

    checked = integer(minimum)
    if expected is None:
        return checked

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(expected)
        return value

    parse.__name__ = f"int>={minimum}"
    return parse


#: What numpy, zipfile and zlib raise for a truncated, bit-flipped or foreign ``.npz``.
NPZ_READ_ERRORS = (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError, KeyError)


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every member of the ``.npz`` archive at ``path``, read in full (CRCs checked) with
    ``allow_pickle=False`` (object arrays refused: nothing on disk runs code).

    Raises FileNotFoundError if there is no file, and ValueError naming the file (and the member
    that fails, if one does) for anything that is not a readable archive of plain arrays.
    """
    path = check_path(path, "path")
    if not path.is_file():
        raise FileNotFoundError(f"no .npz file at {str(path)!r}")
    try:
        archive = np.load(path, allow_pickle=False)
    except NPZ_READ_ERRORS as error:
        raise ValueError(f"{path}: not a readable .npz file ({error})") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise ValueError(f"{path}: not a readable .npz file (holds a single {type(archive).__name__}, "
                         "not an .npz archive of named arrays)")
    with archive:
        members = {}
        for key in archive.files:
            try:
                members[key] = archive[key]
            except ValueError as error:  # e.g. object arrays, refused with allow_pickle=False
                raise ValueError(f"{path}: {key} cannot be read ({error})") from None
            except NPZ_READ_ERRORS as error:
                raise ValueError(f"{path}: not a readable .npz file ({key}: {error})") from None
    return members


def check_path(value: Any, name: str) -> Path:
    """A filesystem path (str or os.PathLike) as Path; TypeError naming ``name`` otherwise."""
    if isinstance(value, (str, os.PathLike)) and not isinstance(value, bytes):
        path = Path(value)
        if str(path) == "" or "\x00" in str(path):
            raise ValueError(f"{name} must be a non-empty path without NUL characters, got {value!r}")
        return path
    raise TypeError(f"{name} must be a path (str or os.PathLike), got {type(value).__name__}")


def _holds_bool(value: list | tuple, depth: int = 0) -> bool:
    """Whether a nested list/tuple holds a Python or numpy bool (nesting beyond 32 levels is refused later)."""
    for item in value:
        if isinstance(item, (bool, np.bool_)):
            return True
        if isinstance(item, (list, tuple)) and depth < 32 and _holds_bool(item, depth + 1):
            return True
    return False


def _object_array_as_float(array: np.ndarray, name: str, expected: str, value: Any) -> np.ndarray:
    """An object array whose elements are all real numbers (not bool) as float64; ValueError otherwise."""
    items = array.ravel().tolist()
    if not all(isinstance(x, numbers.Real) and not isinstance(x, bool) for x in items):
        if any(isinstance(x, numbers.Complex) and not isinstance(x, numbers.Real) for x in items):
            raise ValueError(f"{name} must be {expected} (real, not complex), got {_shown(value)}")
        raise ValueError(f"{name} must be {expected}, got {_shown(value)}")
    try:
        return np.array([float(x) for x in items], dtype=np.float64).reshape(array.shape)
    except (OverflowError, ValueError):
        raise ValueError(f"{name} must be {expected}, got {_shown(value)}") from None


def _shown(value: Any, limit: int = 80) -> str:
    """A short repr of ``value`` for error messages."""
    try:
        text = repr(value)
    except Exception:  # a broken __repr__ must not hide the real problem
        text = f"<{type(value).__name__}>"
    text = " ".join(text.split())  # numpy reprs span lines
    return text if len(text) <= limit else text[: limit - 3] + "..."


BOOL_WORDS = {"1": True, "true": True, "yes": True, "0": False, "false": False, "no": False}
"""The spellings a boolean ``name=value`` override takes (any case); anything else is refused."""


def field_overrides(cls: type, pairs: list[str], option: str) -> dict[str, object]:
    """Command-line ``["name=value", ...]`` -> keyword arguments of the dataclass ``cls``, each value
    typed like the field's default (bool: one of :data:`BOOL_WORDS`; tuple: comma-separated numbers;
    int, float, str). ``option`` (e.g. ``"--set"``) names the flag in the ValueError for an unknown
    field, a pair without ``=``, or a value of the wrong type (which also names the field); the
    values' ranges are the dataclass's own checks."""
    defaults = cls()
    names = sorted(f.name for f in dataclasses.fields(cls))
    overrides: dict[str, object] = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        if not sep or name not in names:
            raise ValueError(f"{option} expects name=value with a {cls.__name__} field name {names}, got {pair!r}")
        try:
            overrides[name] = _typed_like(getattr(defaults, name), text.strip())
        except ValueError as error:
            raise ValueError(f"{option} {name}: {error}") from None
    return overrides


def _typed_like(default: Any, text: str) -> Any:
    """``text`` as a value of ``default``'s type; ValueError saying what was expected."""
    if isinstance(default, bool):
        if text.lower() not in BOOL_WORDS:
            raise ValueError(f"expected a bool ({'/'.join(BOOL_WORDS)}), got {text!r}")
        return BOOL_WORDS[text.lower()]
    forms = {tuple: "comma-separated numbers", int: "an integer", float: "a number"}
    try:
        if isinstance(default, tuple):
            return tuple(float(v) for v in text.split(","))
        return type(default)(text)
    except ValueError:
        raise ValueError(f"expected {forms.get(type(default), type(default).__name__)}, got {text!r}") from None


def show_progress(progress: bool | str) -> bool:
    """Whether to draw a progress bar: asked for (True, or a non-empty bar label) AND stderr is a
    terminal (a log file gets no bar updates, so logs stay readable)."""
    import sys

    stream = sys.stderr
    return bool(progress) and stream is not None and hasattr(stream, "isatty") and stream.isatty()
