"""The A/B twin over the REST API: forking, lockstep, refusals, and what a twin shows."""

from __future__ import annotations

import json
import time

import httpx
import numpy as np
import pytest

from server.app import Service
from server.checkpoints import DEFAULT_NAME, FALLBACK_NAME
from server.testing import models_copy, wait_until


pytestmark = pytest.mark.xdist_group("server_twin")  # its module-scoped service starts once, on one worker


@pytest.fixture(scope="module")
def svc(tmp_path_factory):
    models = models_copy(tmp_path_factory.mktemp("models"))
    (models / "garbage.pt").write_bytes(b"not a checkpoint at all")
    with Service(api_port=0, viser_port=0, models_dir=models) as s:
        yield s


@pytest.fixture
def api(svc):
    with httpx.Client(base_url=svc.api_url, timeout=30.0) as c:
        c.delete("/twin").raise_for_status()
        c.post("/reset", json={"trajectory": "figure8", "seed": 0}).raise_for_status()
        c.post("/ude/toggle", json={"enabled": True}).raise_for_status()
        yield c
        c.delete("/twin")
        c.post("/speed", json={"speed": 1.0})
        c.post("/reset", json={})


def state(api) -> dict:
    r = api.get("/state")
    assert r.status_code == 200, r.text
    return r.json()


@pytest.mark.parametrize(
    ("body", "status", "words"),
    [
        ({}, 422, "variant"),
        ({"variant": {}}, 422, "empty variant"),
        ({"variant": {"ude_enabled": False, "gain": 2}}, 422, "gain"),
        ({"variant": {"ude_enabled": None}}, 422, "null"),
        ({"variant": {"ude_enabled": 0}}, 422, "boolean"),
        ({"variant": {"checkpoint": "no_such_model"}}, 404, "no checkpoint 'no_such_model.pt'"),
        ({"variant": {"checkpoint": "../ccm_default"}}, 422, "outside models/"),
        ({"variant": {"checkpoint": "garbage"}}, 422, "garbage.pt"),
        ({"variant": {"controller": "pid"}}, 422, "controller"),
        ({"variant": {"controller": "lqr", "checkpoint": FALLBACK_NAME}}, 422, "N-CCM"),
    ],
)
def test_bad_variants_are_refused_and_change_nothing(api, body, status, words):
    api.post("/twin", json={"variant": {"ude_enabled": False}}).raise_for_status()
    before = state(api)
    r = api.post("/twin", json=body)
    assert r.status_code == status, r.text
    assert words in json.dumps(r.json()["detail"]), r.text
    after = state(api)
    # the twin that flew before still flies, unchanged; the main run is untouched
    assert after["twin"]["variant"] == {"ude_enabled": False} and after["twin"]["forked_at_t"] == before["twin"]["forked_at_t"]
    assert after["state"] == "running"
    wait_until(lambda: state(api)["t"] > before["t"], timeout=30, what="the main run flying on")
    assert after["checkpoint"] == before["checkpoint"] and after["ude_enabled"] is True


def test_fork_state_traces_and_end(api):
    assert state(api)["twin"] is None
    assert api.get("/twin").status_code == 404
    assert api.get("/traces", params={"run": "twin"}).status_code == 404
    r = api.post("/twin", json={"variant": {"ude_enabled": False}})
    assert r.status_code == 200, r.text
    twin = r.json()["twin"]
    assert twin["variant"] == {"ude_enabled": False} and twin["ude_enabled"] is False and twin["attitude"] is True
    assert twin["checkpoint"]["name"] == FALLBACK_NAME
    wait_until(lambda: state(api)["t"] > twin["forked_at_t"] + 1.0, timeout=30, what="1 s of lockstep")
    s = state(api)
    assert s["twin"]["alive"] and len(s["twin"]["drone_pos"]) == 3
    got = api.get("/twin").json()  # what /state shows under twin, a publish or two later
    assert {k: got[k] for k in twin} == twin and got["alive"] and len(got["x"]) == 18
    tr = api.get("/traces", params={"run": "twin", "signals": "x,payload_error"}).json()
    main = api.get("/traces", params={"signals": "x,x_ref", "since": twin["forked_at_t"] - 1e-9}).json()
    assert tr["t"][0] == pytest.approx(twin["forked_at_t"]) and len(tr["x"][0]) == 18
    n = min(len(tr["t"]), len(main["t"]))
    assert tr["t"][:n] == main["t"][:n], "the twin's rows are not at the main run's times"
    assert tr["x"][0] == main["x"][0], "the fork did not copy the state"
    # the twin flies the main run's reference: its error is its own payload against the main run's x_ref
    x_twin, x_ref = np.asarray(tr["x"][:n]), np.asarray(main["x_ref"][:n])
    np.testing.assert_allclose(np.asarray(tr["payload_error"][:n]), x_twin[:, :3] - x_ref[:, :3], rtol=0, atol=1e-12)
    # UDE off in the twin only: the two runs part (the UDE acts from the fork's first step on)
    assert np.abs(x_twin[-1] - np.asarray(main["x"][n - 1])).max() > 1e-9
    csv = api.get("/traces", params={"run": "twin", "format": "csv"})
    assert csv.status_code == 200 and csv.text.startswith("t,payload_error_0")
    assert api.delete("/twin").json() == {"ended": True}
    assert api.delete("/twin").json() == {"ended": False}
    assert api.get("/twin").status_code == 404
    assert state(api)["twin"] is None and api.get("/traces", params={"run": "twin"}).status_code == 404


