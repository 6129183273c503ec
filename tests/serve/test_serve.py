"""``dstdata serve`` over HTTP (no browser): what each route returns, confinement to the store,
read-only, memory:// and s3:// stores, the command's ready line and Ctrl-C."""

from __future__ import annotations

import json
import os
import re
import signal
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from serve_helpers import fill_store, get, get_json, motion_block, png_pixels, snapshot, start, stop

from dstdata.store import Store, create_store, open_store, write_layer
from dstdata.view.preview import colorize_depth, depth_range
from dstdata.view.serve import MAX_PAGE, StoreServer
from dstdata.view.serve.views import THUMB_WIDTH


# -- what the routes return -------------------------------------------------------------------
def test_store_lists_domains_layers_and_intrinsics(server: StoreServer,
                                                   serve_store: Store) -> None:
    data = get_json(server, "/api/store")
    assert data["url"] == serve_store.url
    assert [d["name"] for d in data["domains"]] == list(serve_store.domains) == ["cam", "wide"]
    cam = data["domains"][0]
    assert cam["frames"] == 30 and cam["canvas"] == {"width": 64, "height": 40}
    assert [lay["name"] for lay in cam["layers"]] == ["masks/motion", "pred/net", "seg/instance"]
    assert cam["splits"] == {"train": 30} and cam["depth_kinds"] == {"lidar": 30}
    fx = serve_store.domain("cam").frames.column("fx").to_numpy()
    assert cam["intrinsics"]["fx"]["median"] == pytest.approx(float(np.median(fx)))
    assert cam["intrinsics"]["fx"]["median"] == pytest.approx(0.9 * 64)  # make_frame's K
    assert cam["intrinsics"]["cx"]["median"] == pytest.approx(31.5)
    assert cam["intrinsics"]["distinct"] == 1
    assert data["domains"][1]["arrays"] == ["depth", "image", "valid"]
    assert len(data["turbo"]) == 16 and all(re.fullmatch("#[0-9a-f]{6}", c) for c in data["turbo"])


def test_frames_page_is_a_slice_of_the_table(server: StoreServer, serve_store: Store) -> None:
    page = get_json(server, "/api/frames?domain=cam&offset=24&limit=10")
    keys = serve_store.domain("cam").frames.column("frame_key").to_pylist()
    assert page["total"] == 30 and page["offset"] == 24
    assert [f["index"] for f in page["frames"]] == list(range(24, 30))
    assert [f["frame_key"] for f in page["frames"]] == keys[24:30]
    assert get(server, f"/api/frames?domain=cam&limit={MAX_PAGE + 1}")[0] == 400
    assert get(server, "/api/frames?domain=cam&offset=x")[0] == 400


def test_frame_lists_its_planes_and_legends(server: StoreServer, serve_store: Store) -> None:
    f = get_json(server, "/api/frame?domain=cam&index=5")
    dom = serve_store.domain("cam")
    assert f["name"] == "fake/seq0/0000000005" and f["row"]["frame_key"] == "0000000005"
    kinds = {p["name"]: p["kind"] for p in f["planes"]}
    assert kinds == {"depth": "depth", "semantic": "semantic", "masks/motion": "mask",
                     "pred/net": "depth", "seg/instance": "labels"}
    assert f["points"] is True  # lidar depth is offered as points
    legend = next(p["legend"] for p in f["planes"] if p["name"] == "depth")
    near, far = depth_range(dom.read("depth", 5))  # type: ignore[misc]
    assert legend == pytest.approx({"near": near, "far": far})
    wide = get_json(server, "/api/frame?domain=wide&index=0")
    assert wide["points"] is False  # dense depth is drawn as an image, not 2560 points
    assert {p["name"]: p["kind"] for p in wide["planes"]} == {"depth": "depth", "valid": "valid"}


def test_rgb_png_is_domain_read_exactly(server: StoreServer, serve_store: Store) -> None:
    for domain, index in (("cam", 0), ("cam", 29), ("wide", 3)):
        status, headers, body = get(server, f"/plane.png?domain={domain}&index={index}&name=image")
        assert status == 200 and headers["Content-Type"] == "image/png"
        rgb = png_pixels(body)
        np.testing.assert_array_equal(rgb, serve_store.domain(domain).read("image", index))


