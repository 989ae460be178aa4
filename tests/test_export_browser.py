"""The exported flight page in headless Chromium with the network off: it asks for nothing but
its own file, the scene draws, and the timeline plays."""

from __future__ import annotations

import io
import shutil

import numpy as np
import pytest
from PIL import Image

from server.scene.page import flight_page, sample_flight
from server.testing import wait_until
from support import CHROMIUM, CHROMIUM_ARGS as ARGS
from support import PHYSICAL
from support import made_up_traces as traces

pytestmark = [
    pytest.mark.browser,
    pytest.mark.realtime,  # software rendering beside another test worker falls behind its waits
    pytest.mark.slow,
    pytest.mark.skipif(shutil.which(CHROMIUM) is None, reason=f"{CHROMIUM} is absent (apt-get install -y chromium)"),
]
VIEW = {"width": 640, "height": 400}  # small: the canvas is drawn in software


def _shot(page) -> np.ndarray:
    png = page.screenshot(clip={"x": 0, "y": 0, "width": VIEW["width"], "height": VIEW["height"] - 50}, timeout=60_000)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


def test_the_page_plays_offline(tmp_path, artifacts_dir):
    from playwright.sync_api import sync_playwright

    tr = traces(30.0)
    tr["x"][:, 0], tr["x"][:, 1] = np.cos(0.6 * tr["t"]), np.sin(0.6 * tr["t"])  # a 1 m circle
    path = tmp_path / "flight.html"
    path.write_text(flight_page(sample_flight(tr, PHYSICAL), title="offline flight"))
    asked: list[str] = []

    def only_files(route) -> None:
        if route.request.url.startswith("file://"):
            route.continue_()
        else:
            asked.append(route.request.url)
            route.abort()

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            context = browser.new_context(viewport=VIEW, offline=True)
            context.route("**/*", only_files)
            page = context.new_page()
            page.goto(path.as_uri())
            assert page.title() == "offline flight"
            clock = page.locator(".mantine-NumberInput-input").first  # the player's time, in s
            clock.wait_for(timeout=60_000)
            clock.page.set_default_timeout(60_000)  # software rendering on a loaded machine stalls the page
            now = lambda: float(clock.input_value() or "nan")  # noqa: E731
            wait_until(lambda: now() >= 0.5, timeout=60, what="the timeline to start", every=0.2)
            a, t_a = _shot(page), now()
            # the player's clock is the wall clock (a slow frame jumps it), and it loops at the end
            wait_until(lambda: abs(now() - t_a) >= 1.0, timeout=60, what="the timeline to move 1 s", every=0.2)
            b = _shot(page)
            page.screenshot(path=str(artifacts_dir / "export_page.png"))
        finally:
            browser.close()
    assert not asked, f"the page asked the network for {asked[:3]}"
    assert a.std() > 5, "the canvas is blank"
    assert (np.abs(a - b).sum(-1) > 30).sum() > 20, "nothing moved on the canvas in a second of playback"
