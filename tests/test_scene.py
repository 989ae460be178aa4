"""The viser scene seen by real websocket clients speaking viser's wire protocol."""

from __future__ import annotations

import time

import httpx
import numpy as np
import pytest
import torch

from sim_core.ccm.checkpoint import load_checkpoint, save_checkpoint
from sim_core.params import preset

from server.app import Service
from server.checkpoints import FALLBACK_NAME
from server.scene.bodies import ASSETS, load_obj
from server.testing import models_copy, wait_until

from support import gui, listen

CABLE_LENGTH = preset("paper").physical.l


pytestmark = pytest.mark.xdist_group("scene")  # its module-scoped service starts once, on one worker


@pytest.fixture(scope="module")
def svc(tmp_path_factory):
    models = models_copy(tmp_path_factory.mktemp("models"))
    model, _ = load_checkpoint(models / FALLBACK_NAME)
    save_checkpoint(models / "authors_f32.pt", model, dtype=torch.float32)  # a second entry for the dropdown
    with Service(api_port=0, viser_port=0, models_dir=models, monitor_nice=0) as s:  # the evaluator keeps up beside a second test worker
        yield s


def updates(msgs, kind: str, name: str, field: str) -> list[tuple[float, np.ndarray]]:
    got = []
    for t, m in msgs:
        if m["type"] == kind and m["name"] == name:
            value = m[field] if kind != "SceneNodeUpdateMessage" else m["updates"].get(field)
            if value is not None:
                got.append((t, np.asarray(value, dtype=np.float64)))
    return got


def test_the_asset_loads():
    parts = load_obj(ASSETS / "quadrotor.obj")
    assert set(parts) == {"frame", "rotors"}
    for v, f in parts.values():
        assert v.shape[1] == 3 and f.shape[1] == 3 and f.max() < len(v)
    assert np.abs(parts["frame"][0]).max() < 0.25  # small enough to fly 0.44 m apart


@pytest.mark.realtime
def test_clients_see_drones_and_cables_move(svc):
    seconds = 3.0
    runs = listen(svc, seconds, clients=3)  # any number of browsers at once
    for msgs in runs:
        created = {m["name"] for _, m in msgs if m["type"].endswith("Message") and "props" in m and "name" in m}
        assert {"/drones/d1", "/drones/d2", "/drones/d3", "/cables", "/payload", "/reference/path",
                "/reference/point", "/payload_trail", "/forces/disturbance", "/forces/ude_estimate"} <= created
        for j in (1, 2, 3):
            poses = updates(msgs, "SetPositionMessage", f"/drones/d{j}", "position")
            turns = updates(msgs, "SetOrientationMessage", f"/drones/d{j}", "wxyz")
            assert len({tuple(p) for _, p in poses}) > 20, f"drone {j} barely moved: {len(poses)} poses"
            assert len({tuple(q) for _, q in turns}) > 20
            for _, q in turns:
                assert abs(np.linalg.norm(q) - 1) < 1e-3
        cables = updates(msgs, "SceneNodeUpdateMessage", "/cables", "points")
        assert len({c.tobytes() for _, c in cables}) > 20
        for _, c in cables:
            seg = c.reshape(3, 2, 3)
            np.testing.assert_allclose(np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1), CABLE_LENGTH, atol=1e-4)
        # the drone end of each cable is where the drone is drawn
        last_cable = cables[-1][1].reshape(3, 2, 3)
        last_drones = [updates(msgs, "SetPositionMessage", f"/drones/d{j}", "position")[-1][1] for j in (1, 2, 3)]
        np.testing.assert_allclose(last_cable[:, 1], np.asarray(last_drones), atol=1e-5)
    poses = updates(runs[0], "SetPositionMessage", "/drones/d1", "position")
    span = poses[-1][0] - poses[0][0]
    assert (len(poses) - 1) / span >= 20, f"{(len(poses) - 1) / span:.1f} drone updates/s on the wire"


def test_a_reset_takes_the_last_runs_trail_away_at_once(svc):
    """Paused right after a reset, the scene shows none of the run before: its trail is one
    point, not the last run's path."""
    with httpx.Client(base_url=svc.api_url, timeout=30.0) as api:
        wait_until(lambda: api.get("/state").json()["t"] > 0.5, timeout=30, what="a trail to draw")
        wait_until(lambda: len(svc.scene.trail.points) > 3, timeout=10, what="the trail drawn")
        api.post("/reset", json={}).raise_for_status()
        api.post("/pause").raise_for_status()
        try:
            run = api.get("/state").json()["step"]
            wait_until(lambda: svc.scene._drawn_version >= svc.runner.latest.version, timeout=10, what="the reset drawn")
            assert svc.runner.latest.status.step == run
            pts = np.asarray(svc.scene.trail.points)
            assert pts.shape == (1, 2, 3) and np.allclose(pts[0, 0], pts[0, 1]), pts.shape
        finally:
            api.post("/resume").raise_for_status()


