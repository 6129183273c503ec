"""Training samples/s streamed from the store, against a Monodepth2-style PNG loader.

    python bench/bench_stream.py [--frames 40] [--samples 96] [--workers 0] [--train-steps N]

Writes a synthetic KITTI raw drive (``image_02``, 1242×375 PNGs, Velodyne scans), ingests it
(Velodyne GT), adjusts it onto a 640×192 canvas (the training size; for KITTI onto its own
camera this is a resize) and writes a ``masks/motion`` layer.  Then, in one run, over the
SAME target frames with the same batch size and worker count:

* **store**: :class:`dsttrain.data.TripletDataset` (triplet + K/inv_K pyramid + GT depth +
  valid + motion, Monodepth2's jitter and flip) through a ``DataLoader``;
* **md2**: a loader written here after monodepth2's ``KITTIRAWDataset`` / ``MonoDataset``:
  per sample it opens the three raw PNGs with PIL, flips them, resizes each to 640×192 and
  down the 4-scale pyramid with LANCZOS (Monodepth2's ``ANTIALIAS``), converts every scale
  to a tensor with and without colour jitter (PIL ``ImageEnhance`` + HSV hue shift, as
  torchvision's PIL backend does; one draw per sample), reads the calibration files and
  projects the Velodyne scan for GT (``dstdata``'s projection, straight to 640×192);
* **md2-s0**: the same with only scale 0 (no pyramid, one jittered copy) — the leanest PIL
  loader producing what the store loader produces, so the ratio is not just the pyramid.

Prints samples/s of each and the ratios.  ``--train-steps N`` also times N CPU training steps
(``dsttrain.train.DepthPoseModel``, self-supervised, MobileNetV2 depth + ResNet18 pose,
batch 4 at 640×192, forward + backward + Adam) on batches from the store loader.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from PIL import Image, ImageEnhance

from dstdata.adjust import adjust_domain, canvas_from_domain
from dstdata.camera import resize_intrinsics
from dstdata.ingest import ingest
from dstdata.sources import SourceOptions, open_source
from dstdata.sources.kitti import camera_calib, read_scan, velodyne_depth
from dstdata.store import Domain, create_store
from dstdata.synth import SynthConfig, synthesize
from dsttrain.data import TripletDataset

W, H = 640, 192
BATCH = 4
MOTION = "masks/motion"


# ----------------------------------------------------------------------------- data


def build_store(work: Path, frames: int) -> tuple[Domain, Domain, Path]:
    """(native KITTI domain, its 640×192 derived domain, raw root)."""
    raw = work / "kitti-raw"
    if not raw.exists():
        synthesize("kitti", raw, SynthConfig(frames=frames))
    store = create_store(work / "store")
    src = open_source("kitti", raw, SourceOptions(camera="image_02", depth="velodyne"))
    ingest(src, store, "kitti", shard_frames=8)
    canvas = canvas_from_domain(store.domain("kitti"), W, H)
    adjust_domain(store, "kitti", "kitti640", canvas, target="kitti")
    dom = store.domain("kitti640")
    if MOTION not in dom.layers:
        from dstdata.store import write_layer

        def motion(rng: range) -> np.ndarray:  # a moving box per frame, as a mask would be
            out = np.zeros((len(rng), H, W), np.uint8)
            for k, i in enumerate(rng):
                out[k, 80:150, 20 + 10 * i : 120 + 10 * i] = 1
            return out

        dom = write_layer(dom, MOTION, np.uint8, motion, attrs={"producer": "bench_stream"})
    return store.domain("kitti"), dom, raw


def _to_tensor(img: Image.Image) -> torch.Tensor:
    """torchvision's ``to_tensor`` for an RGB PIL image."""
    return torch.from_numpy(np.array(img)).permute(2, 0, 1).float().div(255.0)


