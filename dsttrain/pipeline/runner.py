"""The stage runner behind ``dsttrain run``: ``RUN/stages.json`` and the rerun rules.

A :class:`Stage` is a name, the stages it reads (``deps``), the config tables it reads
(``sections``) and a plain function ``fn(ctx) -> outputs`` (a JSON dict that fingerprints what
it wrote: table and sidecar hashes, checkpoint sha256, file sha256).  Its **input hash** is the
sha256 of its tables (without execution-only keys) and, for each dependency, that stage's input
hash and outputs — a chain, so a change anywhere upstream reaches every stage below it.

``RUN/stages.json`` (written atomically after every change) holds per stage: ``status``
(``running`` while it runs — and after its process was killed outright, when nothing could
change it —, ``interrupted`` after Ctrl-C / SIGTERM, ``failed`` after an error, with the
one-line ``error``, ``done``), ``input_hash``, ``inputs`` (the hash of each table and
dependency), ``outputs``, ``started``/``finished`` (UTC ISO), ``seconds`` (summed over
attempts) and ``attempts``.  Rules, stage by stage in order:

* ``done`` with the same input hash → skipped;
* ``running``, ``interrupted`` or ``failed`` with the same input hash → run again with
  ``ctx.resume = True``: the stage continues its own work (training from its last checkpoint,
  layer writes from their committed shards);
* no record, or another input hash → run with ``ctx.resume = False``: the stage replaces
  what it wrote before;
* ``start`` (``--from``) redoes that stage and every later one (the earlier ones must be
  done and are left alone); ``until`` stops after that stage.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from dstdata.errors import DstDataError, UsageError

__all__ = [
    "STAGES_FILE",
    "RunSummary",
    "Stage",
    "StageContext",
    "StageInterrupted",
    "StagePlan",
    "load_state",
    "plan_stages",
    "run_stages",
    "select_stages",
    "write_json",
]

STAGES_FILE = "stages.json"
#: the statuses of a stage that started and did not finish: a rerun with the same inputs
#: resumes it
UNFINISHED = ("running", "interrupted", "failed")
STATE_VERSION = 1


class StageInterrupted(DstDataError):
    """A stage stopped on request (Ctrl-C / SIGTERM) after saving what it can resume from."""


@dataclass
class StageContext:
    """What a stage function gets: the config object, the run folder, its own folder
    (``RUN/<stage>``, created), whether it resumes an interrupted attempt, and the recorded
    outputs of its dependencies."""

    name: str
    config: Any
    run: Path
    folder: Path
    resume: bool
    deps: dict[str, dict[str, Any]]
    log: Callable[[str], None] = print


StageFn = Callable[[StageContext], dict[str, Any]]


@dataclass(frozen=True)
class Stage:
    name: str
    deps: tuple[str, ...]
    sections: tuple[str, ...]
    fn: StageFn


@dataclass
class RunSummary:
    """What :func:`run_stages` did: stages ``ran`` (in order), ``skipped`` (unchanged) and
    the final state (``stages.json``)."""

    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    state: dict[str, Any] = field(default_factory=dict)


def _sha(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, allow_nan=False).encode()).hexdigest()


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def load_state(run: str | os.PathLike[str]) -> dict[str, Any]:
    """``RUN/stages.json`` (an empty state when there is none)."""
    path = Path(run) / STAGES_FILE
    if not path.is_file():
        return {"version": STATE_VERSION, "stages": {}}
    try:
        state: dict[str, Any] = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise UsageError(f"{path}: not JSON ({exc}); remove it to start the run afresh") from None
    if state.get("version") != STATE_VERSION or not isinstance(state.get("stages"), dict):
        raise UsageError(f"{path}: version {state.get('version')!r}, expected {STATE_VERSION}"
                         "; remove it to start the run afresh")
    return state


def _save(run: Path, state: dict[str, Any]) -> None:
    path = run / STAGES_FILE
    tmp = path.with_name(f".{STAGES_FILE}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(state, indent=2, sort_keys=False, allow_nan=False) + "\n")
    os.replace(tmp, path)


def select_stages(stages: Sequence[Stage], start: str | None, until: str | None
                  ) -> list[Stage]:
    """The stages from ``start`` to ``until`` (inclusive) in order; unknown names are a
    :class:`UsageError` listing the stages."""
    names = [s.name for s in stages]
    for flag, name in (("--from", start), ("--until", until)):
        if name is not None and name not in names:
            raise UsageError(f"{flag} {name!r}: no such stage; stages are {names}")
    lo = 0 if start is None else names.index(start)
    hi = len(names) - 1 if until is None else names.index(until)
    if lo > hi:
        raise UsageError(f"--from {start!r} comes after --until {until!r} (order: {names})")
    return list(stages[lo : hi + 1])


def _check_graph(stages: Sequence[Stage], sections: Mapping[str, Any]) -> None:
    seen: set[str] = set()
    for s in stages:
        for d in s.deps:
            if d not in seen:
                raise UsageError(f"stage {s.name!r} depends on {d!r}, which is not an earlier "
                                 "stage")
        for sec in s.sections:
            if sec not in sections:
                raise UsageError(f"stage {s.name!r} reads config table [{sec}], which is "
                                 f"missing (tables: {sorted(sections)})")
        seen.add(s.name)


def _inputs(stage: Stage, sections: Mapping[str, Any], deps: Mapping[str, Mapping[str, Any]]
            ) -> tuple[dict[str, Any], str]:
    """The stage's ``inputs`` record (the hash of each table and dependency) and its input
    hash, from the tables and its dependencies' records."""
    inputs = {"sections": {sec: _sha(sections[sec]) for sec in stage.sections},
              "deps": {d: _sha({"input_hash": r["input_hash"], "outputs": r["outputs"]})
                       for d, r in deps.items()}}
    return inputs, _sha({"stage": stage.name, **inputs})


