"""Recordings as store frames (used by the adjust benchmark and for store-level fixtures)."""

import numpy as np

from dstdata.synth import SynthConfig, record
from dstdata.synth.frames import recording_frames


def test_frames_carry_the_renders_and_mark_moving_vehicles() -> None:
    (rec,) = record("kitti", SynthConfig(frames=2, size=(160, 48)))
    frames = recording_frames([rec], camera="image_02", max_depth_m=50.0)
    assert [f.frame_key for f in frames] == ["000000", "000001"]
    for f, fr in zip(frames, rec.frames, strict=True):
        r = fr.cameras["image_02"]
        np.testing.assert_array_equal(f.image, r.image)
        near = r.depth <= 50.0
        np.testing.assert_array_equal(f.depth[near], r.depth[near])
        assert not f.depth[~near].any()
        moving = [i for i, m in fr.moving.items() if m]
        np.testing.assert_array_equal(f.motion == 1, np.isin(r.instance, moving))
        assert f.world_T_camera == r.world_T_camera
        assert f.intrinsics == rec.camera("image_02").intrinsics
