"""``dsttrain run`` and ``dsttrain demo``: argument builders and handlers (registered in
:data:`dsttrain.cli.COMMANDS`)."""

from __future__ import annotations

import argparse

from dstdata.cli_args import (
    DEVICES,
    EXIT_INTERRUPTED,
    EXIT_USAGE,
    existing_file,
    output_dir,
    positive_int,
    show_progress,
)

__all__ = ["build_demo", "build_run", "cmd_demo", "cmd_run"]


def build_run(p: argparse.ArgumentParser) -> None:
    from dsttrain.pipeline.stages import STAGE_NAMES

    p.add_argument("config", metavar="CONFIG.toml", type=existing_file,
                   help="the recipe (docs/pipeline.md)")
    p.add_argument("--out", required=True, type=output_dir, metavar="RUN",
                   help="run folder: stages.json, one folder per stage, report.md")
    p.add_argument("--from", dest="start", default=None, metavar="STAGE", choices=STAGE_NAMES,
                   help="redo this stage and every later one (earlier ones must be done; "
                   "default: none, each stage by the rerun rules)")
    p.add_argument("--until", default=None, metavar="STAGE", choices=STAGE_NAMES,
                   help="stop after this stage (default: the last)")
    p.add_argument("--plan", action="store_true",
                   help="print the stages (to run / done), their inputs and outputs, the frames "
                        "of every domain and role, the triplets and steps of every training; "
                        "write nothing (exit 2 naming the key when the run cannot work)")


def cmd_run(args: argparse.Namespace) -> int:
    import sys
    from dataclasses import replace

    from dsttrain.pipeline import StageInterrupted, load_config, run_pipeline
    from dsttrain.pipeline.plan import PlanError, build_plan

    config = load_config(args.config)
    if not show_progress(args):  # an execution key: no stage's input hash changes
        config = replace(config, run=replace(config.run, progress=False))
    try:
        if args.plan:
            print(build_plan(config, args.out, start=args.start, until=args.until).text(),
                  end="")
            return 0
        summary = run_pipeline(config, args.out, start=args.start, until=args.until)
    except PlanError as exc:
        print(f"PlanError: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (StageInterrupted, KeyboardInterrupt) as exc:
        print(f"interrupted: {args.prog}: {exc or 'Ctrl-C'}; rerun the same command to resume",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"ran {summary.ran or 'nothing'}; unchanged {summary.skipped or 'nothing'}")
    print(f"wrote {args.out}/stages.json")
    return 0


def build_demo(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, type=output_dir, metavar="DIR",
                   help="writes DIR/raw (synthetic layouts), DIR/store, DIR/run")
    p.add_argument("--steps", type=positive_int, default=None,
                   help="optimiser steps of train-self and of train-self-masked (a fine-tune of "
                        "it); train-sup makes half as many (default: 100)")
    p.add_argument("--overwrite", action="store_true", help="start DIR afresh")
    p.add_argument("--device", default="cpu", choices=DEVICES, help="cpu or cuda")


def cmd_demo(args: argparse.Namespace) -> int:
    import sys

    from dsttrain.demo import run_demo
    from dsttrain.pipeline import StageInterrupted

    try:
        result = run_demo(args.out, steps=args.steps, overwrite=args.overwrite,
                          device=args.device, progress=show_progress(args))
    except (StageInterrupted, KeyboardInterrupt) as exc:
        print(f"interrupted: {args.prog}: {exc or 'Ctrl-C'}; rerun the same command (without "
              "--overwrite) to resume", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(result.table)
    print(f"report: {result.report}")
    return 0
