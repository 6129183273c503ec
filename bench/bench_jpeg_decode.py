"""JPEG decode to an RGB numpy array: Pillow, simplejpeg and OpenCV at full size and at the DCT
scales 1/2, 1/4, 1/8, interleaved, with each one's pixels compared to Pillow's.

    python bench/bench_jpeg_decode.py [--files F.jpg ...] [--reps 15]

Default files: a 1936×1216 JPEG written here from a rendered DDAD-size synthetic frame
(quality 90, 4:2:0, as DDAD's are) — pass the real DDAD images with ``--files`` when you have
them.  Every decoder runs once per round on every file, rounds interleaved, and the median
per call is printed (the machine may be shared), with "= Pillow" when the pixels equal
``numpy.asarray(Image.open(f).convert("RGB"))`` (at a reduced scale: Pillow's ``draft``).
This chose ``dstdata.imagefile``'s binding (docs/benchmarks.md, "JPEG decoding").
"""

from __future__ import annotations

import argparse
import io
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import simplejpeg
from PIL import Image

Decoder = Callable[[bytes, int], np.ndarray]


def pillow(data: bytes, s: int) -> np.ndarray:
    with Image.open(io.BytesIO(data)) as im:
        if s > 1:
            im.draft("RGB", (im.size[0] // s, im.size[1] // s))
        return np.asarray(im.convert("RGB"))


def sjpeg(data: bytes, s: int) -> np.ndarray:
    h, w, _, _ = simplejpeg.decode_jpeg_header(data)
    out: np.ndarray = simplejpeg.decode_jpeg(data, colorspace="RGB", min_height=-(-h // s),
                                             min_width=-(-w // s))
    return out


_CV_FLAGS = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2,
             4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


def opencv(data: bytes, s: int) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), _CV_FLAGS[s])
    out: np.ndarray = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    return out


DECODERS: dict[str, Decoder] = {"Pillow": pillow, "simplejpeg": sjpeg, "OpenCV": opencv}


def synthetic(folder: Path) -> list[Path]:
    from dstdata.synth import SynthConfig, synthesize

    synthesize("ddad", folder, SynthConfig(frames=1))
    return sorted(folder.rglob("*.jpg"))[:1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--files", type=Path, nargs="+")
    ap.add_argument("--reps", type=int, default=15)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        files = args.files or synthetic(Path(tmp))
        blobs = [f.read_bytes() for f in files]
        with Image.open(files[0]) as im:
            size = im.size
        kb = sum(map(len, blobs)) / len(blobs) / 1e3
        print(f"{len(files)} file(s), {size[0]}x{size[1]}, {kb:.0f}"
              f" kB each; {args.reps} interleaved rounds; load {os.getloadavg()[0]:.1f} on "
              f"{os.cpu_count()} cores; simplejpeg {simplejpeg.__version__}, "
              f"Pillow {Image.__version__}, OpenCV {cv2.__version__}")
        times: dict[tuple[str, int], list[float]] = {}
        same: dict[tuple[str, int], bool] = {}
        for s in (1, 2, 4, 8):
            for name, fn in DECODERS.items():
                same[(name, s)] = all(np.array_equal(fn(b, s), pillow(b, s)) for b in blobs)
                times[(name, s)] = []
        for _ in range(args.reps):
            for s in (1, 2, 4, 8):
                for name, fn in DECODERS.items():
                    t0 = time.perf_counter()
                    for b in blobs:
                        fn(b, s)
                    times[(name, s)].append((time.perf_counter() - t0) / len(blobs))
        print(f"load {os.getloadavg()[0]:.1f} after the run; median ms per decode:")
        for s in (1, 2, 4, 8):
            base = statistics.median(times[("Pillow", s)])
            cells = []
            for name in DECODERS:
                m = statistics.median(times[(name, s)])
                cells.append(f"{name} {m * 1e3:6.1f} ms (x{base / m:4.2f} of Pillow"
                             f"{', = Pillow' if same[(name, s)] else ', DIFFERENT pixels'})")
            print(f"  1/{s}: " + "; ".join(cells))
        full = statistics.median(times[("simplejpeg", 1)])
        for s in (2, 4, 8):
            part = statistics.median(times[("simplejpeg", s)]) / full
            print(f"  simplejpeg 1/{s} costs {part:.2f}"
                  " of its full decode")


if __name__ == "__main__":
    main()
