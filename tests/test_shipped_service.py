"""The service as ``slungsim serve`` ships it: the options its command line passes (the compiled
step, the loop in a sim process of its own, SCHED_FIFO where the OS grants it, the monitor) over
a models folder holding the shipped default checkpoint. One service for the module; each test
starts from its own fresh run.

What a request changes is checked where a user sees it: in /state, in the traces, and in the
run's recording, which the library replays headless (eagerly, in this process) to the same
states. Wall-clock figures (missed deadlines, answer times) are the realtime tests' business.
"""

from __future__ import annotations

import os

import httpx
import numpy as np
import pytest

from sim_core.recording import Recording, load_recording, replay

from server import priority
from server.checkpoints import DEFAULT_NAME, FALLBACK_NAME
from server.http.client import RemoteRunner
from server.testing import is_our_child, models_copy, wait_until
from support import shipped_service

# the shipped compiled step, built cold once on one worker: the others after it load it from the compile cache
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("compiled_shipped")]

FIFO_ALLOWED = hasattr(os, "sched_setscheduler") and os.geteuid() == 0 and (os.cpu_count() or 1) >= priority.MIN_CPUS
HEAVY = {"physical": {"m_p": 1.69}}  # heavy_payload.yaml's plant: 30 % over the model's 1.3 kg
# a compiled step and a rounding-different eager replay part by far less than this on a contracting loop
REPLAY_ATOL = 1e-6
# A request that needs a new compiled step may wait for its build: minutes on a loaded 2-core
# machine. How long it may take is the realtime tests' business; here it only must not hang.
BUILD_TIMEOUT_S = 600.0


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    return models_copy(tmp_path_factory.mktemp("models"), default=True)


@pytest.fixture(scope="module")
def shipped(models):
    with shipped_service(models) as svc:
        yield svc


@pytest.fixture
def api(shipped):
    """A client of the shipped service, on a fresh figure-8 run of the default at 1x, UDE on, no twin."""
    with httpx.Client(base_url=shipped.api_url, timeout=60.0) as c:
        c.delete("/twin").raise_for_status()
        c.post("/checkpoints/load", json={"name": DEFAULT_NAME}).raise_for_status()
        c.post("/reset", json={"trajectory": "figure8", "seed": 0, "plant": {}}, timeout=BUILD_TIMEOUT_S).raise_for_status()
        c.post("/ude/toggle", json={"enabled": True}).raise_for_status()
        c.post("/speed", json={"speed": 1.0}).raise_for_status()
        c.post("/resume")  # a fresh run flies at once; harmless when it already does
        yield c


def state(api) -> dict:
    r = api.get("/state")
    assert r.status_code == 200, r.text
    return r.json()


def run_to(api, t: float) -> dict:
    return wait_until(lambda: (s := state(api))["t"] >= t and s, timeout=240, what=f"sim time {t}", every=0.01)


def recording(api, folder) -> Recording:
    r = api.get("/recording", params={"format": "json"})
    assert r.status_code == 200, r.text
    (folder / "recording.json").write_bytes(r.content)
    return load_recording(folder / "recording.json")


