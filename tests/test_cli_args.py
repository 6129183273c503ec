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
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from dstdata import cli as dcli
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
TRAIN = "{store} --domains d --mode self --out {tmp} --size 32x32 --steps 1"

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
        "kitti {kitti} --store {tmp}",
        [
            ("kitti {kitti} --store {tmp} --limit -1", "--limit"),
            ("kitti {missing} --store {tmp}", "{missing}"),
            ("kitti {file} --store {tmp}", "{file}"),
            ("kitti {kitti} --store {file}", "{file}"),
            ("kitti {kitti} --store {tmp} --split-file {missing}", "--split-file"),
            ("kitti {kitti} --store {tmp} --split nosuch", "nosuch"),
            ("kitti {kitti} --store {tmp} --camera nosuch", "nosuch"),
            ("kitti {kitti} --store {tmp} --depth nosuch", "nosuch"),
            ("kitti {kitti} --store {tmp} --hood nosuch", "--hood"),
            ("kitti {kitti} --store {tmp} --sweeps", "--sweeps"),
            ("kitti {kitti} --store {tmp} --domain a/b", "a/b"),
            ("kitti {kitti} --store {tmp} --domain=", "domain name ''"),
            ("kitti {kitti} --store {tmp} --scheduler bogus", "--scheduler"),
            ("kitti {kitti} --store {tmp} --scheduler local:0", "--scheduler"),
        ],
    ),
    "dstdata adjust": Entry(
        "{store} --source d --target d --size 32x32 --out {name}",
        [
            ("{store} --source nope --target d --size 32x32 --out {name}", "nope"),
            ("{store} --source d --target nope --size 32x32 --out {name}", "nope"),
            ("{nostore} --source d --target d --size 32x32 --out {name}", "{nostore}"),
            ("{store} --source d --target d --size 0x32 --out {name}", "--size"),
            ("{store} --source d --target d --size 32x32 --out a/b", "a/b"),
            ("{store} --source d --target d --size 32x32 --out {name} --scheduler local:x",
             "--scheduler"),
            ("{store} --source d --target d --size 32x32 --out {name} --split nosuch", "nosuch"),
            ("{store} --source d --size 32x32 --out {name} --fx 10 --fy 10 --cx 5", "--cy"),
            ("{store} --source d --target d --size 32x32 --out {name} --fx 10", "--target"),
            ("{store} --source d --size 32x32 --out {name} --fx 10 --fy 10 --cx 5 --cy 900",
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
        "{store}", [("{nostore}", "{nostore}"), ("{store} --domain nope", "nope")]
    ),
    "dstdata layers remove": Entry(
        "{store} --domain d --name pred/x",
        [
            ("{store} --domain d --name pred/nope", "pred/nope"),
            ("{store} --domain d --name rgb", "rgb"),
            ("{store} --domain nope --name pred/x", "nope"),
        ],
    ),
    "dstdata layers import": Entry(
        "{store} --domain d --name pred/x --from {pred}",
        [
            ("{store} --domain d --name pred/x --from {missing}", "{missing}"),
            ("{store} --domain d --name pred/x --from {file}", "{file}"),
            ("{store} --domain d --name bad --from {pred}", "bad"),
            ("{store} --domain d --name pred/x --from {pred} --dtype floaty", "--dtype"),
            ("{store} --domain d --name pred/x --from {pred} --scale 0", "--scale"),
            ("{store} --domain nope --name pred/x --from {pred}", "nope"),
        ],
    ),
    "dstdata layers export": Entry(
        "{store} --domain d --name pred/x --out {tmp}.npz",
        [
            ("{store} --domain d --name pred/nope --out {tmp}.npz", "pred/nope"),
            ("{store} --domain d --name pred/x --out {file}/x.npz", "--out"),
            ("{store} --domain nope --name pred/x --out {tmp}.npz", "nope"),
        ],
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
            ("{store} --domain d --unsup pred/a --sup pred/b --out bad", "bad"),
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
            ("{store} --domain d --pred pred/nope --out {tmp}.json", "pred/nope"),
            ("{store} --domain nope --pred pred/x --out {tmp}.json", "nope"),
            ("{store} --pred pred/x --out {tmp}.json", "--domain"),
            ("{store} --domain d --pred pred/x --gt {gt} --out {tmp}.json", "--gt"),
            ("{nostore} --domain d --pred pred/x --out {tmp}.json", "{nostore}"),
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
            ("{store} --domain d --pred pred/x --out {tmp}.json", "--scale"),
            ("{store} --domain d --pred pred/nope --out {tmp}.json --median-scaling", "pred/nope"),
            ("{nostore} --domain d --pred pred/x --out {tmp}.json --median-scaling", "{nostore}"),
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
            (TRAIN + " --motion-layer masks/nope", "masks/nope"),
            (TRAIN + " --encoder-weights {missing}", "--encoder-weights"),
            (TRAIN + " --init {missing}", "--init"),
            (TRAIN + " --epochs 2", "--epochs"),
            (TRAIN.replace("32x32", "100x64"), "--size"),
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
            ("{store} --domains nope --out {tmp} --size 32x32 --steps 1", "nope"),
            ("{nostore} --domains d --out {tmp} --size 32x32 --steps 1", "{nostore}"),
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
def _leaves(
    parser: argparse.ArgumentParser, prefix: str
) -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """``(command path, parser)`` of every subcommand that has no subcommands of its own."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield prefix, parser
    for action in subs:
        for name, child in action.choices.items():
            yield from _leaves(child, f"{prefix} {name}")


def _commands() -> dict[str, argparse.ArgumentParser]:
    return {path: p for cli, build in PARSERS.items() for path, p in _leaves(build(), cli)}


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
            flag = a.option_strings[-1]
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


# -- subprocesses: nothing but the one line ------------------------------------------------------
SUBPROCESS = [
    ("dstdata show", "{store} --domain d --index 99 --out {tmp}.png", "--index 99"),
    ("dstdata ingest", "kitti {kitti} --store {tmp} --limit -1", "--limit"),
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
            "--size", "32x32", "--steps", "1"]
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