@pytest.mark.realtime
def test_scene_draws_at_least_30_hz(svc):
    f0, t0 = svc.scene.frames, time.perf_counter()
    time.sleep(2.0)
    rate = (svc.scene.frames - f0) / (time.perf_counter() - t0)
    assert rate >= 30.0, f"scene at {rate:.1f} Hz"


def test_gui_panel_and_ude_switch(svc):
    api = httpx.Client(base_url=svc.api_url, timeout=10)
    api.post("/ude/toggle", json={"enabled": True}).raise_for_status()
    msgs = listen(svc, 1.0)[0]
    ude = gui(msgs, "GuiCheckboxMessage", "UDE on")
    for kind, label in [("GuiDropdownMessage", "Trajectory"), ("GuiDropdownMessage", "Checkpoint"),
                        ("GuiButtonMessage", "Reset"), ("GuiButtonMessage", "Gust"),
                        ("GuiSliderMessage", "Speed"), ("GuiSliderMessage", "Wind [m/s]")]:
        gui(msgs, kind, label)
    assert sum(m["type"] == "GuiUplotMessage" for _, m in msgs) == 3  # the errors, the UDE, the certificate
    assert any(m["type"] == "GuiMarkdownMessage" for _, m in msgs)
    # A client flips the switch: the sim follows, the API reports it.
    listen(svc, 0.5, send=[{"type": "GuiUpdateMessage", "uuid": ude["uuid"], "updates": {"value": False}}])
    wait_until(lambda: api.get("/state").json()["ude_enabled"] is False, timeout=5, what="UDE off via the GUI")
    # The API flips it back: every client's switch follows.
    api.post("/ude/toggle", json={"enabled": True}).raise_for_status()
    msgs = listen(svc, 1.0)[0]
    values = [m["updates"]["value"] for _, m in msgs if m["type"] == "GuiUpdateMessage" and m["uuid"] == ude["uuid"]]
    assert values and values[-1] is True, values


def test_status_line_reports_the_loop(svc):
    msgs = listen(svc, 1.0)[0]
    contents = [m["updates"]["_markdown"] for _, m in msgs if m["type"] == "GuiUpdateMessage" and "_markdown" in m["updates"]]
    assert contents, "status line never updated"
    text = contents[-1]
    for words in ("t = ", "RTF", "missed deadlines", "acc2026_authors.pt", "UDE"):
        assert words in text, text


def test_the_certificate_colours_the_trail_and_reaches_the_status_line(svc):
    """The shipped fallback (the authors' networks) fails the contraction condition along its flight."""
    from server.scene.monitor_panel import FAILS

    api = httpx.Client(base_url=svc.api_url, timeout=10)
    api.post("/reset", json={"trajectory": "figure8"}).raise_for_status()
    wait_until(lambda: api.get("/state").json()["monitor"]["violations"] >= 3, timeout=120, what="3 violations")
    msgs = listen(svc, 1.5)[0]
    colours = updates(msgs, "SceneNodeUpdateMessage", "/payload_trail", "colors")
    assert colours, "the trail was never coloured"
    last = colours[-1][1].reshape(-1, 2, 3)
    assert (last[-3:] == FAILS).all(), last[-3:]  # the newest segments: laid after a violation
    text = [m["updates"]["_markdown"] for _, m in msgs if m["type"] == "GuiUpdateMessage" and "_markdown" in m["updates"]][-1]
    assert "certificate: max eig +" in text and "violations" in text, text


def test_gui_controls_drive_the_sim(svc):
    api = httpx.Client(base_url=svc.api_url, timeout=10)
    api.post("/reset", json={"trajectory": "figure8"}).raise_for_status()
    msgs = listen(svc, 1.0)[0]
    uuid = {
        label: gui(msgs, kind, label)["uuid"]
        for kind, label in [
            ("GuiSliderMessage", "Wind towards [deg]"),
            ("GuiSliderMessage", "Wind [m/s]"),
            ("GuiButtonMessage", "Gust"),
            ("GuiButtonMessage", "Clear disturbances"),
            ("GuiButtonMessage", "Pause"),
            ("GuiDropdownMessage", "Trajectory"),
            ("GuiSliderMessage", "Speed"),
            ("GuiDropdownMessage", "Checkpoint"),
        ]
    }

    def act(label: str, value) -> None:
        listen(svc, 0.3, send=[{"type": "GuiUpdateMessage", "uuid": uuid[label], "updates": {"value": value}}])

    def added(kind: str) -> list[dict]:
        return [d for d in api.get("/disturbance").json()["active"] if d["source"] == "request" and d["kind"] == kind]

    act("Wind towards [deg]", 90)
    act("Wind [m/s]", 5.0)
    wind = wait_until(lambda: added("wind"), timeout=5, what="steady wind from the panel")
    np.testing.assert_allclose(wind[0]["params"]["wind_velocity"], [0.0, 5.0, 0.0], atol=1e-9)
    act("Gust", True)
    gusts = wait_until(lambda: [d for d in added("wind") if d["params"]["duration_s"]], timeout=5, what="a gust")
    assert gusts[0]["params"]["duration_s"] == 2.0
    act("Clear disturbances", True)
    wait_until(lambda: not added("wind"), timeout=5, what="cleared disturbances")
    act("Pause", True)
    wait_until(lambda: api.get("/state").json()["state"] == "paused", timeout=5, what="paused from the panel")
    act("Pause", True)  # the same button resumes
    wait_until(lambda: api.get("/state").json()["state"] == "running", timeout=5, what="resumed from the panel")
    act("Speed", 2.0)
    wait_until(lambda: api.get("/state").json()["speed"] == 2.0, timeout=5, what="speed from the panel")
    act("Trajectory", "hover")
    s = wait_until(lambda: (s := api.get("/state").json())["trajectory"] == "hover" and s, timeout=5, what="hover")
    assert s["t"] < 2.0  # a new trajectory is a new run
    act("Checkpoint", "authors_f32.pt")
    wait_until(lambda: api.get("/state").json()["checkpoint"]["name"] == "authors_f32.pt", timeout=10, what="swap")
    act("Checkpoint", FALLBACK_NAME)
    wait_until(lambda: api.get("/state").json()["checkpoint"]["name"] == FALLBACK_NAME, timeout=10, what="swap back")
    api.post("/speed", json={"speed": 1.0})
    api.post("/reset", json={"trajectory": "figure8"})


