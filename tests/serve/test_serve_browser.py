"""``dstdata serve`` in a real headless Chromium (Debian's ``chromium`` + ``chromedriver``,
driven by Selenium): the page lists the domains, shows a frame whose pixels are
``Domain.read``'s, switches overlays on and off, draws LiDAR points, and the server refuses
paths outside the store.

Skips when Chromium, ChromeDriver or Selenium is missing, except under the project's strict
switch ``DST_STRICT_BROWSER=1`` (set by ``.ci/run``), where that fails.
"""

from __future__ import annotations

import io
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image
from serve_helpers import motion_block

from dstdata.store import Store
from dstdata.view.preview import colorize_depth
from dstdata.view.serve import StoreServer

CHROMIUM = os.environ.get("DST_CHROMIUM", "/usr/bin/chromium")
CHROMEDRIVER = os.environ.get("DST_CHROMEDRIVER", "/usr/bin/chromedriver")
#: What this machine's closed network needs: no background connections, no first-run work.
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--no-first-run",
                  "--window-size=1280,900")
TIMEOUT = 20


def _missing() -> str | None:
    for path in (CHROMIUM, CHROMEDRIVER):
        if not (os.path.isfile(path) and os.access(path, os.X_OK)):
            return f"{path} is absent (Debian: apt-get install chromium chromium-driver)"
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (pip install -e '.[dev]')"
    return None


MISSING = _missing()
STRICT = os.environ.get("DST_STRICT_BROWSER", "").lower() in ("1", "true")
if MISSING and not STRICT:  # skip before any fixture builds a store
    pytest.skip(f"{MISSING}: the page of dstdata serve goes untested in a browser",
                allow_module_level=True)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if MISSING:
        pytest.fail(f"DST_STRICT_BROWSER=1 and {MISSING}: the page of dstdata serve goes "
                    "untested in a browser", pytrace=False)
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="dst-chromium-")
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in (*CHROMIUM_FLAGS, f"--user-data-dir={profile}"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
    driver.set_script_timeout(TIMEOUT)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def _open(driver: Any, url: str, *, wait: str = "body[data-state=ready]") -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as ec
    from selenium.webdriver.support.ui import WebDriverWait

    driver.get(url)
    WebDriverWait(driver, TIMEOUT).until(ec.presence_of_element_located((By.CSS_SELECTOR, wait)))


def _wait(driver: Any, css: str) -> Any:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as ec
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, TIMEOUT).until(
        ec.presence_of_element_located((By.CSS_SELECTOR, css)))


#: The pixels of an <img> (natural size) or a <canvas>, read back through a 2-D canvas.
READ_PIXELS = """
const el = document.querySelector(arguments[0]);
let c = el;
if (el.tagName === "IMG") {
  c = document.createElement("canvas");
  c.width = el.naturalWidth; c.height = el.naturalHeight;
  c.getContext("2d").drawImage(el, 0, 0);
}
const d = c.getContext("2d").getImageData(0, 0, c.width, c.height);
return [c.width, c.height, Array.from(d.data)];
"""


def _pixels(driver: Any, css: str) -> np.ndarray:
    w, h, data = driver.execute_script(READ_PIXELS, css)
    return np.asarray(data, dtype=np.uint8).reshape(h, w, 4)


def _shot(driver: Any, css: str) -> np.ndarray:
    from selenium.webdriver.common.by import By

    png = driver.find_element(By.CSS_SELECTOR, css).screenshot_as_png
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def _errors(driver: Any) -> list[str]:
    return [e["message"] for e in driver.get_log("browser") if e["level"] == "SEVERE"]