def test_overlays_are_drawn_where_the_planes_say(server: StoreServer, serve_store: Store) -> None:
    dom = serve_store.domain("cam")
    h, w = 40, 64

    def overlay(name: str, index: int = 7, domain: str = "cam") -> np.ndarray:
        status, _, body = get(server, f"/plane.png?domain={domain}&index={index}&name={name}")
        assert status == 200, body
        img = png_pixels(body)
        assert img.shape[-1] == 4, f"{name}: overlays are RGBA"
        return img

    mask = overlay("masks/motion")
    np.testing.assert_array_equal(mask[..., 3] > 0, motion_block(7, h, w) > 0)
    assert (mask[motion_block(7, h, w) > 0][:, :3] == [255, 0, 0]).all()
    sem = dom.read("semantic", 7)
    sem_img = overlay("semantic")
    road, car = sem == 0, sem == 13  # Cityscapes trainId colours
    assert (sem_img[road][:, :3] == [128, 64, 128]).all()
    assert (sem_img[car][:, :3] == [0, 0, 142]).all()
    assert (sem_img[..., 3] == 255).all()  # make_frame has no ignore pixel
    inst = overlay("seg/instance")
    assert (inst[..., 3] > 0).sum() == 10 * 10 + 10 * 20
    assert (inst[22, 12, :3] != inst[30, 50, :3]).any()  # two ids, two colours
    pred = dom.read("pred/net", 7)
    np.testing.assert_array_equal(overlay("pred/net")[..., 3] > 0, pred > 0)
    depth = dom.read("depth", 7)
    d_img = overlay("depth")
    assert (d_img[depth > 0][:, 3] == 255).all()
    near = np.unravel_index(np.argmin(np.where(depth > 0, depth, np.inf)), depth.shape)
    assert d_img[near][0] > d_img[near][2]  # the nearest return is red, not blue
    valid = overlay("valid", 0, "wide")
    padding = serve_store.domain("wide").read("valid", 0) == 0
    np.testing.assert_array_equal(valid[..., 3] > 0, padding)
    assert padding[:, :8].all() and not padding[:, 8:].any()


def test_points_are_every_depth_return_nearest_last(server: StoreServer,
                                                    serve_store: Store) -> None:
    depth = serve_store.domain("cam").read("depth", 11)
    status, _, body = get(server, "/points.bin?domain=cam&index=11")
    assert status == 200
    n, near, far = struct.unpack_from("<Iff", body)
    assert n == int((depth > 0).sum()) and len(body) == 12 + 11 * n
    z = np.frombuffer(body, "<f4", n, 12)
    u = np.frombuffer(body, "<u2", n, 12 + 4 * n).astype(int)
    v = np.frombuffer(body, "<u2", n, 12 + 6 * n).astype(int)
    rgb = np.frombuffer(body, np.uint8, 3 * n, 12 + 8 * n).reshape(n, 3)
    np.testing.assert_array_equal(z, depth[v, u])
    assert set(zip(v.tolist(), u.tolist(), strict=True)) == set(zip(*np.nonzero(depth > 0),
                                                                    strict=True))
    assert (np.diff(z) <= 0).all()  # far to near
    np.testing.assert_array_equal(rgb, colorize_depth(depth)[v, u, :3])
    assert (near, far) == pytest.approx(depth_range(depth))
    assert get(server, "/points.bin?domain=cam&index=11&name=semantic")[0] == 400


def test_thumbnail_is_the_rgb_shrunk_never_enlarged(server: StoreServer,
                                                    serve_store: Store) -> None:
    small = png_pixels(get(server, "/thumb.png?domain=cam&index=2")[2])
    np.testing.assert_array_equal(small, serve_store.domain("cam").read("image", 2))
    assert 64 < THUMB_WIDTH


def test_pixel_reads_every_plane(server: StoreServer, serve_store: Store) -> None:
    dom = serve_store.domain("cam")
    data = get_json(server, "/api/pixel?domain=cam&index=4&x=12&y=9")
    assert data["values"]["image"] == dom.read("image", 4)[9, 12].tolist()
    assert data["values"]["masks/motion"] == 1
    assert data["values"]["pred/net"] == pytest.approx(float(dom.read("pred/net", 4)[9, 12]))
    assert get(server, "/api/pixel?domain=cam&index=4&x=64&y=0")[0] == 404