def test_second_fork_replaces_first_and_reset_pause_speed_act_on_both(api):
    api.post("/twin", json={"variant": {"ude_enabled": False}}).raise_for_status()
    r = api.post("/twin", json={"variant": {"attitude": False, "checkpoint": FALLBACK_NAME}})
    assert r.status_code == 200, r.text
    assert r.json()["twin"]["variant"] == {"attitude": False, "checkpoint": FALLBACK_NAME}
    forked_at = r.json()["twin"]["forked_at_t"]
    # the twin must have a recorded step before the pause, or its traces are empty
    wait_until(lambda: state(api)["t"] >= forked_at + 0.05, timeout=30, what="the twin flying")
    api.post("/pause").raise_for_status()
    a = state(api)
    time.sleep(0.3)  # 30 steps at speed 1 had it flown on
    b = state(api)
    assert b["t"] == a["t"] and b["x"] == a["x"] and b["twin"]["x"] == a["twin"]["x"], "paused, yet a run moved"
    tw = api.get("/traces", params={"run": "twin", "signals": "x"}).json()
    assert tw["t"][-1] == pytest.approx(a["t"] - 0.01), "the twin is not at the main run's time when paused"
    api.post("/resume").raise_for_status()
    api.post("/reset", json={}).raise_for_status()
    s = state(api)
    assert s["twin"]["forked_at_t"] == 0.0 and s["twin"]["variant"] == {"attitude": False, "checkpoint": FALLBACK_NAME}
    api.post("/speed", json={"speed": 2.0}).raise_for_status()
    wait_until(lambda: state(api)["t"] > 0.5, timeout=30, what="the reset run flying")
    tw = api.get("/traces", params={"run": "twin", "signals": "x"}).json()
    assert tw["t"][0] == 0.0, "the twin's traces did not restart with the reset"
    main = api.get("/traces", params={"signals": "x"}).json()
    assert tw["x"][0] == main["x"][0]


# ----- the compiled service, driven faster than real time -----


@pytest.fixture(scope="module")
def fast(tmp_path_factory):
    models = models_copy(tmp_path_factory.mktemp("models_fast"), default=True)  # the shipped default controller
    with Service(api_port=0, viser_port=0, models_dir=models, checkpoint=DEFAULT_NAME, compile=True) as s:
        with httpx.Client(base_url=s.api_url, timeout=30.0) as c:
            yield c


def run_to(api, t: float) -> dict:
    return wait_until(lambda: (s := state(api))["t"] >= t and s, timeout=120, what=f"sim time {t}", every=0.01)


