"""bench/experiment_transfer.py: each arm's config is a recipe ``dsttrain run`` accepts, with
only what the arm names changed; the tables' mean ± std are the seeds' sample statistics."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType

import pytest

from dsttrain.pipeline.config import parse_config
from dsttrain.pipeline.stages import stages_for

BENCH = Path(__file__).resolve().parents[1] / "bench" / "experiment_transfer.py"


@pytest.fixture(scope="module")
def exp() -> ModuleType:
    spec = importlib.util.spec_from_file_location("experiment_transfer", BENCH)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["experiment_transfer"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_every_arm_is_a_valid_recipe_differing_only_where_it_says(exp: ModuleType,
                                                                  tmp_path: Path) -> None:
    import tomllib

    budget = exp.BUDGETS["full"]
    texts = {arm: exp.arm_config(tmp_path / "store", arm, budget, (96, 64), 3)
             for arm in exp.ARMS}
    configs = {arm: parse_config(tomllib.loads(t), path=arm) for arm, t in texts.items()}
    base = configs["fov"]
    assert base.adjust.method == "fov" and base.run.seed == 3 and base.run.tables == ()
    assert base.train.size == (64, 96) and base.adjust.canvas == (96, 64)  # (H, W) / (W, H)
    assert base.train_self_masked.init == "train-self"
    assert base.train_self_masked.steps == budget.masked_steps
    assert base.masks.criterion == "symmetric" and base.masks.C == 1.5
    assert configs["naive-crop"].adjust.method == "naive-crop"
    assert configs["naive-resize"].adjust.method == "naive-resize"
    assert configs["fov-nomasks"].masks.C == exp.NO_MASKS_C
    tables = configs["fov+tables"]
    assert tables.run.tables == ("table1", "table2", "table3")
    assert tables.train_target_self.steps == budget.self_steps
    assert tables.train_target_sup.steps == budget.target_sup_steps
    names = {st.name for st in stages_for(tables)}
    assert {"train-target-sup", "train-source-self-fov", "tables"} <= names
    # the arms agree on everything else (the recipe is the same)
    for arm, cfg in configs.items():
        assert cfg.train == base.train, arm
        assert cfg.train_self == base.train_self and cfg.fit_scale == base.fit_scale, arm


def test_mean_std_is_the_sample_statistics_of_the_finite_values(exp: ModuleType) -> None:
    cell = exp.mean_std([1.0, 2.0, None, 4.0, float("nan")])
    assert cell["n"] == 3 and cell["mean"] == pytest.approx(7 / 3)
    assert cell["std"] == pytest.approx(math.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2
                                                   + (4 - 7 / 3) ** 2) / 2))
    assert exp.fmt(cell, ".2f") == "2.33 ± 1.53"
    assert exp.mean_std([5.0])["std"] is None and exp.fmt(exp.mean_std([5.0])) == "5.000"
    assert exp.fmt(exp.mean_std([])) == "–"


def test_a_plan_names_known_variants_and_arms(exp: ModuleType) -> None:
    assert exp.parse_plan(exp.DEFAULT_PLAN)["wide-narrow-unequal"] == ["fov", "naive-crop"]
    with pytest.raises(SystemExit, match="unknown arm"):
        exp.parse_plan("wide-narrow=fov,bogus")
    with pytest.raises(Exception, match="unknown world variant"):
        exp.parse_plan("nowhere=fov")
