"""The paper's recipe as named stages: ``dsttrain run CONFIG.toml --out RUN [--plan]``.

:mod:`~dsttrain.pipeline.config` (TOML → frozen dataclasses), :mod:`~dsttrain.pipeline.plan`
(roles → split labels, frame/triplet/step counts, the checks a run starts with),
:mod:`~dsttrain.pipeline.stages` (one function per stage and the graph),
:mod:`~dsttrain.pipeline.runner` (``RUN/stages.json``: skip, resume, redo),
:mod:`~dsttrain.pipeline.tables` (Tables 1–3, Figure 4), :mod:`~dsttrain.pipeline.report`
(``RUN/report.md``).
"""

from dsttrain.pipeline.config import PipelineConfig, load_config
from dsttrain.pipeline.runner import RunSummary, Stage, StageContext, StageInterrupted, run_stages

__all__ = ["PipelineConfig", "RunSummary", "Stage", "StageContext", "StageInterrupted",
           "load_config", "run_pipeline", "run_stages"]


def run_pipeline(config: PipelineConfig, out: str, *, start: str | None = None,
                 until: str | None = None) -> RunSummary:
    """Check ``config`` (:func:`~dsttrain.pipeline.plan.build_plan`: a
    :class:`~dsttrain.pipeline.plan.PlanError` before anything is written), then run the
    stages of :func:`~dsttrain.pipeline.stages.stages_for` in ``out`` with the roles resolved
    to split labels (``RUN/config.toml`` keeps the configuration each call used)."""
    from pathlib import Path

    from dsttrain.pipeline.plan import build_plan, resolve_config
    from dsttrain.pipeline.stages import stages_for

    run = Path(out)
    plan = build_plan(config, run, start=start, until=until)
    resolved = resolve_config(config, plan)
    run.mkdir(parents=True, exist_ok=True)
    if config.text:
        (run / "config.toml").write_text(config.text)
    return run_stages(stages_for(config), resolved.sections(), run, config=resolved,
                      start=start, until=until)
