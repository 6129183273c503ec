"""The read path of committed data: every read of a domain's arrays and table goes here.

:class:`dstdata.store.Domain`'s public reads (``read``, ``read_many``, ``read_block``,
``read_stored``, ``read_batch``) are thin wrappers around these functions; nothing outside
``dstdata.store`` touches Zarr to read a committed domain.

* **Stored values**: a plane ``(H, W[, C])`` for pixel arrays and layers; for an ``image``
  array kept as image files (codec ``source`` or ``jpeg:<Q>``) the file's bytes.
* **Planes**: stored values turned into the canvas plane every caller sees — an image file
  decoded (:mod:`dstdata.imagefile`; optionally at a reduced DCT scale) and placed at
  ``[0:height, 0:width]`` of the canvas (the frame's real size from the table), the rest 0.
* **Damage**: Zarr and its codecs report a damaged shard in many ways (``RuntimeError: error
  during blosc decompression``, zstd frame errors, a CRC32C mismatch in the shard index or of
  an image file, ``ValueError`` on a truncated file), and a *deleted* shard file reads
  silently as fill values.  Every read turns each of these into one
  :class:`CorruptStoreError` naming the store, domain, array, frame index,
  ``dataset/sequence/frame_key``, the shard file and the fix (see ``docs/store-format.md``,
  "Concurrency and damage").
* **Local fast path**: frames of a local store (or of a remote one's local cache copies)
  are decoded straight from the shard files by :mod:`dstdata.store._shardread`; whatever
  that cannot read exactly is read again through Zarr here, which names the damage.
"""

from __future__ import annotations

import asyncio
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from dstdata import imagefile
from dstdata.errors import CorruptStoreError, DstDataError
from dstdata.store._fs import sha256_hex
from dstdata.store.arrowio import read_parquet
from dstdata.store.codecs import image_file_codec
from dstdata.store.rows import frame_checksum

if TYPE_CHECKING:
    from dstdata.store.store import Domain

__all__ = [
    "FrameBatch",
    "corrupt_frame",
    "file_problem",
    "fix_text",
    "frame_name",
    "holds_files",
    "load_table",
    "quiet_zarr",
    "read_batch",
    "read_block",
    "read_plane",
    "read_stored",
    "shard_file",
    "to_plane",
]


