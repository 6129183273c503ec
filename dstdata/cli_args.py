"""Argument types and the parser class shared by the ``dstdata`` and ``dsttrain`` commands.

Every numeric or path option of both CLIs is parsed by one of the ``type=`` validators below,
so a bad value is refused before any work starts, with a message naming the option, the value
and what was expected.  :class:`ArgParser` prints argparse's own usage errors as one line,
``UsageError: PROG: --flag: message``, and exits 2 (no usage block, no traceback)::

    >>> positive_int("3")
    3
    >>> size_hxw("320x1024")
    (320, 1024)

Each validator carries ``bad_examples``: values it must refuse (the CLI argument test feeds
them to every option that uses it).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from collections.abc import Callable
from typing import NoReturn, TypeVar

__all__ = [
    "DEVICES",
    "ArgParser",
    "add_scheduler",
    "byte_size",
    "existing_dir",
    "existing_file",
    "factor",
    "finite_float",
    "non_negative_float",
    "non_negative_int",
    "open_interval",
    "output_dir",
    "output_file",
    "output_path",
    "percentage",
    "positive_float",
    "positive_int",
    "probability",
    "scheduler_spec",
    "size_hxw",
    "size_hxw32",
    "size_wxh",
]

#: The values of every ``--device`` option.
DEVICES = ("cpu", "cuda")

T = TypeVar("T")
N = TypeVar("N", int, float)


class ArgParser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` whose usage errors are one line on stderr,
    ``UsageError: PROG: MESSAGE (see PROG --help)``, with exit status 2.  Subcommand parsers
    made with ``add_subparsers().add_parser`` are of this class too."""

    def error(self, message: str) -> NoReturn:
        message = re.sub(r"^argument ([^:]+): ", r"\1: ", message).replace("\n", " ")
        sys.stderr.write(f"UsageError: {self.prog}: {message} (see {self.prog} --help)\n")
        sys.exit(2)


def _validator(
    name: str, bad: tuple[str, ...]
) -> Callable[[Callable[[str], T]], Callable[[str], T]]:
    def wrap(fn: Callable[[str], T]) -> Callable[[str], T]:
        fn.__name__ = name
        fn.bad_examples = bad  # type: ignore[attr-defined]
        return fn

    return wrap


def _fail(text: str, expected: str) -> NoReturn:
    raise argparse.ArgumentTypeError(f"{text!r}: expected {expected}")


def _int(text: str, expected: str) -> int:
    try:
        return int(text)
    except ValueError:
        _fail(text, expected)


def _float(text: str, expected: str) -> float:
    try:
        value = float(text)
    except ValueError:
        _fail(text, expected)
    if not math.isfinite(value):
        _fail(text, expected)
    return value


def _bounded(parse: Callable[[str, str], N], text: str, expected: str,
             ok: Callable[[N], bool]) -> N:
    """``parse(text)``, refused with ``expected`` unless ``ok(value)``."""
    value = parse(text, expected)
    if not ok(value):
        _fail(text, expected)
    return value


@_validator("positive_int", ("0", "-1", "1.5", "x"))
def positive_int(text: str) -> int:
    """An integer >= 1 (a count of frames, steps, workers, …)."""
    return _bounded(_int, text, "an integer >= 1", lambda v: v >= 1)


_UNITS = {"": 1, "K": 10**3, "M": 10**6, "G": 10**9, "T": 10**12,
          "KI": 2**10, "MI": 2**20, "GI": 2**30, "TI": 2**40}


