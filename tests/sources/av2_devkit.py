"""Run the official Argoverse 2 devkit (``av2`` 0.3.6) over synthetic logs; print what it reads.

Runs inside the separate environment ``.av2-venv`` (built by ``bash .ci/av2-env.sh``; av2 pulls
torch, kornia, polars …), not the project's.  It imports nothing from ``dstdata``.

Usage::

    .av2-venv/bin/python tests/sources/av2_devkit.py CAMERA DATA_DIR [DATA_DIR ...]

Each ``DATA_DIR`` holds log folders (one split of the sensor dataset).  Prints one JSON
object::

    {"logs": {log_id: {"frames": [{"cam_ns", "lidar_ns", "K": 3x3, "size": [W, H],
                                   "ego_SE3_cam": 4x4, "city_SE3_ego": 4x4,
                                   "uv": [[u, v], ...], "z": [...]}, ...]}}}

through the devkit's own calls: ``AV2SensorDataLoader.get_log_pinhole_camera`` (K, size,
``ego_SE3_cam``), ``get_city_SE3_ego`` (exact-timestamp pose), ``get_closest_lidar_fpath``
(``SynchronizationDB``'s nearest sweep within 51 ms), ``Sweep.from_feather`` and
``project_ego_to_img_motion_compensated`` (``uv``/``z`` of the points it marks valid, in the
sweep's order).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any


def main(argv: list[str]) -> int:
    camera = argv[1]

    from av2.datasets.sensor.av2_sensor_dataloader import AV2SensorDataLoader

    out: dict[str, dict[str, list[dict[str, object]]]] = {}
    for data_dir in map(Path, argv[2:]):
        loader = AV2SensorDataLoader(data_dir=data_dir, labels_dir=data_dir)
        for log_id in loader.get_log_ids():
            out[log_id] = {"frames": _frames(loader, log_id, camera)}
    sys.stdout.write(json.dumps({"logs": out}) + "\n")
    return 0


def _frames(loader: Any, log_id: str, camera: str) -> list[dict[str, object]]:
    """What the devkit reads for every image of ``camera`` in one log."""
    from av2.structures.sweep import Sweep

    cam = loader.get_log_pinhole_camera(log_id, camera)
    frames: list[dict[str, object]] = []
    for img in loader.get_ordered_log_cam_fpaths(log_id, camera):
        cam_ns = int(img.stem)
        lidar_path = loader.get_closest_lidar_fpath(log_id, cam_ns)
        rec: dict[str, object] = {
            "cam_ns": cam_ns,
            "lidar_ns": None if lidar_path is None else int(lidar_path.stem),
            "K": cam.intrinsics.K.tolist(),
            "size": [cam.width_px, cam.height_px],
            "ego_SE3_cam": cam.ego_SE3_cam.transform_matrix.tolist(),
            "city_SE3_ego": loader.get_city_SE3_ego(log_id, cam_ns).transform_matrix.tolist(),
            "uv": [],
            "z": [],
        }
        if lidar_path is not None:
            sweep = Sweep.from_feather(lidar_path)
            uv, points_cam, valid = loader.project_ego_to_img_motion_compensated(
                sweep.xyz, camera, cam_ns, int(lidar_path.stem), log_id)
            rec["uv"] = uv[valid].tolist()
            rec["z"] = points_cam[valid, 2].tolist()
        frames.append(rec)
    return frames


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
