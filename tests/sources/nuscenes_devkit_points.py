"""The official devkit's LiDAR points per keyframe, for comparing with the nuScenes adapter.

Runs inside the separate devkit environment (``.devkit-venv``, built by
``bash .ci/devkit-env.sh``; nuscenes-devkit 1.2.0 pins numpy < 2).  It imports nothing from
``dstdata``.

Usage::

    .devkit-venv/bin/python tests/sources/nuscenes_devkit_points.py DATAROOT VERSION CAMERA [PAIRS]

Prints one JSON object on stdout::

    {"samples": [{"scene", "lidar_token", "cam_token", "im_size": [W, H],
                  "uv": [[u, v], ...], "depth": [z, ...]}, ...],
     "splits": {name: [scene names]},
     "pairs": [{"lidar_token", "cam_token", "uv", "depth"}, ...]}

``uv``/``depth`` are ``NuScenesExplorer.map_pointcloud_to_image(lidar_token, cam_token)``'s
points (default ``min_dist=1.0``), in the devkit's order; ``splits`` is
``nuscenes.utils.splits.create_splits_scenes()``; ``pairs`` (empty without ``PAIRS``) projects
each ``[lidar_token, cam_token]`` of the JSON file ``PAIRS`` the same way — any two sample_data,
sweeps included (the devkit pairs nothing itself beyond a sample's keyframes).
"""

from __future__ import annotations

import json
import sys


def main(argv: list[str]) -> int:
    dataroot, version, camera = argv[1], argv[2], argv[3]

    from nuscenes.nuscenes import NuScenes, NuScenesExplorer
    from nuscenes.utils.splits import create_splits_scenes

    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    explorer = NuScenesExplorer(nusc)
    samples = []
    for scene in nusc.scene:
        token = scene["first_sample_token"]
        while token:
            sample = nusc.get("sample", token)
            lidar_tok, cam_tok = sample["data"]["LIDAR_TOP"], sample["data"][camera]
            points, depth, im = explorer.map_pointcloud_to_image(lidar_tok, cam_tok)
            samples.append(
                {
                    "scene": scene["name"],
                    "lidar_token": lidar_tok,
                    "cam_token": cam_tok,
                    "im_size": list(im.size),
                    "uv": points[:2].T.tolist(),
                    "depth": depth.tolist(),
                }
            )
            token = sample["next"]
    splits = {k: list(v) for k, v in create_splits_scenes().items()}
    pairs = []
    if len(argv) > 4:
        with open(argv[4]) as f:
            for lidar_tok, cam_tok in json.load(f):
                points, depth, _im = explorer.map_pointcloud_to_image(lidar_tok, cam_tok)
                pairs.append({"lidar_token": lidar_tok, "cam_token": cam_tok,
                              "uv": points[:2].T.tolist(), "depth": depth.tolist()})
    sys.stdout.write(json.dumps({"samples": samples, "splits": splits, "pairs": pairs}) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