def test_panel_flies_a_shipped_scenario_and_sets_turbulence(svc):
    api = httpx.Client(base_url=svc.api_url, timeout=10)
    api.post("/reset", json={"trajectory": "figure8"}).raise_for_status()
    msgs = listen(svc, 1.0)[0]
    pick = gui(msgs, "GuiDropdownMessage", "Scenario")
    assert "wind_ramp" in pick["props"]["options"]
    fly_btn = gui(msgs, "GuiButtonMessage", "fly scenario")["uuid"]
    turb = gui(msgs, "GuiSliderMessage", "Turbulence W20 [m/s]")["uuid"]

    def act(uuid: str, value) -> None:
        listen(svc, 0.3, send=[{"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}}])

    def dryden() -> list[dict]:
        return [d for d in api.get("/disturbance").json()["active"] if d["kind"] == "dryden"]

    act(turb, 8.0)
    items = wait_until(dryden, timeout=5, what="turbulence from the panel")
    assert len(items) == 1 and items[0]["params"]["wind_speed_20ft"] == 8.0
    act(turb, 12.0)
    items = wait_until(lambda: (d := dryden()) and d[0]["params"]["wind_speed_20ft"] == 12.0 and d, timeout=5, what="turbulence updated")
    assert len(items) == 1
    act(turb, 0.0)
    wait_until(lambda: not dryden(), timeout=5, what="turbulence off")
    act(pick["uuid"], "wind_ramp")
    act(fly_btn, True)
    s = wait_until(lambda: (s := api.get("/state").json())["scenario"] and s, timeout=10, what="the scenario flying")
    assert s["scenario"]["name"] == "wind-ramp" and s["scenario"]["duration"] == 40.0
    api.post("/reset", json={"trajectory": "figure8"})


def _camera(msgs, kind: str, field: str, *, initial: bool) -> list[np.ndarray]:
    return [np.asarray(m[field]) for _, m in msgs if m["type"] == kind and m["initial"] is initial]


def test_a_browser_opens_framed_on_the_bodies(svc):
    msgs = listen(svc, 1.0)[0]
    look_at = _camera(msgs, "SetCameraLookAtMessage", "look_at", initial=True)[-1]
    position = _camera(msgs, "SetCameraPositionMessage", "position", initial=True)[-1]
    payload = updates(msgs, "SetPositionMessage", "/payload", "position")[-1][1]
    # close enough that a drone (0.33 m across) is tens of pixels, with payload and drones in view
    assert 1.0 < np.linalg.norm(position - look_at) < 4.0
    assert np.linalg.norm(look_at - payload) < 1.0


def test_follow_payload_moves_the_camera_with_it(svc):
    follow = gui(listen(svc, 0.5)[0], "GuiCheckboxMessage", "Follow payload")
    try:
        msgs = listen(svc, 1.5, send=[{"type": "GuiUpdateMessage", "uuid": follow["uuid"], "updates": {"value": True}}])[0]
        looks = _camera(msgs, "SetCameraLookAtMessage", "look_at", initial=False)
        payloads = np.asarray([p for _, p in updates(msgs, "SetPositionMessage", "/payload", "position")])
        assert len(looks) >= 3, f"{len(looks)} camera moves in 1.5 s"  # it follows (how often: the frame rate, a benchmark)
        # each time the camera looks at where the payload is drawn: exactly, but for the updates
        # viser drops from a client's queue when a newer position of the same node overtakes them
        gaps = np.asarray([np.linalg.norm(payloads - look, axis=1).min() for look in looks])
        assert np.median(gaps) < 1e-6 and gaps.max() < 0.05, gaps.max()
    finally:
        listen(svc, 0.3, send=[{"type": "GuiUpdateMessage", "uuid": follow["uuid"], "updates": {"value": False}}])
    msgs = listen(svc, 1.0)[0]
    assert not _camera(msgs, "SetCameraLookAtMessage", "look_at", initial=False), "the camera still follows"