def test_page_in_chromium(browser: Any, server: StoreServer, serve_store: Store,
                          tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By

    driver = browser
    # the store page lists the domains, the sidebar too
    _open(driver, server.url)
    listed = [e.get_attribute("data-domain")
              for e in driver.find_elements(By.CSS_SELECTOR, "#domain-list li")]
    assert listed == list(serve_store.domains) == ["cam", "wide"]
    rows = driver.find_elements(By.CSS_SELECTOR, "#domains-table tr[data-domain]")
    assert [r.get_attribute("data-domain") for r in rows] == listed

    # a domain: its intrinsics and the frame grid, every thumbnail decoded
    driver.find_element(By.CSS_SELECTOR, '#domain-list li[data-domain="cam"] a').click()
    _wait(driver, "#grid .cell")
    _wait(driver, "body[data-state=ready]")
    cells = driver.find_elements(By.CSS_SELECTOR, "#grid .cell")
    assert [int(c.get_attribute("data-index")) for c in cells] == list(range(30))
    assert driver.execute_script(
        "return [...document.querySelectorAll('#grid img')].every(i => i.naturalWidth === 64)")
    assert "57.600" in driver.find_element(By.ID, "intrinsics").text  # fx = 0.9 · 64

    # a frame: the RGB the page shows is Domain.read's, pixel for pixel
    driver.find_element(By.CSS_SELECTOR, '#grid .cell[data-index="7"]').click()
    _wait(driver, "#viewer[data-ready='1']")
    dom = serve_store.domain("cam")
    shown = _pixels(driver, "#rgb")
    np.testing.assert_array_equal(shown[..., :3], dom.read("image", 7))
    assert (shown[..., 3] == 255).all()

    # LiDAR points: every return, nearest on top in its own colour
    canvas = driver.find_element(By.ID, "points")
    depth = dom.read("depth", 7)
    assert int(canvas.get_attribute("data-points")) == int((depth > 0).sum())
    drawn = _pixels(driver, "#points")
    v, u = np.unravel_index(np.argmin(np.where(depth > 0, depth, np.inf)), depth.shape)
    np.testing.assert_array_equal(drawn[v, u, :3], colorize_depth(depth)[v, u, :3])
    assert (drawn[..., 3] > 0).sum() >= (depth > 0).sum()

    # switch an overlay on: the picture changes where the mask is; off: back as it was
    driver.find_element(By.CSS_SELECTOR, 'input[data-plane="points"]').click()  # off
    _wait(driver, "#viewer[data-ready='1']")
    before = _shot(driver, "#viewer")
    driver.find_element(By.CSS_SELECTOR, 'input[data-plane="masks/motion"]').click()
    _wait(driver, "#viewer[data-ready='1'] img.overlay[data-plane='masks/motion']")
    overlay = _pixels(driver, "img.overlay[data-plane='masks/motion']")
    np.testing.assert_array_equal(overlay[..., 3] > 0, motion_block(7, 40, 64) > 0)
    with_mask = _shot(driver, "#viewer")
    assert with_mask.shape == before.shape
    changed = np.abs(with_mask.astype(int) - before.astype(int)).max(axis=-1) > 8
    ys, xs = np.nonzero(changed)
    assert changed.any(), "switching masks/motion on changed nothing on screen"
    sy, sx = before.shape[0] / 40, before.shape[1] / 64  # screen pixels per canvas pixel
    assert 8 * sy - 2 <= ys.min() and ys.max() <= 14 * sy + 2  # rows 8..13 of the canvas
    assert 11 * sx - 2 <= xs.min() and xs.max() <= 21 * sx + 2  # columns 11..20 (frame 7)
    assert driver.find_element(By.CSS_SELECTOR, "img.overlay[data-plane='masks/motion']") \
        .is_displayed()
    driver.find_element(By.CSS_SELECTOR, 'input[data-plane="masks/motion"]').click()
    _wait(driver, "#viewer[data-ready='1']")
    np.testing.assert_array_equal(_shot(driver, "#viewer"), before)

    # the next frame keeps the overlays chosen and shows its own pixels
    driver.find_element(By.ID, "next").click()
    _wait(driver, "#viewer[data-ready='1'] #rgb[alt^='fake/seq0/0000000008']")
    np.testing.assert_array_equal(_pixels(driver, "#rgb")[..., :3], dom.read("image", 8))

    # nothing failed in the page so far: no script error, no missing resource
    assert not _errors(driver), _errors(driver)

    # paths outside the store are refused, whatever the spelling
    statuses = driver.execute_async_script("""
        const done = arguments[arguments.length - 1];
        const paths = arguments[0];
        Promise.all(paths.map(p => fetch(p).then(r => r.status))).then(done);
    """, ["/static/%252e%252e/dst.json", "/static/..%5cdst.json", "/dst.json",
          "/api/frames?domain=..%2F..", "/plane.png?domain=cam&index=0&name=..%2Fdst.json",
          "/plane.png?domain=cam&index=0&name=%2Fetc%2Fpasswd"])
    assert statuses == [400, 400, 404, 404, 404, 404]
    _open(driver, server.url + "static/%2e%2e/%2e%2e/dst.json", wait="body")
    assert "dst-store" not in driver.page_source
    assert '"error"' in driver.page_source
