"""The live certificate monitor: the certifier's numbers at the flown steps, in /state and /traces."""

from __future__ import annotations

import io
import json
import os
import shutil
import threading

import httpx
import numpy as np
import pytest
import torch

from sim_core.ccm import DEFAULT_CHECKPOINT
from sim_core.ccm.monitor import flown_model
from sim_core.closed_loop import ClosedLoop, StepRecord
from sim_core.params import preset
from sim_core.reference import reference_feedforward
from sim_core.traces import CERTIFICATE_SIGNALS, Traces
from slungsim.cli import main as slungsim

from server import checkpoints as ckpt
from server.app import Service
from server.http.encode import TraceBodies
from server.contract import EVALUATOR_NICE
from server.sim.monitor import LiveMonitor
from server.testing import models_copy, wait_until

from support import contraction_by_autograd

PARAMS = preset("paper")
CCM = list(CERTIFICATE_SIGNALS)


def _no_nan(text: str):
    def refuse(name: str):
        raise AssertionError(f"{name} in a JSON body")

    return json.loads(text, parse_constant=refuse)


def _derived(model, d: dict, trajectory: str) -> dict:
    """The condition at the rows' x, x* and k*(t), built by autograd (support.contraction_by_autograd)."""
    k = reference_feedforward(trajectory, torch.as_tensor(d["t"]), PARAMS.physical)
    c = PARAMS.controller
    m = flown_model(model, f_b=c.f_b, a=c.a)
    return contraction_by_autograd(m, torch.as_tensor(d["x"]), torch.as_tensor(d["x_ref"]), k.double(), lam=0.5)


def test_a_held_row_is_filled_late_and_its_block_is_not_cached():
    ring = Traces(4, 1, late=CERTIFICATE_SIGNALS)
    z = torch.zeros

    def rec(t):
        return StepRecord(t, z(1, 18), z(1, 18), z(1, 9), z(1, 9), z(1, 9), z(1, 12), z(1, 3, 4), z(1, 3, 3), z(1, 3), z(1, 3, 3), z(1), z(1, 3))

    bodies = TraceBodies(rows=2)
    ring.append(rec(0.0))
    row = ring.hold()
    ring.append(rec(0.01))
    assert ring.settled == 0 == row
    first = b"".join(bodies.json(bodies.plan(ring, since=None, names=CCM, format="json"), CCM))
    assert json.loads(first)["ccm_max_eig"] == [None, None]
    ring.fill(row, {"ccm_max_eig": np.array([-0.5]), "ccm_energy": np.array([2.0])})
    assert ring.settled == 2
    again = json.loads(b"".join(bodies.json(bodies.plan(ring, since=None, names=CCM, format="json"), CCM)))
    assert again["ccm_max_eig"] == [-0.5, None] and again["ccm_energy"] == [2.0, None]
    for t in (0.02, 0.03, 0.04, 0.05):  # the ring wraps: a reused slot starts NaN, a late fill of an overwritten row is dropped
        ring.append(rec(t))
    ring.fill(row, {"ccm_max_eig": np.array([9.0]), "ccm_energy": np.array([9.0])})
    assert np.isnan(ring.arrays(signals=CCM)["ccm_max_eig"]).all()


def test_a_lost_evaluator_is_reported_and_its_row_released():
    model, _ = ckpt.load_named(ckpt.MODELS_DIR, ckpt.FALLBACK_NAME)
    loop, lock, ring = ClosedLoop(PARAMS, model, trajectory="hover"), threading.Lock(), Traces(10, 1, late=CERTIFICATE_SIGNALS)
    mon = LiveMonitor(model, PARAMS)
    mon.start(lock)
    try:
        assert os.getpriority(os.PRIO_PROCESS, mon._proc.pid) == min(19, os.getpriority(os.PRIO_PROCESS, 0) + EVALUATOR_NICE)
        mon._proc.kill()  # gone before it read anything
        mon._proc.wait()
        for _ in range(11):  # steps 0 and 10 are due
            rec = loop.step()
            with lock:
                ring.append(rec)
                mon.offer(loop, rec, ring, PARAMS.dt)
        wait_until(lambda: mon.status().error, timeout=10, what="the monitor's error")
    finally:
        mon.stop()
    st = mon.status()
    assert "evaluator process is gone" in st.error and st.evaluations == 0
    assert ring.settled == ring.count and np.isnan(ring.arrays(signals=CCM)["ccm_max_eig"]).all()


