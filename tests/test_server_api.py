"""REST API against a live service (real sim thread, real HTTP on a free port)."""

from __future__ import annotations

import dataclasses
import io
import json
import math
import time
import zipfile
from pathlib import Path

import httpx
import numpy as np
import pytest
import torch

from sim_core.ccm.checkpoint import MAX_CHECKPOINT_BYTES, load_checkpoint, save_checkpoint
from sim_core.traces import SIGNALS

from server.app import Service
from server.checkpoints import FALLBACK_NAME
from server.testing import models_copy, wait_until


pytestmark = pytest.mark.xdist_group("server_api")  # its module-scoped service starts once, on one worker


@pytest.fixture(scope="module")
def svc(tmp_path_factory):
    models = models_copy(tmp_path_factory.mktemp("models"))
    model, _ = load_checkpoint(models / FALLBACK_NAME)
    save_checkpoint(models / "authors_f32.pt", model, dtype=torch.float32)  # same nets, other sha256
    (models / "garbage.pt").write_bytes(b"not a checkpoint at all")
    with Service(api_port=0, viser_port=0, models_dir=models) as s:
        yield s


@pytest.fixture(scope="module")
def api(svc):
    with httpx.Client(base_url=svc.api_url, timeout=15.0) as c:
        yield c


@pytest.fixture
def fresh(api):
    """A fresh figure-8 run of the authors' networks at 1x with the UDE on and no twin, before
    the test, whatever the test before it left behind (a swap, a pause, a failure half-way)."""
    api.delete("/twin").raise_for_status()
    api.post("/checkpoints/load", json={"name": FALLBACK_NAME}).raise_for_status()
    api.post("/reset", json={"trajectory": "figure8", "seed": 0, "plant": {}}).raise_for_status()
    api.post("/speed", json={"speed": 1.0}).raise_for_status()
    api.post("/ude/toggle", json={"enabled": True}).raise_for_status()
    yield api
    api.post("/speed", json={"speed": 1.0})
    api.post("/reset", json={})


def state(api) -> dict:
    r = api.get("/state")
    assert r.status_code == 200, r.text
    return r.json()


def wait_sim(api, t: float, *, timeout: float = 60.0) -> dict:
    """Wait until sim time reaches t; returns that state."""
    return wait_until(lambda: (s := state(api))["t"] >= t and s, timeout=timeout, what=f"sim time {t}")


def detail(r: httpx.Response) -> str:
    return json.dumps(r.json()["detail"])


# ----- reading -----


def test_health_docs_and_state(fresh):
    api = fresh
    assert api.get("/health").json()["status"] == "ok"
    assert api.get("/docs").status_code == 200
    paths = api.get("/openapi.json").json()["paths"]
    assert {"/state", "/traces", "/disturbance", "/ude/toggle", "/checkpoints/load", "/reset"} <= set(paths)
    s = state(api)
    assert s["state"] == "running" and s["trajectory"] == "figure8" and s["checkpoint"]["name"] == FALLBACK_NAME
    assert len(s["x"]) == 18 and len(s["x_ref"]) == 18 and len(s["drone_pos"]) == 3
    for q in s["attitudes"]["quaternions"]:
        assert math.isclose(np.linalg.norm(q), 1.0, abs_tol=1e-3)
    assert {"rtf", "missed_deadlines", "steps", "ude_enabled", "disturbances", "warnings"} <= set(s)
    assert s["disturbances"][0] == {
        "id": None, "source": "preset", "kind": "constant", "params": {"delta": [0.3, -0.2, 0.5] + [0.3] * 9}, "scale_now": 1.0
    }
    t0 = s["t"]
    assert wait_sim(api, t0 + 0.2)["step"] > s["step"]


@pytest.mark.realtime
def test_runs_at_the_requested_speed(fresh):
    """At 0.25x a step has 40 ms of budget, far above its cost: sim time tracks wall time within 1 %."""
    fresh.post("/speed", json={"speed": 0.25}).raise_for_status()
    time.sleep(0.3)
    a, w0 = state(fresh), time.perf_counter()
    time.sleep(3.0)
    b, w1 = state(fresh), time.perf_counter()
    ratio = (b["t"] - a["t"]) / (w1 - w0) / 0.25
    assert 0.97 < ratio < 1.03, ratio  # two HTTP round trips of jitter on 3 s
    assert abs(b["rtf"] - 0.25) < 0.0025, b["rtf"]  # the loop's own measure: within 1 %


