"""The paper's recipe as named stages: ``dsttrain run CONFIG.toml --out RUN``.

:mod:`~dsttrain.pipeline.config` (TOML → frozen dataclasses), :mod:`~dsttrain.pipeline.stages`
(one function per stage and the graph), :mod:`~dsttrain.pipeline.runner` (``RUN/stages.json``:
skip, resume, redo), :mod:`~dsttrain.pipeline.report` (``RUN/report.md``).
"""

from dsttrain.pipeline.config import PipelineConfig, load_config
from dsttrain.pipeline.runner import RunSummary, Stage, StageContext, StageInterrupted, run_stages

__all__ = ["PipelineConfig", "RunSummary", "Stage", "StageContext", "StageInterrupted",
           "load_config", "run_pipeline", "run_stages"]


def run_pipeline(config: PipelineConfig, out: str, *, start: str | None = None,
                 until: str | None = None) -> RunSummary:
    """Run the recipe's :data:`~dsttrain.pipeline.stages.STAGES` for ``config`` in ``out``
    (``RUN/config.toml`` keeps the configuration each call used)."""
    from pathlib import Path

    from dsttrain.pipeline.stages import STAGES, Names

    run = Path(out)
    Names(config, run)  # a bad tag is an error before any stage runs
    run.mkdir(parents=True, exist_ok=True)
    if config.text:
        (run / "config.toml").write_text(config.text)
    return run_stages(STAGES, config.sections(), run, config=config, start=start, until=until)