def test_etag_revalidation(server: StoreServer) -> None:
    path = "/plane.png?domain=cam&index=3&name=pred/net"
    _, headers, _ = get(server, path)
    etag = headers["ETag"]
    assert get(server, path, headers={"If-None-Match": etag})[0] == 304
    other = get(server, "/plane.png?domain=cam&index=4&name=pred/net")[1]["ETag"]
    assert other != etag


# -- confinement and read-only ----------------------------------------------------------------
REFUSED = [
    ("/static/../dst.json", 400),
    ("/static/%2e%2e/dst.json", 400),
    ("/static/%2E%2E%2Fdst.json", 400),
    ("/static/%252e%252e%252fdst.json", 400),  # encoded twice
    ("/static/..%5cdst.json", 400),
    ("/static/app.js%00.png", 400),
    ("/../../etc/passwd", 400),
    ("/dst.json", 404),
    ("/arrays.zarr/cam/image/zarr.json", 404),
    ("/tables/cam.parquet", 404),
    ("/static//etc/passwd", 404),
    ("/static/%2Fetc%2Fpasswd", 404),
    ("/api/frames?domain=../cam", 404),
    ("/api/frames?domain=%2E%2E%2Fcam", 404),
    ("/api/frames?domain=cam/../wide", 404),
    ("/plane.png?domain=cam&index=0&name=../../dst.json", 404),
    ("/plane.png?domain=cam&index=0&name=/etc/passwd", 404),
    ("/plane.png?domain=cam&index=0&name=pred", 404),
    ("/plane.png?domain=cam&index=-1&name=image", 400),
    ("/plane.png?domain=cam&index=1e3&name=image", 400),
    ("/plane.png?domain=cam&index=30&name=image", 404),
    ("/plane.png?domain=cam&domain=wide&index=0&name=image", 400),
    ("/plane.png?domain=cam&index=0", 400),
]


@pytest.mark.parametrize(("path", "status"), REFUSED, ids=[p for p, _ in REFUSED])
def test_paths_outside_the_store_are_refused(server: StoreServer, path: str, status: int) -> None:
    got, headers, body = get(server, path)
    assert got == status, body
    assert headers["Content-Type"] == "application/json"
    assert "error" in json.loads(body)
    assert b"dst-store" not in body and b"root:" not in body


def test_writes_are_refused_and_nothing_is_written(tmp_path: Path) -> None:
    store = fill_store(create_store(tmp_path / "store"), n_cam=4, n_wide=2)
    before = snapshot(tmp_path / "store")
    srv, thread = start(store.url)
    try:
        for method in ("POST", "PUT", "DELETE", "PATCH"):
            status, _, body = get(srv, "/api/store", method=method)
            assert status == 405, (method, body)
        for name in store.domains:  # every route on every frame of every domain
            dom = store.domain(name)
            get_json(srv, f"/api/frames?domain={name}&limit={MAX_PAGE}")
            for i in range(len(dom)):
                f = get_json(srv, f"/api/frame?domain={name}&index={i}")
                for plane in ["image", *(p["name"] for p in f["planes"])]:
                    assert get(srv, f"/plane.png?domain={name}&index={i}&name={plane}")[0] == 200
                assert get(srv, f"/thumb.png?domain={name}&index={i}")[0] == 200
                assert get(srv, f"/points.bin?domain={name}&index={i}")[0] == 200
    finally:
        stop(srv, thread)
    assert snapshot(tmp_path / "store") == before


def test_foreign_host_header_is_refused(server: StoreServer) -> None:
    assert get(server, "/api/store", headers={"Host": "evil.example"})[0] == 400
    assert get(server, "/api/store", headers={"Host": f"localhost:{server.port}"})[0] == 200