@pytest.mark.slow
@pytest.mark.xdist_group("compiled_shipped")  # the shipped compiled step: built once, on one worker
def test_unchanged_twin_stays_bitwise_equal_for_60_s(fast):
    fast.post("/reset", json={"trajectory": "figure8", "seed": 0}).raise_for_status()
    fast.post("/ude/toggle", json={"enabled": True}).raise_for_status()
    fast.post("/speed", json={"speed": 10.0}).raise_for_status()
    run_to(fast, 1.0)
    fork = fast.post("/twin", json={"variant": {"ude_enabled": True}}).json()["twin"]
    # a push and a wind while both fly: the same items act on both, drag from each one's velocity
    fast.post("/disturbance", json={"force": [1.0, 0.0, 0.0], "target": "drone2", "duration_s": 2.0})
    fast.post("/disturbance", json={"wind_velocity": [4.0, -2.0, 0.0], "duration_s": 5.0, "ramp_s": 1.0})
    run_to(fast, fork["forked_at_t"] + 60.0)
    fast.post("/pause").raise_for_status()
    sig = "x,attitude,ude_T_hat,zeta_applied,delta"
    main = fast.get("/traces", params={"signals": sig, "since": fork["forked_at_t"] - 1e-9}).json()
    twin = fast.get("/traces", params={"signals": sig, "run": "twin"}).json()
    assert main["t"] == twin["t"] and main["t"][-1] >= fork["forked_at_t"] + 59.99
    for k in sig.split(","):
        a, b = np.asarray(main[k]), np.asarray(twin[k])
        assert a.shape == b.shape and np.array_equal(a, b), f"{k} diverged by {np.abs(a - b).max()}"
    s = state(fast)
    assert s["x"] == s["twin"]["x"]
    fast.delete("/twin")
    fast.post("/resume")


@pytest.mark.slow
@pytest.mark.xdist_group("compiled_shipped")
def test_paper_effect_live_ude_off_twin_drifts(fast):
    """The paper preset's figure-8 under its constant disturbance, the shipped default controller:
    the UDE holds the payload on the path, a twin forked with it off drifts away. (With the
    authors' checkpoint the main run is at ~6 cm at t = 40 s, not under 1 cm.)"""
    fast.post("/reset", json={"trajectory": "figure8", "seed": 0}).raise_for_status()
    fast.post("/ude/toggle", json={"enabled": True}).raise_for_status()
    fast.post("/speed", json={"speed": 10.0}).raise_for_status()
    run_to(fast, 10.0)
    fast.post("/pause").raise_for_status()  # forked while paused: at the state's time, however long the request takes
    t_fork = state(fast)["t"]
    fork = fast.post("/twin", json={"variant": {"ude_enabled": False}}).json()["twin"]
    assert fork["forked_at_t"] == t_fork
    fast.post("/resume").raise_for_status()
    run_to(fast, fork["forked_at_t"] + 30.0)
    fast.post("/pause").raise_for_status()
    s = state(fast)
    e_main = float(np.linalg.norm(s["errors"]["payload_error"]))
    e_twin = float(np.linalg.norm(s["twin"]["errors"]["payload_error"]))
    print(f"fork at t = {fork['forked_at_t']:.2f} s; at t = {s['t']:.2f} s: main |e| = {e_main * 100:.2f} cm, twin (UDE off) {e_twin * 100:.2f} cm")
    assert e_main < 0.01 and e_twin > 0.10
    fast.delete("/twin")
    fast.post("/speed", json={"speed": 1.0})
    fast.post("/resume")


@pytest.mark.parametrize("kind", ["lqr", "geometric"])
def test_a_baseline_twin_flies_beside_the_n_ccm(api, kind):
    """A twin flying a baseline: /state names its controller, it holds the figure-8 as the main
    run does (both within 0.2 m here), and its payload parts from the main run's."""
    r = api.post("/twin", json={"variant": {"controller": kind}})
    assert r.status_code == 200, r.text
    tw = r.json()["twin"]
    assert tw["controller"] == kind and tw["variant"] == {"controller": kind}
    forked = tw["forked_at_t"]
    wait_until(lambda: state(api)["t"] > forked + 3.0, timeout=30, what="3 s of lockstep")
    s = state(api)
    assert s["twin"]["controller"] == kind and s["twin"]["alive"]
    main_err = np.linalg.norm(np.subtract(s["payload_pos"], s["payload_ref"]))
    twin_err = np.linalg.norm(np.subtract(s["twin"]["payload_pos"], s["payload_ref"]))
    assert main_err < 0.2 and twin_err < 0.2, (main_err, twin_err)
    assert np.linalg.norm(np.subtract(s["twin"]["payload_pos"], s["payload_pos"])) > 1e-4
