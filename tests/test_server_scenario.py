"""Live scenarios and recordings: every live run is recorded and replays headless bit for bit,
a scenario flown live is the scenario flown headless, and every refusal names its field.

The runner flies eagerly at speed 10 (behind real time, so as fast as it can) under the API
through FastAPI's test client: no sockets, no viser. Commands land on whatever step the sim
thread is at; the recording notes which, and the replay must land them on the same steps.
"""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from sim_core import assets
from sim_core.closed_loop import ClosedLoop
from sim_core.disturbance import DrydenTurbulence, ForceDisturbance, GustDisturbance, NoiseDisturbance, WindDisturbance
from sim_core.params import preset
from sim_core.recording import load_recording, replay
from sim_core.scenario import MAX_EVENTS, SetUDE, parse_scenario, run_scenario

from server import checkpoints as ckpt
from server.sim.plan import plan
from server.http.app import create_app
from server.sim.runner import Runner
from server.http.schemas import DisturbanceRequest
from server.testing import models_copy, wait_until


pytestmark = pytest.mark.xdist_group("server_scenario")  # its module-scoped service starts once, on one worker


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    folder = models_copy(tmp_path_factory.mktemp("models"))
    shutil.copy(ckpt.MODELS_DIR / ckpt.DEFAULT_NAME, folder / ckpt.DEFAULT_NAME)
    return folder


@pytest.fixture(scope="module")
def runner(models):
    model, info = ckpt.load_named(models, ckpt.DEFAULT_NAME)
    r = Runner(ClosedLoop(preset("paper"), model, trajectory="figure8"), checkpoint=info, speed=10.0, planner=plan)
    r.start()
    yield r
    r.stop()


@pytest.fixture(scope="module")
def api(runner, models):
    with TestClient(create_app(runner, models_dir=models)) as c:
        yield c


@pytest.fixture
def fresh(api):
    api.post("/reset", json={"trajectory": "figure8", "seed": 0, "plant": {}}).raise_for_status()
    api.post("/ude/toggle", json={"enabled": True}).raise_for_status()
    api.post("/checkpoints/load", json={"name": ckpt.DEFAULT_NAME}).raise_for_status()
    api.post("/reset", json={}).raise_for_status()  # a run that starts on the default, UDE on
    yield api
    api.post("/resume")


def at_step(runner: Runner, k: int) -> None:
    wait_until(lambda: runner.latest.status.step >= k, timeout=120, what=f"step {k}", every=0.002)


def detail(r) -> str:
    return json.dumps(r.json()["detail"])


def live_x(api) -> np.ndarray:
    return np.asarray(api.get("/traces", params={"signals": "x", "since": -1}).json()["x"])


# ----- every live run is recorded -----


def test_a_live_run_replays_bit_for_bit(fresh, runner, models, tmp_path):
    """A push, turbulence, a UDE toggle, a wind change and a checkpoint swap, each landing on
    whatever step the sim thread was at; the download replays headless with max |dx| == 0."""
    api = fresh
    # items of the run before the reset: the next run's item ids (and turbulence streams) start over
    api.post("/disturbance", json={"wind_velocity": [1.0, 0.0, 0.0]}).raise_for_status()
    api.post("/reset", json={"trajectory": "figure8", "seed": 7}).raise_for_status()
    at_step(runner, 5)
    api.post("/disturbance", json={"kind": "dryden", "mean_wind": [3.0, 1.0, 0.0], "wind_speed_20ft": 8.0}).raise_for_status()
    at_step(runner, 12)
    api.post("/disturbance", json={"target": "drone2", "force": [2.0, 0.0, 1.0], "duration_s": 0.15, "ramp_s": 0.05}).raise_for_status()
    at_step(runner, 20)
    assert api.post("/ude/toggle").json() == {"ude_enabled": False}
    at_step(runner, 26)
    wind = api.post("/disturbance", json={"wind_velocity": [4.0, 0.0, 0.0]}).json()["id"]
    at_step(runner, 32)
    api.delete("/disturbance", params={"id": wind}).raise_for_status()
    api.post("/disturbance", json={"wind_velocity": [0.0, -5.0, 0.0], "ramp_s": 0.1}).raise_for_status()
    at_step(runner, 38)
    api.post("/checkpoints/load", json={"name": ckpt.FALLBACK_NAME}).raise_for_status()
    at_step(runner, 50)
    api.post("/pause").raise_for_status()

    r = api.get("/recording")
    assert r.status_code == 200 and r.headers["content-type"] == "application/octet-stream"
    path = tmp_path / "live.npz"
    path.write_bytes(r.content)
    rec = load_recording(path)
    steps = runner.latest.status.step
    assert rec.steps == steps and rec.seed == 7 and rec.scenario.initial.x0 is not None and rec.compiled is False
    actions = [c.event.action for c in rec.commands]
    assert actions == ["add", "add", "ude", "add", "remove", "add", "checkpoint"], actions
    assert [c.step for c in rec.commands] == sorted(c.step for c in rec.commands)
    assert rec.checkpoints[ckpt.FALLBACK_NAME].sha256 == hashlib.sha256((models / ckpt.FALLBACK_NAME).read_bytes()).hexdigest()
    assert rec == load_recording(_write(tmp_path / "live.json", api.get("/recording", params={"format": "json"}).content))

    live = np.load(path)["x"]
    assert live.shape == (steps, 18) and np.array_equal(live, live_x(api))
    tr, _ = replay(rec, models_dir=models)
    assert float(np.abs(tr.to_npz_dict()["x"] - live).max()) == 0.0
    # not vacuous: the same start without the last three commands flies another run
    cut = replay(rec.model_copy(update={"commands": rec.commands[:4]}), models_dir=models)[0].to_npz_dict()["x"]
    assert float(np.abs(cut - live).max()) > 1e-6