def _pil_jitter(img: Image.Image, order: np.ndarray, b: float, c: float, s: float,
                h: float) -> Image.Image:
    """torchvision ``ColorJitter`` on a PIL image (its PIL backend, ``functional_pil``)."""
    for op in order:
        if op == 0:
            img = ImageEnhance.Brightness(img).enhance(b)
        elif op == 1:
            img = ImageEnhance.Contrast(img).enhance(c)
        elif op == 2:
            img = ImageEnhance.Color(img).enhance(s)
        else:
            hh, ss, vv = img.convert("HSV").split()
            np_h = np.array(hh, dtype=np.uint8)
            with np.errstate(over="ignore"):
                np_h += np.uint8(int(h * 255) % 256)
            img = Image.merge("HSV", (Image.fromarray(np_h, "L"), ss, vv)).convert("RGB")
    return img


class Md2KittiRaw(torch.utils.data.Dataset[dict[str, Any]]):
    """Monodepth2's ``KITTIRAWDataset`` data path on the raw KITTI layout (see module doc)."""

    def __init__(self, raw: Path, native: Domain, derived: Domain, indices: np.ndarray,
                 scales: int = 4, seed: int = 0) -> None:
        rows = native.frames.select(["prev", "next", "source_files"]).to_pylist()
        src_of = derived.frames.column("source_frame").to_pylist()
        self.raw, self.scales, self.seed = raw, scales, seed
        self.items = []
        for t in indices:
            j = int(src_of[int(t)])
            ids = (rows[j]["prev"], j, rows[j]["next"])
            pngs = [next(f for f in rows[k]["source_files"] if f.endswith(".png")) for k in ids]
            velo = next(f for f in rows[j]["source_files"] if f.endswith(".bin"))
            self.items.append((pngs, velo))
        self.date = self.items[0][1].split("/")[0]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict[str, Any]:
        rng = np.random.default_rng([self.seed, i])
        do_color, do_flip = rng.random() > 0.5, rng.random() > 0.5
        pngs, velo = self.items[i]
        inputs: dict[Any, Any] = {}
        order = rng.permutation(4)
        b, c, s = rng.uniform(0.8, 1.2, 3)
        h = rng.uniform(-0.1, 0.1)
        for n, path in zip((-1, 0, 1), pngs, strict=True):
            img = Image.open(self.raw / path).convert("RGB")
            if do_flip:
                img = img.transpose(Image.Transpose.FLIP_LEFT_RIGHT)
            prev = img
            for k in range(self.scales):  # Monodepth2 resizes each scale from the previous
                prev = prev.resize((W // 2**k, H // 2**k), Image.Resampling.LANCZOS)
                inputs[("color", n, k)] = _to_tensor(prev)
                aug = _pil_jitter(prev, order, b, c, s, h) if do_color else prev
                inputs[("color_aug", n, k)] = _to_tensor(aug)
        calib = camera_calib(self.raw / self.date, "image_02")  # md2 re-reads calib per sample
        k_full = calib.intrinsics
        for k in range(self.scales):
            kk = resize_intrinsics(k_full, W // 2**k, H // 2**k)
            m = np.eye(4, dtype=np.float32)
            m[0, 0], m[1, 1], m[0, 2], m[1, 2] = kk.fx, kk.fy, kk.cx, kk.cy
            if do_flip:
                m[0, 2] = W // 2**k - 1 - kk.cx
            inputs[("K", k)] = torch.from_numpy(m)
            inputs[("inv_K", k)] = torch.from_numpy(np.linalg.pinv(m))
        depth = velodyne_depth(read_scan(self.raw / velo), calib.cam_T_velo,
                               resize_intrinsics(k_full, W, H))
        if do_flip:
            depth = np.ascontiguousarray(depth[:, ::-1])
        inputs["depth_gt"] = torch.from_numpy(depth)[None]
        return {str(k): v for k, v in inputs.items()}


# ----------------------------------------------------------------------------- timing


def _batches(loader: torch.utils.data.DataLoader[Any]) -> Iterator[Any]:
    while True:
        yield from loader


def rate(dataset: torch.utils.data.Dataset[Any], samples: int,
         workers: int) -> tuple[float, float]:
    """(wall, CPU) samples/s over ``samples`` samples after one warm-up batch (worker start
    excluded).  CPU time is this process's (all its threads), so it means something only
    with ``workers = 0``; on a loaded machine it is the steadier figure."""
    loader = torch.utils.data.DataLoader(
        dataset, batch_size=BATCH, shuffle=True, num_workers=workers,
        persistent_workers=workers > 0, generator=torch.Generator().manual_seed(0),
    )
    it = _batches(loader)
    next(it)
    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    while n < samples:
        batch = next(it)
        n += len(batch["image"] if "image" in batch else batch["depth_gt"])
    return n / (time.perf_counter() - t0), n / max(time.process_time() - c0, 1e-9)


def train_steps_per_s(dataset: TripletDataset, steps: int) -> float:
    """CPU training steps/s of the paper's networks on batches of ``dataset``."""
    from dsttrain.nets import DepthNet, PoseNet
    from dsttrain.train import DepthPoseModel

    torch.manual_seed(0)
    model = DepthPoseModel("self", DepthNet("mobilenetv2", None), PoseNet("resnet18", None),
                           use_motion=True)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    loader = torch.utils.data.DataLoader(dataset, batch_size=BATCH, shuffle=True)
    it = _batches(loader)

    def step() -> None:
        out = model(next(it))
        opt.zero_grad(set_to_none=True)
        out["loss"].backward()
        opt.step()

    step()  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40, help="frames of the synthetic drive")
    ap.add_argument("--samples", type=int, default=96, help="samples timed per loader")
    ap.add_argument("--workers", type=int, default=0, help="DataLoader workers (0 = in process)")
    ap.add_argument("--train-steps", type=int, default=0,
                    help="also time this many CPU training steps (0 = skip)")
    ap.add_argument("--work", type=Path, default=None,
                    help="folder for the raw drive and store (reused; default: a temp dir)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        native, dom, raw = build_store(work, args.frames)
        print(f"data: {len(dom)} frames at {W}x{H} ready in {time.perf_counter() - t0:.1f} s")
        ours = TripletDataset(dom, motion_layer=MOTION, augment=True, gt=True, seed=0)
        print(f"{len(ours)} samples (targets with both neighbours); batch {BATCH}, "
              f"workers {args.workers}, {args.samples} samples timed per loader")
        results = {
            "store": rate(ours, args.samples, args.workers),
            "md2": rate(Md2KittiRaw(raw, native, dom, ours.indices), args.samples,
                        args.workers),
            "md2-s0": rate(Md2KittiRaw(raw, native, dom, ours.indices, scales=1),
                           args.samples, args.workers),
        }
        for name, (r, c) in results.items():
            cpu = f", CPU {c:7.1f} samples/s" if args.workers == 0 else ""
            print(f"  {name:8s} wall {r:7.1f} samples/s ({1000 / r:6.1f} ms/sample){cpu}")
        print(f"load average {' '.join(f'{x:.1f}' for x in os.getloadavg())} "
              f"on {os.cpu_count()} cores (CPU time is the steadier figure under load)")
        for base in ("md2", "md2-s0"):
            wall = results["store"][0] / results[base][0]
            cpu_ratio = results["store"][1] / results[base][1]
            extra = f", CPU {cpu_ratio:.1f}x" if args.workers == 0 else ""
            print(f"ratio store/{base:6s}: wall {wall:.1f}x{extra}")
        if args.train_steps:
            sps = train_steps_per_s(ours, args.train_steps)
            print(f"training: {sps:.3f} steps/s on CPU (batch {BATCH} at {W}x{H}, "
                  f"{BATCH * sps:.2f} samples/s)")


if __name__ == "__main__":
    main()
