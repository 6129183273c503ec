"""Bad arguments, every command of both CLIs (issue 13, item 7).

Every subcommand — found by walking ``build_parser()`` of ``dstdata`` and ``dsttrain`` — must
have an entry in :data:`MATRIX`; a new subcommand without one fails
:func:`test_every_subcommand_has_a_matrix_entry`.  For every entry:

* each explicit case (negative, zero, out of range, wrong type, missing file, wrong store,
  unknown domain or layer) exits 1 or 2 with exactly one ``TypeName: message`` line on stderr
  that names the argument (the token given with the case) and no traceback;
* every option parsed by a validator of :mod:`dstdata.cli_args` is fed that validator's
  ``bad_examples``, every option with ``choices`` a value outside them: exit 2, one
  ``UsageError:`` line naming the option;
* no option is parsed by a bare ``int`` / ``float`` (which let ``-1`` through).

A few cases run as real subprocesses, to prove nothing at all (no traceback, no warning)
reaches stderr beyond the one line.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from dstdata import cli as dcli
from dstdata.cli_args import (
    HelpFormatter,
    Renamed,
    existing_dir,
    existing_file,
    run_command,
    size_wxh,
    size_wxh32,
    subcommands,
)
from dstdata.store import create_store, spec_for_frames, write_frames
from dstdata.testing import make_frames
from dsttrain import cli as tcli

PARSERS: dict[str, Callable[[], argparse.ArgumentParser]] = {
    "dstdata": dcli.build_parser,
    "dsttrain": tcli.build_parser,
}
MAINS: dict[str, Callable[[list[str]], int]] = {"dstdata": dcli.main, "dsttrain": tcli.main}

#: One line, ``TypeName: message``, the type a CamelCase name (``UsageError``, ``StoreError``).
ONE_LINE = re.compile(r"^[A-Z][A-Za-z]+: \S.*$")


@dataclass
class Entry:
    """The bad-argument cases of one subcommand.

    ``base``: a well-formed argument list (placeholders below), to which the generated
    per-option cases append one bad option.  ``cases``: ``(arguments, token)`` — run through
    ``main``; the stderr line must contain ``token``.  ``findings``: cases whose problems are
    findings on stdout with exit 1 (``validate``), not an error on stderr.

    Placeholders: ``{store}`` a store whose domain ``d`` has 20 frames, ``{nostore}`` an empty
    folder, ``{file}`` a text file, ``{missing}`` an absent path, ``{kitti}`` a 2-frame KITTI
    layout, ``{pred}`` / ``{gt}`` two ``.npz`` files, ``{tmp}`` a fresh path for each case.
    """

    base: str
    cases: list[tuple[str, str]]
    findings: list[tuple[str, str]] = field(default_factory=list)


NPZ_FORM = "--pred {pred} --gt {gt} --out {tmp}.json"
TRAIN = "{store} --domains d --mode self --out {tmp} --size 64x32 --steps 1"

MATRIX: dict[str, Entry] = {
    # -- dstdata ------------------------------------------------------------------------
    "dstdata info": Entry("{store}", [("{nostore}", "{nostore}"), ("{file}", "{file}")]),
    "dstdata validate": Entry(
        "{store}",
        [],
        findings=[("{nostore}", "manifest"), ("{store} --domain nope", "nope")],
    ),
    "dstdata synth": Entry(
        "--format kitti --out {tmp}",
        [
            ("--format kitti --out {file}", "--out"),
            ("--format kitti --out {file}/x", "--out"),
            ("--format kitti --out {tmp} --cameras FOO", "--cameras"),
            ("--format kitti --out {tmp} --fov-deg 80 --fx 5", "--fx"),
        ],
    ),
    "dstdata ingest": Entry(
        "kitti {kitti} {tmp}",
        [
            ("kitti {kitti} {tmp} --limit -1", "--limit"),
            ("kitti {missing} {tmp}", "{missing}"),
            ("kitti {file} {tmp}", "{file}"),
            ("kitti {kitti} {file}", "{file}"),
            ("kitti {kitti} {tmp} --split-file {missing}", "--split-file"),
            ("kitti {kitti} {tmp} --split nosuch", "nosuch"),
            ("kitti {kitti} {tmp} --camera nosuch", "nosuch"),
            ("kitti {kitti} {tmp} --depth nosuch", "nosuch"),
            ("kitti {kitti} {tmp} --hood nosuch", "--hood"),
            ("kitti {kitti} {tmp} --sweeps", "--sweeps"),
            ("kitti {kitti} {tmp} --domain a/b", "a/b"),
            ("kitti {kitti} {tmp} --domain=", "domain name ''"),
            ("kitti {kitti} {tmp} --scheduler bogus", "--scheduler"),
            ("kitti {kitti} {tmp} --scheduler local:0", "--scheduler"),
        ],
    ),
    "dstdata adjust": Entry(
        "{store} --source d --target d --size 48x24 --into {name}",
        [
            ("{store} --source nope --target d --size 48x24 --into {name}", "nope"),
            ("{store} --source d --target nope --size 48x24 --into {name}", "nope"),
            ("{nostore} --source d --target d --size 48x24 --into {name}", "{nostore}"),
            ("{store} --source d --target d --size 0x32 --into {name}", "--size"),
            ("{store} --source d --target d --size 24x48 --into {name}", "did you mean 48x24?"),
            ("{store} --source d --target d --size 48x24 --into a/b", "a/b"),
            ("{store} --source d --target d --size 48x24 --into {name} --scheduler local:x",
             "--scheduler"),
            ("{store} --source d --target d --size 48x24 --into {name} --split nosuch", "nosuch"),
            ("{store} --source d --size 48x24 --into {name} --fx 10 --fy 10 --cx 5", "--cy"),
            ("{store} --source d --target d --size 48x24 --into {name} --fx 10", "--target"),
            ("{store} --source d --size 48x24 --into {name} --fx 10 --fy 10 --cx 5 --cy 900",
             "cy"),
        ],
    ),
    "dstdata show": Entry(
        "{store} --domain d --out {tmp}.png",
        [
            ("{store} --domain d --index 99 --out {tmp}.png", "--index 99"),
            ("{store} --domain d --index 20 --out {tmp}.png", "(0..19)"),
            ("{store} --domain d --index -1 --out {tmp}.png", "--index"),
            ("{store} --domain nope --out {tmp}.png", "nope"),
            ("{store} --domain d --layer pred/nope --out {tmp}.png", "pred/nope"),
            ("{store} --domain d --out {missing}/x.png", "--out"),
            ("{nostore} --domain d --out {tmp}.png", "{nostore}"),
        ],
    ),
    "dstdata serve": Entry(  # every case fails before the server starts
        "{store}",
        [("{nostore}", "{nostore}"), ("{file}", "{file}"), ("{store} --port 70000", "--port")],
    ),
    "dstdata layers list": Entry(
        "{store}", [("{nostore}", "{nostore}"), ("{store} --domain nope", "nope"),
                    ("{store} --layer pred/nope", "pred/nope")]
    ),
    "dstdata layers remove": Entry(
        "{store} --domain d --layer pred/x",
        [
            ("{store} --domain d --layer pred/nope", "pred/nope"),
            ("{store} --domain d --layer rgb", "rgb"),
            ("{store} --domain nope --layer pred/x", "nope"),
        ],
    ),
    "dstdata layers import": Entry(
        "{store} --domain d --into pred/x --from {pred}",
        [
            ("{store} --domain d --into pred/x --from {missing}", "{missing}"),
            ("{store} --domain d --into pred/x --from {file}", "{file}"),
            ("{store} --domain d --into bad --from {pred}", "bad"),
            ("{store} --domain d --into pred/x --from {pred} --dtype floaty", "--dtype"),
            ("{store} --domain d --into pred/x --from {pred} --scale 0", "--scale"),
            ("{store} --domain nope --into pred/x --from {pred}", "nope"),
        ],
    ),
    "dstdata layers export": Entry(
        "{store} --domain d --layer pred/x --out {tmp}.npz",
        [
            ("{store} --domain d --layer pred/nope --out {tmp}.npz", "pred/nope"),
            ("{store} --domain d --layer pred/x --out {file}/x.npz", "--out"),
            ("{store} --domain nope --layer pred/x --out {tmp}.npz", "nope"),
        ],
    ),
    "dstdata domains list": Entry("{store}", [("{nostore}", "{nostore}"), ("{file}", "{file}")]),
    "dstdata domains remove": Entry(
        "{store} d", [("{store} nope", "nope"), ("{nostore} d", "{nostore}")]
    ),
    "dstdata lease show": Entry("{store}", [("{nostore}", "{nostore}"), ("{file}", "{file}")]),
    "dstdata lease break": Entry(
        "{store} --domain d",
        [("{store} --domain d --layer bad", "bad"), ("{nostore} --domain d", "{nostore}")],
    ),
    "dstdata masks": Entry(
        "{store} --domain d --unsup pred/a --sup pred/b",
        [
            ("{store} --domain d --unsup pred/a --sup pred/b --C -1", "--C"),
            ("{store} --domain d --unsup pred/a --sup pred/b --scheduler bogus", "--scheduler"),
            ("{store} --domain d --unsup pred/a --sup pred/b", "--instance"),
            ("{store} --domain d --unsup pred/a --sup pred/b --into bad", "bad"),
            ("{store} --domain nope --unsup pred/a --sup pred/b", "nope"),
            ("{nostore} --domain d --unsup pred/a --sup pred/b", "{nostore}"),
        ],
    ),
    "dstdata segment": Entry(
        "{store} --domain d --from-labels",
        [
            ("{store} --domain d --model {missing}", "{missing}"),
            ("{store} --domain d --from-labels --scheduler local:0", "--scheduler"),
            ("{store} --domain d --model {file}", "{file}"),
            ("{store} --domain nope --from-labels", "nope"),
            ("{nostore} --domain d --from-labels", "{nostore}"),
        ],
    ),
    "dstdata demo": Entry(
        "--out {tmp}", [("--out {file}", "{file}"), ("--out {file}/x --frames 2", "{file}")]
    ),
    "dstdata repair": Entry(
        "{store} --domain d",
        [
            ("{store} --domain nope", "nope"),
            ("{store} --domain d --root {missing}", "--root"),
            ("{store} --domain d --root {file}", "--root"),
            ("{nostore} --domain d", "{nostore}"),
        ],
    ),
    # -- dsttrain -----------------------------------------------------------------------
    "dsttrain fit-scale": Entry(
        NPZ_FORM,
        [
            ("--pred {missing} --gt {gt} --out {tmp}.json", "{missing}"),
            ("--pred {file} --gt {gt} --out {tmp}.json", "{file}"),
            ("--pred {pred} --gt {gt} --out {missing}/f.json", "--out"),
            ("--pred {pred} --gt {gt} --out {tmp}.json --max-points 1", "--max-points"),
            ("--pred {pred} --gt {gt} --out {tmp}.json --domain d", "--domain"),
            ("{store} --domain d --layer pred/nope --out {tmp}.json", "pred/nope"),
            ("{store} --domain nope --layer pred/x --out {tmp}.json", "nope"),
            ("{store} --layer pred/x --out {tmp}.json", "--domain"),
            ("{store} --domain d --layer pred/x --gt {gt} --out {tmp}.json", "--gt"),
            ("{store} --domain d --out {tmp}.json", "--layer"),
            ("--layer pred/x --gt {gt} --out {tmp}.json", "--layer"),
            ("{nostore} --domain d --layer pred/x --out {tmp}.json", "{nostore}"),
        ],
    ),
    "dsttrain evaluate": Entry(
        NPZ_FORM,
        [
            (NPZ_FORM + " --scale {missing}", "--scale"),
            (NPZ_FORM + " --scale {file}", "{file}"),
            (NPZ_FORM + " --native", "--native"),
            (NPZ_FORM + " --scale {file} --median-scaling", "--median-scaling"),
            ("--pred {pred} --gt {gt} --out {missing}/m.json", "--out"),
            ("{store} --domain d --layer pred/x --out {tmp}.json", "--scale"),
            ("{store} --domain d --layer pred/nope --out {tmp}.json --median-scaling",
             "pred/nope"),
            ("{nostore} --domain d --layer pred/x --out {tmp}.json --median-scaling",
             "{nostore}"),
        ],
    ),
    "dsttrain run": Entry(
        "{file} --out {tmp}",
        [("{missing} --out {tmp}", "CONFIG.toml"), ("{file} --out {tmp}", "{file}"),
         ("{file} --out {tmp} --from nosuch", "--from"), ("{file} --out {file}", "--out")],
    ),
    "dsttrain demo": Entry("--out {tmp}", [("--out {file}", "--out")]),
    "dsttrain train": Entry(
        "{store} --domains d --mode self --out {tmp}",
        [
            (TRAIN.replace("--domains d", "--domains nope"), "nope"),
            (TRAIN.replace("--domains d", "--domains d,,e"), "--domains"),
            (TRAIN.replace("{store}", "{nostore}"), "{nostore}"),
            (TRAIN + " --domain-weights 1,x", "--domain-weights"),
            (TRAIN + " --layer masks/nope", "masks/nope"),
            (TRAIN + " --encoder-weights {missing}", "--encoder-weights"),
            (TRAIN + " --init {missing}", "--init"),
            (TRAIN + " --epochs 2", "--epochs"),
            (TRAIN.replace("64x32", "100x64"), "--size"),
            (TRAIN.replace("--out {tmp}", "--out {file}"), "--out"),
        ],
    ),
    "dsttrain predict": Entry(
        "{missing} {store} --domain d --into x",
        [
            ("{missing} {store} --domain d --into x", "{missing}"),
            ("{missing} {store} --domain d --into a/b", "a/b"),
            ("{missing} {store} --domain d --into x --scheduler bogus", "--scheduler"),
        ],
    ),
    "dsttrain train-seg": Entry(
        "{store} --domains d --out {tmp}",
        [
            ("{store} --domains nope --out {tmp} --size 64x32 --steps 1", "nope"),
            ("{nostore} --domains d --out {tmp} --size 64x32 --steps 1", "{nostore}"),
            ("{store} --domains d,,e --out {tmp} --steps 1", "--domains"),
            ("{store} --domains d --out {file}/run --steps 1", "--out"),
        ],
    ),
    "dsttrain export-onnx": Entry(
        "{missing} --out {tmp}",
        [("{missing} --out {tmp}", "{missing}"), ("{missing} --out {file}", "--out")],
    ),
}


# -- discovery ------------------------------------------------------------------------------
def _commands() -> dict[str, argparse.ArgumentParser]:
    return {path: p for build in PARSERS.values() for path, p in subcommands(build())}


COMMANDS = _commands()


def test_every_subcommand_has_a_matrix_entry() -> None:
    missing = sorted(set(COMMANDS) - set(MATRIX))
    assert not missing, (
        f"subcommands without bad-argument cases: {missing}; add an Entry for each to MATRIX "
        "in tests/test_cli_args.py (a well-formed base and cases for its wrong values)"
    )
    stale = sorted(set(MATRIX) - set(COMMANDS))
    assert not stale, f"MATRIX names commands that no longer exist: {stale}"
    empty = sorted(k for k, e in MATRIX.items() if not (e.cases or e.findings))
    assert not empty, f"MATRIX entries without a case: {empty}"


def test_no_option_takes_a_bare_int_or_float() -> None:
    bare = [
        f"{path} {'/'.join(a.option_strings) or a.dest}"
        for path, p in COMMANDS.items()
        for a in p._actions
        if a.type in (int, float)
    ]
    assert not bare, (
        f"options parsed by a bare int/float (no range check; -1 passes): {bare}; use a "
        "validator of dstdata.cli_args (positive_int, non_negative_int, positive_float, …)"
    )


# -- placeholders -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def places(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    root = tmp_path_factory.mktemp("cli_args")
    store = create_store(root / "store")
    frames = make_frames(20, semantic=True)
    write_frames(store, "d", frames, spec=spec_for_frames(frames, shard_frames=8))
    (root / "nostore").mkdir()
    (root / "file.txt").write_text("not a store, not JSON, not TOML, not an .npz\n")
    rng = np.random.default_rng(0)
    gt = [rng.uniform(1, 50, (6, 8)).astype(np.float32) for _ in range(3)]
    np.savez(root / "pred.npz", *[g * 0.1 for g in gt])
    np.savez(root / "gt.npz", *gt)
    assert dcli.main(["synth", "--format", "kitti", "--out", str(root / "kitti"),
                      "--frames", "2", "--size", "64x32"]) == 0
    return {
        "store": store.url, "nostore": str(root / "nostore"), "file": str(root / "file.txt"),
        "missing": str(root / "missing"), "kitti": str(root / "kitti"),
        "pred": str(root / "pred.npz"), "gt": str(root / "gt.npz"), "root": str(root),
    }


_counter = iter(range(10**6))


def _argv(command: str, template: str, places: dict[str, str]) -> list[str]:
    n = next(_counter)
    values = {**places, "tmp": f"{places['root']}/t{n}", "name": f"out{n}"}
    return [*command.split()[1:], *(t.format(**values) for t in template.split())]


def _run(command: str, argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    try:
        rc = MAINS[command.split()[0]](argv)
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return rc, out, err


def _check_one_line(err: str, token: str, rc: int) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc in (1, 2), f"exit status {rc}, expected 1 or 2; stderr: {err!r}"
    usage = lines[:1] and lines[0].startswith(("UsageError:", "PlanError:"))
    assert (rc == 2) == bool(usage), f"a usage error exits 2, any other error 1: {rc} {err!r}"
    assert "Traceback" not in err, err
    assert len(lines) == 1, f"expected one stderr line, got {len(lines)}: {err!r}"
    assert ONE_LINE.match(lines[0]), f"not 'TypeName: message': {lines[0]!r}"
    assert token in lines[0], f"the message does not name {token!r}: {lines[0]!r}"
    return lines[0]


# -- the matrix --------------------------------------------------------------------------------
EXPLICIT = [(cmd, args, token) for cmd, e in MATRIX.items() for args, token in e.cases]


@pytest.mark.parametrize(("command", "args", "token"), EXPLICIT,
                         ids=[f"{c}: {a}" for c, a, _ in EXPLICIT])
def test_bad_argument_is_one_named_error(command: str, args: str, token: str,
                                         places: dict[str, str],
                                         capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = _run(command, _argv(command, args, places), capsys)
    _check_one_line(err, token.format(**places), rc)


FINDINGS = [(cmd, args, token) for cmd, e in MATRIX.items() for args, token in e.findings]


@pytest.mark.parametrize(("command", "args", "token"), FINDINGS,
                         ids=[f"{c}: {a}" for c, a, _ in FINDINGS])
def test_bad_argument_is_a_finding(command: str, args: str, token: str, places: dict[str, str],
                                   capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, err = _run(command, _argv(command, args, places), capsys)
    assert rc == 1 and err == "" and "FAILED" in out and token in out, (rc, out, err)


def _generated() -> list[tuple[str, str, str]]:
    """``(command, option, bad value)`` for every validated option and every choices option."""
    cases = []
    for path, p in COMMANDS.items():
        for a in p._actions:
            if not a.option_strings or isinstance(a, argparse._SubParsersAction):
                continue
            flag = next(o for o in a.option_strings if o.startswith("--"))
            for bad in getattr(a.type, "bad_examples", ()):
                cases.append((path, flag, bad))
            if a.choices is not None:
                cases.append((path, flag, "no-such-choice"))
    return cases


GENERATED = _generated()


@pytest.mark.parametrize(("command", "flag", "bad"), GENERATED,
                         ids=[f"{c} {f} {b}" for c, f, b in GENERATED])
def test_validated_option_refuses_bad_value(command: str, flag: str, bad: str,
                                            places: dict[str, str],
                                            capsys: pytest.CaptureFixture[str]) -> None:
    argv = [*_argv(command, MATRIX[command].base, places), f"{flag}={bad}"]
    rc, _, err = _run(command, argv, capsys)
    line = _check_one_line(err, flag, rc)
    assert rc == 2 and line.startswith("UsageError: "), line


def test_generated_cases_cover_the_kinds_of_wrong_value() -> None:
    """The validators' bad examples include negative, zero, wrong type and missing paths."""
    bad = {b for _, _, b in GENERATED}
    assert {"-1", "0", "x", "nan", "0x10"} <= bad
    assert any("nonexistent" in b for b in bad)
    assert len({c for c, _, _ in GENERATED}) >= 15  # options of most commands are checked


