"""Layers from and to plain files (``dstdata layers import|export|list``).

Import reads predictions made elsewhere: an ``.npz`` keyed by ``frame_key`` (or
``<sequence>/<frame_key>``, or the decimal array index), or a folder of ``<frame_key>.npy`` /
``<frame_key>.png`` (16-bit PNGs such as KITTI's depth maps; ``<sequence>/<frame_key>.*`` in
sub-folders also match).  Each plane is checked against its frame's real ``height × width``
(the frame occupies the top-left of the canvas), resized with the stated method when asked,
multiplied by ``scale`` and stored; frames the input lacks are left 0 and listed in the
layer's report.  Export writes each frame cropped to its real size into one ``.npz``.
"""

from __future__ import annotations

import hashlib
import io
import os
import zipfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import DTypeLike, NDArray

from dstdata.errors import (
    ArrayNotFoundError,
    CorruptFileError,
    MissingFileError,
    ShapeError,
    UsageError,
)
from dstdata.store import Domain, Store
from dstdata.store.layers import check_layer_name, default_layer_dtype, write_layer

__all__ = [
    "RESIZE",
    "ImportResult",
    "export_layer",
    "format_layer_rows",
    "frame_keys",
    "import_layer",
    "layer_rows",
]

RESIZE = ("none", "nearest", "bilinear")
_INTERP = {"nearest": cv2.INTER_NEAREST, "bilinear": cv2.INTER_LINEAR}


@dataclass(frozen=True)
class ImportResult:
    """``domain`` after the import; ``frames`` in the domain; ``missing`` frame names the
    input lacked (left 0); ``unmatched`` input keys that name no frame; ``unchanged`` when
    the layer already held this import."""

    domain: Domain
    frames: int
    missing: list[str]
    unmatched: list[str]
    unchanged: bool


def frame_keys(domain: Domain) -> list[str]:
    """The key each frame is exported under: its ``frame_key`` when that is unique in the
    domain, else ``<sequence>/<frame_key>``."""
    t = domain.frames
    keys = t.column("frame_key").to_pylist()
    seqs = t.column("sequence").to_pylist()
    if len(set(keys)) == len(keys):
        return [str(k) for k in keys]
    return [f"{s}/{k}" for s, k in zip(seqs, keys, strict=True)]