@_validator("byte_size", ("0", "-5G", "1.5.G", "12X", "G"))
def byte_size(text: str) -> int:
    """A positive number of bytes: ``800000000``, ``800M``, ``50G``, ``1.5T`` (powers of
    1000) or ``512Mi``/``2Gi`` (powers of 1024); a trailing ``B`` is allowed."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([KMGT]i?)?[bB]?\s*", text, flags=re.IGNORECASE)
    expected = "a positive byte count such as 800M, 50G or 2Gi"
    if m is None:
        _fail(text, expected)
    value = int(float(m.group(1)) * _UNITS[(m.group(2) or "").upper()])
    if value < 1:
        _fail(text, expected)
    return value


@_validator("non_negative_int", ("-1", "1.5", "x"))
def non_negative_int(text: str) -> int:
    """An integer >= 0 (an index, a seed, a number of extra processes, pixels)."""
    return _bounded(_int, text, "an integer >= 0", lambda v: v >= 0)


@_validator("finite_float", ("nan", "inf", "x"))
def finite_float(text: str) -> float:
    """Any finite number."""
    return _float(text, "a finite number")


@_validator("positive_float", ("0", "-1", "nan", "inf", "x"))
def positive_float(text: str) -> float:
    """A finite number > 0 (a length in metres, a focal in pixels, a learning rate)."""
    return _bounded(_float, text, "a finite number > 0", lambda v: v > 0)


@_validator("non_negative_float", ("-1", "nan", "inf", "x"))
def non_negative_float(text: str) -> float:
    """A finite number >= 0."""
    return _bounded(_float, text, "a finite number >= 0", lambda v: v >= 0)


@_validator("probability", ("-0.1", "1.5", "nan", "x"))
def probability(text: str) -> float:
    """A number in [0, 1]."""
    return _bounded(_float, text, "a number in [0, 1]", lambda v: 0 <= v <= 1)


@_validator("factor", ("0", "-0.5", "1.5", "nan", "x"))
def factor(text: str) -> float:
    """A multiplicative factor in (0, 1] (a learning-rate drop)."""
    return _bounded(_float, text, "a factor in (0, 1]", lambda v: 0 < v <= 1)


@_validator("percentage", ("0", "-1", "101", "nan", "x"))
def percentage(text: str) -> float:
    """A percentage in (0, 100]."""
    return _bounded(_float, text, "a percentage in (0, 100]", lambda v: 0 < v <= 100)


def open_interval(lo: float, hi: float, unit: str = "") -> Callable[[str], float]:
    """A validator for a finite number strictly between ``lo`` and ``hi``."""
    expected = f"a number in ({lo:g}, {hi:g}){' ' + unit if unit else ''}"

    def check(text: str) -> float:
        return _bounded(_float, text, expected, lambda v: lo < v < hi)

    bad = (f"{lo:g}", f"{hi:g}", "nan", "x")
    return _validator(f"number in ({lo:g}, {hi:g})", bad)(check)


def _two_ints(text: str, order: str, multiple: int = 1) -> tuple[int, int]:
    example = {"HxW": "320x1024", "WxH": "1024x320"}[order]
    if multiple > 1:
        expected = f"{order} in pixels, both positive multiples of {multiple}, e.g. {example}"
    else:
        expected = f"{order} in pixels, both positive, e.g. {example}"
    parts = text.lower().replace("×", "x").split("x")
    if len(parts) != 2:
        _fail(text, expected)
    try:
        a, b = (int(p) for p in parts)
    except ValueError:
        _fail(text, expected)
    if a <= 0 or b <= 0 or a % multiple or b % multiple:
        _fail(text, expected)
    return a, b


@_validator("size HxW", ("0x10", "10", "10x-5", "axb", "10x10x3"))
def size_hxw(text: str) -> tuple[int, int]:
    """``"HxW"`` → ``(height, width)`` in pixels, both positive."""
    return _two_ints(text, "HxW")


@_validator("size HxW", ("0x32", "100x100", "32", "axb"))
def size_hxw32(text: str) -> tuple[int, int]:
    """``"HxW"`` → ``(height, width)``, both positive multiples of 32 (the networks'
    encoders downsample 32×)."""
    return _two_ints(text, "HxW", multiple=32)


@_validator("size WxH", ("0x10", "10", "10x-5", "axb", "10x10x3"))
def size_wxh(text: str) -> tuple[int, int]:
    """``"WxH"`` → ``(width, height)`` in pixels, both positive."""
    return _two_ints(text, "WxH")


@_validator("existing file", ("/nonexistent/dst-missing-file", "/"))
def existing_file(text: str) -> str:
    """The path of a local file that exists."""
    if not os.path.isfile(text):
        what = "a folder" if os.path.isdir(text) else "missing"
        _fail(text, f"an existing file ({what})")
    return text


@_validator("existing folder", ("/nonexistent/dst-missing-folder",))
def existing_dir(text: str) -> str:
    """The path of a local folder that exists."""
    if not os.path.isdir(text):
        what = "a file" if os.path.exists(text) else "missing"
        _fail(text, f"an existing folder ({what})")
    return text


@_validator("output file", ("/nonexistent/dst-missing-folder/out.json", "/"))
def output_file(text: str) -> str:
    """A local file to write: its folder must exist and it must not be a folder itself.
    (URLs with a scheme, ``s3://…``, pass unchecked.)"""
    if "://" in text:
        return text
    if not text or os.path.isdir(text):
        _fail(text, "a file name to write (this is a folder)")
    folder = os.path.dirname(os.path.abspath(text))
    if not os.path.isdir(folder):
        _fail(text, f"a file in an existing folder ({folder} does not exist)")
    return text


def _nearest_existing_parent(path: str) -> str:
    """The closest folder above ``path`` that exists (it may be a file: the caller checks)."""
    folder = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(folder):
        folder = os.path.dirname(folder)
    return folder


@_validator("output path", ("/dev/null/out.npz", "/"))
def output_path(text: str) -> str:
    """A local file to write whose missing folders the command creates: it must not be a
    folder, and none of the folders above it may be a file.  (URLs pass unchecked.)"""
    if "://" in text:
        return text
    if not text or os.path.isdir(text):
        _fail(text, "a file name to write (this is a folder)")
    folder = _nearest_existing_parent(text)
    if not os.path.isdir(folder):
        _fail(text, f"a file in a folder ({folder} is a file)")
    return text


@_validator("output folder", ("/dev/null", "/dev/null/run"))
def output_dir(text: str) -> str:
    """A local folder to write (a run, a layout): absent (the command creates it) or a
    folder, and none of the folders above it a file.  (URLs pass unchecked.)"""
    if "://" in text:
        return text
    if not text or (os.path.exists(text) and not os.path.isdir(text)):
        _fail(text, "a folder to write (this is a file)")
    folder = _nearest_existing_parent(text)
    if not os.path.isdir(folder):
        _fail(text, f"a folder to write ({folder} is a file)")
    return text


def scheduler_spec(text: str) -> object:
    """A ``--scheduler`` value, ``local[:N]`` or ``tcp://HOST:PORT``, parsed into a
    :class:`dstdata.scheduler.SchedulerSpec`."""
    from dstdata.errors import UsageError
    from dstdata.scheduler import parse_scheduler

    try:
        return parse_scheduler(text)
    except UsageError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_scheduler(p: argparse.ArgumentParser) -> None:
    """``--scheduler``: one Dask task per shard (``dstdata.scheduler``); the command plans,
    holds the write lease and commits."""
    p.add_argument(
        "--scheduler",
        type=scheduler_spec,
        help="run one Dask task per shard: local[:N] (N worker processes here) or "
        "tcp://HOST:PORT (a running scheduler; needs the 'dask' extra)",
    )
