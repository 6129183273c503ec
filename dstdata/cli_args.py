"""Argument types and the parser class shared by the ``dstdata`` and ``dsttrain`` commands.

Every numeric or path option of both CLIs is parsed by one of the ``type=`` validators below,
so a bad value is refused before any work starts, with a message naming the option, the value
and what was expected.  :class:`ArgParser` prints argparse's own usage errors as one line,
``UsageError: PROG: --flag: message``, and exits 2 (no usage block, no traceback)::

    >>> positive_int("3")
    3
    >>> size_wxh("1024x320")
    (1024, 320)

The grammar both commands share (docs/cli.md) lives here too: image sizes are ``WxH``
(:func:`size_wxh`, :func:`size_wxh32`), the options every subcommand has (:func:`add_common`:
``-v``/``-q``/``--no-progress``), old spellings that keep working with a one-line deprecation
note (:class:`Renamed`, :func:`deprecated`), the help formatter that shows every default
(:class:`HelpFormatter`), and :func:`run_command`, the one ``main`` of both commands (usage
errors exit 2, project errors 1, Ctrl-C 130, each as one line on stderr).

Each validator carries ``bad_examples``: values it must refuse (the CLI argument test feeds
them to every option that uses it).
"""

from __future__ import annotations

import argparse
import copy
import logging
import math
import os
import re
import sys
import textwrap
from collections.abc import Callable, Iterator, Sequence
from typing import Any, NoReturn, TypeVar

__all__ = [
    "DEVICES",
    "EXIT_INTERRUPTED",
    "EXIT_USAGE",
    "ArgParser",
    "HelpFormatter",
    "Renamed",
    "add_common",
    "add_scheduler",
    "add_size",
    "byte_size",
    "deprecated",
    "existing_dir",
    "existing_file",
    "factor",
    "finish_parser",
    "finite_float",
    "non_negative_float",
    "non_negative_int",
    "open_interval",
    "output_dir",
    "output_file",
    "output_path",
    "percentage",
    "positive_float",
    "positive_float_or_none",
    "positive_int",
    "probability",
    "run_command",
    "scheduler_spec",
    "show_progress",
    "size_wxh",
    "size_wxh32",
    "subcommands",
]

#: The values of every ``--device`` option.
DEVICES = ("cpu", "cuda")

#: Exit status of a usage error (argparse's, and :class:`dstdata.errors.UsageError`).
EXIT_USAGE = 2
#: Exit status after Ctrl-C (SIGINT): 128 + 2, as a shell reports it.
EXIT_INTERRUPTED = 130

T = TypeVar("T")
N = TypeVar("N", int, float)