class _Input:
    """Planes by key from an ``.npz`` file or a folder of ``.npy`` / ``.png`` files."""

    def __init__(self, path: Path) -> None:
        self.path = path
        if not path.exists():
            raise MissingFileError(f"{path}: no such file or folder to import")
        self.files: dict[str, Path] = {}
        self._npz: Any = None
        if path.is_dir():
            for f in sorted(path.rglob("*")):
                if f.suffix.lower() in (".npy", ".png") and f.is_file():
                    key = f.relative_to(path).with_suffix("").as_posix()
                    if key in self.files:
                        raise UsageError(
                            f"{path}: both {self.files[key].name} and {f.name} name frame {key}"
                        )
                    self.files[key] = f
            self.keys = set(self.files)
        elif path.suffix.lower() == ".npz":
            try:
                self._npz = np.load(path, allow_pickle=False)
            except (OSError, ValueError, zipfile.BadZipFile) as e:
                raise CorruptFileError(f"{path}: cannot be read as .npz: {e}") from None
            self.keys = set(self._npz.files)
        else:
            raise UsageError(f"{path}: expected a .npz file or a folder of .npy/.png files")
        if not self.keys:
            raise UsageError(f"{path}: holds no .npz entries / .npy / .png files to import")

    def sha256(self) -> str:
        """A digest of the whole input (names and bytes), recorded in the layer's attrs."""
        h = hashlib.sha256()
        files = [self.path] if self._npz is not None else list(self.files.values())
        for f in files:
            h.update(f.relative_to(self.path).as_posix().encode() if f != self.path else b"")
            with open(f, "rb") as fh:
                for chunk in iter(lambda: fh.read(1 << 20), b""):
                    h.update(chunk)
        return h.hexdigest()

    def shape(self, key: str) -> tuple[int, ...]:
        """The plane's shape from the file header only (npy header, PNG IHDR)."""
        try:
            if self._npz is not None:
                with zipfile.ZipFile(self.path) as z, z.open(f"{key}.npy") as f:
                    version = np.lib.format.read_magic(f)
                    read = (
                        np.lib.format.read_array_header_1_0
                        if version == (1, 0)
                        else np.lib.format.read_array_header_2_0
                    )
                    shape = read(f)[0]
            elif self.files[key].suffix.lower() == ".npy":
                shape = np.load(self.files[key], mmap_mode="r", allow_pickle=False).shape
            else:
                with open(self.files[key], "rb") as fh:
                    head = fh.read(24)
                if head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
                    raise CorruptFileError(f"{self.files[key]}: not a PNG file")
                shape = (int.from_bytes(head[20:24], "big"), int.from_bytes(head[16:20], "big"))
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as e:
            raise CorruptFileError(f"{self.path}: {key!r}: header unreadable: {e}") from None
        return _squeeze(tuple(int(v) for v in shape))

    def load(self, key: str) -> NDArray[Any]:
        if self._npz is not None:
            try:
                arr = np.asarray(self._npz[key])
            except (OSError, ValueError, zipfile.BadZipFile) as e:
                raise CorruptFileError(f"{self.path}: entry {key!r} unreadable: {e}") from None
            where = f"{self.path} entry {key!r}"
        else:
            f = self.files[key]
            where = str(f)
            if f.suffix.lower() == ".npy":
                try:
                    arr = np.load(f, allow_pickle=False)
                except (OSError, ValueError) as e:
                    raise CorruptFileError(f"{f}: cannot be read as .npy: {e}") from None
            else:
                img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise CorruptFileError(f"{f}: cannot be decoded as a PNG image")
                arr = img
        arr = arr.reshape(_squeeze(arr.shape))
        if arr.ndim != 2 or arr.dtype.kind not in "biuf":
            raise ShapeError(
                f"{where}: shape {arr.shape} dtype {arr.dtype}, expected one plane (H, W) of "
                "numbers",
                actual=arr.shape,
                expected="(H, W)",
            )
        return arr


def _squeeze(shape: tuple[int, ...]) -> tuple[int, ...]:
    """``(1, H, W)`` and ``(H, W, 1)`` are one plane ``(H, W)``."""
    if len(shape) == 3 and shape[0] == 1:
        return shape[1:]
    if len(shape) == 3 and shape[-1] == 1:
        return shape[:-1]
    return shape


def _match(domain: Domain, inp: _Input, *, by_index: bool) -> tuple[list[str | None], list[str]]:
    """For each frame, the input key holding it (or None); and the input keys left over."""
    t = domain.frames
    keys = [str(k) for k in t.column("frame_key").to_pylist()]
    seqs = [str(s) for s in t.column("sequence").to_pylist()]
    unique = len(set(keys)) == len(keys)
    found: list[str | None] = []
    for i, (seq, key) in enumerate(zip(seqs, keys, strict=True)):
        options = [f"{seq}/{key}"] + ([key] if unique else []) + ([str(i)] if by_index else [])
        found.append(next((o for o in options if o in inp.keys), None))
    used = {k for k in found if k is not None}
    unmatched = sorted(inp.keys - used)
    if not used:
        raise UsageError(
            f"{inp.path}: none of its {len(inp.keys)} keys (e.g. {sorted(inp.keys)[:3]}) names a "
            f"frame of domain {domain.name!r} (frame keys look like {keys[:2]}"
            + (", or the decimal index" if by_index else "")
            + ")"
        )
    return found, unmatched


