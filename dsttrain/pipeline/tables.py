"""The paper's Tables 1–3 and Figure 4 from what the stages recorded (``RUN/tables/``).

Every cell names what it scored — ``domain``, ``split``, ``layer``, ``frames`` (and the G or
fit file it applied) — so it can be recomputed from the stored layers with
:func:`dsttrain.store_eval.evaluate_store` / :func:`~dsttrain.store_eval.fit_scale_store`.

* ``table1.json`` — one row per source → target, the paper's columns: *Our Source-to-Target
  DST* (``dst``: AbsRel, AbsRel_norm, scale_ratio ± std, G), *Full-sup.* (``full_sup``:
  AbsRel), *Self-sup.* (``self_sup``: AbsRel_norm), *Target-to-Target DST* (``t2t``: AbsRel,
  with its G and the fit on the target's train split); a column the run did not compute is
  null.
* ``table2.json`` — one row per (network, domain) the run fitted on a test split: all
  predictions (I_dscale mean ± std, G_dscale, Pearson) and the AbsRel_norm-filtered ones
  (remaining pixels, I_dscale, G_dscale, Pearson).
* ``table3.json`` — G_dscale (filtered) on each domain's test split, the target's row first:
  ``separate`` (source-self on the native source, target-self on the target),
  ``separate_fov`` (source-self-fov on the adjusted source; the target's as before) and
  ``joint`` (the method's network on both adjusted domains).
* ``figure4.json`` — every scatter plot the run drew (GT against prediction), with the fit
  it shows: the method's network on the source's test split, the separate single-domain
  trainings on their test splits (the paper's Figure 4), the Target-to-Target fit.

The Markdown of each (``table1.md`` …) is what ``report.md`` shows.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dsttrain.pipeline.runner import StageContext, write_json

if TYPE_CHECKING:  # the stages call write_tables with their Names
    from dsttrain.pipeline.stages import Names

__all__ = ["FIGURE4", "TABLE1_COLUMNS", "figure4", "table1", "table1_markdown", "table2",
           "table2_markdown", "table3", "table3_markdown", "write_tables"]

FIGURE4 = "figure4.json"

#: Table 1's result columns: (key, metric, header).
TABLE1_COLUMNS = (("dst", "AbsRel", "DST ↓AbsRel"), ("dst", "AbsRel_norm", "DST ↓AbsRel_norm"),
                  ("dst", "scale_ratio", "DST scale_ratio"),
                  ("full_sup", "AbsRel", "Full-sup. ↓AbsRel"),
                  ("self_sup", "AbsRel_norm", "Self-sup. ↓AbsRel_norm"),
                  ("t2t", "AbsRel", "Target-to-Target DST ↓AbsRel"))


def _load(path: str | Path) -> Any:
    return json.loads(Path(path).read_text())


def _cell(row: dict[str, Any]) -> dict[str, Any]:
    """An evaluate row → a Table-1 cell: its metrics and what was scored."""
    keep = ("AbsRel", "AbsRel_norm", "scale_ratio", "scale_ratio_std", "G_dscale", "delta1")
    scored = {k: row.get(k) for k in ("domain", "native_domain", "split", "layer", "frames",
                                      "crop", "file")}
    return {**{k: row.get(k) for k in keep}, "scored": scored}


def table1(config: Any, evaluate: dict[str, Any], target: dict[str, Any] | None
           ) -> dict[str, Any]:
    """Table 1 from ``evaluate``'s rows and (when the run has them) ``evaluate-target``'s."""
    t = target or {}
    row: dict[str, Any] = {"target": config.run.target, "source": config.run.source,
                           "method": config.adjust.method,
                           "dst": _cell(evaluate["transfer"]),
                           "full_sup": _cell(t["full_sup"]) if "full_sup" in t else None,
                           "self_sup": _cell(t["self_sup"]) if "self_sup" in t else None,
                           "t2t": None}
    if "t2t" in t:
        row["t2t"] = {**_cell(t["t2t"]), "fit": t["t2t"]["fit"]}
    return {"table": 1, "columns": [{"key": k, "metric": m, "header": h}
                                    for k, m, h in TABLE1_COLUMNS],
            "rows": [row]}


def _fmt(value: Any, spec: str = ".3f") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return format(value, spec)


def table1_markdown(t1: dict[str, Any]) -> str:
    """The paper's column layout: Target | Source | DST AbsRel | AbsRel_norm | scale_ratio |
    Full-sup. AbsRel | Self-sup. AbsRel_norm | Target-to-Target DST AbsRel."""
    head = ["Target", "Source", *(h for _, _, h in TABLE1_COLUMNS)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in t1["rows"]:
        cells = [row["target"], row["source"]]
        for key, metric, _ in TABLE1_COLUMNS:
            c = row.get(key)
            if c is None:
                cells.append("–")
            elif metric == "scale_ratio":
                cells.append(f"{_fmt(c['scale_ratio'], '.2f')}±{_fmt(c['scale_ratio_std'], '.2f')}")
            else:
                cells.append(_fmt(c.get(metric)))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _fit_summary(fit: dict[str, Any] | None) -> dict[str, Any] | None:
    if fit is None:
        return None
    return {k: fit.get(k) for k in ("G_dscale", "I_dscale_mean", "I_dscale_std", "pearson",
                                    "remaining_fraction", "n_points", "n_images")}


def table2(fits: list[dict[str, Any]]) -> dict[str, Any]:
    """Table 2: one row per fit of ``fit-networks``."""
    rows = []
    for f in fits:
        data = _load(f["file"])
        rows.append({"network": f["network"], "mode": f["mode"], "domain": f["domain"],
                     "role": f["role"], "split": f["split"], "layer": f["layer"],
                     "frames": f["frames"], "file": f["file"],
                     "all": _fit_summary(data["all"]), "filtered": _fit_summary(data["filtered"]),
                     "max_abs_rel_norm": (data["filtered"] or {}).get("max_abs_rel_norm")})
    return {"table": 2, "rows": rows}


def table2_markdown(t2: dict[str, Any]) -> str:
    head = ["Network", "Test domain (split)", "I_dscale", "G_dscale", "↑Pearson",
            "Remaining pixels", "I_dscale (filtered)", "G_dscale (filtered)",
            "↑Pearson (filtered)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in t2["rows"]:
        a, b = r["all"], r["filtered"] or {}
        rem = b.get("remaining_fraction")
        lines.append("| " + " | ".join([
            f"{r['network']} ({r['mode']})", f"{r['domain']} ({r['split']}, {r['frames']})",
            f"{_fmt(a['I_dscale_mean'], '.1f')}±{_fmt(a['I_dscale_std'], '.1f')}",
            _fmt(a["G_dscale"], ".1f"), _fmt(a["pearson"], ".2f"),
            "–" if rem is None else f"{100 * rem:.1f}%",
            f"{_fmt(b.get('I_dscale_mean'), '.1f')}±{_fmt(b.get('I_dscale_std'), '.1f')}",
            _fmt(b.get("G_dscale"), ".1f"), _fmt(b.get("pearson"), ".2f")]) + " |")
    return "\n".join(lines) + "\n"


def _g_cell(fits: dict[tuple[str, str], dict[str, Any]], network: str, domain: str
            ) -> dict[str, Any] | None:
    f = fits.get((network, domain))
    if f is None:
        return None
    return {"G_dscale": f["G_dscale"], "network": network, "domain": domain,
            "split": f["split"], "layer": f["layer"], "frames": f["frames"], "file": f["file"]}


def table3(names: Any, fits: list[dict[str, Any]]) -> dict[str, Any]:
    """Table 3 from the fits (``G_dscale``: the filtered fit when ``[fit_scale] filter``)."""
    by = {(f["network"], f["domain"]): f for f in fits}
    target = {"separate": _g_cell(by, "target-self", names.target_adj)}
    target["separate_fov"] = target["separate"]
    rows = [{"test_domain": names.target, "type": "T", **target,
             "joint": _g_cell(by, "final", names.target_adj)},
            {"test_domain": names.source, "type": "S",
             "separate": _g_cell(by, "source-self", names.source),
             "separate_fov": _g_cell(by, "source-self-fov", names.source_adj),
             "joint": _g_cell(by, "final", names.source_adj)}]
    return {"table": 3, "columns": ["separate", "separate_fov", "joint"], "rows": rows}


def table3_markdown(t3: dict[str, Any]) -> str:
    head = ["Test domain", "Type", "Separate trainings", "Separate trainings (S →FOV T)",
            "Joint training (S →FOV T)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in t3["rows"]:
        cells = [r["test_domain"], r["type"]]
        cells += [_fmt(None if r[c] is None else r[c]["G_dscale"], ".1f")
                  for c in ("separate", "separate_fov", "joint")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def figure4(fit_scale: dict[str, Any], names: Any, fits: list[dict[str, Any]],
            target: dict[str, Any] | None) -> dict[str, Any]:
    """Every scatter of the run: the method's fit on the source (``fit-scale``), each
    network's fit (``fit-networks``) and the Target-to-Target fit (``evaluate-target``)."""
    def panel(png: str, network: str, fit_file: str) -> dict[str, Any]:
        data = _load(fit_file)
        return {"png": png, "network": network, "domain": data["domain"],
                "split": data["split"], "layer": data["layer"], "frames": data["frames"],
                "G_dscale": data["G_dscale"], "G_all": data["all"]["G_dscale"], "fit": fit_file}

    panels = [panel(fit_scale["scatter"], "final", fit_scale["fit"])]
    panels += [panel(f["scatter"], f["network"], f["file"]) for f in fits if f["scatter"]]
    if target is not None and "t2t" in target:
        fit = target["t2t"]["fit"]
        panels.append(panel(fit["scatter"], "target-self (target train split)", fit["file"]))
    return {"figure": 4, "panels": panels}


def write_tables(ctx: StageContext, n: Names) -> dict[str, Path]:
    """Write the tables the run's ``[run] tables`` asks for (Table 1 always) and Figure 4's
    JSON into the stage folder, with the run's store names ``n``; returns ``{name: path}``."""
    cfg = ctx.config
    target = ctx.deps.get("evaluate-target", {}).get("rows")
    fits = _load(ctx.deps["fit-networks"]["fits"]) if "fit-networks" in ctx.deps else []
    out: dict[str, Path] = {}
    made: dict[str, tuple[dict[str, Any], Any]] = {
        "table1": (table1(cfg, ctx.deps["evaluate"]["rows"], target), table1_markdown)}
    if "table2" in cfg.run.tables:
        made["table2"] = (table2(fits), table2_markdown)
    if "table3" in cfg.run.tables:
        made["table3"] = (table3(n, fits), table3_markdown)
    for name, (data, render) in made.items():
        path = ctx.folder / f"{name}.json"
        write_json(path, data)
        path.with_suffix(".md").write_text(render(data))
        out[name] = path
    path = ctx.folder / FIGURE4
    write_json(path, figure4(ctx.deps["fit-scale"], n, fits, target))
    out["figure4"] = path
    return out