def payload_error(x: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    return np.linalg.norm(x[:, :3] - x_ref[:, :3], axis=1)


def test_it_flies_as_shipped(shipped, api, tmp_path):
    s = state(api)
    assert s["state"] == "running" and s["trajectory"] == "figure8" and s["preset"] == "paper"
    assert s["checkpoint"]["name"] == DEFAULT_NAME  # the shipped default, found in the models folder
    assert not [w for w in s["warnings"] if "eager" in w], s["warnings"]  # the compiled step built
    assert isinstance(shipped.runner, RemoteRunner) and is_our_child(shipped.runner.pid)  # its own process
    if FIFO_ALLOWED:
        assert s["scheduling"] == f"SCHED_FIFO {priority.SIM_PRIORITY}", s["scheduling"]
    else:
        assert s["scheduling"].startswith("normal ("), s["scheduling"]
    assert s["monitor"] is not None
    run_to(api, s["t"] + 0.5)
    api.post("/pause").raise_for_status()
    rec = recording(api, tmp_path)
    assert rec.compiled is True  # what flew was the compiled step


def test_plant_reset_ude_disturbances_and_swap_fly_as_the_library_does(api, models, tmp_path):
    """A 30 % heavier payload by POST /reset, the UDE off then on, a push, a wind, a checkpoint swap:
    the live traces are the headless replay of the run's recording, and each change shows."""
    r = api.post("/reset", json={"plant": HEAVY, "seed": 3}, timeout=BUILD_TIMEOUT_S)
    assert r.status_code in (200, 202), r.text  # done, or accepted while a step for the plant builds
    wait_until(lambda: state(api)["plant"] == HEAVY, timeout=120, what="the heavy plant flying")
    api.post("/ude/toggle", json={"enabled": False}).raise_for_status()
    api.post("/speed", json={"speed": 4.0}).raise_for_status()
    run_to(api, 3.0)
    api.post("/ude/toggle", json={"enabled": True}).raise_for_status()
    run_to(api, 4.0)
    push = api.post("/disturbance", json={"force": [0.0, 3.0, 0.0], "target": "payload", "duration_s": 0.5})
    wind = api.post("/disturbance", json={"wind_velocity": [4.0, 0.0, 0.0], "ramp_s": 0.2})
    assert push.status_code == 200 and wind.status_code == 200, (push.text, wind.text)
    kinds = {d["kind"] for d in api.get("/disturbance").json()["active"] if d["id"]}
    assert {"force", "wind"} <= kinds, kinds
    run_to(api, 5.0)
    api.post("/checkpoints/load", json={"name": FALLBACK_NAME}).raise_for_status()
    assert state(api)["checkpoint"]["name"] == FALLBACK_NAME
    run_to(api, 6.0)
    api.post("/pause").raise_for_status()
    s = state(api)
    assert s["ude_enabled"] is True and s["plant"] == HEAVY

    live = api.get("/traces", params={"signals": "x,x_ref"}).json()
    x, x_ref = np.asarray(live["x"]), np.asarray(live["x_ref"])
    assert len(live["t"]) == s["step"] and live["t"][0] == 0.0
    rec = recording(api, tmp_path)
    assert rec.compiled is True and rec.scenario.plant.physical.m_p == HEAVY["physical"]["m_p"]
    assert [c.event.action for c in rec.commands] == ["ude", "ude", "add", "add", "checkpoint"]
    flown, _ = replay(rec, models_dir=models, compile=False)
    again = flown.to_npz_dict()["x"]
    assert again.shape == x.shape
    assert np.abs(again - x).max() < REPLAY_ATOL

    # not vacuous, and each change took effect: the same recording without it flies another run
    t = np.asarray(live["t"])
    without_plant = rec.model_copy(update={"scenario": rec.scenario.model_copy(update={"plant": None})})
    nominal = replay(without_plant, models_dir=models, compile=False)[0].to_npz_dict()["x"]
    off = t < 3.0
    # UDE off: nothing takes the extra 3.8 N of weight out, the payload sags below its reference
    assert (x[off, 2] - x_ref[off, 2])[t[off] > 1.0].mean() < (nominal[off, 2] - x_ref[off, 2])[t[off] > 1.0].mean() - 1e-3
    cuts = {}
    for cut in (1, 2, 3, 4):  # the UDE left off, no push nor wind, no wind, no swap
        cuts[cut] = replay(rec.model_copy(update={"commands": rec.commands[:cut]}), models_dir=models, compile=False)[0].to_npz_dict()["x"]
        assert np.abs(cuts[cut] - x).max() > 1e-4, cut
    # UDE on from 3 s: it takes the sag out, which the run left with the UDE off keeps
    late = (t > 3.5) & (t < 4.0)
    assert (x[late, 2] - x_ref[late, 2]).mean() > (cuts[1][late, 2] - x_ref[late, 2]).mean() + 1e-3


def test_new_params_scenario_heavy_payload(api):
    """POST /scenario heavy_payload: its plant and UDE-off start, its UDE-on event at 31.5 s, its end."""
    r = api.post("/scenario", json={"name": "heavy_payload"}, timeout=BUILD_TIMEOUT_S)
    assert r.status_code in (200, 202), r.text  # done, or accepted while a step for its plant builds
    s = wait_until(lambda: (s := state(api))["scenario"] and s, timeout=120, what="the scenario flying")
    assert s["plant"] == HEAVY and s["ude_enabled"] is False and s["scenario"]["name"] == "heavy-payload"
    api.post("/speed", json={"speed": 8.0}).raise_for_status()
    s = wait_until(lambda: (s := state(api))["scenario"]["finished"] and s, timeout=300, what="the scenario's end")
    assert s["state"] == "paused" and s["t"] == pytest.approx(63.0) and s["ude_enabled"] is True
    assert s["scenario"]["applied"] == 1 and "UDE on" in s["scenario"]["last"]
    tr = api.get("/traces", params={"signals": "x,x_ref"}).json()
    t, e = np.asarray(tr["t"]), payload_error(np.asarray(tr["x"]), np.asarray(tr["x_ref"]))
    # the steady error of the UDE off, then what the estimator takes out (figures: test_scenario.py)
    assert e[(t > 20) & (t < 31.5)].mean() > 3 * e[t > 50].mean()


def test_attitude_off_twin_flies_beside_the_run(api):
    api.post("/speed", json={"speed": 2.0}).raise_for_status()
    run_to(api, 1.0)
    r = api.post("/twin", json={"variant": {"attitude": False}}, timeout=BUILD_TIMEOUT_S)
    assert r.status_code in (200, 202), r.text
    tw = wait_until(lambda: (s := state(api))["twin"] and s["twin"]["alive"] and s["t"] > s["twin"]["forked_at_t"] + 1.0 and s["twin"],
                    timeout=120, what="the twin flying 1 s")
    assert tw["variant"] == {"attitude": False} and tw["attitude"] is False
    api.post("/pause").raise_for_status()
    sig = "zeta_cmd,zeta_applied,x"
    twin = api.get("/traces", params={"run": "twin", "signals": sig}).json()
    main = api.get("/traces", params={"signals": sig, "since": twin["t"][0] - 1e-9}).json()
    n = min(len(twin["t"]), len(main["t"]))
    assert n > 50 and twin["t"][:n] == main["t"][:n]
    # without the attitude loop the commanded force is the applied one; the main run's lags behind it
    assert np.array_equal(np.asarray(twin["zeta_cmd"]), np.asarray(twin["zeta_applied"]))
    assert np.abs(np.asarray(main["zeta_cmd"]) - np.asarray(main["zeta_applied"])).max() > 1e-3
    assert twin["x"][0] == main["x"][0]  # forked from the main run's state
    assert api.delete("/twin").json() == {"ended": True}