def import_layer(
    domain: Domain,
    name: str,
    source: str | os.PathLike[str],
    *,
    scale: float = 1.0,
    resize: str = "none",
    dtype: DTypeLike | None = None,
    overwrite: bool = False,
    progress: Callable[[int], None] | None = None,
) -> ImportResult:
    """Import ``source`` as layer ``name`` of ``domain`` (see the module docstring).

    Values are ``input · scale`` (e.g. ``1/256`` for KITTI-style 16-bit depth PNGs) in
    ``dtype`` (default: float16 for ``pred/``, uint8 for ``masks/`` and ``seg/semantic``,
    uint16 for ``seg/instance``; integer layers are rounded).  A plane whose size differs from
    its frame's is resized with ``resize`` (``nearest``/``bilinear``) or, with ``none``, is a
    :class:`ShapeError` naming the frame and both sizes."""
    check_layer_name(name)
    if resize not in RESIZE:
        raise UsageError(f"--resize {resize!r}: expected one of {list(RESIZE)}")
    if not np.isfinite(scale) or scale == 0:
        raise UsageError(f"--scale {scale!r}: expected a finite non-zero factor")
    dt = np.dtype(dtype) if dtype is not None else default_layer_dtype(name)
    if dt.kind in "iu" and resize == "bilinear":
        raise UsageError(
            f"layer {name!r} holds integers ({dt.name}): bilinear resizing would invent labels; "
            "use --resize nearest"
        )
    path = Path(source)
    inp = _Input(path)
    found, unmatched = _match(domain, inp, by_index=inp._npz is not None)
    names = _frame_names(domain)
    missing = [names[i] for i, k in enumerate(found) if k is None]
    t = domain.frames
    heights = t.column("height").to_pylist()
    widths = t.column("width").to_pylist()
    cw, ch = domain.canvas_size
    for i, key in enumerate(found):  # sizes from the headers, before anything is written
        if key is None:
            continue
        shape = inp.shape(key)
        h, w = int(heights[i]), int(widths[i])
        if len(shape) != 2:
            raise ShapeError(
                f"{path}: {key!r} (frame {names[i]}) has shape {shape}, expected one plane "
                f"(H, W) = {(h, w)}",
                actual=shape,
                expected=(h, w),
            )
        if shape != (h, w) and resize == "none":
            raise ShapeError(
                f"{path}: {key!r} (frame {names[i]}) is {shape[1]}x{shape[0]} px, the frame is "
                f"{w}x{h} px; pass --resize nearest|bilinear to resize it",
                actual=shape,
                expected=(h, w),
            )

    def compute(rng: range) -> NDArray[Any]:
        block = np.zeros((len(rng), ch, cw), dtype=np.float64 if dt.kind == "f" else np.int64)
        for j, i in enumerate(rng):
            key = found[i]
            if key is None:
                continue
            plane = inp.load(key)
            h, w = int(heights[i]), int(widths[i])
            if plane.shape != (h, w):
                if resize == "none":  # the header said otherwise: the file changed meanwhile
                    raise ShapeError(
                        f"{path}: {key!r} (frame {names[i]}) is {plane.shape[1]}x"
                        f"{plane.shape[0]} px, the frame is {w}x{h} px",
                        actual=plane.shape,
                        expected=(h, w),
                    )
                src = plane.astype(np.float32 if resize == "bilinear" else plane.dtype)
                if src.dtype.kind == "b":
                    src = src.astype(np.uint8)
                plane = cv2.resize(src, (w, h), interpolation=_INTERP[resize])
            values = plane.astype(np.float64) * scale
            block[j, :h, :w] = values if dt.kind == "f" else np.rint(values)
        return block

    attrs = {
        "producer": "dstdata layers import",
        "source": str(path.resolve()),
        "source_sha256": inp.sha256(),
        "scale": float(scale),
        "resize": resize,
    }
    writer = domain.layer_writer(name, dt, attrs=attrs, overwrite=overwrite)
    unchanged = writer.done
    out = write_layer(
        domain,
        name,
        dt,
        compute,
        attrs=attrs,
        overwrite=overwrite,
        progress=progress,
        report={"missing": missing, "missing_count": len(missing), "unmatched_keys": unmatched},
    )
    return ImportResult(out, len(domain), missing, unmatched, unchanged)


