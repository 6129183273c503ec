"""The ``dstdata`` command: a thin shell that parses, calls one library function, prints.

Errors from the library (:class:`dstdata.errors.DstDataError`) are caught here, printed as
``TypeName: message`` and turned into exit code 1; usage errors exit 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable, Sequence

from dstdata.errors import DstDataError, UsageError

__all__ = ["main"]

Handler = Callable[[argparse.Namespace], int]


def _progress(total: int, desc: str, unit: str = "frame") -> Callable[[int], None]:
    """A tqdm progress bar on stderr, as a callback taking the number of items done."""
    from tqdm import tqdm

    bar = tqdm(
        total=total, desc=desc, unit=unit, file=sys.stderr, leave=False, disable=None
    )  # disabled when stderr is not a terminal

    def step(n: int) -> None:
        bar.update(n)
        if bar.n >= total:
            bar.close()

    return step


# -- info ---------------------------------------------------------------------------------
def _add_info(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="one table of the store's domains")
    p.add_argument("store", help="store path or fsspec URL")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(handler=_cmd_info)


def _cmd_info(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from dstdata.info import format_table, summarize
    from dstdata.store import open_store

    store = open_store(args.store)
    rows = summarize(store)
    if args.json:
        print(json.dumps([asdict(r) for r in rows], indent=2))
    else:
        print(format_table(rows))
        pending = store.pending_domains()
        if pending:
            print(f"\nincomplete (being written): {', '.join(pending)}")
    return 0


# -- validate -----------------------------------------------------------------------------
def _add_validate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "validate",
        help="check a store: manifest, schema, intrinsics, depth, "
        "neighbours; exit 0 clean, 1 problems, 2 usage",
    )
    p.add_argument("store", help="store path or fsspec URL")
    p.add_argument("--domain", help="check only this domain")
    p.add_argument("--deep", action="store_true", help="also recompute content checksums")
    p.add_argument("--json", action="store_true", help="print findings as JSON")
    p.set_defaults(handler=_cmd_validate)


def _cmd_validate(args: argparse.Namespace) -> int:
    from dstdata.validate import validate_store

    findings = validate_store(args.store, domain=args.domain, deep=args.deep)
    errors = [f for f in findings if f.severity == "error"]
    if args.json:
        print(json.dumps({"ok": not errors, "findings": [f.to_json() for f in findings]}, indent=2))
    else:
        for f in findings:
            print(f)
        warn = len(findings) - len(errors)
        print(f"{'OK' if not errors else 'FAILED'}: {len(errors)} error(s), {warn} warning(s)")
    return 1 if errors else 0


COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_add_info, _add_validate]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dstdata", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="log more (-vv: debug)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for add in COMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = [logging.WARNING, logging.INFO, logging.DEBUG][min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    handler: Handler = args.handler
    try:
        return handler(args)
    except UsageError as e:
        print(f"{type(e).__name__}: {e}", file=sys.stderr)
        return 2
    except DstDataError as e:
        print(f"{type(e).__name__}: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