# ----- UDE -----


def test_ude_toggle_and_set(fresh):
    assert fresh.post("/ude/toggle").json() == {"ude_enabled": False}
    assert state(fresh)["ude_enabled"] is False
    assert fresh.post("/ude/toggle").json() == {"ude_enabled": True}
    assert fresh.post("/ude/toggle", json={"enabled": False}).json() == {"ude_enabled": False}
    assert fresh.post("/ude/toggle", json={"enabled": False}).json() == {"ude_enabled": False}
    assert fresh.post("/ude/toggle", json={"enabled": True}).json() == {"ude_enabled": True}


@pytest.mark.parametrize(
    "body",
    [{"enabled": "yes"}, {"enabled": 1}, {"enabled": None}, {"enabled": True, "extra": 1}, {}, [True], "true"],
)
def test_ude_bad_bodies(api, body):
    before = state(api)["ude_enabled"]
    r = api.post("/ude/toggle", json=body)
    assert r.status_code == 422 and r.json()["detail"]
    assert state(api)["ude_enabled"] == before


def test_payload_error_grows_without_ude_and_shrinks_with_it(fresh):
    """Under the preset's constant disturbance: UDE off, the error grows; back on, it comes down."""
    fresh.post("/speed", json={"speed": 10.0})  # as fast as the step allows; assertions use sim time
    s = wait_sim(fresh, 2.0)
    e_on = np.linalg.norm(s["errors"]["payload_error"])
    fresh.post("/ude/toggle", json={"enabled": False}).raise_for_status()
    s = wait_sim(fresh, s["t"] + 2.5)
    e_off = np.linalg.norm(s["errors"]["payload_error"])
    assert e_off > 3 * e_on and e_off > 0.3, (e_on, e_off)
    fresh.post("/ude/toggle", json={"enabled": True}).raise_for_status()
    t_on = s["t"]
    peak, last = e_off, e_off
    while last > 0.5 * peak:
        s = wait_sim(fresh, s["t"] + 0.5)
        last = np.linalg.norm(s["errors"]["payload_error"])
        peak = max(peak, last)
        assert s["t"] - t_on < 15.0, f"error did not come down within 15 s of sim time ({peak=}, {last=})"
    assert s["state"] == "running"


# ----- disturbances -----


def test_force_disturbance_lifecycle(fresh):
    r = fresh.post("/disturbance", json={"target": "payload", "force": [2.0, 0.0, 0.0], "duration_s": 1.0, "ramp_s": 0.1})
    assert r.status_code == 200, r.text
    body = r.json()
    fid = body["id"]
    added = [d for d in body["active"] if d["id"] == fid]
    assert added and added[0]["kind"] == "force" and added[0]["params"]["force"] == [2.0, 0.0, 0.0]
    assert added[0]["params"]["duration_s"] == 1.0 and added[0]["source"] == "request"
    s = wait_sim(fresh, added[0]["params"]["start_t"] + 0.3)
    # delta_p,x = preset constant 0.3 + uniform noise in [0, 0.3] + the 2 N push
    assert 2.2 < s["forces"]["delta"][0] < 2.65, s["forces"]["delta"][:3]
    assert fid in [d["id"] for d in fresh.get("/disturbance").json()["active"]]
    s = wait_sim(fresh, added[0]["params"]["start_t"] + 1.1)
    assert fid not in [d["id"] for d in s["disturbances"]], "expired push still listed"
    assert s["forces"]["delta"][0] < 0.65


def test_wind_noise_list_delete(fresh):
    w = fresh.post("/disturbance", json={"wind_velocity": [5.0, 0.0, 0.0]}).json()["id"]
    n = fresh.post("/disturbance", json={"noise": {"kind": "gaussian", "scale": 0.5}, "ramp_s": 1.0}).json()["id"]
    kinds = {d["id"]: d["kind"] for d in fresh.get("/disturbance").json()["active"]}
    assert kinds[w] == "wind" and kinds[n] == "noise" and kinds[None] in ("constant", "noise")
    s = wait_sim(fresh, state(fresh)["t"] + 0.3)
    delta = np.asarray(s["forces"]["delta"]).reshape(4, 3)
    assert (delta[1:, 0] > 0.3).all(), delta  # drag of a 5 m/s wind along +x on every drone
    r = fresh.delete("/disturbance", params={"id": w})
    assert r.status_code == 200 and w not in [d["id"] for d in r.json()["active"]]
    r = fresh.delete("/disturbance", params={"id": w})
    assert r.status_code == 404 and str(w) in detail(r)
    r = fresh.delete("/disturbance")
    assert [d["source"] for d in r.json()["active"]] == ["preset", "preset"]  # constant + base noise stay