@dataclass(frozen=True)
class StagePlan:
    """What a run would do with one stage: ``status`` ``done`` (unchanged, skipped), ``run``
    (never ran), ``resume`` (interrupted with these inputs), ``redo`` (its inputs changed, or
    something above it will run), or ``not selected`` (outside ``--from``/``--until``)."""

    name: str
    status: str


def plan_stages(stages: Sequence[Stage], sections: Mapping[str, Any],
                run: str | os.PathLike[str], *, start: str | None = None,
                until: str | None = None) -> list[StagePlan]:
    """What :func:`run_stages` would do with each stage, without running or writing anything
    (the rules of the module docstring on ``RUN/stages.json`` as it is)."""
    _check_graph(stages, sections)
    selected = {s.name for s in select_stages(stages, start, until)}
    path = Path(run)
    records: dict[str, Any] = load_state(path)["stages"] if path.is_dir() else {}
    names = [s.name for s in stages]
    unchanged: dict[str, Any] = {}  # stages whose recorded outputs the run would keep
    out = []
    for stage in stages:
        rec = records.get(stage.name)
        done = rec is not None and rec.get("status") == "done"
        if stage.name not in selected:
            if done:
                unchanged[stage.name] = rec
            out.append(StagePlan(stage.name, "not selected"))
            continue
        forced = start is not None and names.index(stage.name) >= names.index(start)
        status = "run" if rec is None else "redo"
        if all(d in unchanged for d in stage.deps) and rec is not None and not forced:
            _, input_hash = _inputs(stage, sections, {d: unchanged[d] for d in stage.deps})
            if rec.get("input_hash") == input_hash:
                status = "done" if done else "resume"
        if status == "done":
            unchanged[stage.name] = rec
        out.append(StagePlan(stage.name, status))
    return out


def run_stages(
    stages: Sequence[Stage], sections: Mapping[str, Any], run: str | os.PathLike[str], *,
    config: Any = None, start: str | None = None, until: str | None = None,
    log: Callable[[str], None] = print,
) -> RunSummary:
    """Run ``stages`` (all of them, in order, as the dependency graph) in folder ``run`` by
    the rules of the module docstring.  ``sections``: the config tables as JSON-able dicts
    (hashed); ``config``: handed to each stage as ``ctx.config``.

    Raises :class:`StageInterrupted` (or ``KeyboardInterrupt``) when a stage stops early; its
    record becomes ``interrupted`` (an error: ``failed``, with the error), so the next call
    resumes it; no error leaves a stage ``running``."""
    _check_graph(stages, sections)
    selected = {s.name for s in select_stages(stages, start, until)}
    out = Path(run)
    out.mkdir(parents=True, exist_ok=True)
    state = load_state(out)
    records: dict[str, Any] = state["stages"]
    summary = RunSummary(state=state)
    names = [s.name for s in stages]
    for stage in stages:
        if stage.name not in selected:
            before = start is not None and names.index(stage.name) < names.index(start)
            if before and records.get(stage.name, {}).get("status") != "done":
                raise UsageError(f"--from {start!r}: earlier stage {stage.name!r} is not done; "
                                 "run without --from first")
            continue
        deps = {}
        for d in stage.deps:
            rec = records.get(d)
            if rec is None or rec.get("status") != "done":
                raise UsageError(f"stage {stage.name!r} needs stage {d!r}, which is not done")
            deps[d] = rec
        inputs, input_hash = _inputs(stage, sections, deps)
        rec = records.get(stage.name)
        forced = start is not None and names.index(stage.name) >= names.index(start)
        same = rec is not None and rec.get("input_hash") == input_hash
        status = rec.get("status") if rec is not None else None
        if same and status == "done" and not forced:
            summary.skipped.append(stage.name)
            log(f"[{stage.name}] unchanged, skipped")
            continue
        resume = bool(same and status in UNFINISHED and not forced)
        why = "resuming" if resume else "running" if rec is None else "redoing"
        previous = float(rec.get("seconds", 0.0)) if resume and rec else 0.0
        attempts = int(rec.get("attempts", 0)) + 1 if resume and rec else 1
        records[stage.name] = rec = {
            "status": "running", "input_hash": input_hash, "inputs": inputs, "outputs": None,
            "started": _now(), "finished": None, "seconds": previous, "attempts": attempts,
        }
        _save(out, state)
        folder = out / stage.name
        folder.mkdir(parents=True, exist_ok=True)
        log(f"[{stage.name}] {why}")
        ctx = StageContext(stage.name, config, out, folder, resume,
                           {d: dict(r["outputs"]) for d, r in deps.items()}, log)
        t0 = time.perf_counter()
        try:
            outputs = stage.fn(ctx)
        except (StageInterrupted, KeyboardInterrupt):
            rec["status"] = "interrupted"
            raise
        except BaseException as exc:
            rec.update(status="failed",
                       error=" ".join(f"{type(exc).__name__}: {exc}".splitlines())[:2000])
            raise
        finally:
            rec["seconds"] = previous + time.perf_counter() - t0
            _save(out, state)
        rec.update(status="done", outputs=json.loads(json.dumps(outputs, allow_nan=False)),
                   finished=_now())
        _save(out, state)
        summary.ran.append(stage.name)
        log(f"[{stage.name}] done in {rec['seconds'] - previous:.1f} s")
    return summary


def write_json(path: Path, data: Any) -> None:
    """``data`` as JSON, NaN written as null (a fit without signal has no G)."""
    def clean(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    path.write_text(json.dumps(clean(data), indent=2, allow_nan=False) + "\n")
