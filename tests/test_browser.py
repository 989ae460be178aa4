"""Headless Chromium opens the viser page, flips the UDE switch, and the API sees it."""

from __future__ import annotations

import io
import shutil
import time

import httpx
import numpy as np
import pytest
from PIL import Image


from server.testing import models_copy, wait_until

from support import CHROMIUM
from support import CHROMIUM_ARGS as ARGS
from support import shipped_service


pytestmark = [
    pytest.mark.browser,
    pytest.mark.realtime,  # a software-rendered page beside another test worker falls behind its waits
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which(CHROMIUM) is None, reason=f"{CHROMIUM} is absent (apt-get install -y chromium)"),
]


@pytest.fixture(scope="module")
def svc(tmp_path_factory):
    """The service as ``slungsim serve`` ships it (compiled step, sim process, the shipped default)."""
    with shipped_service(models_copy(tmp_path_factory.mktemp("models"), default=True)) as s:
        yield s


@pytest.fixture(scope="module")
def page(svc):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(svc.viser_url)
        page.wait_for_selector("canvas", timeout=60_000)
        page.get_by_text("UDE on", exact=True).wait_for(timeout=60_000)
        yield page
        browser.close()


def _canvas(page) -> np.ndarray:
    """The 3D view left of the GUI panel (an element screenshot of a live canvas is very slow)."""
    png = page.screenshot(clip={"x": 0, "y": 0, "width": 1000, "height": 900})
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


def test_scene_renders_and_moves(page):
    page.get_by_text("t = ").first.wait_for(timeout=30_000)  # the status line is live
    a = _canvas(page)
    time.sleep(1.0)
    b = _canvas(page)
    assert a.std() > 5, "the canvas is blank"
    assert (np.abs(a - b).sum(-1) > 30).sum() > 20, "nothing moved on the canvas in 1 s"


def test_ude_switch_takes_effect(page, svc, artifacts_dir):
    api = httpx.Client(base_url=svc.api_url, timeout=10)
    api.post("/ude/toggle", json={"enabled": True}).raise_for_status()
    switch = page.get_by_label("UDE on", exact=True)
    wait_until(switch.is_checked, timeout=30, what="the switch showing UDE on")
    switch.uncheck()  # a click that Playwright checks took effect in the page
    wait_until(lambda: api.get("/state").json()["ude_enabled"] is False, timeout=30, what="UDE off through the browser")
    page.get_by_text("UDE off").first.wait_for(timeout=30_000)  # the status line follows
    page.mouse.move(300, 800)  # no tooltip over the panel in the picture
    time.sleep(1.0)
    page.screenshot(path=str(artifacts_dir / "browser_scene.png"))
    switch.check()
    wait_until(lambda: api.get("/state").json()["ude_enabled"] is True, timeout=30, what="UDE back on")


def _cyan(img: np.ndarray) -> int:
    """Pixels of the twin's cyan (rotors, payload, trail): no main-run body has that hue.

    Green and blue nearly equal: the blue drone's lit rotors also pass the first two tests
    (about (110, 160, 220)) and drew 117 such pixels in one run with no twin.
    """
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((g > 150) & (g - r > 45) & (b - r > 45) & (b - g < 30)).sum())


def test_twin_forked_from_the_panel_is_drawn_and_ends(page, svc, artifacts_dir):
    api = httpx.Client(base_url=svc.api_url, timeout=10)
    api.delete("/twin").raise_for_status()
    # a UDE-off twin of a UDE-off run would fly inside the main bodies, hidden by them
    api.post("/ude/toggle", json={"enabled": True}).raise_for_status()
    page.mouse.move(300, 800)
    time.sleep(0.5)
    before = _canvas(page)
    assert _cyan(before) < 100, "cyan on the canvas before any twin"  # a few antialiased pixels; a twin draws ~800
    page.get_by_role("button", name="fork twin: UDE off").click()
    twin = wait_until(lambda: api.get("/state").json()["twin"], timeout=30, what="a twin forked from the panel")
    assert twin["variant"] == {"ude_enabled": False}
    page.get_by_text("forked at t =").first.wait_for(timeout=30_000)  # the legend names it
    page.mouse.move(300, 800)
    wait_until(lambda: _cyan(_canvas(page)) > 300, timeout=60, what="the twin drawn in cyan", every=0.5)
    time.sleep(4.0)  # its trail grows beside the main run's
    after = _canvas(page)
    assert (np.abs(after - before).sum(-1) > 30).sum() > 200
    page.screenshot(path=str(artifacts_dir / "browser_twin.png"))
    page.get_by_role("button", name="end twin").click()
    wait_until(lambda: api.get("/state").json()["twin"] is None, timeout=30, what="the twin ended from the panel")
    wait_until(lambda: _cyan(_canvas(page)) < 100, timeout=60, what="the twin gone from the canvas", every=0.5)
