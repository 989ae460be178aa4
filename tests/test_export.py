"""The flight page: sampling, the recording it embeds, the framing of its view, the CLI's
``--html`` and the live service's ``GET /recording.html``. The page in a real browser, offline,
is in test_export_browser.py."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import re

import httpx
import msgspec
import numpy as np
import pytest
import torch
import zstandard

from sim_core.dynamics import drone_positions
from sim_core.params import preset

from server.app import Service
from server.scene.camera import FOV_RAD, VIEW_DIRECTION, framing
from server.scene.page import FPS, flight_page, sample_flight
from server.testing import models_copy, wait_until, with_buffers

from support import PHYSICAL, slungsim
from support import made_up_traces as traces

def recording(page: str) -> dict:
    """The viser recording a page embeds: durationSeconds and messages [(time, message)], with
    arrays as numpy. Layout: [size][zstd of: [msgpack size][msgpack][8-aligned raw buffers]]."""
    b64 = re.search(r'window\.__VISER_EMBED_DATA__="([^"]+)"', page).group(1)
    raw = base64.b64decode(b64)
    inner = zstandard.ZstdDecompressor().decompress(raw[8:], max_output_size=int.from_bytes(raw[:8], "little"))
    n = int.from_bytes(inner[:8], "little")
    rec = msgspec.msgpack.decode(inner[8 : 8 + n])
    buffers, off = [], 8 + n
    for size in rec["binaryBufferLengths"]:
        off += (8 - off % 8) % 8
        buffers.append(inner[off : off + size])
        off += size

    rec["messages"] = with_buffers(rec["messages"], buffers)
    return rec


def positions(rec: dict, name: str, frames: int) -> np.ndarray:
    """Where the page puts node ``name`` at each of its ``frames`` frames: (frames, 3). viser
    sends a position only when it changes, so a frame without one keeps the one before."""
    out = np.full((frames, 3), np.nan)
    for t, m in rec["messages"]:
        if m["type"] == "SetPositionMessage" and m["name"] == name:
            out[round(t * FPS) :] = m["position"]
    return out


def test_frames_are_sampled_at_the_page_rate():
    tr = traces(2.0)
    f = sample_flight(tr, PHYSICAL)
    assert len(f.t) == 2 * FPS + 1
    np.testing.assert_allclose(np.diff(f.t), 1 / FPS, atol=1e-9)
    np.testing.assert_allclose(f.payload[:, 0], 0.5 * f.t, atol=1e-9)
    np.testing.assert_allclose(f.error, 0.02, atol=1e-9)
    # the drones hang on the plant's cables, and turn with the traces' quaternions
    np.testing.assert_allclose(np.linalg.norm(f.drones - f.payload[:, None], axis=2), PHYSICAL.l, atol=1e-9)
    np.testing.assert_allclose(f.wxyz[:, 0, 3], np.sin(0.1 * f.t), atol=1e-9)
    # a batch: scenario 0 of it
    batch = {k: np.stack([v, v + 1.0]) if k != "t" else v for k, v in tr.items()}
    np.testing.assert_allclose(sample_flight(batch, PHYSICAL).payload, f.payload)


@pytest.mark.parametrize(
    "change, words",
    [({"x": np.zeros((3, 18))}, "x, x_ref (N, 18)"), ({"t": np.zeros(0), "x": np.zeros((0, 18)), "x_ref": np.zeros((0, 18))}, "N >= 1")],
)
def test_bad_traces_are_refused(change, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        sample_flight({**traces(0.5), **change}, PHYSICAL)


def test_the_page_embeds_the_flight_and_names_nothing_outside():
    f = sample_flight(traces(2.0), PHYSICAL)
    page = flight_page(f, title="a <test> flight")
    assert "<title>a &lt;test&gt; flight</title>" in page
    # nothing to fetch: no script, style, image or frame from anywhere
    assert not re.search(r"""(?:src|href)\s*=\s*["']?(?:https?:)?//""", page)
    rec = recording(page)
    assert rec["durationSeconds"] == pytest.approx(2.0)
    np.testing.assert_allclose(positions(rec, "/payload", len(f.t))[1:], f.payload[1:], atol=1e-6)  # float32
    np.testing.assert_allclose(positions(rec, "/drones/d2", len(f.t)), f.drones[:, 1], atol=1e-6)
    # the cables run from the payload to the drones of the same frame
    cables = [(round(t * FPS), m["updates"]["points"]) for t, m in rec["messages"]
              if m["type"] == "SceneNodeUpdateMessage" and m["name"] == "/cables" and "points" in m["updates"]]
    assert len(cables) == len(f.t)
    for k, pts in cables:
        seg = pts.reshape(3, 2, 3)
        np.testing.assert_allclose(seg[:, 0], np.repeat(f.payload[k][None], 3, 0), atol=1e-6)
        np.testing.assert_allclose(seg[:, 1], f.drones[k], atol=1e-6)
    created = {m["name"] for _, m in rec["messages"] if "props" in m and "name" in m}
    assert {"/payload", "/cables", "/payload_trail", "/reference/path", "/drones/d1/rotors", "/ground"} <= created
    labels = [m["updates"]["text"] for _, m in rec["messages"] if m["type"] == "SceneNodeUpdateMessage"
              and m["name"] == "/payload/label" and "text" in m["updates"]]
    assert labels[0] == "t = 0.0 s · |e| = 2.0 cm" and labels[-1].startswith("t = 2.0 s")


