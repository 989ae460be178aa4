"""Take the README's screenshots of the live scene: an A/B twin, the certificate monitor and a
scenario flying.

    python examples/readme_screenshots.py --out docs

Starts a service (paper preset, figure-8, the shipped default checkpoint, compiled step) on free
ports, opens its scene in headless Chromium (``/usr/bin/chromium``, Playwright) with the camera
following the payload, and drives the run through the REST API:

- ``twin.png``: reset, fork a UDE-off twin at t = 10 s, shoot at t = 30 s;
- ``monitor.png``: the "Certificate" folder scrolled into view, same run;
- ``scenario.png``: the shipped ``gust_payload_ude_off_then_on`` scenario at t = 12 s.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import httpx

from server.app import Service

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking"]
# Software WebGL in headless Chromium raises a notification that would cover the panel.
HIDE = ".mantine-Notifications-root{display:none!important}"


def wait_t(api: httpx.Client, t: float, *, timeout: float = 120.0) -> dict:
    """Poll /state until the main run's sim time reaches t seconds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        s = api.get("/state").json()
        if s["t"] >= t:
            return s
        time.sleep(0.1)
    raise TimeoutError(f"the run did not reach t = {t} s in {timeout} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("docs"), help="folder for the PNG files (default docs)")
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=800)
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    from playwright.sync_api import sync_playwright

    with Service(api_port=0, viser_port=0, compile=True) as svc, httpx.Client(base_url=svc.api_url, timeout=30) as api:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": args.width, "height": args.height})
            page.goto(svc.viser_url)
            page.wait_for_selector("canvas", timeout=60_000)
            page.get_by_text("UDE on", exact=True).wait_for(timeout=60_000)
            page.add_style_tag(content=HIDE)
            svc.scene.camera.follow.value = True  # the figure-8 leaves the start's framing

            api.post("/reset", json={}).raise_for_status()
            wait_t(api, 10.0)
            api.post("/twin", json={"variant": {"ude_enabled": False}}).raise_for_status()
            s = wait_t(api, 30.0)
            page.screenshot(path=str(args.out / "twin.png"))
            print(f"twin.png at t = {s['t']:.1f} s")

            page.get_by_text("Certificate", exact=True).first.scroll_into_view_if_needed()
            time.sleep(1.0)
            page.screenshot(path=str(args.out / "monitor.png"))
            print("monitor.png")

            api.delete("/twin")
            api.post("/scenario", json={"name": "gust_payload_ude_off_then_on"}).raise_for_status()
            s = wait_t(api, 12.0)
            page.screenshot(path=str(args.out / "scenario.png"))
            print(f"scenario.png at t = {s['t']:.1f} s")
            browser.close()


if __name__ == "__main__":
    main()