pytestmark = pytest.mark.xdist_group("server_monitor")  # its module-scoped service starts once, on one worker


@pytest.fixture(scope="module")
def svc(tmp_path_factory):
    """One service (one evaluator process) for the module, flying the shipped default."""
    models = models_copy(tmp_path_factory.mktemp("models"))
    shutil.copy(DEFAULT_CHECKPOINT, models / DEFAULT_CHECKPOINT.name)
    # at its shipped +19 the evaluator gets next to no CPU beside a second busy test worker on
    # two cores (its first evaluation then takes minutes); its niceness is checked above
    with Service(api_port=0, viser_port=0, models_dir=models, monitor_nice=0) as s:
        # the evaluator's start (a fresh interpreter importing torch) is the fixture's, not a test's
        wait_until(lambda: s.runner.latest.status.monitor.evaluations, timeout=120, what="the first evaluation")
        yield s


@pytest.fixture
def api(svc):
    with httpx.Client(base_url=svc.api_url, timeout=15.0) as c:
        yield c
        c.post("/checkpoints/load", json={"name": DEFAULT_CHECKPOINT.name}).raise_for_status()
        c.post("/resume")  # whatever a test left paused


def _settled(svc) -> None:
    """Every offered row filled, and (paused) /state republished with the last of them."""
    r = svc.runner
    wait_until(lambda: r.with_traces(lambda st: st.settled == st.count), timeout=30, what="the last evaluation")
    filled = lambda: r.with_traces(lambda st: int(np.isfinite(st.arrays(signals=["ccm_max_eig"])["ccm_max_eig"]).sum()))  # noqa: E731
    wait_until(lambda: r.latest.status.monitor.evaluations == filled(), timeout=5, what="/state to show it")


def test_live_numbers_are_the_certifiers_at_the_flown_steps_and_follow_a_swap(svc, api):
    r = svc.runner
    default, _ = ckpt.load_named(svc.models_dir, DEFAULT_CHECKPOINT.name)
    authors, _ = ckpt.load_named(svc.models_dir, ckpt.FALLBACK_NAME)
    api.post("/reset", json={"trajectory": "figure8"}).raise_for_status()
    wait_until(lambda: r.latest.status.monitor.evaluations >= 4, timeout=60, what="4 evaluations")
    r.pause()  # swapped while paused: the steps from t_swap on fly the authors' networks
    r.set_checkpoint(ckpt.read_named(svc.models_dir, ckpt.FALLBACK_NAME))
    t_swap = r.latest.status.t
    r.resume()
    wait_until(lambda: (r.latest.status.monitor.t or 0) >= t_swap + 0.3, timeout=60, what="evaluations after the swap")
    r.pause()
    _settled(svc)
    m = r.latest.status.monitor
    d = r.traces(since=None, signals=["x", "x_ref", *CCM])
    done = np.isfinite(d["ccm_max_eig"])
    steps = np.round(d["t"] / PARAMS.dt).astype(int)
    assert m.every_steps == 10 and (steps[done] % 10 == 0).all()
    assert done.sum() == m.evaluations and np.isnan(d["ccm_energy"][~done]).all()
    before, after = done & (d["t"] < t_swap), done & (d["t"] >= t_swap)
    for model, rows in ((default, before), (authors, after)):
        sub = {k: v[rows] for k, v in d.items()}
        ref = _derived(model, sub, "figure8")
        eig = ref["max_eig"].numpy()
        np.testing.assert_allclose(sub["ccm_max_eig"], eig, rtol=0, atol=1e-8 * np.abs(eig).max())
        np.testing.assert_allclose(sub["ccm_energy"], ref["energy"].numpy(), rtol=1e-8, atol=1e-15)
    # the shipped default certifies the figure-8 start; the authors' networks do not (f_b = 3)
    assert (d["ccm_max_eig"][before] < 0).all() and (d["ccm_max_eig"][after] > 0).all()
    assert m.violations == after.sum() > 0
    last = np.flatnonzero(done)[-1]
    assert (m.t, m.ccm_max_eig, m.ccm_energy) == (d["t"][last], d["ccm_max_eig"][last], d["ccm_energy"][last])


