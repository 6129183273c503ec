"""Issue check: the real DDAD sample adjusted onto a KITTI-sized canvas (1024×320) and the
synthetic KITTI layout adjusted onto a DDAD-front canvas (960×608) both validate clean."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dstdata.adjust import adjust_domain, canvas_from_domain
from dstdata.camera import resize_intrinsics
from dstdata.ingest import ingest
from dstdata.sources import SourceOptions, open_source
from dstdata.store import Store
from dstdata.synth import SynthConfig, synthesize
from dstdata.types import Intrinsics
from dstdata.validate import validate_store

REAL_DDAD = Path(__file__).resolve().parents[1].parent / "shared" / "realdata" / "ddad_dgp"
# KITTI 2011_09_26 image_02 on the paper's KITTI-target canvas
KITTI_CANVAS = resize_intrinsics(Intrinsics(721.5377, 721.5377, 609.5593, 172.854, 1242, 375),
                                 1024, 320)


@pytest.mark.skipif(not REAL_DDAD.is_dir(), reason=(
    f"real DDAD sample absent ({REAL_DDAD}): adjusting real DDAD frames onto a KITTI canvas "
    "goes unchecked (ingest → adjust → validate on real images)"
))
def test_real_ddad_onto_a_kitti_canvas(store: Store) -> None:
    src = open_source("ddad", REAL_DDAD, SourceOptions(camera="CAMERA_01"))
    ingest(src, store, "ddad")
    res = adjust_domain(store, "ddad", "ddad_on_kitti", KITTI_CANVAS)
    assert res.frames == 3
    d = store.domain("ddad_on_kitti")
    assert d.canvas_size == (1024, 320)
    # DDAD's front camera is narrower (48° vs 71°): the real pixels sit in the middle
    valid = d.read("valid", 0)
    assert 0.2 < valid.mean() < 0.6 and valid[160, 512] == 1 and valid[160, 0] == 0
    assert np.count_nonzero(d.read("depth", 0)) > 500
    assert validate_store(store.url, deep=True) == []


def test_synthetic_kitti_onto_a_ddad_front_canvas(store: Store, tmp_path: Path) -> None:
    synthesize("kitti", tmp_path / "kitti", SynthConfig(frames=4, size=(621, 188)))
    synthesize("ddad", tmp_path / "ddad", SynthConfig(frames=2, size=(484, 304)))
    ingest(open_source("kitti", tmp_path / "kitti"), store, "kitti")
    ingest(open_source("ddad", tmp_path / "ddad"), store, "ddad")
    canvas = canvas_from_domain(store.domain("ddad"), 960, 608)
    adjust_domain(store, "kitti", "kitti_on_ddad", canvas, target="ddad")
    adjust_domain(store, "ddad", "ddad_on_ddad", canvas, target="ddad")
    d = store.domain("kitti_on_ddad")
    assert all(d.intrinsics(i) == canvas for i in range(len(d)))
    assert validate_store(store.url, deep=True) == []