@contextmanager
def quiet_zarr() -> Iterator[None]:
    """Hide zarr's ``UnstableSpecificationWarning`` about the ``variable_length_bytes`` data
    type of image-file arrays while opening or creating one (the format is documented in
    ``docs/store-format.md`` and read by zarr-python 3.x as it is)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*does not have a Zarr V3 specification")
        yield


def holds_files(domain: Domain, array_name: str) -> bool:
    """True when ``array_name`` of ``domain`` stores image files (codec ``source`` or
    ``jpeg:<Q>``) rather than pixels."""
    entry = domain.entry["arrays"].get(array_name)
    return entry is not None and image_file_codec(str(entry.get("codec", "")))


def fix_text(store_url: str, domain: str) -> str:
    """The fix every damage message ends with."""
    return (
        f"rerun the command that wrote the domain with --overwrite, or "
        f"dstdata repair {store_url} --domain {domain}"
    )


def frame_name(domain: Domain, index: int) -> str | None:
    """``dataset/sequence/frame_key`` of frame ``index``, or None when the table is unreadable."""
    try:
        row = domain.frames.slice(index, 1).select(["dataset", "sequence", "frame_key"])
        d = row.to_pylist()[0]
        return f"{d['dataset']}/{d['sequence']}/{d['frame_key']}"
    except Exception:  # naming the frame must never hide the damage being reported
        return None


def shard_file(domain: Domain, array_name: str, index: int, arr: Any = None) -> str:
    """Path, relative to the store, of the shard file holding frame ``index`` of
    ``array_name`` (``arrays.zarr/<domain>/<array>/c/<shard>/0/0[/0]``)."""
    if arr is None:
        arr = domain.array(array_name)
    per_shard = int((arr.shards or arr.chunks)[0])
    coords = (index // per_shard, *([0] * (len(arr.shape) - 1)))
    return f"arrays.zarr/{domain.name}/{array_name}/{arr.metadata.encode_chunk_key(coords)}"


def corrupt_frame(
    domain: Domain, array_name: str, index: int, cause: str, *, path: str | None = None
) -> CorruptStoreError:
    """The error for frame ``index`` of ``array_name`` that cannot be read back."""
    url = domain.store.url
    if path is None:
        try:
            path = shard_file(domain, array_name, index)
        except Exception:  # the array's own metadata may be the damaged part
            path = f"arrays.zarr/{domain.name}/{array_name}"
    name = frame_name(domain, index)
    return CorruptStoreError(
        f"{url}: domain {domain.name!r}, array {array_name!r}, frame {index} "
        f"({name or 'frame name unreadable'}): {cause} (shard file {url}/{path}); "
        f"{fix_text(url, domain.name)}",
        store=url,
        domain=domain.name,
        array=array_name,
        index=index,
        frame=name,
        path=path,
    )


def _all_fill(plane: NDArray[Any], fill: Any) -> bool:
    if fill is None or fill == 0:
        return not plane.any()
    return bool(np.all(plane == fill))


def _stored_value(arr: Any, index: int) -> Any:
    """Zarr's value of frame ``index``: a plane, or for a 1-D image-file array the bytes
    (``arr[i:i+1][0]``: zarr 3.1 wraps a scalar selection of that dtype in nested 0-d
    arrays)."""
    if arr.ndim == 1:
        return bytes(arr[index : index + 1][0])
    return arr[index]


def _stored_checksum(domain: Domain, array_name: str, index: int) -> tuple[str, str] | None:
    """(recorded, recomputed) checksum of the content that ``array_name`` belongs to at frame
    ``index``: the frame's arrays (table checksum) or the layer alone (sidecar), read raw."""
    if array_name in domain.entry["arrays"]:
        planes = {n: _stored_value(domain.array(n), index) for n in domain.array_names}
        recorded = str(domain.frames.column("checksum")[index].as_py())
        return recorded, frame_checksum(planes)
    try:
        sums = domain.layer_sidecar(array_name)["checksums"]
    except (DstDataError, KeyError, AttributeError):
        return None
    return str(sums[index]), frame_checksum({array_name: domain.array(array_name)[index]})


def read_stored(domain: Domain, array_name: str, index: int) -> Any:
    """Frame ``index`` of ``array_name`` as stored — a plane, or an image file's bytes —
    or :class:`CorruptStoreError`.

    A value that is all fill (an empty image file) whose shard file is missing is checked
    against the recorded checksum: an array that was never written (a frame without depth)
    passes, a deleted shard does not; an image file is never empty."""
    try:
        arr = domain.array(array_name)
        out = _stored_value(arr, index)
    except (DstDataError, KeyError):
        raise
    except Exception as e:  # every codec, shard-index and I/O failure of a committed chunk
        raise corrupt_frame(domain, array_name, index, f"{type(e).__name__}: {e}") from None
    empty = len(out) == 0 if isinstance(out, bytes) else _all_fill(out, arr.fill_value)
    if empty:
        path = shard_file(domain, array_name, index, arr)
        if isinstance(out, bytes):
            gone = not domain.store.location.exists(path)
            raise corrupt_frame(
                domain, array_name, index,
                "the stored image file is empty (" + ("the shard file is missing)" if gone
                                                      else "its chunk was never written)"),
                path=path)
        if not domain.store.location.exists(path):
            try:
                sums = _stored_checksum(domain, array_name, index)
            except (DstDataError, KeyError):
                raise
            except Exception as e:
                raise corrupt_frame(
                    domain, array_name, index, f"{type(e).__name__}: {e}", path=path
                ) from None
            if sums is not None and sums[0] != sums[1]:
                raise corrupt_frame(
                    domain,
                    array_name,
                    index,
                    "the shard file is missing (reads as fill values; checksum "
                    f"{sums[1][:16]}… ≠ recorded {sums[0][:16]}…)",
                    path=path,
                )
    return out