def _write(path, data: bytes):
    path.write_bytes(data)
    return path


def test_slungsim_replay_of_the_download_compares_itself(fresh, runner, models, tmp_path, capsys):
    from slungsim.cli import main

    api = fresh
    at_step(runner, 3)
    api.post("/disturbance", json={"kind": "gust", "amplitude": 8.0, "rise_s": 0.1, "target": "payload"}).raise_for_status()
    at_step(runner, 20)
    api.post("/pause").raise_for_status()
    path = _write(tmp_path / "rec.npz", api.get("/recording").content)
    assert main(["replay", str(path), "--models-dir", str(models), "--quiet", "--out", str(tmp_path / "again.npz")]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["max_abs_dx"] == 0.0 and summary["compared_rows"] == runner.latest.status.step


@pytest.mark.slow
@pytest.mark.xdist_group("compiled_shipped")  # the shipped compiled step: built once, on one worker
def test_a_compiled_live_run_replays_compiled_bit_for_bit(models, tmp_path):
    """The service's default step: the recording says so, and the replay flies it too."""
    model, info = ckpt.load_named(models, ckpt.DEFAULT_NAME)
    loop = ClosedLoop(preset("paper"), model, trajectory="figure8", compile=True)
    loop.step()
    loop.reset()
    r = Runner(loop, checkpoint=info, speed=10.0, planner=plan)
    r.start()
    try:
        with TestClient(create_app(r, models_dir=models)) as api:
            at_step(r, 10)
            api.post("/disturbance", json={"force": [0.0, 2.0, 0.0], "duration_s": 0.2}).raise_for_status()
            at_step(r, 20)
            api.post("/ude/toggle").raise_for_status()
            at_step(r, 30)
            api.post("/checkpoints/load", json={"name": ckpt.FALLBACK_NAME}).raise_for_status()
            at_step(r, 60)
            api.post("/pause").raise_for_status()
            path = _write(tmp_path / "compiled.npz", api.get("/recording").content)
    finally:
        r.stop()
    rec = load_recording(path)
    assert rec.compiled is True
    tr, _ = replay(rec, models_dir=models)
    assert float(np.abs(tr.to_npz_dict()["x"] - np.load(path)["x"]).max()) == 0.0


def test_disturbance_ids_never_name_an_item_of_a_later_run(fresh):
    api = fresh
    old = api.post("/disturbance", json={"wind_velocity": [1.0, 0.0, 0.0]}).json()["id"]
    api.post("/reset", json={}).raise_for_status()
    new = api.post("/disturbance", json={"wind_velocity": [2.0, 0.0, 0.0]}).json()["id"]
    assert new != old
    assert api.delete("/disturbance", params={"id": old}).status_code == 404
    assert [d["id"] for d in api.get("/disturbance").json()["active"] if d["id"]] == [new]


def test_a_recording_past_its_limit_is_refused_with_the_reason(fresh, runner):
    runner.call(lambda: setattr(runner._live.recorder, "stopped", f"the run applied more than {MAX_EVENTS} commands"))
    r = fresh.get("/recording")
    assert r.status_code == 409 and "more than 10000 commands" in detail(r) and "reset" in detail(r)
    assert any("no recording of this run" in w for w in fresh.get("/state").json()["warnings"])
    fresh.post("/reset", json={}).raise_for_status()
    assert fresh.get("/recording", params={"format": "json"}).status_code == 200


def test_the_command_limit_stops_the_record_not_the_run(fresh, runner):  # fresh: a run whose record has room
    rec = runner.call(lambda: runner._live.recorder)
    loop = runner.loop
    assert rec.stopped is None
    for _ in range(MAX_EVENTS - len(rec.commands)):
        rec.note(0, SetUDE(at=0, enabled=True))
    assert rec.stopped is None
    rec.note(0, SetUDE(at=0, enabled=True))
    assert rec.stopped and len(rec.commands) == MAX_EVENTS and loop is runner.loop


# ----- POST /scenario, GET /scenarios -----


SHORT = """
name: short
trajectory: figure8
duration: 0.6
seed: 4
checkpoint: ccm_default
events:
  - {at: 0.1, action: add, name: push, disturbance: {kind: force, force: [0, 2, 0], target: payload, duration_s: 0.2}}
  - {at: 0.15, action: add, name: turb, disturbance: {kind: dryden, mean_wind: [2, 0, 0], wind_speed_20ft: 6}}
  - {at: 0.2, action: ude, enabled: false}
  - {at: 0.3, action: checkpoint, name: acc2026_authors}
  - {at: 0.35, action: pause, note: look}
  - {at: 0.4, action: remove, name: turb}
  - {at: 0.45, action: ude, enabled: true}
"""


def fly(api, runner, doc: dict) -> dict:
    r = api.post("/scenario", json=doc)
    assert r.status_code == 200, r.text
    return wait_until(lambda: (s := api.get("/state").json())["scenario"]["finished"] and s, timeout=300, what="the scenario's end", every=0.02)


def test_a_scenario_flown_live_is_the_scenario_flown_headless(fresh, runner, models, tmp_path):
    sc = parse_scenario(SHORT)
    s = fly(fresh, runner, json.loads(sc.model_dump_json()))
    assert s["state"] == "paused" and s["t"] == pytest.approx(0.6) and s["step"] == 60
    assert s["scenario"] == {"name": "short", "duration": 0.6, "events": 7, "applied": 7, "last": "UDE on", "finished": True}
    assert any("scenario 'short' ended at t = 0.6 s" in w for w in s["warnings"])
    assert s["checkpoint"]["name"] == ckpt.FALLBACK_NAME and s["seed"] == 4
    tr, _ = run_scenario(sc, models_dir=models)
    assert float(np.abs(tr.to_npz_dict()["x"] - live_x(fresh)).max()) == 0.0
    # its recording holds the scenario's events at their steps
    rec = load_recording(_write(tmp_path / "short.json", fresh.get("/recording", params={"format": "json"}).content))
    assert [c.step for c in rec.commands] == [10, 15, 20, 30, 35, 40, 45] and rec.scenario.name == "short"
    # resume flies on past the end, without a timeline
    fresh.post("/resume").raise_for_status()
    wait_until(lambda: fresh.get("/state").json()["t"] > 0.7, timeout=60, what="flight past the end")


SWITCH = """
name: switch
trajectory: figure8
duration: 0.6
seed: 5
checkpoint: acc2026_authors
controller: lqr
events:
  - {at: 0.2, action: controller, controller: geometric}
  - {at: 0.3, action: add, name: push, disturbance: {kind: force, force: [0, 2, 0], duration_s: 0.1}}
  - {at: 0.4, action: controller, controller: ccm}
"""


def test_a_scenario_flies_its_controllers_live_as_headless(fresh, runner, models, tmp_path):
    """The scenario's first controller flies from its start, and each switch at its step; the
    live run, the headless run and the replay of the live recording are the same run."""
    sc = parse_scenario(SWITCH)
    r = fresh.post("/scenario", json=json.loads(sc.model_dump_json()))
    assert r.status_code == 200, r.text
    assert r.json()["controller"] == "lqr" and r.json()["checkpoint"]["name"] == ckpt.FALLBACK_NAME
    s = wait_until(lambda: (s := fresh.get("/state").json())["scenario"]["finished"] and s, timeout=300, what="the scenario's end", every=0.02)
    assert s["controller"] == "ccm" and s["checkpoint"]["name"] == ckpt.FALLBACK_NAME
    tr, _ = run_scenario(sc, models_dir=models)
    live = live_x(fresh)
    assert float(np.abs(tr.to_npz_dict()["x"] - live).max()) == 0.0
    rec = load_recording(_write(tmp_path / "switch.json", fresh.get("/recording", params={"format": "json"}).content))
    assert rec.scenario.controller == "lqr" and [c.event.action for c in rec.commands] == ["controller", "add", "controller"]
    assert float(np.abs(replay(rec, models_dir=models)[0].to_npz_dict()["x"] - live).max()) == 0.0
    # not vacuous: the N-CCM from the start flies another run
    ccm = run_scenario(sc.model_copy(update={"controller": None, "events": sc.events[1:2]}), models_dir=models)[0]
    assert float(np.abs(ccm.to_npz_dict()["x"] - live).max()) > 1e-4
    # a reset flies on with what flies, and records it
    fresh.post("/scenario", json={"duration": 0.05, "controller": "geometric"}).raise_for_status()
    assert fresh.post("/reset", json={}).json()["controller"] == "geometric"
    from server.scene.live import status_markdown

    assert "controller **geometric**" in status_markdown(runner.latest)  # the scene's status line says it too
    assert fresh.get("/recording", params={"format": "json"}).json()["scenario"]["controller"] == "geometric"


@pytest.mark.slow
def test_twenty_seconds_of_a_scenario_live_and_headless_are_identical(fresh, runner, models):
    sc = parse_scenario("""
name: twenty
trajectory: figure8
duration: 20
seed: 2
events:
  - {at: 3, action: add, name: push, disturbance: {kind: force, force: [3, -2, 0], target: payload, duration_s: 1, ramp_s: 0.2}}
  - {at: 6, action: ude, enabled: false}
  - {at: 9, action: checkpoint, name: acc2026_authors}
  - {at: 12, action: ude, enabled: true}
  - {at: 15, action: checkpoint, name: ccm_default}
""")
    fly(fresh, runner, json.loads(sc.model_dump_json()))
    tr, _ = run_scenario(sc, models_dir=models)
    live = live_x(fresh)
    assert live.shape == (2000, 18)
    assert float(np.abs(tr.to_npz_dict()["x"] - live).max()) == 0.0


def test_a_recording_flies_again_live(fresh, runner, models):
    api = fresh
    at_step(runner, 4)
    api.post("/disturbance", json={"force": [0.0, 0.0, 3.0], "duration_s": 0.1}).raise_for_status()
    at_step(runner, 10)
    api.post("/ude/toggle").raise_for_status()
    at_step(runner, 25)
    api.post("/pause").raise_for_status()
    first = live_x(api)
    rec = api.get("/recording", params={"format": "json"}).json()
    s = fly(api, runner, rec)
    assert s["step"] == len(first)
    assert np.array_equal(live_x(api), first)


def test_the_shipped_scenarios_are_listed_and_fly_by_name(fresh, runner):
    listed = {e["name"]: e for e in fresh.get("/scenarios").json()["scenarios"]}
    files = {p.stem for p in assets.scenarios_dir().glob("*.yaml")}
    assert set(listed) == files and "wind_ramp" in listed
    assert listed["wind_ramp"]["duration"] == 40.0 and listed["wind_ramp"]["title"] == "wind-ramp" and listed["wind_ramp"]["description"]
    r = fresh.post("/scenario", json={"name": "gust_payload_ude_off_then_on"})
    assert r.status_code == 200, r.text
    s = r.json()
    assert s["scenario"]["name"] == "gust-payload-ude-off-then-on" and s["trajectory"] == "hover" and s["ude_enabled"] is False
    assert s["t"] < 1.0 and not s["scenario"]["finished"]


def _doc(**extra) -> dict:
    return {"duration": 2.0, **extra}


@pytest.mark.parametrize(
    ("body", "status", "words"),
    [
        (_doc(events=[{"at": 3, "action": "ude", "enabled": False}]), 422, "events.0.at: 3.0 s is past the duration"),
        (_doc(duration=1e5), 422, "less than or equal to 3600"),
        (_doc(events=[{"at": 1, "action": "add", "name": "p", "disturbance": {"kind": "force", "force": [1e6, 0, 0]}}]), 422, "force"),
        (_doc(events=[{"at": 1, "action": "add", "name": "p", "disturbance": {"kind": "tornado"}}]), 422, "tornado"),
        (_doc(events=[{"at": 1, "action": "teleport"}]), 422, "teleport"),
        (_doc(events=[{"at": 1, "action": "remove", "name": "nothing"}]), 422, "no disturbance 'nothing' is active"),
        (_doc(duration="2"), 422, "valid number"),
        (_doc(seed=True), 422, "valid integer"),
        (_doc(color="red"), 422, "color"),
        (_doc(plant={"physical": {"m_p": 1e3}}), 422, "m_p"),
        (_doc(initial={"x0": [1e3] * 18}), 422, "initial"),
        (_doc(checkpoint="../../etc/passwd"), 422, "outside models/"),
        (_doc(checkpoint="no_such_net"), 404, "no checkpoint 'no_such_net.pt'"),
        (_doc(events=[{"at": 1, "action": "checkpoint", "name": "nope"}]), 404, "nope"),
        (_doc(controller="ccm:../../etc/passwd"), 422, "outside models/"),
        (_doc(controller="ccm:/etc/passwd"), 422, "controller"),
        (_doc(events=[{"at": 1, "action": "controller", "controller": "ccm:/tmp/x.pt"}]), 422, "events"),
        (_doc(controller="ccm:no_such_net"), 404, "no checkpoint 'no_such_net.pt'"),
        (_doc(controller="pid"), 422, "unknown controller"),
        ({"name": "no_such_scenario"}, 404, "wind_ramp"),
        ({"name": "../wind_ramp"}, 422, "name"),
        ([1, 2], 422, "a scenario document"),
    ],
)
def test_bad_scenarios_are_refused_and_change_nothing(fresh, runner, body, status, words):
    run_id = runner.latest.run_id
    r = fresh.post("/scenario", json=body)
    assert r.status_code == status, r.text
    assert words in detail(r), detail(r)
    assert runner.latest.run_id == run_id and fresh.get("/state").json()["scenario"] is None


def test_a_recording_that_needs_another_checkpoint_names_its_sha256(fresh, tmp_path):
    rec = fresh.get("/recording", params={"format": "json"}).json()
    key = rec["scenario"]["checkpoint"]
    rec["checkpoints"][key]["sha256"] = "ab" * 32
    r = fresh.post("/scenario", json=rec)
    assert r.status_code == 404 and f"with sha256 {'ab' * 32}" in detail(r), r.text
    rec["checkpoints"][key]["file"] = "elsewhere.pt"
    r = fresh.post("/scenario", json=rec)
    assert r.status_code == 404 and f"sha256 {'ab' * 32}); models/ has no elsewhere.pt" in detail(r), r.text


def test_scenario_body_must_be_json(fresh):
    r = fresh.post("/scenario", content=b"duration: 5", headers={"content-type": "application/yaml"})
    assert r.status_code == 415
    r = fresh.post("/scenario", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422


# ----- the plant on reset -----


def test_reset_takes_plant_overrides_and_state_shows_them(fresh, runner):
    r = fresh.post("/reset", json={"plant": {"physical.m_p": 2.0, "drag": {"cda_drone": 0.06}}})
    assert r.status_code == 200, r.text
    assert r.json()["plant"] == {"physical": {"m_p": 2.0}, "drag": {"cda_drone": 0.06}}
    assert runner.loop.plant.m_p == 2.0 and runner.loop.params.physical.m_p == 1.3  # the model stays
    assert fresh.post("/reset", json={}).json()["plant"] == {"physical": {"m_p": 2.0}, "drag": {"cda_drone": 0.06}}
    rec = fresh.get("/recording", params={"format": "json"}).json()
    assert rec["scenario"]["plant"]["physical"]["m_p"] == 2.0
    assert fresh.post("/reset", json={"plant": {}}).json()["plant"] == {}


@pytest.mark.parametrize(
    ("plant", "words"),
    [
        ({"physical.m_p": -1}, "plant.physical.m_p"),
        ({"physical.m_p": "2"}, "valid number"),
        ({"physical.mass": 2}, "plant.physical.mass"),
        ({"wing": {"m_p": 2}}, "plant.wing"),
        ({"physical": {"J": [0.1, 0.1]}}, "J"),
        ({"physical": {"l": 0.2}}, "outside the model's domain"),
    ],
)
def test_bad_plants_are_refused(fresh, runner, plant, words):
    run_id = runner.latest.run_id
    r = fresh.post("/reset", json={"plant": plant})
    assert r.status_code == 422, r.text
    assert words in detail(r).replace('", "', "."), detail(r)
    assert runner.latest.run_id == run_id


# ----- every disturbance kind through POST /disturbance -----


@pytest.mark.parametrize(
    ("body", "cls"),
    [
        ({"kind": "dryden", "mean_wind": [4, 0, 0], "wind_speed_20ft": 7.7}, DrydenTurbulence),
        ({"kind": "gust", "amplitude": 10, "length_m": 5, "speed": 5, "target": "payload"}, GustDisturbance),
    ],
)
def test_request_kinds_become_sim_core_items(body, cls):
    from pydantic import TypeAdapter

    item = TypeAdapter(DisturbanceRequest).validate_python(body).item()
    assert type(item) is cls and item.start_t == 0.0


@pytest.mark.parametrize(
    ("short", "kind", "cls"),
    [
        ({"force": [1, 0, 0]}, "force", ForceDisturbance),
        ({"force": [1, -2, 3.5], "target": "all", "duration_s": 2, "ramp_s": 0.5}, "force", ForceDisturbance),
        ({"wind_velocity": [3, -1, 0], "ramp_s": 1}, "wind", WindDisturbance),
        ({"noise": {"kind": "gaussian", "scale": 0.2}, "duration_s": 4}, "noise", NoiseDisturbance),
    ],
)
def test_a_short_form_is_its_kind_with_kind_left_out(short, kind, cls):
    from pydantic import TypeAdapter

    adapter = TypeAdapter(DisturbanceRequest)
    item = adapter.validate_python(short).item()
    assert type(item) is cls and item == adapter.validate_python({"kind": kind, **short}).item()
    assert item.model_dump() == adapter.validate_json(json.dumps({"kind": kind, **short})).item().model_dump()
    # a short form starts when it lands: start_t is the kind form's alone
    with pytest.raises(ValidationError) as e:
        adapter.validate_python({**short, "start_t": 1})
    assert [(err["loc"], err["type"]) for err in e.value.errors()] == [((kind,), "extra_forbidden")]
    assert "start_t" in e.value.errors()[0]["msg"]


def test_every_kind_can_be_added_and_is_listed(fresh):
    bodies = {
        "force": {"kind": "force", "force": [1, 0, 0], "target": "drone1", "duration_s": 5},
        "wind": {"kind": "wind", "wind_velocity": [2, 0, 0]},
        "noise": {"kind": "noise", "noise": {"kind": "gaussian", "scale": 0.1}},
        "dryden": {"kind": "dryden", "mean_wind": [3, 0, 0], "intensity": [1.0, 1.0, 0.5]},
        "gust": {"kind": "gust", "amplitude": 5, "rise_s": 2, "direction": [0, 1, 0]},
        "constant": {"kind": "constant", "delta": [0.1] * 12, "ramp_s": 1},
    }
    ids = {}
    for kind, body in bodies.items():
        r = fresh.post("/disturbance", json=body)
        assert r.status_code == 200, (kind, r.text)
        ids[kind] = r.json()["id"]
    listed = {d["id"]: d for d in fresh.get("/disturbance").json()["active"] if d["source"] == "request"}
    for kind, body in bodies.items():
        d = listed[ids[kind]]
        assert d["kind"] == kind
        for field, value in body.items():
            if field != "kind":
                assert d["params"][field] == (value if not isinstance(value, dict) else {**d["params"][field], **value}), (kind, field)
    assert listed[ids["dryden"]]["params"]["start_t"] == pytest.approx(fresh.get("/state").json()["t"], abs=1.0)


@pytest.mark.parametrize(
    ("body", "words"),
    [
        ({"kind": "tornado"}, "or a kind: force, wind, noise, dryden, gust, constant"),
        ({"kind": "gust", "amplitude": 5}, "exactly one of rise_s or length_m"),
        ({"kind": "gust", "amplitude": 500, "rise_s": 1}, "amplitude"),
        ({"kind": "dryden", "intensity": [1, 1, 1], "wind_speed_20ft": 5}, "intensity or wind_speed_20ft"),
        ({"kind": "dryden", "wind_speed_20ft": "5"}, "valid number"),
        ({"kind": "dryden", "altitude_m": 1e4}, "altitude_m"),
        ({"kind": "constant", "delta": [0.1] * 11}, "delta"),
        ({"kind": "force", "force": [100, 0, 0]}, "less than or equal to 50"),
        ({"kind": "wind", "wind_velocity": [1, 0, 0], "gain": 2}, "gain"),
    ],
)
def test_bad_kinds_are_refused(api, body, words):
    r = api.post("/disturbance", json=body)
    assert r.status_code == 422, r.text
    assert words in detail(r), detail(r)
