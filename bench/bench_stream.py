"""Training samples/s streamed from the store, against a Monodepth2-style PNG/JPEG loader.

    python bench/bench_stream.py [--frames 40] [--samples 96] [--workers 0] [--train-steps N]
    python bench/bench_stream.py --ddad [--frames 12] [--samples 16] [--reps 3]

``--ddad`` (issue 19): a DDAD-size JPEG domain — a synthetic DDAD drive (front camera,
1936×1216 JPEGs) ingested with the default ``source`` codec, so the store keeps the JPEG
files — streamed at 960×608 and 480×304 (W×H) by ``TripletDataset`` (triplet, K pyramid,
valid, jitter + flip; no GT on either side) against a Monodepth2-style loader of the same
JPEG files (PIL open, flip, LANCZOS resize, jitter; ``md2-s0``: scale 0 only, as the store
loader; ``md2``: with the 4-scale pyramid and ``color_aug`` copies).  At 480×304 the store
also runs with ``reduced_decode=False`` (full decode, then resize): the reduced DCT decode's
gain.  Loaders are timed in interleaved repetitions (every loader once per round, ``--reps``
rounds) and the medians printed with the ratios, because the machine may be shared.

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


class Md2Jpeg(torch.utils.data.Dataset[dict[str, Any]]):
    """Monodepth2's ``MonoDataset`` image path on JPEG files (PIL ``open`` + ``convert``,
    flip, LANCZOS resize per scale, ``color``/``color_aug`` tensors; no GT)."""

    def __init__(self, triplets: list[tuple[Path, Path, Path]], size: tuple[int, int],
                 scales: int, seed: int = 0) -> None:
        self.triplets, self.size, self.scales, self.seed = triplets, size, scales, seed

    def __len__(self) -> int:
        return len(self.triplets)

    def __getitem__(self, i: int) -> dict[str, Any]:
        rng = np.random.default_rng([self.seed, i])
        do_color, do_flip = rng.random() > 0.5, rng.random() > 0.5
        order = rng.permutation(4)
        b, c, s = rng.uniform(0.8, 1.2, 3)
        h = rng.uniform(-0.1, 0.1)
        w0, h0 = self.size
        out: dict[str, Any] = {}
        for n, path in zip((-1, 0, 1), self.triplets[i], strict=True):
            img = Image.open(path).convert("RGB")
            if do_flip:
                img = img.transpose(Image.Transpose.FLIP_LEFT_RIGHT)
            prev = img
            for k in range(self.scales):
                prev = prev.resize((w0 // 2**k, h0 // 2**k), Image.Resampling.LANCZOS)
                aug = _pil_jitter(prev, order, b, c, s, h) if do_color else prev
                out[f"color_aug_{n}_{k}"] = _to_tensor(aug)
                if self.scales > 1:
                    out[f"color_{n}_{k}"] = _to_tensor(prev)
        out["image"] = torch.stack([out[f"color_aug_{n}_0"] for n in (-1, 0, 1)])
        return out


def ddad_main(args: argparse.Namespace, work: Path) -> None:
    """The ``--ddad`` run (see the module docstring)."""
    import statistics

    from dstdata.sources.ddad import DdadSource

    raw = work / "ddad-raw"
    if not (raw / "done").exists():
        synthesize("ddad", raw, SynthConfig(frames=args.frames))
        (raw / "done").write_text("ok")
    store = create_store(work / "ddad-store")
    src = DdadSource(raw, SourceOptions())
    ingest(src, store, "ddad", shard_frames=8)
    dom = store.domain("ddad")
    print(f"domain ddad: {len(dom)} frames, canvas {dom.canvas_size[0]}x{dom.canvas_size[1]}, "
          f"image codec {dom.codec('image')}")
    rows = dom.frames.select(["prev", "next", "source_files"]).to_pylist()
    files = [raw / r["source_files"][0] for r in rows]
    loaders: dict[str, torch.utils.data.Dataset[Any]] = {}
    for w, h in ((960, 608), (480, 304)):
        ours = TripletDataset(dom, size=(h, w), augment=True, gt=False, seed=0)
        trip = [(files[int(rows[int(t)]["prev"])], files[int(t)], files[int(rows[int(t)]["next"])])
                for t in ours.indices]
        loaders[f"store {w}x{h}"] = ours
        if w == 480:
            loaders[f"store {w}x{h} full decode"] = TripletDataset(
                dom, size=(h, w), augment=True, gt=False, seed=0, reduced_decode=False)
        loaders[f"md2-s0 {w}x{h}"] = Md2Jpeg(trip, (w, h), scales=1)
        loaders[f"md2 {w}x{h}"] = Md2Jpeg(trip, (w, h), scales=4)
    print(f"{len(ours)} samples (triplets); batch {BATCH}, workers {args.workers}, "
          f"{args.samples} samples per loader per round, {args.reps} interleaved rounds; "
          f"load {' '.join(f'{x:.1f}' for x in os.getloadavg())} on {os.cpu_count()} cores")
    walls: dict[str, list[float]] = {k: [] for k in loaders}
    cpus: dict[str, list[float]] = {k: [] for k in loaders}
    for rnd in range(args.reps):
        for name, ds in loaders.items():
            r, c = rate(ds, args.samples, args.workers)
            walls[name].append(r)
            cpus[name].append(c)
        print(f"  round {rnd + 1}: " + ", ".join(f"{k} {walls[k][-1]:.2f}" for k in loaders)
              + f" samples/s (load {os.getloadavg()[0]:.1f})")
    med = {k: statistics.median(v) for k, v in walls.items()}
    medc = {k: statistics.median(v) for k, v in cpus.items()}
    print("medians (wall samples/s, CPU samples/s with workers=0):")
    for k in loaders:
        print(f"  {k:28s} wall {med[k]:6.2f} samples/s ({1000 / med[k]:7.1f} ms/sample)"
              + (f", CPU {medc[k]:6.2f}" if args.workers == 0 else ""))
    for w, h in ((960, 608), (480, 304)):
        for base in ("md2-s0", "md2"):
            a, b = f"store {w}x{h}", f"{base} {w}x{h}"
            print(f"ratio {a} / {b}: wall {med[a] / med[b]:.2f}x"
                  + (f", CPU {medc[a] / medc[b]:.2f}x" if args.workers == 0 else ""))
    a, b = "store 480x304", "store 480x304 full decode"
    print(f"reduced decode gain at 480x304 ({a} / {b}): wall {med[a] / med[b]:.2f}x"
          + (f", CPU {medc[a] / medc[b]:.2f}x" if args.workers == 0 else ""))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ddad", action="store_true",
                    help="DDAD-size JPEG domain at 960x608 and 480x304 (see above)")
    ap.add_argument("--reps", type=int, default=3, help="--ddad: interleaved rounds")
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
        if args.ddad:
            ddad_main(args, work)
            return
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
