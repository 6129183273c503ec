"""The README's main job: the whole recipe on the synthetic world (``dsttrain demo``).

1. Write two synthetic drives sets in vKITTI2's layout (the only layout that ships exact
   semantic and instance labels, so segmentation is **copied from those labels**, not run
   through a model): a KITTI-like *source* (vKITTI2's native KITTI camera, ≈ 81° horizontal
   FOV, 1.58 m high; depth GT used for training and for the scale fit) and a DDAD-front-like
   *target* (47° horizontal FOV, DDAD's 1.59 aspect, 1.9 m high; its GT is only used for
   scoring).  Three sequences each: the first two are the ``train`` split, the last ``test``.
2. Ingest both (the planned frames carry their split), then run the recipe
   (:mod:`dsttrain.pipeline`) with :data:`DEMO_CONFIG` at a small size (the 160×96 canvas;
   100 self-supervised steps, 50 supervised, 100 masked fine-tuning steps from the
   self-supervised networks): ``adjust`` → ``train-self`` → … → ``report``.  About 5 minutes
   on an idle 2-core CPU.
3. Print the Table-1 row and where ``report.md`` is.

Everything lives under ``DIR``: ``raw/`` (layouts), ``store/``, ``run/`` (the pipeline run),
``demo.toml`` (the configuration used).  A rerun resumes / skips what is done.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

from dstdata.errors import UsageError
from dstdata.ingest import ingest
from dstdata.sources import open_source
from dstdata.store import create_store
from dstdata.synth import SynthConfig, synthesize

__all__ = ["DEMO_CONFIG", "DemoResult", "demo_config", "run_demo", "write_demo_store"]

#: source and target rigs ``(W, H)``: KITTI's aspect at a third of its width; DDAD's front
#: camera's aspect at an eighth.
SOURCE_SIZE = (416, 128)
TARGET_SIZE = (256, 160)
#: the training canvas ``(W, H)`` both domains are adjusted onto (the target's field of view,
#: its rig downscaled; DDAD's aspect within 4 %); the networks train at exactly this size.
CANVAS = (160, 96)
POSE_ENCODER = "mobilenetv2"  # half the step time of resnet18 on a CPU at this size
FRAMES = 16  # per sequence
SEQUENCES = 3  # the last one is the test split
DEFAULT_STEPS = 100  # train-self, and train-self-masked (a fine-tune of it); train-sup: half

DEMO_CONFIG = """\
# dsttrain demo: the recipe on the synthetic world at a small size (docs/pipeline.md)
[run]
store = "{store}"
source = "source"
target = "target"
tag = "demo"
seed = 0
device = "{device}"
# the method's stages only: [run] tables = ["table1", "table2", "table3"] adds four trainings

[splits]
# both domains were ingested with splits train (two sequences) / test (the third): the
# vkitti2 protocol's roles, written out
source_train = "train"
source_test = "test"
target_train = "train"
target_test = "test"

[adjust]
method = "fov"
canvas = "{cw}x{ch}"

[train]
size = "{cw}x{ch}"
batch = 4
pose_encoder = "{pose}"
lr = 2e-4
lr_drop_epoch = 1000
checkpoint_every = 20

[train_self]
steps = {steps}

[train_sup]
steps = {sup_steps}

[train_self_masked]
steps = {steps}
init = "train-self"

[segment]
labels = true

[masks]
C = 1.5
R = 10.0
min_road_px = 200

[fit_scale]
filter = 0.15
max_points = 2000000

[evaluate]
crop = "none"
"""


@dataclass(frozen=True)
class DemoResult:
    """The Markdown Table-1 row(s), ``report.md`` and the run folder."""

    table: str
    report: Path
    run: Path


def ingest_split_by_sequence(store_url: str, raw: Path, name: str) -> None:
    """Ingest the vKITTI2 layout ``raw`` as domain ``name``: its last sequence is the ``test``
    split, the others ``train``."""
    src = open_source("vkitti2", raw)
    refs = src.plan()
    seqs = sorted({r.sequence for r in refs})
    test = set(seqs[-1:])
    refs = [replace(r, split="test" if r.sequence in test else "train") for r in refs]
    from dstdata.store import open_store

    ingest(src, open_store(store_url), name, refs=refs, shard_frames=8)


def write_demo_store(root: Path, *, frames: int = FRAMES, seed: int = 0,
                     variant: str = "demo", sequences: int = SEQUENCES) -> Path:
    """Synthesize both layouts of world ``variant`` (:mod:`dstdata.synth.variants`; the
    demo's by default) under ``root/raw`` (kept on a rerun, like a real dataset) and ingest
    them into ``root/store`` as domains ``source`` and ``target``; returns the store."""
    from dstdata.synth.variants import get_variant

    raw = root / "raw"
    v = get_variant(variant).sized(frames=frames, sequences=sequences, seed=seed)
    rigs: dict[str, SynthConfig] = {"source": v.source, "target": v.target}
    store = create_store(root / "store")
    for name, cfg in rigs.items():
        if not (raw / name).exists():
            synthesize("vkitti2", raw / name, cfg)
        ingest_split_by_sequence(store.url, raw / name, name)
    return root / "store"


def demo_config(store: str | Path, *, steps: int = DEFAULT_STEPS, sup_steps: int | None = None,
                device: str = "cpu") -> str:
    """:data:`DEMO_CONFIG` (TOML text) for ``store``: ``steps`` for ``train-self`` and
    ``train-self-masked``, ``sup_steps`` (default ``max(1, steps // 2)``; supervision learns
    faster, and only the masks use it) for ``train-sup``."""
    return DEMO_CONFIG.format(store=Path(store).as_posix(), device=device, cw=CANVAS[0],
                              ch=CANVAS[1], pose=POSE_ENCODER, steps=steps,
                              sup_steps=max(1, steps // 2) if sup_steps is None else sup_steps)


def run_demo(out: str | Path, *, steps: int | None = None, overwrite: bool = False,
             device: str = "cpu", frames: int = FRAMES, seed: int = 0,
             progress: bool = True) -> DemoResult:
    """Build ``out`` (see the module docstring) and run the recipe; returns the table."""
    from dsttrain.pipeline import load_config, run_pipeline

    root = Path(out)
    if steps is not None and steps < 1:
        raise UsageError(f"steps={steps} (--steps): expected an integer >= 1 (None: the demo's)")
    if root.exists() and not root.is_dir():
        raise UsageError(f"--out {root}: is a file; expected a folder (absent or a demo's)")
    if overwrite and root.exists():
        shutil.rmtree(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file on the path, no permission
        raise UsageError(f"--out {root}: cannot create the folder ({exc})") from exc
    store = write_demo_store(root, frames=frames, seed=seed)
    config_path = root / "demo.toml"
    config_path.write_text(demo_config(store, steps=DEFAULT_STEPS if steps is None else steps,
                                       device=device))
    run = root / "run"
    config = load_config(config_path)
    if not progress:  # an execution key: the stages' input hashes stay the same
        config = replace(config, run=replace(config.run, progress=False))
    run_pipeline(config, str(run))
    from dsttrain.pipeline.report import table1_rows
    from dsttrain.report import metrics_table

    rows = json.loads((run / "evaluate" / "metrics.json").read_text())
    table = metrics_table(table1_rows(rows))
    return DemoResult(table, run / "report.md", run)