# -- the grammar both commands share (docs/cli.md) ----------------------------------------------
def _relaxed(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """``parser`` with its existence checks of input files and folders off (an example names
    files a reader would have): every other validator still runs."""
    stack = [parser]
    while stack:
        p = stack.pop()
        for a in p._actions:
            if a.type in (existing_file, existing_dir):
                a.type = None
            if isinstance(a, argparse._SubParsersAction):
                stack.extend(a.choices.values())
    return parser


def _parse(cli: str, argv: list[str], *, relaxed: bool = False) -> argparse.Namespace:
    parser = PARSERS[cli]()
    return (_relaxed(parser) if relaxed else parser).parse_args(argv)


def test_every_option_has_help_and_shows_its_default() -> None:
    """Help text on every option; an option that takes a value says its default (the
    formatter adds ``(default: X)``; a ``None`` default's help says what leaving it out
    does); only an old spelling may be hidden."""
    problems = []
    for path, p in COMMANDS.items():
        fmt = HelpFormatter(path)
        one_of = {id(a) for g in p._mutually_exclusive_groups if g.required
                  for a in g._group_actions}  # one of them is required: no default
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            name = a.option_strings[0] if a.option_strings else a.dest
            if a.help == argparse.SUPPRESS:
                if not (isinstance(a, Renamed) and set(a.old) == set(a.option_strings)):
                    problems.append(f"{path} {name}: hidden, and not an old spelling")
                continue
            if not (a.help or "").strip():
                problems.append(f"{path} {name}: no help text")
                continue
            text = fmt._expand_help(a)
            if not a.option_strings or a.nargs == 0 or a.required or id(a) in one_of \
                    or a.default is argparse.SUPPRESS:
                continue
            if "default" not in text:
                problems.append(f"{path} {name}: the help does not say its default: {text!r}")
            elif a.default is not None and str(a.default) not in text:
                problems.append(f"{path} {name}: default {a.default!r} not shown: {text!r}")
    assert not problems, "\n".join(problems)


def test_every_subcommand_help_has_examples_that_parse(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    """The epilog of every subcommand's help is ``example(s):`` and command lines of that
    subcommand, each of which parses (input files need not exist) in today's spellings."""
    for path, p in COMMANDS.items():
        lines = (p.epilog or "").splitlines()
        assert lines and lines[0].startswith("example"), f"{path}: no example in its help"
        assert p.epilog is not None and p.epilog.split("\n", 1)[1] in p.format_help(), path
        examples = [ln.strip() for ln in lines[1:] if ln.strip()]
        assert examples and all(e.startswith(f"{path} ") for e in examples), (path, examples)
        for example in examples:
            cli, *argv = shlex.split(example.split("   (", 1)[0])
            capsys.readouterr()
            try:
                ns = _parse(cli, argv, relaxed=True)
            except SystemExit:
                pytest.fail(f"{path}: its example does not parse: {example}\n"
                            f"{capsys.readouterr().err}")
            assert ns.prog == path
            assert "DeprecationWarning" not in capsys.readouterr().err, example


def test_readme_and_cli_doc_commands_parse(capsys: pytest.CaptureFixture[str]) -> None:
    """Every ``dstdata``/``dsttrain`` line of a bash block in README.md and docs/cli.md
    parses in today's spellings (no DeprecationWarning)."""
    root = Path(__file__).resolve().parents[1]
    found = 0
    for doc in ("README.md", "docs/cli.md"):
        text = (root / doc).read_text()
        for block in re.findall(r"```bash\n(.*?)```", text, re.S):
            for line in block.splitlines():
                line = line.split("#", 1)[0].split("&&")[0].strip()
                if not line.startswith(("dstdata ", "dsttrain ")) or "…" in line:
                    continue
                cli, *argv = shlex.split(line)
                capsys.readouterr()
                try:
                    _parse(cli, argv, relaxed=True)
                except SystemExit:
                    pytest.fail(f"{doc}: {line}\n{capsys.readouterr().err}")
                assert "DeprecationWarning" not in capsys.readouterr().err, (doc, line)
                found += 1
    assert found >= 15, found


SIZED = {"dstdata synth", "dstdata adjust", "dsttrain train", "dsttrain predict",
         "dsttrain train-seg"}


def test_one_size_convention_everywhere() -> None:
    """Every ``--size`` of both commands is WxH (width first): the validator, the metavar and
    the help say so, and no validator of the other order is left."""
    import dstdata.cli_args as cli_args

    sized = {path: a for path, p in COMMANDS.items() for a in p._actions
             if "--size" in a.option_strings}
    assert set(sized) == SIZED
    for path, a in sized.items():
        assert a.type in (size_wxh, size_wxh32) and a.metavar == "WxH", path
        assert "WxH" in (a.help or ""), path
    assert not [n for n in cli_args.__all__ if "hxw" in n.lower()]
    assert size_wxh("1024x320") == (1024, 320) and size_wxh32("640×192") == (640, 192)
    assert _parse("dsttrain", ["train", "s", "--domains", "a", "--mode", "self", "--out",
                               "r", "--size", "640x192"]).size == (640, 192)


def test_an_aspect_against_the_target_is_refused_naming_the_convention() -> None:
    """A size whose orientation (or pixel aspect, beyond 25 %) contradicts its reference is
    refused, naming the convention, the reference and the swapped size; --force-aspect keeps
    it; the paper's own canvases pass."""
    from dstdata.camera import aspect_conflict, check_aspect
    from dstdata.errors import UsageError

    for size, ref in (((1024, 320), (1242, 375)), ((960, 608), (1936, 1216)),
                      ((800, 488), (1600, 900)), ((160, 96), (256, 160)), ((64, 64), (60, 56))):
        assert aspect_conflict(*size, *ref) is None, (size, ref)
    for size, ref in (((320, 1024), (1242, 375)), ((96, 160), (1936, 1216)),
                      ((64, 60), (56, 60)), ((1024, 320), (1936, 1216))):
        assert aspect_conflict(*size, *ref) is not None, (size, ref)
    with pytest.raises(UsageError) as exc:
        check_aspect((96, 160), (1936, 1216), what="--size", reference_what="target 'ddad'")
    text = str(exc.value)
    assert text.startswith("--size 96x160 is portrait") and "target 'ddad' 1936x1216" in text
    assert "WxH" in text and "did you mean 160x96?" in text and "--force-aspect" in text
    check_aspect((96, 160), (1936, 1216), what="--size", reference_what="t", force=True)


def test_toml_sizes_are_wxh_and_an_old_bare_pair_is_refused() -> None:
    """``[train] size`` and ``[adjust] canvas`` take "WxH" or {width, height}; the bare pair
    keeps its old meaning in ``canvas`` ([W, H]) and is refused in ``size`` (it was [H, W]),
    naming the spelling that means what it meant."""
    from dstdata.errors import InvalidValueError
    from dsttrain.pipeline.config import parse_config

    def cfg(**tables: dict[str, object]) -> object:
        return parse_config({"run": {"store": "s", "source": "a", "target": "b"}, **tables})

    for spelled in ("160x96", {"width": 160, "height": 96}):
        c = cfg(adjust={"canvas": spelled}, train={"size": spelled})
        assert c.adjust.canvas == (160, 96) and c.train.size == (96, 160)  # (W, H) / (H, W)
    assert cfg(adjust={"canvas": [160, 96]}).adjust.canvas == (160, 96)
    with pytest.raises(InvalidValueError, match=r'\[train\]\.size = \[96, 160\]: a bare pair.*'
                       r'"160x96" \(WxH\)'):
        cfg(train={"size": [96, 160]})
    for bad in ("160", "0x96", "96 by 160", {"w": 1, "h": 2}, [1, 2, 3]):
        with pytest.raises(InvalidValueError, match="WxH"):
            cfg(adjust={"canvas": bad})


def test_usage_errors_exit_2_and_every_subcommand_has_the_shared_options(
        places: dict[str, str], capsys: pytest.CaptureFixture[str]) -> None:
    """A usage error is one line and exit 2 in every subcommand of both commands; each has
    -v/-q/--no-progress; both commands have --version."""
    for path, p in COMMANDS.items():
        assert {"verbose", "quiet", "no_progress"} <= {a.dest for a in p._actions}, path
        argv = [*_argv(path, MATRIX[path].base, places), "--no-such-option"]
        rc, _, err = _run(path, argv, capsys)
        line = _check_one_line(err, "--no-such-option", rc)
        assert rc == 2 and line.startswith(f"UsageError: {path}: "), line
    for cli in MAINS:
        with pytest.raises(SystemExit) as exc:
            MAINS[cli](["--version"])
        assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"{cli} 0.1.0"
    from dstdata.cli_args import show_progress

    assert show_progress(_parse("dstdata", ["info", "s"]))
    for argv in (["info", "s", "-q"], ["info", "s", "--no-progress"], ["-q", "info", "s"]):
        assert not show_progress(_parse("dstdata", argv)), argv
    assert _parse("dsttrain", ["-v", "export-onnx", "r", "--out", "o"]).verbose == 1
    assert _parse("dsttrain", ["export-onnx", "r", "--out", "o", "-vv"]).verbose == 2


#: commands whose Ctrl-C hint says how to resume (they write a store or a run)
RESUMABLE = {"dstdata ingest", "dstdata adjust", "dstdata segment", "dstdata masks",
             "dstdata layers import", "dstdata repair", "dsttrain predict", "dsttrain run",
             "dsttrain demo"}


def test_ctrl_c_anywhere_is_one_line_and_exit_130(places: dict[str, str],
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """KeyboardInterrupt out of any subcommand of either command: exit 130 and one
    ``interrupted: COMMAND …`` line; the writers' says how to resume (the real signal, with
    worker processes and the store checked after it, is tests/test_cli_faults.py)."""

    def interrupted(args: argparse.Namespace) -> int:
        raise KeyboardInterrupt

    for path, entry in MATRIX.items():
        parser = PARSERS[path.split()[0]]()
        dict(subcommands(parser))[path].set_defaults(handler=interrupted)
        capsys.readouterr()
        rc = run_command(parser, _argv(path, entry.base, places))
        out, err = capsys.readouterr()
        lines = err.splitlines()
        assert rc == 130 and out == "" and len(lines) == 1, (path, rc, err)
        assert lines[0].startswith(f"interrupted: {path} stopped by Ctrl-C"), lines
        assert ("resume" in lines[0]) == (path in RESUMABLE), lines


#: old spellings that keep working: (command, old arguments, new arguments, the old flag)
OLD_SPELLINGS = [
    ("dstdata ingest", "kitti R --store S", "kitti R S", "--store"),
    ("dstdata adjust", "S --source a --target b --size 64x32 --out c",
     "S --source a --target b --size 64x32 --into c", "--out"),
    ("dstdata masks", "S --domain d --unsup pred/a --sup pred/b --out masks/m",
     "S --domain d --unsup pred/a --sup pred/b --into masks/m", "--out"),
    ("dstdata layers import", "S --domain d --name pred/x --from f.npz",
     "S --domain d --into pred/x --from f.npz", "--name"),
    ("dstdata layers remove", "S --domain d --name pred/x", "S --domain d --layer pred/x",
     "--name"),
    ("dstdata layers export", "S --domain d --name pred/x --out f.npz",
     "S --domain d --layer pred/x --out f.npz", "--name"),
    ("dstdata layers list", "S --name pred/x", "S --layer pred/x", "--name"),
    ("dsttrain train", "S --domains d --mode self --out r --motion-layer masks/m",
     "S --domains d --mode self --out r --layer masks/m", "--motion-layer"),
]


@pytest.mark.parametrize(("command", "old", "new", "flag"), OLD_SPELLINGS,
                         ids=[f"{c} {f}" for c, _, _, f in OLD_SPELLINGS])
def test_old_spellings_parse_the_same_with_one_deprecation_line(
        command: str, old: str, new: str, flag: str, capsys: pytest.CaptureFixture[str]
) -> None:
    cli, *sub = command.split()
    capsys.readouterr()
    a = vars(_parse(cli, [*sub, *old.split()]))
    err = capsys.readouterr().err.splitlines()
    b = vars(_parse(cli, [*sub, *new.split()]))
    assert capsys.readouterr().err == ""
    if flag == "--store":
        a["store"], a["store_option"] = a.pop("store_option"), None
    assert a == b
    assert len(err) == 1 and err[0].startswith(f"DeprecationWarning: {command}: {flag} "), err
    assert "docs/cli.md" in err[0] and "still works" in err[0]


def test_the_store_forms_old_pred_spelling_reads_the_layer(
        capsys: pytest.CaptureFixture[str]) -> None:
    """``fit-scale``/``evaluate STORE --pred pred/NAME`` (the old spelling) is --layer."""
    for command in ("fit-scale", "evaluate"):
        ns = _parse("dsttrain", [command, "S", "--domain", "d", "--pred", "pred/x", "--out",
                                 "f.json"])
        capsys.readouterr()
        assert tcli._check_form(ns) and ns.layer == "pred/x"
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and err[0].startswith(f"DeprecationWarning: dsttrain {command}: "
                                                   "--pred"), err


# -- subprocesses: nothing but the one line ------------------------------------------------------
SUBPROCESS = [
    ("dstdata show", "{store} --domain d --index 99 --out {tmp}.png", "--index 99"),
    ("dstdata ingest", "kitti {kitti} {tmp} --limit -1", "--limit"),
    ("dsttrain fit-scale", NPZ_FORM + " --cap -5", "--cap"),
]


def test_subprocess_stderr_is_the_one_line(places: dict[str, str]) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = []
    for command, args, token in SUBPROCESS:
        module = "dstdata.cli" if command.startswith("dstdata") else "dsttrain.cli"
        argv = [sys.executable, "-m", module, *_argv(command, args, places)]
        procs.append((subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                       text=True, env=env), token))
    for proc, token in procs:
        _, err = proc.communicate(timeout=120)
        _check_one_line(err, token, proc.returncode)


def test_train_with_a_wrong_domain_writes_no_run(places: dict[str, str],
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    """A typo in --domains must not leave RUN/config.json behind (the rerun would be refused
    as 'already holds a run')."""
    out = Path(places["root"]) / "typo-run"
    argv = ["train", places["store"], "--domains", "nope", "--mode", "self", "--out", str(out),
            "--size", "64x32", "--steps", "1"]
    rc, _, err = _run("dsttrain train", argv, capsys)
    _check_one_line(err, "nope", rc)
    assert not (out / "config.json").exists()


def test_library_raises_project_errors_for_bad_values(places: dict[str, str]) -> None:
    """The checks behind the CLI live in the library too: project errors, never a bare
    IndexError / KeyError / OSError (the subclasses stay IndexError / KeyError for callers)."""
    from dstdata.errors import ArrayNotFoundError, DstDataError, FrameIndexError, StoreError
    from dstdata.ingest import ingest
    from dstdata.store import open_store
    from dstdata.testing import FakeSource

    domain = open_store(places["store"]).domain("d")
    for index in (20, -1):
        with pytest.raises(FrameIndexError, match=r"domain 'd' has 20 frames \(0\.\.19\)"):
            domain.read("image", index)
    assert issubclass(FrameIndexError, IndexError) and issubclass(FrameIndexError, DstDataError)
    assert [f.frame_key for f in (domain.read_frame(i) for i in (0, 19))] == [
        f"{i:010d}" for i in (0, 19)
    ]
    with pytest.raises(ArrayNotFoundError, match="no array or layer 'pred/nope'"):
        domain.read("pred/nope", 0)
    with pytest.raises(StoreError, match="is a file"):
        create_store(places["file"])
    store = create_store(Path(places["root"]) / "limit-store")
    for limit in (0, -1):
        with pytest.raises(DstDataError, match="limit"):
            ingest(FakeSource(3), store, "fake", limit=limit)
    assert "fake" not in store.domains
