"""Run the real nuScenes devkit (1.2.0) over a written synthetic tree; print what it computes.

Runs inside the separate devkit environment (``.devkit-venv``, built by ``.ci/devkit-env.sh``),
not the project's: the devkit pins numpy < 2.  It imports nothing from ``dstdata``.

Usage::

    .devkit-venv/bin/python tests/synth/devkit_check.py DATAROOT VERSION [CAMERA]

Prints one JSON object on stdout::

    {"n_scenes": .., "n_samples": .., "scenes": [names], "mini_split_scenes": [names],
     "samples": [{"token", "timestamp", "lidar_token", "cam_token", "lidar_file", "cam_file",
                  "im_size": [W, H], "uv": [[u, v], ...], "depth": [z, ...],
                  "cam_intrinsic": K, "n_multisweep": int}, ...]}

``uv``/``depth`` are ``NuScenesExplorer.map_pointcloud_to_image(lidar, camera)``'s points
(sub-pixel, after its ``depth > 1 m`` and 1-pixel-margin filters) and their camera z.
"""

from __future__ import annotations

import json
import sys


def main(argv: list[str]) -> int:
    dataroot, version = argv[1], argv[2]
    camera = argv[3] if len(argv) > 3 else "CAM_FRONT"

    from nuscenes.nuscenes import NuScenes, NuScenesExplorer
    from nuscenes.utils.data_classes import LidarPointCloud
    from nuscenes.utils.splits import create_splits_scenes

    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    explorer = NuScenesExplorer(nusc)
    splits = create_splits_scenes()
    mini = set(splits["mini_train"]) | set(splits["mini_val"])

    samples = []
    for scene in nusc.scene:
        token = scene["first_sample_token"]
        while token:
            sample = nusc.get("sample", token)
            lidar_tok = sample["data"]["LIDAR_TOP"]
            cam_tok = sample["data"][camera]
            points, depth, im = explorer.map_pointcloud_to_image(lidar_tok, cam_tok)
            _path, _boxes, k = nusc.get_sample_data(cam_tok)
            multi, _times = LidarPointCloud.from_file_multisweep(
                nusc, sample, "LIDAR_TOP", "LIDAR_TOP", nsweeps=3
            )
            samples.append(
                {
                    "token": token,
                    "scene": scene["name"],
                    "timestamp": sample["timestamp"],
                    "lidar_token": lidar_tok,
                    "cam_token": cam_tok,
                    "lidar_file": nusc.get("sample_data", lidar_tok)["filename"],
                    "cam_file": nusc.get("sample_data", cam_tok)["filename"],
                    "im_size": list(im.size),
                    "uv": points[:2].T.tolist(),
                    "depth": depth.tolist(),
                    "cam_intrinsic": [list(map(float, row)) for row in k],
                    "n_multisweep": int(multi.points.shape[1]),
                }
            )
            token = sample["next"]
    result = {
        "n_scenes": len(nusc.scene),
        "n_samples": len(nusc.sample),
        "n_sample_data": len(nusc.sample_data),
        "scenes": [s["name"] for s in nusc.scene],
        "mini_split_scenes": sorted(s["name"] for s in nusc.scene if s["name"] in mini),
        "samples": samples,
    }
    sys.stdout.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