def _frame_names(domain: Domain) -> list[str]:
    t = domain.frames
    return [
        f"{d}/{s}/{k}"
        for d, s, k in zip(
            t.column("dataset").to_pylist(),
            t.column("sequence").to_pylist(),
            t.column("frame_key").to_pylist(),
            strict=True,
        )
    ]


def export_layer(domain: Domain, name: str, out: str | os.PathLike[str]) -> int:
    """Write layer (or array) ``name`` to ``out`` (``.npz``), one entry per frame keyed as
    :func:`frame_keys` says, each cropped to the frame's real size; return the frame count."""
    if not domain.has(name):
        raise UsageError(
            f"domain {domain.name!r} has no layer {name!r}; it has {list(domain.layers)}"
        )
    target = Path(out)
    if target.suffix.lower() != ".npz":
        raise UsageError(f"--out {target}: expected a .npz file name")
    t = domain.frames
    heights, widths = t.column("height").to_pylist(), t.column("width").to_pylist()
    arr = domain.array(name)
    step = int(domain.entry["shard_frames"])

    def planes() -> Iterator[tuple[str, NDArray[Any]]]:
        keys = frame_keys(domain)
        for lo in range(0, len(domain), step):
            block = arr[lo : min(lo + step, len(domain))]
            for j in range(block.shape[0]):
                i = lo + j
                yield keys[i], block[j, : heights[i], : widths[i]]

    _write_npz_atomic(target, planes())
    return len(domain)


def _write_npz_atomic(target: Path, planes: Iterator[tuple[str, NDArray[Any]]]) -> None:
    """An ``.npz`` (zip of ``.npy``, deflated) written entry by entry to a temporary name,
    then renamed: a reader never sees a partial file, and memory holds one frame at a time."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.partial")
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as z:
            for key, plane in planes:
                buf = io.BytesIO()
                np.save(buf, np.ascontiguousarray(plane), allow_pickle=False)
                z.writestr(f"{key}.npy", buf.getvalue())
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def layer_rows(store: Store, domain: str | None = None,
               layer: str | None = None) -> list[dict[str, Any]]:
    """One record per committed layer (of ``domain``, named ``layer``; None: all): domain,
    layer, dtype, shape, codec, attrs, report.  :class:`ArrayNotFoundError` when ``layer``
    is given and no selected domain has it."""
    names = store.domains if domain is None else (store.domain(domain).name,)
    out: list[dict[str, Any]] = []
    for dn in names:
        d = store.domain(dn)
        for n in d.layers:
            if layer is not None and n != layer:
                continue
            info = d.layer_info(n)
            side = d.layer_sidecar(n)
            out.append(
                {
                    "domain": dn,
                    "layer": n,
                    "dtype": info["dtype"],
                    "shape": info["shape"],
                    "codec": info["codec"],
                    "attrs": info["attrs"],
                    "report": side.get("report"),
                }
            )
    if layer is not None and not out:
        where = f"domain {domain!r}" if domain is not None else f"any domain of {store.url}"
        raise ArrayNotFoundError(f"no layer {layer!r} in {where}")
    return out


def format_layer_rows(rows: Sequence[Mapping[str, Any]]) -> str:
    """A plain-text table of :func:`layer_rows`."""
    head = ["domain", "layer", "dtype", "shape", "producer", "report"]
    lines = [head]
    for r in rows:
        rep = r["report"]
        summary = (
            " ".join(f"{k}:{v}" for k, v in rep.items() if isinstance(v, (int, float, str)))
            if isinstance(rep, dict)
            else ""
        )
        lines.append(
            [
                r["domain"],
                r["layer"],
                r["dtype"],
                "x".join(map(str, r["shape"])),
                str(r["attrs"].get("producer", "")),
                summary,
            ]
        )
    widths = [max(len(row[i]) for row in lines) for i in range(len(head))]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in lines
    )
