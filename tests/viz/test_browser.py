"""A real browser opens the demo's report: no console errors, every image decodes, the 3D views draw.

Headless Debian Chromium driven by Selenium (chromedriver from the Debian package, so Selenium
Manager never downloads anything). ``make test`` installs the packages; without them the test
is skipped locally and fails under CI (``CI`` set).
"""
from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-quic",
         "--no-first-run", "--disable-component-update", "--disable-sync", "--disable-default-apps",
         "--disable-extensions", "--window-size=1200,900",
         # WebGL on the CPU (SwiftShader): explicit, as the silent fallback is deprecated.
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]


def _need(cond: bool, why: str):
    if not cond:
        if os.environ.get("CI"):
            pytest.fail(f"{why} (make test installs it)")
        pytest.skip(why)


@pytest.fixture(scope="module")
def browser():
    _need(CHROMIUM.exists() and CHROMEDRIVER.exists(), "chromium and chromium-driver are not installed")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:  # pragma: no cover - the test extra installs it
        _need(False, "selenium is not installed")
    profile = tempfile.mkdtemp(prefix="neuralatlas-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for f in FLAGS + [f"--user-data-dir={profile}"]:
        opts.add_argument(f)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=opts)
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture(scope="module")
def opened(browser):
    """The demo report loaded, with the console and network logs of the visit."""
    from demo_run import demo_run

    res, _ = demo_run()
    browser.get_log("browser")  # drop anything logged before the visit
    browser.get_log("performance")
    browser.get(res.report.resolve().as_uri())
    deadline = time.time() + 60
    while time.time() < deadline:
        state = browser.execute_script(
            "const v = [...document.querySelectorAll('.na-3d')];"
            "return {n: v.length, loaded: v.filter(e => e.dataset.loaded === '1').length,"
            " canvases: v.filter(e => e.querySelector('canvas')).length, ready: document.readyState};")
        if state["ready"] == "complete" and state["n"] and state["canvases"] == state["n"] == state["loaded"]:
            break
        time.sleep(0.5)
    time.sleep(3)  # let vtk.js fetch its arrays and render
    return browser, res, state


def test_no_console_errors(opened):
    browser, _, _ = opened
    severe = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    assert not severe, severe


def test_nothing_is_fetched_from_the_network(opened):
    browser, res, _ = opened
    urls = []
    for entry in browser.get_log("performance"):
        msg = json.loads(entry["message"])["message"]
        if msg["method"] == "Network.requestWillBeSent":
            urls.append(msg["params"]["request"]["url"])
    assert any(u.startswith("file://") for u in urls)  # the page itself was logged
    remote = [u for u in urls if u.split(":", 1)[0] in ("http", "https", "ws", "wss", "ftp")]
    assert not remote, remote[:5]


def test_every_image_decodes(opened):
    browser, res, _ = opened
    imgs = browser.execute_script(
        "return [...document.images].map(i => [i.complete, i.naturalWidth, i.naturalHeight, i.alt]);")
    assert len(imgs) >= 8
    bad = [i for i in imgs if not (i[0] and i[1] > 0 and i[2] > 0)]
    assert not bad, bad


def test_every_3d_view_is_drawn(opened):
    from PIL import Image
    from selenium.webdriver.common.by import By

    browser, res, state = opened
    assert state["n"] >= 5 and state["loaded"] == state["n"] and state["canvases"] == state["n"], state
    views = browser.find_elements(By.CSS_SELECTOR, ".na-3d")
    for k, view in enumerate(views):
        browser.execute_script("arguments[0].scrollIntoView({block: 'center'});", view)
        time.sleep(0.4)
        img = np.asarray(Image.open(io.BytesIO(view.screenshot_as_png)).convert("RGB")).astype(int)
        h, w = img.shape[:2]
        assert h > 200 and w > 300
        # the background is the most common colour; the mesh must cover a good part of the view
        flat = img.reshape(-1, 3)
        colours, counts = np.unique(flat, axis=0, return_counts=True)
        bg = colours[np.argmax(counts)]
        drawn = np.abs(flat - bg).sum(axis=1) > 30
        assert drawn.mean() > 0.03, f"3D view {k} looks blank ({100 * drawn.mean():.1f} % drawn)"
        # and it is shaded, not a flat silhouette
        assert len(np.unique(flat[drawn] // 16, axis=0)) > 20, f"3D view {k} is a flat shape"