def test_framing_fits_every_point():
    rng = np.random.default_rng(0)
    tan_v = math.tan(FOV_RAD / 2)
    for _ in range(20):
        pts = rng.normal(size=(50, 3)) * rng.uniform(0.1, 5.0, size=3) + rng.uniform(-5, 5, size=3)
        pos, look = framing(pts, fill=0.6, aspect=1.5)
        fwd = (look - pos) / np.linalg.norm(look - pos)
        np.testing.assert_allclose(fwd, -VIEW_DIRECTION, atol=1e-12)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        rel = pts - pos
        depth = rel @ fwd
        h = (rel @ right) / depth / (1.5 * tan_v)  # -1..1 across the view
        v = (rel @ np.cross(right, fwd)) / depth / tan_v
        assert (depth > 0).all()
        edge = max(np.abs(h).max(), np.abs(v).max())
        assert 0.59 < edge <= 0.6 + 1e-9  # inside the middle 60 %, and no farther than that needs
        # shifted: the same view moved right by a quarter of its half-width at the look-at point
        pos2, look2 = framing(pts, fill=0.6, aspect=1.5, right_shift=0.25)
        distance = np.linalg.norm(look - pos)
        np.testing.assert_allclose(look2 - look, right * 0.25 * distance * 1.5 * tan_v, atol=1e-9)
        np.testing.assert_allclose(pos2 - look2, pos - look, atol=1e-9)
    pos, look = framing(np.full((2, 3), np.nan))  # nothing finite: the origin
    np.testing.assert_allclose(look, 0.0)


def test_simulate_scenario_writes_the_page(tmp_path):
    out = tmp_path / "page" / "g.html"
    r = slungsim("simulate", "--scenario", "gust_payload_ude_off_then_on", "--duration", "0.3", "--no-certificate",
                 "--quiet", "--out", tmp_path / "g.npz", "--html", out)
    assert r.returncode == 0, r.stderr
    json.loads(r.stdout.strip().splitlines()[-1])  # the summary stays the last line
    page = out.read_text()
    assert "<title>slungsim: scenario " in page
    tr = np.load(tmp_path / "g.npz")
    rec = recording(page)
    assert rec["durationSeconds"] == pytest.approx(tr["t"][-1] - tr["t"][0], abs=1 / FPS)
    drones = drone_positions(torch.as_tensor(tr["x"][:: 100 // FPS]), PHYSICAL).numpy()
    np.testing.assert_allclose(positions(rec, "/drones/d1", len(drones)), drones[:, 0], atol=1e-6)


def test_simulate_html_into_a_folder_is_a_one_line_error(tmp_path):
    r = slungsim("simulate", "--duration", "0.05", "--no-certificate", "--quiet", "--out", tmp_path / "o.npz",
                 "--html", tmp_path)
    assert r.returncode == 1 and r.stderr.count("\n") == 1 and r.stderr.startswith("slungsim simulate: error: "), r.stderr


pytestmark = pytest.mark.xdist_group("export")  # its module-scoped service starts once, on one worker


@pytest.fixture(scope="module")
def idle(tmp_path_factory):
    """The service's API over a runner that never starts: (runner, GET on the app)."""
    from server import checkpoints as ckpt
    from server.http.app import create_app
    from server.sim.runner import Runner
    from sim_core.closed_loop import ClosedLoop

    models = models_copy(tmp_path_factory.mktemp("models"))
    model, info = ckpt.load_named(models, ckpt.FALLBACK_NAME)
    runner = Runner(ClosedLoop(preset("paper"), model, trajectory="circle"), checkpoint=info)
    app = create_app(runner, models_dir=models)

    def get(path: str, **params) -> httpx.Response:
        async def once() -> httpx.Response:
            async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://test") as c:
                return await c.get(path, params=params)

        return asyncio.run(once())

    return runner, get


def test_before_the_first_step_the_page_shows_the_state_as_it_stands(idle):
    runner, get = idle
    r = get("/recording.html")
    assert r.status_code == 200, r.text[:300]
    rec = recording(r.text)
    assert rec["durationSeconds"] == 0.0  # one frame
    drones = drone_positions(torch.as_tensor([runner.latest.snapshot.x]), PHYSICAL).numpy()[0]
    np.testing.assert_allclose(positions(rec, "/drones/d1", 1)[0], drones[0], atol=1e-6)


@pytest.mark.parametrize("last_s", ["0", "0.5", "601", "nan", "inf", "a"])
def test_recording_bounds(idle, last_s):
    r = idle[1]("/recording.html", last_s=last_s)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "last_s"], r.text


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    with Service(api_port=0, viser_port=0, models_dir=models_copy(tmp_path_factory.mktemp("models"))) as svc:
        with httpx.Client(base_url=svc.api_url, timeout=60.0) as c:
            yield c


@pytest.mark.slow
def test_recording_of_the_live_run(api):
    wait_until(lambda: api.get("/state").json()["t"] >= 1.5, timeout=120, what="1.5 s of sim time")
    r = api.get("/recording.html", params={"last_s": 1})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html"), r.text[:300]
    assert "figure8" in r.headers["content-disposition"]
    rec = recording(r.text)
    assert 1.0 - 1.5 / FPS <= rec["durationSeconds"] <= 1.0
    # the page's payload ends where the run's traces put it
    last = positions(rec, "/payload", round(rec["durationSeconds"] * FPS) + 1)[-1]
    tr = api.get("/traces", params={"signals": "x", "since": 0}).json()
    t = np.asarray(tr["t"])
    # the title's end time is rounded to 0.1 s and the last frame is within a frame of the end
    end = float(re.search(r"t = [\d.]+-([\d.]+) s", r.text).group(1))
    i = np.searchsorted(t, end - 0.05 - 1.0 / FPS - 1e-6)
    assert np.linalg.norm(np.asarray(tr["x"])[i:, :3] - last, axis=1).min() < 1e-4
