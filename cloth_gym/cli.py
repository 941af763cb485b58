"""The command line's one error path, used by every script under ``scripts/``.

A bad flag value ends the script with exit status 2 and one ``error:`` line naming the flag (after
argparse's usage line), before any work: argparse's own ``parser.error``. Two stages feed it:

* flag types (``type=`` of ``add_argument``): :func:`integer`, :func:`real`, :func:`seed`,
  :func:`fraction`, :func:`input_file`, :func:`output_dir`, :func:`output_file` refuse a value
  as it is parsed, with the checks of :mod:`cloth_gym.utils` (``check_int``, ``check_real``,
  ``check_seed``), so the command line takes exactly what the library takes;
* after ``parser.parse_args(argv)``, the script's checks of the parsed values (cross-flag rules, configs built
  from the flags, files loaded) run inside ``with checking(parser):``: a ValueError, TypeError or
  OSError raised there becomes ``parser.error``; inside ``with about("--flag"):`` the message names
  that flag.

    def parse_args(argv=None):
        parser = argparse.ArgumentParser()
        parser.add_argument("--goals", type=cli.integer(1), default=50)
        parser.add_argument("--cloth", nargs="+", default=[])
        args = parser.parse_args(argv)
        with cli.checking(parser), cli.about("--cloth"):
            args.cloth = field_overrides(ClothConfig, args.cloth, "--cloth")
            ClothConfig(**args.cloth)
        return args
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from cloth_gym.utils import MAX_SEED, check_int, check_real, check_seed

#: What :func:`checking` and :func:`about` turn into a flag error (anything else is a bug, not bad input).
INPUT_ERRORS = (ValueError, TypeError, OSError)


class FlagError(ValueError):
    """A bad value of the command-line flag ``flag``."""

    def __init__(self, flag: str, message: str) -> None:
        self.flag = flag
        text = one_line(message)
        if text.startswith((f"{flag} ", f"{flag}:")):  # already names it (e.g. field_overrides' errors)
            text = text[len(flag):].lstrip(": ")
        super().__init__(f"argument {flag}: {text}")


def one_line(message: str) -> str:
    """``message`` with its line breaks and runs of spaces collapsed (the error is one line)."""
    return " ".join(str(message).split())


@contextmanager
def about(flag: str) -> Iterator[None]:
    """Errors of bad input (:data:`INPUT_ERRORS`) raised inside are about ``flag``: re-raised as a
    :class:`FlagError` naming it (an error already naming another flag passes unchanged)."""
    try:
        yield
    except FlagError:
        raise
    except INPUT_ERRORS as error:
        raise FlagError(flag, str(error)) from None


@contextmanager
def checking(parser: argparse.ArgumentParser) -> Iterator[None]:
    """Bad input (:data:`INPUT_ERRORS`) raised inside ends the program through ``parser.error``: exit 2,
    one line (a :class:`FlagError`'s names its flag). Wraps a script's checks of its parsed flags."""
    try:
        yield
    except INPUT_ERRORS as error:
        parser.error(one_line(str(error)))


def _typed(name: str, convert: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse type: ``convert(text)``, its ValueError/TypeError/OSError as argparse's own error."""

    def parse_one(text: str) -> Any:
        try:
            return convert(text)
        except INPUT_ERRORS as error:
            raise argparse.ArgumentTypeError(one_line(str(error)).removeprefix(f"{_VALUE} ")) from None

    parse_one.__name__ = name  # argparse shows it for values it cannot convert
    return parse_one


_VALUE = "value"  # the name the checks give a flag's value; argparse's message names the flag instead


def _int_of(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"expected an integer, got {text!r}") from None


def _float_of(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"expected a number, got {text!r}") from None


def integer(minimum: int | None = None, maximum: int | None = None) -> Callable[[str], int]:
    """Type of an integer flag in [``minimum``, ``maximum``] (``cloth_gym.utils.check_int``)."""
    return _typed("integer", lambda text: check_int(_int_of(text), _VALUE, minimum, maximum=maximum))


def seed(offset: int = 0) -> Callable[[str], int]:
    """Type of a seed flag: an integer in [0, 2⁶³ − 1] (``cloth_gym.utils.check_seed``); with ``offset``,
    in [0, 2⁶³ − 1 − offset], for a script that also seeds with ``seed + offset``."""
    if offset:
        return integer(0, MAX_SEED - offset)
    return _typed("seed", lambda text: check_seed(_int_of(text), _VALUE))


def real(minimum: float | None = None, maximum: float | None = None, strict: bool = False,
         unit: str = "") -> Callable[[str], float]:
    """Type of a number flag: finite, >= ``minimum`` (> with ``strict``), <= ``maximum``
    (``cloth_gym.utils.check_real``; NaN and inf are refused)."""
    low = "" if minimum is None else f"{'>' if strict else '>='} {minimum:g}"
    high = "" if maximum is None else f"<= {maximum:g}"
    bounds = " and ".join(b for b in (low, high) if b)
    expected = "a finite number" + (f" {bounds}" if bounds else "") + (f" {unit}" if unit else "")
    return _typed("real", lambda text: check_real(_float_of(text), _VALUE, expected, minimum=minimum,
                                                   strict=strict, maximum=maximum))


def fraction() -> Callable[[str], float]:
    """Type of a share: a number in [0, 1]."""
    return real(0.0, 1.0)


def _input_file(text: str) -> Path:
    path = Path(text)
    if not path.exists():
        raise ValueError(f"no file at {text!r}")
    if not path.is_file():
        raise ValueError(f"{text!r} is not a file")
    return path


def input_file() -> Callable[[str], Path]:
    """Type of a file that is read: it must exist and be a file (not a folder)."""
    return _typed("file", _input_file)


_STEM_CHARACTERS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-.")


def _file_stem(text: str) -> str:
    if not text or not set(text) <= _STEM_CHARACTERS or text.strip(".") == "":
        raise ValueError(f"{text!r} is not a file-name stem (letters, digits, '_', '-', '.'; no folders)")
    return text


def file_stem() -> Callable[[str], str]:
    """Type of a file-name stem or prefix written inside a fixed folder (no separators, not '.' or '..')."""
    return _typed("file-name stem", _file_stem)


def _output(text: str, folder: bool) -> Path:
    path = Path(text)
    if text == "":
        raise ValueError("expected a path, got ''")
    if folder and path.exists() and not path.is_dir():
        raise ValueError(f"{text!r} exists and is not a folder")
    if not folder and path.is_dir():
        raise ValueError(f"{text!r} is a folder, not a file")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ValueError(f"{str(parent)!r} (a parent of {text!r}) is a file, not a folder")
            break
    return path


def output_dir() -> Callable[[str], Path]:
    """Type of a folder that is written: absent (it is created) or a folder, under no file."""
    return _typed("folder", lambda text: _output(text, folder=True))


def output_file() -> Callable[[str], Path]:
    """Type of a file that is written: not a folder, under no file."""
    return _typed("file", lambda text: _output(text, folder=False))


@contextmanager
def about_fields(flags: dict[str, str]) -> Iterator[None]:
    """Like :func:`about` for a config built from several flags: an error whose message starts with a
    field name of ``flags`` (``{"iterations": "--iterations", ...}``), possibly after a ``"section: "``
    prefix such as ``"policy: "``, is about that field's flag; any other is re-raised unchanged."""
    try:
        yield
    except FlagError:
        raise
    except INPUT_ERRORS as error:
        message = str(error)
        for text in (message.split(": ", 1)[-1], message):  # the field after a section prefix first
            for field, flag in flags.items():
                if text.startswith(f"{field} ") or text.startswith(f"{field}:"):
                    raise FlagError(flag, message) from None
        raise
