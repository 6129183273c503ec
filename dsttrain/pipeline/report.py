"""``RUN/report.md``: Table 1 in the paper's column layout and the extended metrics, G_dscale
against the target's oracle, Tables 2 and 3 (with ``[run] tables``), the Figure-4 scatters,
the loss curves, the masks, per-stage timings and the configuration — all read from what the
stages wrote (``RUN/stages.json``, the stage folders, ``RUN/tables/``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from dsttrain.metrics import DepthMetrics
from dsttrain.pipeline.runner import StageContext, load_state
from dsttrain.report import MetricsRow, metrics_table

__all__ = ["REPORT", "table1_rows", "write_report"]

REPORT = "report.md"

#: evaluate's files → the "Source" column of the table.
_HOW = {"transfer": "G_dscale from source (transferred)", "oracle": "oracle G (target GT)",
        "median": "median scaling (per image)", "source": "G_dscale (in-domain)"}


def _metrics(path: str | Path) -> DepthMetrics:
    data = json.loads(Path(path).read_text())["metrics"]
    data["skipped_images"] = tuple(data["skipped_images"])
    return DepthMetrics(**data)


def table1_rows(rows: dict[str, Any]) -> list[MetricsRow]:
    """``evaluate``'s recorded rows as :class:`MetricsRow` (target rows first)."""
    out = []
    for key in ("transfer", "oracle", "median", "source"):
        if key in rows:
            out.append(MetricsRow(rows[key]["domain"], _HOW[key], _metrics(rows[key]["file"])))
    return out


def _rel(run: Path, path: str | Path) -> str:
    try:
        return str(Path(path).resolve().relative_to(run.resolve()))
    except ValueError:
        return str(path)


def _fmt(value: Any, spec: str = ".4g") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return format(value, spec)


def write_report(ctx: StageContext) -> Path:
    """Write ``RUN/report.md`` from the recorded outputs; returns its path."""
    from dsttrain.pipeline.tables import table1, table1_markdown

    run = ctx.run
    state = load_state(run)["stages"]
    ev = ctx.deps["evaluate"]["rows"]
    cfg = ctx.config
    tabs = {k: v["file"] for k, v in ctx.deps.get("tables", {}).items()}
    t1 = json.loads(Path(tabs["table1"]).read_text()) if "table1" in tabs else table1(
        cfg, ev, None)
    sp = cfg.splits
    how = (f"native resolution (each {cfg.run.target} frame through the inverse affine)"
           if cfg.evaluate.native else "the canvas")
    lines = [f"# Depth-scale transfer: {cfg.run.source} → {cfg.run.target}", "",
             f"Store `{cfg.run.store}`, method `{cfg.adjust.method}`, config "
             f"`{cfg.path or '(in memory)'}` (copied below). Splits: source train "
             f"`{sp.source_train}` / test `{sp.source_test}`, target train `{sp.target_train}` "
             f"/ test `{sp.target_test}`; scored at {how}, crop `{cfg.evaluate.crop}`, cap "
             f"{cfg.evaluate.cap:g} m.", "",
             "## Table 1 (target test split)", "", table1_markdown(t1),
             "All metrics of the method's network (`RUN/evaluate/`):", "",
             metrics_table(table1_rows(ev), extended=True)]
    g = ev["transfer"]["G_dscale"]
    lines += ["## Scale", "", "| | G_dscale |", "|---|---|",
              f"| fitted on the source ({sp.source_test} split) | {_fmt(g)} |"]
    if "oracle" in ev:
        go = ev["oracle"]["G_dscale"]
        lines += [f"| oracle, fitted on the target's GT | {_fmt(go)} |",
                  f"| ratio transferred / oracle | {_fmt(g / go, '.4f')} |"]
    for name, title in (("table2", "Table 2: GT against prediction on each test split, every "
                                   "network"),
                        ("table3", "Table 3: G_dscale (filtered) on each domain's test split")):
        if name in tabs:
            lines += ["", f"## {title}", "",
                      Path(tabs[name]).with_suffix(".md").read_text().rstrip(),
                      f"\n(`{_rel(run, tabs[name])}`)"]
    lines += ["", "## Figure 4: GT against prediction", ""]
    if "figure4" in tabs:
        for panel in json.loads(Path(tabs["figure4"]).read_text())["panels"]:
            lines.append(f"- `{panel['network']}` on `{panel['domain']}` split "
                         f"`{panel['split']}` ({panel['frames']} frames), G_dscale "
                         f"{_fmt(panel['G_dscale'])}: ![{panel['network']}]"
                         f"({_rel(run, panel['png'])})")
    else:
        scatter = ctx.deps.get("fit-scale", {}).get("scatter", run / "fit-scale" / "scatter.png")
        lines.append(f"The method's network on the source's test split: "
                     f"![scatter]({_rel(run, scatter)})")
    lines += ["", "## Loss curves", ""]
    for stage in ("train-self", "train-sup", "train-self-masked", "train-target-sup",
                  "train-target-self", "train-source-self", "train-source-self-fov"):
        if stage not in ctx.deps:
            continue
        rec = ctx.deps.get(stage, {})
        png = Path(rec.get("run", run / stage)) / "loss.png"
        lines.append(f"- `{stage}`: {rec.get('step', '?')} steps, last loss "
                     f"{_fmt(rec.get('loss'))} — ![{stage}]({_rel(run, png)})")
    lines += ["", "## Motion masks", ""]
    for dom, info in ctx.deps.get("masks", {}).items():
        summary = ", ".join(f"{k} {v}" for k, v in sorted(info.get("summary", {}).items()))
        lines.append(f"- `{dom}`: {summary or 'no summary'}")
    lines += ["", "## Segmentation", ""]
    for dom, info in ctx.deps.get("segment", {}).items():
        lines.append(f"- `{dom}`: from {info.get('source')}")
    lines += ["", "## Stages", "", "| stage | status | seconds | attempts | finished |",
              "|---|---|---|---|---|"]
    for name, rec in state.items():
        lines.append(f"| {name} | {rec['status']} | {rec.get('seconds', 0):.1f} | "
                     f"{rec.get('attempts', 1)} | {rec.get('finished') or ''} |")
    lines += ["", "## Configuration", "", "```toml", (cfg.text or "").rstrip(), "```", ""]
    path = run / REPORT
    path.write_text("\n".join(lines))
    return path