def to_plane(domain: Domain, array_name: str, index: int, value: Any, *,
             scale: int = 1) -> NDArray[Any]:
    """The canvas plane of a stored ``value`` of frame ``index``: itself for pixel arrays;
    an image file decoded (``scale`` 2/4/8: libjpeg's reduced decode, a PNG area-averaged
    to the same grid) and placed at ``[0:h, 0:w]`` of a zero canvas of ``(H/s, W/s, 3)``.
    A file that does not decode, or decodes to another size than the table's, is a
    :class:`CorruptStoreError` naming the frame."""
    if not isinstance(value, bytes):
        if scale != 1:
            raise ValueError(f"array {array_name!r} holds pixels; only image files decode "
                             "at a reduced scale")
        return np.asarray(value)
    try:
        return _file_plane(domain, index, value, scale)
    except _UndecodableFile as e:
        raise corrupt_frame(domain, array_name, index, str(e)) from None


def file_problem(domain: Domain, index: int, data: bytes) -> str | None:
    """Why stored image file ``data`` of frame ``index`` is unusable (does not decode, or to
    another size than the table's), or None when it decodes to its frame."""
    try:
        _file_plane(domain, index, data, 1)
    except _UndecodableFile as e:
        return str(e)
    return None


class _UndecodableFile(Exception):
    """A stored image file that does not decode to its frame's size (the message says why)."""