@pytest.mark.parametrize(
    "body, words",
    [
        ({}, "exactly one"),
        ({"force": [1, 0, 0], "wind_velocity": [1, 0, 0]}, "exactly one"),
        ({"force": [1, 0]}, "force"),
        ({"force": [1, 0, 0, 0]}, "force"),
        ({"force": [1e6, 0, 0]}, "less than or equal"),
        ({"force": ["a", 0, 0]}, "force"),
        ({"force": [1, 0, 0], "target": "drone7"}, "target"),
        ({"wind_velocity": [1, 0, 0], "target": "drone1"}, "target"),
        ({"force": [1, 0, 0], "noise": None}, "exactly one"),
        ({"force": [True, 0, 0]}, "valid number"),  # strict: a bool is not a number
        ({"force": ["1", 0, 0]}, "valid number"),
        ({"noise": {"kind": "uniform", "scale": "1"}}, "valid number"),
        ({"wind_velocity": [-31, 0, 0]}, "greater than or equal"),
        ({"force": [1, 0, 0], "duration_s": 0}, "greater than"),
        ({"force": [1, 0, 0], "duration_s": -1}, "greater than"),
        ({"force": [1, 0, 0], "ramp_s": 1e9}, "less than or equal"),
        ({"noise": {"kind": "none"}}, "uniform"),
        ({"noise": {"kind": "laplace", "scale": 1}}, "kind"),
        ({"noise": {"kind": "uniform", "scale": 1e3}}, "scale"),
        ({"force": [1, 0, 0], "start_t": 5}, "start_t"),
        ({"force": [1, 0, 0], "color": "red"}, "color"),
    ],
)
def test_disturbance_bad_inputs(api, body, words):
    before = [d["id"] for d in api.get("/disturbance").json()["active"]]
    r = api.post("/disturbance", json=body)
    assert r.status_code == 422, r.text
    assert words in detail(r), detail(r)
    assert [d["id"] for d in api.get("/disturbance").json()["active"]] == before


def test_non_finite_numbers_refused(api):
    for raw in ('{"force": [NaN, 0, 0]}', '{"force": [Infinity, 0, 0]}', '{"wind_velocity": [0, -Infinity, 0]}'):
        r = api.post("/disturbance", content=raw, headers={"content-type": "application/json"})
        assert r.status_code == 422, (raw, r.text)
    r = api.post("/reset", content='{"x0": [NaN' + ", 0" * 17 + "]}", headers={"content-type": "application/json"})
    assert r.status_code == 422


