"""Small in-memory frames for tests and examples (no dataset on disk needed)."""

from __future__ import annotations

import numpy as np

from dstdata.errors import CorruptFileError
from dstdata.sources.base import FrameRef
from dstdata.types import Frame, Intrinsics, Pose

__all__ = ["FakeSource", "as_jpeg", "make_frame", "make_frames"]


def make_frame(
    index: int,
    *,
    sequence: str = "seq0",
    size: tuple[int, int] = (48, 24),
    seed: int = 0,
    intrinsics: Intrinsics | None = None,
    dataset: str = "fake",
    camera: str = "cam0",
    split: str = "train",
    semantic: bool = False,
) -> Frame:
    """One deterministic frame: random RGB, sparse depth (about 30 % valid, 1–60 m), a pose
    moving 1 m per frame along z, timestamps 100 ms apart.  ``size`` is ``(W, H)``."""
    w, h = size
    rng = np.random.default_rng([seed, index])
    k = intrinsics or Intrinsics(0.9 * w, 0.9 * w, (w - 1) / 2, (h - 1) / 2, w, h)
    depth = rng.uniform(1.0, 60.0, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) > 0.3] = 0.0
    pose = Pose.from_rt(np.eye(3), [0.0, 0.0, float(index)])
    return Frame(
        image=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        intrinsics=k,
        dataset=dataset,
        sequence=sequence,
        frame_key=f"{index:010d}",
        camera=camera,
        timestamp_us=index * 100_000,
        depth=depth,
        depth_kind="lidar",
        semantic=rng.integers(0, 19, (h, w), dtype=np.uint8) if semantic else None,
        world_T_camera=pose,
        camera_height_m=1.65,
        split=split,
        source_files=(f"{sequence}/{index:010d}.png",),
    )


def as_jpeg(frame: Frame, quality: int = 90) -> Frame:
    """``frame`` as a JPEG dataset would ship it: its image encoded as a JPEG file (4:2:0,
    what cameras write) and replaced by that file's decode, carried as ``image_file``."""
    import dataclasses
    import io

    from PIL import Image

    from dstdata import imagefile
    from dstdata.types import EncodedImage

    buf = io.BytesIO()
    Image.fromarray(frame.image).save(buf, format="JPEG", quality=quality)
    data = buf.getvalue()
    pixels = imagefile.decode(data)
    return dataclasses.replace(frame, image=pixels, image_file=EncodedImage(data, "jpeg", pixels))


def make_frames(
    n: int,
    *,
    sequences: int = 1,
    size: tuple[int, int] = (48, 24),
    seed: int = 0,
    semantic: bool = False,
) -> list[Frame]:
    """``n`` frames split evenly over ``sequences`` sequences, in sequence then time order."""
    per = -(-n // sequences)
    return [
        make_frame(i, sequence=f"seq{i // per}", size=size, seed=seed, semantic=semantic)
        for i in range(n)
    ]


class FakeSource:
    """An in-memory :class:`~dstdata.sources.Source` of :func:`make_frame` frames.

    ``fail`` names frame indices whose load raises a :class:`CorruptFileError`, as a damaged
    file would; ``jpeg`` ships the images as JPEG files (:func:`as_jpeg`), as DDAD or
    nuScenes do, so ingest keeps them with the ``source`` image codec by default.
    """

    name = "fake"

    def __init__(
        self,
        n: int = 10,
        *,
        sequences: int = 2,
        size: tuple[int, int] = (48, 24),
        fail: frozenset[int] = frozenset(),
        seed: int = 0,
        jpeg: bool = False,
    ) -> None:
        from pathlib import Path

        self.root = Path("/fake")
        self.n, self.sequences, self.size, self.fail, self.seed = n, sequences, size, fail, seed
        self.jpeg = jpeg

    @property
    def arrays(self) -> tuple[str, ...]:
        return ("depth", "image", "semantic")

    def plan(self) -> list[FrameRef]:
        per = -(-self.n // self.sequences)
        return [
            FrameRef(
                sequence=f"seq{i // per}",
                frame_key=f"{i:010d}",
                camera="cam0",
                timestamp_us=i * 100_000,
                width=self.size[0],
                height=self.size[1],
                split="train",
                files=(f"seq{i // per}/{i:010d}.png",),
                payload={"i": i},
            )
            for i in range(self.n)
        ]

    def load(self, ref: FrameRef) -> Frame:
        i = int(ref.payload["i"])
        if i in self.fail:
            raise CorruptFileError(
                f"/fake/{ref.files[0]} (frame {ref.name}, field image): "
                "cannot be decoded as an image"
            )
        frame = make_frame(i, sequence=ref.sequence, size=self.size, seed=self.seed,
                           semantic=True)
        return as_jpeg(frame) if self.jpeg else frame

    def domain_attrs(self) -> dict[str, object]:
        return {"dataset": "fake", "camera": "cam0", "depth_cap_m": 80.0}