def _file_plane(domain: Domain, index: int, data: bytes, scale: int) -> NDArray[np.uint8]:
    w, h = (int(v) for v in domain.frame_sizes[index])
    cw, ch = domain.canvas_size
    try:
        if scale > 1 and imagefile.sniff(data) != "jpeg":
            import cv2

            full = imagefile.decode(data)
            size = (-(-full.shape[1] // scale), -(-full.shape[0] // scale))
            rgb = np.asarray(cv2.resize(full, size, interpolation=cv2.INTER_AREA), np.uint8)
        else:
            rgb = imagefile.decode(data, scale=scale)
    except ValueError as e:
        raise _UndecodableFile(f"the stored image file does not decode ({e})") from None
    want = (-(-h // scale), -(-w // scale))
    if rgb.shape[:2] != want:
        raise _UndecodableFile(
            f"the stored image file decodes to {rgb.shape[1]}x{rgb.shape[0]}, the frames "
            f"table says {w}x{h}" + (f" (at 1/{scale}: {want[1]}x{want[0]})" if scale > 1
                                     else ""))
    if scale == 1 and (h, w) == (ch, cw):
        return rgb
    out = np.zeros((ch // scale, cw // scale, 3), np.uint8)
    out[: rgb.shape[0], : rgb.shape[1]] = rgb
    return out


def read_plane(domain: Domain, array_name: str, index: int, *, scale: int = 1
               ) -> NDArray[Any]:
    """Frame ``index`` of array (or layer) ``array_name`` as a canvas plane, or
    :class:`CorruptStoreError` (:func:`read_stored`, then :func:`to_plane`)."""
    return to_plane(domain, array_name, index, read_stored(domain, array_name, index),
                    scale=scale)


def _read_stored_block(arr: Any, lo: int, hi: int) -> tuple[NDArray[Any], dict[int, str]]:
    """Frames ``lo:hi`` of the Zarr array ``arr`` as stored (one shard, normally one read)
    and ``{index: error}`` for the frames that do not decode (left at the fill value).  A
    shard that fails as a whole is read again frame by frame, so one bad chunk costs one
    frame."""
    try:
        return arr[lo:hi], {}
    except Exception:  # every codec / shard-index / I/O failure; located below
        pass
    block = np.full((hi - lo, *arr.shape[1:]), arr.fill_value, dtype=arr.dtype)
    bad: dict[int, str] = {}
    for i in range(lo, hi):
        try:
            block[i - lo] = _stored_value(arr, i) if arr.ndim == 1 else arr[i]
        except Exception as e:
            bad[i] = f"{type(e).__name__}: {e}"
    return block, bad


def read_block(domain: Domain, array_name: str, lo: int, hi: int, *, decode: bool = True
               ) -> tuple[Any, dict[int, str]]:
    """Frames ``lo:hi`` of ``array_name`` (normally one shard, one read) and ``{index:
    error}`` for the frames that cannot be read (left at the fill value), so a check can go
    on past a bad frame.  ``decode=False`` gives the stored values (an image-file array: a
    list of ``bytes``, ``b""`` where unreadable); otherwise ``(hi - lo, H, W[, C])`` canvas
    planes, an image file that does not decode counted as bad.  Missing shard files are not
    detected here (they read as fill): compare the checksums, as ``validate --deep`` does."""
    arr = domain.array(array_name)
    block, bad = _read_stored_block(arr, lo, hi)
    if arr.ndim != 1:
        return block, bad
    files = [b"" if i + lo in bad else bytes(v) for i, v in enumerate(block)]
    if not decode:
        return files, bad
    w, h = domain.canvas_size
    planes = np.zeros((hi - lo, h, w, 3), np.uint8)
    for j, data in enumerate(files):
        if lo + j in bad:
            continue
        if not data:
            bad[lo + j] = "the stored image file is empty"
            continue
        try:
            planes[j] = _file_plane(domain, lo + j, data, 1)
        except _UndecodableFile as e:
            bad[lo + j] = str(e)
    return planes, bad


@dataclass(frozen=True)
class FrameBatch:
    """What :func:`read_batch` returns: ``planes[name]`` ``(len(ids), H', W'[, C])`` per
    requested array or layer, and ``image_scale`` ``s``: the ``image`` planes are the canvas
    at ``1/s`` (``H' = H/s``, ``W' = W/s``; 1 = full size), every other plane full size."""

    planes: dict[str, NDArray[Any]]
    image_scale: int = 1


def read_batch(domain: Domain, requests: Mapping[str, Sequence[int]], *,
               image_min_size: tuple[int, int] | None = None) -> FrameBatch:
    """Planes of several arrays/layers and frames at once — a training sample's triplet RGB,
    masks and GT — each equal to :func:`read_plane` of it.

    ``image_min_size`` ``(W, H)``: the size the caller will resize the RGB to; an
    ``image`` kept as JPEG files is then decoded at the largest DCT scale whose canvas is
    still at least that size and that divides the canvas and the frames' sizes exactly
    (:func:`dstdata.imagefile.dct_scale`), so intrinsics follow the one resizing rule.

    A local store (or the local copies of a remote store's cache) is read straight from the
    shard files (:mod:`dstdata.store._shardread`); other stores fetch every request in one
    round trip of Zarr's event loop, consecutive frames as one slice.  Any failure falls back
    to :func:`read_plane` frame by frame, which names the damage."""
    reqs = {n: [int(i) for i in ids] for n, ids in requests.items()}
    for ids in reqs.values():
        for i in ids:
            domain._check_index(i)
    scale = 1
    if image_min_size is not None and "image" in reqs and holds_files(domain, "image"):
        sizes = [tuple(domain.frame_sizes[i]) for i in reqs["image"]]
        scale = imagefile.dct_scale(sizes, domain.canvas_size, image_min_size)
    stored = _fetch(domain, reqs)
    planes: dict[str, NDArray[Any]] = {}
    for name, ids in reqs.items():
        got = stored.get(name)
        if got is None:
            planes[name] = _stack([read_plane(domain, name, i, scale=_scale_of(name, scale))
                                   for i in ids], domain, name, scale)
        elif isinstance(got, list):  # image files
            planes[name] = _stack([to_plane(domain, name, i, v, scale=scale)
                                   if v else read_plane(domain, name, i, scale=scale)
                                   for i, v in zip(ids, got, strict=True)], domain, name, scale)
        else:
            planes[name] = got
    return FrameBatch(planes, scale)


def _scale_of(name: str, scale: int) -> int:
    return scale if name == "image" else 1


def _stack(planes: list[NDArray[Any]], domain: Domain, name: str, scale: int) -> NDArray[Any]:
    if planes:
        return np.stack(planes)
    arr = domain.array(name)
    if arr.ndim == 1:
        w, h = domain.canvas_size
        return np.zeros((0, h // scale, w // scale, 3), np.uint8)
    return np.empty((0, *arr.shape[1:]), dtype=arr.dtype)


def _fetch(domain: Domain, reqs: Mapping[str, list[int]]) -> dict[str, Any]:
    """Stored values per request: an array of planes, a list of ``bytes`` for image files,
    or None where the fast paths could not read every frame exactly (the caller reads those
    through :func:`read_plane`)."""
    reader = domain.shard_reader()
    out: dict[str, Any] = {}
    if reader is not None:
        for name, ids in reqs.items():
            try:
                got = reader.read(name, domain.array(name), ids)
            except Exception:  # located and reported plane by plane by the caller
                out[name] = None
                continue
            out[name] = [bytes(v) for v in got] if got.dtype == object else got
        return out
    try:
        got_all = _gather(domain, reqs)
    except Exception:
        return dict.fromkeys(reqs)
    for name, block in got_all.items():
        if block.dtype == object:
            out[name] = [bytes(v) for v in block]
        elif name == "image" and any(not p.any() for p in block):
            out[name] = None  # an all-zero RGB plane: what a deleted shard reads as; re-check
        else:
            out[name] = block
    return out


def _gather(domain: Domain, reqs: Mapping[str, list[int]]) -> dict[str, NDArray[Any]]:
    """Every request in one round trip of Zarr's event loop (consecutive frames as one
    slice; each hop and each request cost more than decoding on a busy machine)."""
    from zarr.core.sync import sync

    plan = []
    for name, ids in reqs.items():
        a = domain.array(name).async_array
        lo = min(ids) if ids else 0
        if ids and sorted(ids) == list(range(lo, lo + len(ids))):
            plan.append((name, a, [slice(lo, lo + len(ids))], ids))
        else:  # frames apart: one request each, still in the same round trip
            plan.append((name, a, [slice(i, i + 1) for i in ids], ids))

    async def fetch() -> list[Any]:
        return await asyncio.gather(*[a.getitem(sel) for _, a, sels, _ in plan for sel in sels])

    got = iter(sync(fetch()))
    out: dict[str, NDArray[Any]] = {}
    for name, _, sels, ids in plan:
        block = np.concatenate([np.asarray(next(got)) for _ in sels]) if sels else np.empty(0)
        if len(sels) == 1 and ids:
            block = block[np.asarray(ids) - min(ids)]
        out[name] = block
    return out


def load_table(domain: Domain) -> pa.Table:
    """The frames table of ``domain``, checked against the manifest's sha256."""
    url, path = domain.store.url, domain.entry["table"]

    def damaged(what: str) -> CorruptStoreError:
        return CorruptStoreError(
            f"{url}: domain {domain.name!r}: frames table {url}/{path} {what}; "
            f"{fix_text(url, domain.name)}",
            store=url,
            domain=domain.name,
            path=path,
        )

    try:
        data = domain.read_file(path)  # through the store's cache, if it has one
    except FileNotFoundError:
        raise damaged("is missing") from None
    if sha256_hex(data) != domain.entry["table_sha256"]:
        raise damaged(
            f"does not match the sha256 in the manifest (found {sha256_hex(data)[:16]}…, "
            f"recorded {domain.entry['table_sha256'][:16]}…): it was modified outside dstdata"
        )
    try:
        return read_parquet(data)
    except (pa.ArrowException, OSError, ValueError) as e:
        raise damaged(f"cannot be parsed as Parquet ({type(e).__name__}: {e})") from None