def test_malformed_json(api):
    r = api.post("/disturbance", content="{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422 and r.json()["detail"]
    assert api.delete("/disturbance", params={"id": "x"}).status_code == 422
    assert api.delete("/disturbance", params={"id": 0}).status_code == 422


def test_unparsable_body_is_a_documented_400(api):
    paths = api.get("/openapi.json").json()["paths"]
    # not UTF-8, nor the UTF-16/32 that JSON's decoder detects by the first bytes (b"\xff\xfe" is
    # UTF-16's mark: decoded, then refused as JSON with a 422, as test_malformed_json's is)
    unparsable = {path: (b"\xff", "application/json") for path in ("/reset", "/speed", "/ude/toggle", "/disturbance")}
    unparsable["/checkpoints/load"] = (b"--x\r\nno headers, no end", "multipart/form-data; boundary=x")  # a broken form
    for path, (body, kind) in unparsable.items():
        r = api.post(path, content=body, headers={"content-type": kind})
        assert r.status_code == 400, (path, r.text)
        assert "400" in paths[path]["post"]["responses"], path


def test_405_names_every_method_of_the_path(api):
    r = api.request("OPTIONS", "/disturbance")
    assert r.status_code == 405 and r.headers["allow"] == "DELETE, GET, POST"
    assert api.request("PUT", "/state").headers["allow"] == "GET"


def test_the_schema_says_exactly_one_kind(api):
    body = api.get("/openapi.json").json()["paths"]["/disturbance"]["post"]["requestBody"]
    variants = body["content"]["application/json"]["schema"]["oneOf"]
    assert [v["$ref"].rsplit("/", 1)[1] for v in variants] == [
        "ForceKind", "WindKind", "NoiseKind", "DrydenKind", "GustKind", "ConstantKind",
    ]
    # the short forms are these kinds with kind left out
    schemas = api.get("/openapi.json").json()["components"]["schemas"]
    for name, kind in (("ForceKind", "force"), ("WindKind", "wind"), ("NoiseKind", "noise")):
        assert "kind" not in schemas[name]["required"] and schemas[name]["properties"]["kind"]["default"] == kind
    for name in ("DrydenKind", "GustKind", "ConstantKind"):
        assert "kind" in schemas[name]["required"]


def test_a_step_that_went_nan_reports_no_forces(svc):
    """A failed step's forces are NaN; /state reports null forces, never null numbers."""
    from server.http.views import state_response

    p = svc.runner.latest
    assert p.snapshot.last is not None, "the run has flown no step"
    nan = {
        k: (np.full(np.shape(v), np.nan).tolist() if k != "ude_T_err" else math.nan)
        for k, v in dataclasses.asdict(p.snapshot.last).items()
    }
    nan_snapshot = dataclasses.replace(p.snapshot, last=dataclasses.replace(p.snapshot.last, **nan))
    out = state_response(dataclasses.replace(p, snapshot=nan_snapshot))
    assert out.forces is None and out.errors is None
    assert "null" not in out.model_dump_json(include={"x", "x_ref", "t", "attitudes"})


# ----- run control -----


def test_pause_resume(fresh):
    r = fresh.post("/pause")
    assert r.status_code == 200 and r.json()["state"] == "paused"
    t = state(fresh)["t"]
    time.sleep(0.3)
    s = state(fresh)
    assert s["t"] == t and s["state"] == "paused" and s["rtf"] == 0.0
    assert fresh.post("/resume").json()["state"] == "running"
    wait_sim(fresh, t + 0.1, timeout=10)


def _x_at_step(api, step: int) -> list[float]:
    tr = api.get("/traces", params={"signals": "x"}).json()
    return tr["x"][step - 1]  # row k holds the state after step k + 1


def test_step_flies_a_paused_run_as_it_would_have_flown(fresh):
    """POST /step on a paused run: the steps it flies are the run's own (seeded noise and all),
    bit for bit those of the same run flown straight, and the run stays paused."""
    assert fresh.post("/step").status_code == 409  # flying
    assert fresh.post("/step", json={"steps": 2.0}).status_code == 409  # 2.0 is an integer to JSON Schema
    fresh.post("/speed", json={"speed": 10.0}).raise_for_status()
    straight = wait_sim(fresh, 1.5)["step"]
    fresh.post("/speed", json={"speed": 1.0}).raise_for_status()  # a few steps at most before the pause
    fresh.post("/reset", json={"trajectory": "figure8", "seed": 0}).raise_for_status()
    k = fresh.post("/pause").json()["step"]
    assert k < straight - 100, f"paused at step {k} only"
    while k < straight:
        r = fresh.post("/step", json={"steps": min(100, straight - k)})
        assert r.status_code == 200, r.text
        assert r.json()["state"] == "paused" and r.json()["step"] == min(k + 100, straight)
        k = r.json()["step"]
    time.sleep(0.2)
    assert state(fresh)["step"] == straight, "a stepped run must stay paused"
    stepped = _x_at_step(fresh, straight)
    fresh.post("/reset", json={"trajectory": "figure8", "seed": 0}).raise_for_status()
    fresh.post("/speed", json={"speed": 10.0}).raise_for_status()
    wait_until(lambda: state(fresh)["step"] >= straight, timeout=60, what=f"step {straight}")
    assert _x_at_step(fresh, straight) == stepped
    assert fresh.post("/step", json={"steps": 1}).status_code == 409


@pytest.mark.parametrize("body", [{"steps": 0}, {"steps": 101}, {"steps": 1.5}, {"steps": "one"}, {"steps": None}, {"n": 1}])
def test_step_bad_bodies(api, body):
    r = api.post("/step", json=body)
    assert r.status_code == 422, (body, r.text)


def test_reset_trajectory_seed_x0(fresh):
    r = fresh.post("/reset", json={"trajectory": "hover", "seed": 7})
    assert r.status_code == 200, r.text
    s = r.json()
    assert s["trajectory"] == "hover" and s["seed"] == 7 and s["t"] < 0.5 and s["state"] == "running"
    x0 = state(fresh)["x_ref"]
    x0[0] += 0.2  # start 20 cm off the reference
    s = fresh.post("/reset", json={"x0": x0}).json()
    assert s["trajectory"] == "hover"
    assert abs(state(fresh)["x"][0] - x0[0]) < 0.05


@pytest.mark.parametrize(
    "body, code, words",
    [
        ({"trajectory": "spiral"}, 422, "trajectory"),
        ({"seed": -1}, 422, "seed"),
        ({"seed": 2**40}, 422, "seed"),
        ({"x0": [0.0] * 17}, 422, "x0"),
        ({"x0": [0.0] * 18 + [1.0]}, 422, "x0"),
        ({"x0": [1e9] + [0.0] * 17}, 422, "x0"),
        ({"x0": [0, 0, 0, 0.98, 0, 0, 0, 0, 0] + [0.0] * 9}, 422, "domain"),  # cable 1 horizontal
        ({"x0": [0.0] * 18}, 422, "singular"),  # every cable vertical: went NaN at t = 0.01 s
        ({"x0": [0, 0, 0, 0.3, 0, -0.3, 0, 0.1, 0] + [0.0] * 9}, 422, "one plane"),  # all in the x-z plane
        ({"seed": False}, 422, "seed"),  # strict: a bool is not an int
        ({"seed": "3"}, 422, "seed"),
        ({"x0": [True] + [0.0] * 17}, 422, "x0"),
        ({"trajectory": "hover", "bogus": True}, 422, "bogus"),
    ],
)
def test_reset_bad_inputs_leave_the_run_alone(fresh, body, code, words):
    before = state(fresh)
    r = fresh.post("/reset", json=body)
    assert r.status_code == code, r.text
    assert words in detail(r), detail(r)
    after = state(fresh)
    assert after["trajectory"] == before["trajectory"] and after["t"] >= before["t"] and after["state"] == "running"


def test_speed_bounds(fresh):
    assert fresh.post("/speed", json={"speed": 2.0}).json()["speed"] == 2.0
    for bad in (0.0, -1.0, 11.0, "fast", None):
        r = fresh.post("/speed", json={"speed": bad})
        assert r.status_code == 422, (bad, r.text)
    assert state(fresh)["speed"] == 2.0


def test_leaving_the_domain_pauses_and_reset_recovers(fresh):
    fresh.post("/speed", json={"speed": 10.0})
    fresh.post("/disturbance", json={"target": "drone1", "force": [50, 50, 0]}).raise_for_status()
    s = wait_until(lambda: (s := state(fresh))["state"] == "out-of-domain" and s, timeout=30, what="domain exit")
    assert s["reason"] and any("left the domain" in w for w in s["warnings"])
    assert s["drone_pos"] is None
    assert fresh.get("/health").json() == {"status": "ok", "sim": "out-of-domain", "t": s["t"]}
    t = s["t"]
    time.sleep(0.2)
    assert state(fresh)["t"] == t, "a run out of its domain must stay paused"
    r = fresh.post("/resume")
    assert r.status_code == 409 and "reset" in detail(r)
    assert fresh.get("/traces", params={"signals": "x"}).status_code == 200
    s = fresh.post("/reset", json={}).json()
    assert s["state"] == "running" and s["reason"] is None and s["t"] < 1.0
    assert [d["source"] for d in state(fresh)["disturbances"]] == ["preset", "preset"]
    wait_sim(fresh, 0.5, timeout=20)


# ----- traces -----


def test_traces_json_and_csv(fresh, svc):
    assert svc.runner.trace_capacity >= 60_000  # 10 min at 100 Hz
    wait_sim(fresh, 1.0)
    d = fresh.get("/traces", params={"signals": "payload_error,ude_T_err,zeta_cmd,zeta_applied,delta"}).json()
    t = np.asarray(d["t"])
    assert len(t) >= 100 and (np.diff(t) > 0).all()
    assert np.asarray(d["payload_error"]).shape == (len(t), 3)
    assert np.asarray(d["ude_T_err"]).shape == (len(t),)
    assert np.asarray(d["zeta_cmd"]).shape == (len(t), 9) and np.asarray(d["delta"]).shape == (len(t), 12)
    since = float(t[len(t) // 2])
    d2 = fresh.get("/traces", params={"since": since}).json()
    assert set(d2) == {"t", "payload_error", "ude_T_err", "ude_perp_err"}  # the defaults
    assert min(d2["t"]) > since
    all_signals = fresh.get("/traces", params={"signals": ",".join(SIGNALS), "since": since}).json()
    assert set(all_signals) == {"t", *SIGNALS}
    csv = fresh.get("/traces", params={"signals": "payload_error,ude_T_err", "format": "csv"})
    assert csv.headers["content-type"].startswith("text/csv")
    rows = np.loadtxt(io.StringIO(csv.text), delimiter=",", skiprows=1, ndmin=2)
    assert csv.text.splitlines()[0] == "t,payload_error_0,payload_error_1,payload_error_2,ude_T_err"
    assert rows.shape[1] == 5 and (np.diff(rows[:, 0]) > 0).all()
    # a window with no rows (since in the future) is a header, not a 500 (found by the fuzz run)
    empty = fresh.get("/traces", params={"signals": "payload_error,ude_T_err", "format": "csv", "since": 1e6})
    assert empty.status_code == 200 and empty.text.strip() == "t,payload_error_0,payload_error_1,payload_error_2,ude_T_err"


def test_traces_restart_with_a_reset(fresh):
    wait_sim(fresh, 0.5)
    fresh.post("/reset", json={})
    t = np.asarray(fresh.get("/traces").json()["t"])
    assert (np.diff(t) > 0).all() and (len(t) == 0 or t[0] < 0.5)


@pytest.mark.parametrize(
    "params, code, words",
    [
        ({"signals": "payload_error,nope"}, 422, "nope"),
        ({"signals": ""}, 422, "unknown signal"),
        ({"signals": "x,,x_ref"}, 422, "unknown signal"),
        ({"format": "xml"}, 422, "format"),
        ({"since": "yesterday"}, 422, "since"),
        ({"since": "1e400"}, 422, "since"),
        ({"signals": "x" * 2000}, 422, "signals"),
    ],
)
def test_traces_bad_inputs(api, params, code, words):
    r = api.get("/traces", params=params)
    assert r.status_code == code, r.text
    assert words in detail(r), detail(r)


# ----- checkpoints -----


def test_checkpoint_list_and_swap_by_name(fresh):
    listing = fresh.get("/checkpoints").json()
    names = [c["name"] for c in listing["checkpoints"]]
    assert {FALLBACK_NAME, "authors_f32.pt", "garbage.pt"} <= set(names)
    assert listing["active"]["name"] == FALLBACK_NAME and listing["max_upload_bytes"] == MAX_CHECKPOINT_BYTES
    assert [c["description"] for c in listing["checkpoints"] if c["name"] == FALLBACK_NAME][0]
    t0 = state(fresh)["t"]
    r = fresh.post("/checkpoints/load", json={"name": "authors_f32"})  # '.pt' may be left out
    assert r.status_code == 200, r.text
    assert r.json()["active"]["name"] == "authors_f32.pt"
    s = state(fresh)
    assert s["checkpoint"]["name"] == "authors_f32.pt" and s["t"] >= t0 and s["state"] == "running"
    fresh.post("/checkpoints/load", json={"name": FALLBACK_NAME}).raise_for_status()


def _saved(obj) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


class Payload:
    """Something whose unpickling would import and run code from this module."""


def _authors_format(svc_models: Path, *, break_shape: bool = False) -> bytes:
    model, _ = load_checkpoint(svc_models / FALLBACK_NAME)
    obj = {k: getattr(model, k).state_dict() for k in ("model_u_w1", "model_u_w2", "model_W")}
    if break_shape:
        k = next(iter(obj["model_W"]))
        obj["model_W"][k] = torch.zeros(3, 3)
    return _saved(obj)


def test_checkpoint_uploads(fresh, svc):
    ours = (svc.models_dir / "authors_f32.pt").read_bytes()
    r = fresh.post("/checkpoints/load", files={"file": ("mine.pt", ours)})
    assert r.status_code == 200, r.text
    assert r.json()["active"] == {**r.json()["active"], "name": "mine.pt", "source": "upload", "format": "slungsim-ccm"}
    r = fresh.post("/checkpoints/load", files={"file": ("theirs.pth.tar", _authors_format(svc.models_dir))})
    assert r.status_code == 200, r.text
    assert r.json()["active"]["format"] == "acc2026"
    assert state(fresh)["checkpoint"]["name"] == "theirs.pth.tar"
    fresh.post("/checkpoints/load", json={"name": FALLBACK_NAME}).raise_for_status()


def _npz() -> bytes:
    buf = io.BytesIO()
    np.savez(buf, x=np.zeros(3))
    return buf.getvalue()


def _zip() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("readme.txt", "hello")
    return buf.getvalue()


def test_bad_checkpoints_leave_the_controller_untouched(fresh, svc):
    good = (svc.models_dir / FALLBACK_NAME).read_bytes()
    cases = [
        ({"json": {"name": "../x"}}, 422, "outside models/"),
        ({"json": {"name": "/etc/passwd"}}, 422, "outside models/"),
        ({"json": {"name": "..\\x.pt"}}, 422, "outside models/"),
        ({"json": {"name": "missing.pt"}}, 404, "available"),
        ({"json": {"name": "garbage.pt"}}, 422, "garbage.pt: not a checkpoint: a text file"),
        ({"json": {"name": ""}}, 422, "name"),
        ({"json": {"nam": "x"}}, 422, "name"),
        ({"content": b"{", "headers": {"content-type": "application/json"}}, 422, "json"),
        ({"files": {"file": ("evil.pt", _saved({"x": Payload()}))}}, 422, "pickled code"),
        ({"files": {"file": ("shape.pt", _authors_format(svc.models_dir, break_shape=True))}}, 422, "shape"),
        ({"files": {"file": ("junk.pt", b"\x00garbage" * 100)}}, 422, "junk.pt: not a checkpoint: unrecognised binary"),
        ({"files": {"file": ("zip.pt", b"PK\x03\x04" + b"\x00" * 100)}}, 422, "truncated or damaged zip"),
        ({"files": {"file": ("cut.pt", good[: len(good) // 2])}}, 422, "truncated"),
        ({"files": {"file": ("empty.pt", b"")}}, 422, "not a checkpoint: an empty file"),
        ({"files": {"file": ("dict.pt", _saved({"a": torch.zeros(2)}))}}, 422, "neither"),
        ({"files": {"file": ("passwd", b"root:x:0:0:root:/root:/bin/bash\n")}}, 422, "passwd: not a checkpoint: a text file"),
        ({"files": {"file": ("card.json", b'{"description": "x"}')}}, 422, "not a checkpoint: a JSON text file"),
        ({"files": {"file": ("a.npz", _npz())}}, 422, "not a checkpoint: a numpy .npz archive (arrays: x.npy)"),
        ({"files": {"file": ("a.zip", _zip())}}, 422, "not a checkpoint: a zip archive without data.pkl"),
        ({"files": {"file": ("a.png", b"\x89PNG\r\n\x1a\n" + b"\x00" * 20)}}, 422, "not a checkpoint: a PNG image"),
        ({"files": {"file": ("big.pt", b"\x00" * (MAX_CHECKPOINT_BYTES + 1))}}, 413, "limit"),
        ({"files": {"checkpoint": ("x.pt", good)}}, 422, "field 'file'"),
        ({"content": b"name=x", "headers": {"content-type": "application/x-www-form-urlencoded"}}, 415, "multipart"),
        ({"content": b"--nope", "headers": {"content-type": "multipart/form-data"}}, 400, "multipart"),
    ]
    for kwargs, code, words in cases:
        r = fresh.post("/checkpoints/load", **kwargs)
        assert r.status_code == code, (kwargs.get("json") or list(kwargs.get("files", {}).values())[0][0], r.text[:300])
        assert words.lower() in detail(r).lower(), detail(r)
        s = state(fresh)
        assert s["checkpoint"]["name"] == FALLBACK_NAME and s["state"] == "running"