def test_the_authors_checkpoint_reports_violations_in_state(api):
    api.post("/checkpoints/load", json={"name": ckpt.FALLBACK_NAME}).raise_for_status()
    api.post("/reset", json={"trajectory": "hover"}).raise_for_status()
    s = wait_until(lambda: (s := api.get("/state").json())["monitor"]["evaluations"] >= 3 and s, timeout=60, what="3 evaluations")
    m = s["monitor"]
    assert s["checkpoint"]["name"] == ckpt.FALLBACK_NAME
    assert m["violations"] == m["evaluations"] and m["ccm_max_eig"] > 0 and m["ccm_energy"] >= 0
    assert m["every_steps"] == 10 and m["rate_hz"] > 0 and m["error"] is None


def test_traces_serve_the_certificate_in_json_and_csv(svc, api):
    api.post("/reset", json={"trajectory": "figure8"}).raise_for_status()
    wait_until(lambda: api.get("/state").json()["monitor"]["evaluations"] >= 3, timeout=60, what="3 evaluations")
    api.post("/pause").raise_for_status()
    _settled(svc)
    params = {"signals": "ccm_max_eig,ccm_energy,x"}
    d = _no_nan(api.get("/traces", params=params).text)
    eig = np.asarray(d["ccm_max_eig"], dtype=float)  # null -> nan
    done = np.isfinite(eig)
    assert len(eig) == len(d["t"]) >= 20 and 3 <= done.sum() < len(eig) and (eig[done] < 0).all()
    assert [v is None for v in d["ccm_energy"]] == list(~done)
    csv = api.get("/traces", params={**params, "format": "csv"}).text
    assert csv.splitlines()[0].startswith("t,ccm_max_eig,ccm_energy,x_0,")
    rows = np.loadtxt(io.StringIO(csv), delimiter=",", skiprows=1, ndmin=2)
    # %.10g in CSV; nan where JSON has null
    np.testing.assert_allclose(rows[:, 1], eig, rtol=1e-9)
    np.testing.assert_allclose(rows[:, 2], np.asarray(d["ccm_energy"], dtype=float), rtol=1e-9)
    twin = api.post("/twin", json={"variant": {"ude_enabled": False}})
    assert twin.status_code == 200, twin.text
    tw = _no_nan(api.get("/traces", params={"run": "twin", "signals": "ccm_max_eig"}).text)
    assert all(v is None for v in tw["ccm_max_eig"])  # the monitor watches the main run
    api.delete("/twin").raise_for_status()


def test_no_monitor_turns_it_off(tmp_path, monkeypatch):
    seen = {}
    monkeypatch.setattr("server.app.serve", lambda **kw: seen.update(kw) or 0)
    assert slungsim(["serve", "--no-monitor"]) == 0 and seen["monitor"] is False
    assert slungsim(["serve"]) == 0 and seen["monitor"] is True
    with Service(api_port=0, viser_port=0, models_dir=models_copy(tmp_path), monitor=False) as s:
        api = httpx.Client(base_url=s.api_url, timeout=15.0)
        wait_until(lambda: api.get("/state").json()["step"] >= 30, timeout=60, what="30 steps")
        assert api.get("/state").json()["monitor"] is None
        d = _no_nan(api.get("/traces", params={"signals": "ccm_max_eig,ccm_energy"}).text)
        assert len(d["t"]) >= 30 and all(v is None for v in d["ccm_max_eig"] + d["ccm_energy"])
        assert s.scene.monitor_panel.chart is None