class ArgParser(argparse.ArgumentParser):
    """An :class:`argparse.ArgumentParser` whose usage errors are one line on stderr,
    ``UsageError: PROG: MESSAGE (see PROG --help)``, with exit status 2.  Subcommand parsers
    made with ``add_subparsers().add_parser`` are of this class too, and every parser of this
    class formats its help with :class:`HelpFormatter` (defaults shown, epilog kept)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str, prog: str | None = None) -> NoReturn:
        prog = prog or self.prog
        message = re.sub(r"^argument ([^:]+): ", r"\1: ", message).replace("\n", " ")
        sys.stderr.write(f"UsageError: {prog}: {message} (see {prog} --help)\n")
        sys.exit(EXIT_USAGE)

    def parse_args(self, args: Sequence[str] | None = None,  # type: ignore[override]
                   namespace: argparse.Namespace | None = None) -> argparse.Namespace:
        """As argparse's, but an unrecognized argument is reported by the subcommand it was
        given to (``UsageError: dstdata ingest: unrecognized arguments: …``)."""
        ns, extras = self.parse_known_args(args, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}",
                       prog=getattr(ns, "prog", None))
        return ns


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


@_validator("positive_float_or_none", ("0", "-1", "nan", "x"))
def positive_float_or_none(text: str) -> float | None:
    """A finite number > 0, or ``none`` (the option switched off)."""
    if text.strip().lower() == "none":
        return None
    return _bounded(_float, text, "a finite number > 0, or none", lambda v: v > 0)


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


def _two_ints(text: str, multiple: int = 1) -> tuple[int, int]:
    if multiple > 1:
        expected = f"WxH (width x height) in pixels, both positive multiples of {multiple}, " \
                   "e.g. 1024x320"
    else:
        expected = "WxH (width x height) in pixels, both positive, e.g. 1024x320"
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


@_validator("size WxH", ("0x10", "10", "10x-5", "axb", "10x10x3"))
def size_wxh(text: str) -> tuple[int, int]:
    """``"WxH"`` → ``(width, height)`` in pixels, both positive: the one image-size
    spelling of both commands (docs/cli.md)."""
    return _two_ints(text)


@_validator("size WxH", ("0x32", "100x100", "32", "axb"))
def size_wxh32(text: str) -> tuple[int, int]:
    """``"WxH"`` → ``(width, height)``, both positive multiples of 32 (the networks'
    encoders downsample 32×)."""
    return _two_ints(text, multiple=32)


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
        "tcp://HOST:PORT (a running scheduler; needs the 'dask' extra; default: none, the "
        "work runs in this process or its --workers)",
    )


# -- the grammar both commands share (docs/cli.md) -------------------------------------------
class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help with every default shown: an option whose help does not already say its default
    gets `` (default: VALUE)`` (not for switches, nor for a ``None`` default, whose help says
    what leaving it out means); an epilog (the subcommand's example) keeps its line breaks;
    the old spellings of a :class:`Renamed` option are named after its help, not listed."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if isinstance(action, Renamed) and action.old:
            text += f" (old spelling {', '.join(action.old)}: still accepted)"
        unset = action.default is None or action.default is False or \
            action.default is argparse.SUPPRESS
        shown = not unset and (action.option_strings or action.nargs in ("?", "*"))
        if shown and "default" not in text:
            text += " (default: %(default)s)"
        return text

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        """Descriptions wrapped to the terminal; indented lines (the examples) kept whole."""
        return "\n".join(
            indent + line if line.startswith("  ") or not line.strip() else
            textwrap.fill(line, width, initial_indent=indent, subsequent_indent=indent)
            for line in text.splitlines())

    def _format_action_invocation(self, action: argparse.Action) -> str:
        if isinstance(action, Renamed) and action.old:
            action = copy.copy(action)
            action.option_strings = [o for o in action.option_strings if o not in action.old]
        return super()._format_action_invocation(action)


def add_size(p: argparse.ArgumentParser, what: str, *, default: str, example: str,
             reference: str | None = None, multiple: int = 1, required: bool = False) -> None:
    """``--size WxH`` (the one size spelling, docs/cli.md) for ``what``; with ``reference``
    (what its aspect is checked against) also ``--force-aspect``; ``multiple``: 32 for a
    network's input.  ``default`` says what leaving it out means."""
    fits = f"; its aspect must fit {reference}" if reference else ""
    mult = f", multiples of {multiple}" if multiple > 1 else ""
    p.add_argument("--size", type=size_wxh32 if multiple == 32 else size_wxh, metavar="WxH",
                   required=required, default=None,
                   help=f"{what} WxH, width first{mult}, e.g. {example}{fits}"
                   + ("" if required else f" (default: {default})"))
    if reference:
        p.add_argument("--force-aspect", action="store_true",
                       help=f"accept a --size whose aspect contradicts {reference} (stretched "
                       "pixels); without it such a size is refused")


def deprecated(message: str) -> None:
    """One line on stderr, ``DeprecationWarning: MESSAGE``: an old spelling was used; it
    still works."""
    sys.stderr.write(f"DeprecationWarning: {message}\n")


class Renamed(argparse.Action):
    """An option stored like argparse's default action, whose first option string is its
    name and whose ``old`` option strings are spellings that keep working: each use of one
    prints one :func:`deprecated` line naming the new spelling (``add_argument("--into",
    "--out", action=Renamed, old=("--out",), …)``).  An option whose every spelling is old
    (an option that became a positional argument) says ``instead`` what to write now."""

    def __init__(self, option_strings: Sequence[str], dest: str, *,
                 old: Sequence[str] = (), instead: str | None = None, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, **kwargs)
        self.old = tuple(old)
        self.instead = instead
        unknown = set(self.old) - set(option_strings)
        if unknown or (option_strings[0] in self.old and instead is None):
            raise ValueError(f"old spellings {self.old} must follow the name in "
                             f"{list(option_strings)} (or say what to write instead)")

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        if option_string in self.old:
            now = self.instead or f"is now spelled {self.option_strings[0]}"
            deprecated(f"{parser.prog}: {option_string} {now} (docs/cli.md); the old spelling "
                       "still works")
        setattr(namespace, self.dest, values)