def test_new_layers_appear_on_reload(tmp_path: Path) -> None:
    store = fill_store(create_store(tmp_path / "store"), n_cam=2, n_wide=2)
    srv, thread = start(store.url)
    try:
        before = get_json(srv, "/api/store")["domains"][1]
        assert before["layers"] == []
        write_layer(store.domain("wide"), "masks/new", np.uint8,
                    lambda rng: np.ones((len(rng), 32, 80), np.uint8), attrs={"producer": "t"})
        after = get_json(srv, "/api/store")["domains"][1]
        assert [lay["name"] for lay in after["layers"]] == ["masks/new"]
        img = png_pixels(get(srv, "/plane.png?domain=wide&index=1&name=masks/new")[2])
        assert (img[..., 3] > 0).all()
    finally:
        stop(srv, thread)


# -- other stores -------------------------------------------------------------------------------
def test_memory_store(memory_url: str) -> None:
    store = fill_store(create_store(memory_url), n_cam=8, n_wide=1)
    srv, thread = start(store)
    try:
        assert [d["name"] for d in get_json(srv, "/api/store")["domains"]] == ["cam", "wide"]
        rgb = png_pixels(get(srv, "/plane.png?domain=cam&index=6&name=image")[2])
        np.testing.assert_array_equal(rgb, store.domain("cam").read("image", 6))
    finally:
        stop(srv, thread)


def test_s3_store(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """A store copied file by file to an S3 server (writing it there shard by shard takes
    half a minute against moto) is served through ``open_store("s3://…")``."""
    from moto_s3 import moto_s3

    local = fill_store(create_store(tmp_path / "store"), n_cam=2, n_wide=1)
    with moto_s3(monkeypatch, "serve-bucket"):
        import s3fs

        s3fs.S3FileSystem().put(f"{local.url}/", "serve-bucket/store", recursive=True)
        store = open_store("s3://serve-bucket/store")
        srv, thread = start("s3://serve-bucket/store")
        try:
            assert get_json(srv, "/api/store")["url"] == "s3://serve-bucket/store"
            rgb = png_pixels(get(srv, "/plane.png?domain=cam&index=1&name=image")[2])
            np.testing.assert_array_equal(rgb, store.domain("cam").read("image", 1))
            mask = png_pixels(get(srv, "/plane.png?domain=cam&index=1&name=masks/motion")[2])
            np.testing.assert_array_equal(mask[..., 3] > 0, motion_block(1, 40, 64) > 0)
        finally:
            stop(srv, thread)


# -- the command --------------------------------------------------------------------------------
def test_command_prints_where_and_stops_on_ctrl_c(serve_store: Store, tmp_path: Path) -> None:
    """The ready line names the store and URL; Ctrl-C is one line on stderr and exit 130; the
    working folder stays empty."""
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    before = snapshot(Path(serve_store.url))
    env = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "dstdata.cli", "serve", serve_store.url, "--port", "0"],
        cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        m = re.fullmatch(rf"serving {re.escape(serve_store.url)} at http://127\.0\.0\.1:(\d+)/ "
                         r"\(Ctrl-C stops\)\n", line)
        assert m, line
        assert get_json(int(m.group(1)), "/api/store")["domains"][0]["name"] == "cam"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert err.splitlines() == [f"interrupted: stopped serving {serve_store.url}"], err
    assert list(cwd.iterdir()) == []
    assert snapshot(Path(serve_store.url)) == before


def test_busy_port_is_one_usage_line(serve_store: Store, server: StoreServer,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    from dstdata.cli import main

    assert main(["serve", serve_store.url, "--port", str(server.port)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("UsageError: --host 127.0.0.1 --port "), err


def test_damaged_shard_is_a_named_error(tmp_path: Path) -> None:
    """A shard deleted outside dstdata: the plane is refused with the store's
    CorruptStoreError naming domain and array; the rest of the store is still served."""
    store = fill_store(create_store(tmp_path / "store"), n_cam=12, n_wide=1)  # shards of 8
    (tmp_path / "store" / "arrays.zarr" / "cam" / "image" / "c" / "1" / "0" / "0" / "0").unlink()
    srv, thread = start(store.url)
    try:
        status, _, body = get(srv, "/plane.png?domain=cam&index=9&name=image")
        error = json.loads(body)["error"]
        assert status == 500 and error.startswith("CorruptStoreError: "), error
        assert "'cam'" in error and "image" in error, error
        assert get(srv, "/plane.png?domain=cam&index=2&name=image")[0] == 200  # shard 0
    finally:
        stop(srv, thread)
