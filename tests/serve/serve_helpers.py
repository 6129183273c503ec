"""Helpers of the serve tests: a store with every kind of plane the browser draws, a server
in a thread (imported by tests/serve/conftest.py and the test modules)."""

from __future__ import annotations

import dataclasses
import hashlib
import http.client
import io
import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from dstdata.store import Store, spec_for_frames, write_frames, write_layer
from dstdata.testing import make_frames
from dstdata.view.serve import StoreServer, make_server


def motion_block(index: int, h: int, w: int) -> np.ndarray:
    """``masks/motion`` of frame ``index``: a 6×10 box that moves one pixel right per frame."""
    m = np.zeros((h, w), np.uint8)
    m[8:14, 4 + index % 40 : 14 + index % 40] = 1
    return m


def fill_store(store: Store, n_cam: int = 30, n_wide: int = 4) -> Store:
    """Domain ``cam``: ``n_cam`` frames 64×40 in 2 sequences (RGB, sparse depth, semantic)
    with layers ``masks/motion`` (:func:`motion_block`), ``pred/net`` (float16, dense, 0 in
    the left 4 columns) and ``seg/instance`` (ids 3 and 700); domain ``wide``: ``n_wide``
    frames 80×32 with dense depth and a ``valid`` array whose left 8 columns are padding."""
    frames = make_frames(n_cam, sequences=2, size=(64, 40), semantic=True)
    cam = write_frames(store, "cam", frames, spec=spec_for_frames(frames, shard_frames=8))
    w, h = cam.canvas_size
    cam = write_layer(cam, "masks/motion", np.uint8,
                      lambda rng: np.stack([motion_block(i, h, w) for i in rng]),
                      attrs={"producer": "test"})

    def pred(rng: range) -> np.ndarray:  # dense, 0 (no prediction) in the left 4 columns
        out = np.stack([0.02 * cam.read("depth", i) + 0.5 for i in rng])
        out[:, :, :4] = 0
        return out

    cam = write_layer(cam, "pred/net", np.float16, pred, attrs={"producer": "test"})

    def instances(rng: range) -> np.ndarray:
        out = np.zeros((len(rng), h, w), np.uint16)
        out[:, 20:30, 10:20], out[:, 25:35, 40:60] = 3, 700
        return out

    write_layer(cam, "seg/instance", np.uint16, instances, attrs={"producer": "test"})
    wide = []
    for f in make_frames(n_wide, size=(80, 32), seed=5):
        valid = np.ones((32, 80), np.uint8)
        valid[:, :8] = 0
        dense = np.linspace(2.0, 40.0, 32 * 80, dtype=np.float32).reshape(32, 80) * valid
        wide.append(dataclasses.replace(f, depth=dense, depth_kind="dense",
                                        extra={"valid": valid}))
    write_frames(store, "wide", wide, spec=spec_for_frames(wide, shard_frames=4))
    return store


def start(store: str | Store | Path) -> tuple[StoreServer, threading.Thread]:
    server = make_server(store if isinstance(store, Store) else str(store), port=0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    return server, thread


def stop(server: StoreServer, thread: threading.Thread) -> None:
    server.shutdown()
    server.server_close()
    thread.join(5)


def get(server: StoreServer | int, path: str, *, method: str = "GET",
        headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    """``method path`` sent exactly as written (no client-side normalisation) to ``server``
    (or a port on 127.0.0.1) → ``(status, headers, body)``."""
    port = server if isinstance(server, int) else server.port
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    try:
        conn.request(method, path, headers=headers or {})
        resp = conn.getresponse()
        return resp.status, dict(resp.getheaders()), resp.read()
    finally:
        conn.close()


def get_json(server: StoreServer | int, path: str) -> Any:
    status, _, body = get(server, path)
    assert status == 200, (path, status, body[:300])
    return json.loads(body)


def png_pixels(data: bytes) -> np.ndarray:
    """PNG bytes → ``(H, W, C)`` uint8 as stored (RGB or RGBA), decoded by Pillow."""
    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im)


def snapshot(root: Path) -> dict[str, tuple[int, int, str]]:
    """Every file under ``root``: relative path → (size, mtime_ns, sha256)."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            st = p.stat()
            out[str(p.relative_to(root))] = (st.st_size, st.st_mtime_ns,
                                             hashlib.sha256(p.read_bytes()).hexdigest())
    return out