def add_common(p: argparse.ArgumentParser, *, top: bool = False) -> None:
    """``-v/--verbose``, ``-q/--quiet`` and ``--no-progress``: on the command itself
    (``top``, with the defaults) and on every subcommand (given there, they win; left out,
    the command's stand)."""
    unset: dict[str, Any] = {} if top else {"default": argparse.SUPPRESS}
    p.add_argument("-v", "--verbose", action="count", **({"default": 0} if top else unset),
                   help="log more: -v progress notes, -vv debugging detail")
    p.add_argument("-q", "--quiet", action="store_true", **unset,
                   help="log errors only and draw no progress bars (results still print)")
    p.add_argument("--no-progress", action="store_true", **unset,
                   help="draw no progress bars (they are drawn only when stderr is a terminal)")


def subcommands(parser: argparse.ArgumentParser, prefix: str | None = None
                ) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """``(command path, parser)`` of every subcommand that has no subcommands of its own
    (``"dstdata layers list"``, …)."""
    prefix = parser.prog if prefix is None else prefix
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield prefix, parser
    for action in subs:
        for name, child in action.choices.items():
            yield from subcommands(child, f"{prefix} {name}")


def finish_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The last step of building a command's parser: :func:`add_common` on the command and
    on every subcommand, each of which also records its ``prog`` (for the one-line
    messages of :func:`run_command`)."""
    add_common(parser, top=True)
    for _, leaf in subcommands(parser):
        add_common(leaf)
        leaf.set_defaults(prog=leaf.prog)
    return parser


def show_progress(args: argparse.Namespace) -> bool:
    """False when ``--no-progress`` or ``-q`` was given."""
    return not (getattr(args, "no_progress", False) or getattr(args, "quiet", False))


def _log_level(args: argparse.Namespace) -> int:
    if getattr(args, "quiet", False):
        return logging.ERROR
    return [logging.WARNING, logging.INFO, logging.DEBUG][min(getattr(args, "verbose", 0), 2)]


def run_command(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:
    """The ``main`` of both commands: parse ``argv``, set the log level, run the subcommand's
    ``handler`` and return its exit status.  Everything that goes wrong is one line on
    stderr: a usage error (argparse's or :class:`~dstdata.errors.UsageError`) exits 2, any
    other project error (:class:`~dstdata.errors.DstDataError`) 1, a missing optional
    extra 1 (naming what to install), Ctrl-C 130 (``interrupted: …``, with the subcommand's
    ``interrupted`` hint: how to resume)."""
    from dstdata.errors import DstDataError, MissingExtraError, UsageError

    command, hint = parser.prog, None
    try:
        args = parser.parse_args(argv)
        command = getattr(args, "prog", None) or parser.prog
        hint = getattr(args, "interrupted", None)
        logging.basicConfig(level=_log_level(args),
                            format="%(levelname)s %(name)s: %(message)s")
        status: int = args.handler(args)
        return status
    except UsageError as e:
        sys.stderr.write(f"{type(e).__name__}: {_one_line(e)}\n")
        return EXIT_USAGE
    except DstDataError as e:
        sys.stderr.write(f"{type(e).__name__}: {_one_line(e)}\n")
        return 1
    except ModuleNotFoundError as e:
        extra = MissingExtraError.EXTRAS.get((e.name or "").split(".")[0])
        if extra is None:
            raise
        err = MissingExtraError(f"{command}", module=e.name or "", extra=extra)
        sys.stderr.write(f"{type(err).__name__}: {err}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write(f"interrupted: {command} stopped by Ctrl-C"
                         + (f"; {hint}" if hint else "") + "\n")
        return EXIT_INTERRUPTED


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).splitlines())
