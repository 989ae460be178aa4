"""Monte-Carlo campaigns on the live service: POST, progress, results, cancel, the bounds and the
refusals, the worker's lifecycle and the scene's campaign panel."""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import httpx
import numpy as np
import pyarrow.parquet as pq
import pytest
from support import gui, listen

from sim_core.campaign import run_campaign, spec

from server.app import Service
from server.campaigns.jobs import LIMITS, CampaignRequest, Campaigns
from server.testing import is_our_child, models_copy, wait_until

TINY = {"scenarios": 8, "duration": 0.5, "seed": 5, "arms": [{"name": "UDE on", "ude": True}, {"name": "UDE off", "ude": False}]}
LONG = {**TINY, "duration": 30.0}  # flies for a while: something to cancel
DONE_TIMEOUT_S = 300.0


pytestmark = pytest.mark.xdist_group("server_campaigns")  # its module-scoped service starts once, on one worker


@pytest.fixture(scope="module")
def svc(tmp_path_factory):
    with Service(api_port=0, viser_port=0, models_dir=models_copy(tmp_path_factory.mktemp("models"))) as s:
        # At niceness 19 beside the other test worker the campaign worker gets a few per cent of
        # a core (minutes to import torch); the niceness itself is tested on a Campaigns of its own.
        s.campaigns.limits = LIMITS.model_copy(update={"worker_nice": 0})
        s.runner.pause()  # nothing here needs the run flying: leave the core to the worker
        yield s


@pytest.fixture
def api(svc):
    with httpx.Client(base_url=svc.api_url, timeout=20.0) as c:
        yield c
    for job in svc.campaigns.jobs():  # each test starts with none
        svc.campaigns.delete(job.id)


def niceness(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])


def wait_state(api, loc: str, states: tuple[str, ...], timeout: float = DONE_TIMEOUT_S) -> dict:
    return wait_until(lambda: (s := api.get(loc).json())["state"] in states and s, timeout=timeout, what=f"state in {states}", every=0.25)


# ----- refusals -----


@pytest.mark.parametrize(
    "change, loc",
    [
        ({"scenarios": 0}, ["body", "scenarios"]),
        ({"scenarios": LIMITS.scenarios + 1}, ["body", "scenarios"]),
        ({"scenarios": "8"}, ["body", "scenarios"]),  # strict: a string is not a number
        ({"duration": LIMITS.duration_s + 1}, ["body", "duration"]),
        ({"initial_error": {"scale": -1}}, ["body", "initial_error", "scale"]),
        ({"arms": [{"name": "a", "foo": 1}]}, ["body", "arms", 0, "foo"]),
        ({"arms": [{"name": f"a{k}"} for k in range(LIMITS.arms + 1)]}, ["body", "arms"]),
        ({"arms": [{"name": "a", "checkpoint": "no_such_net"}]}, ["body", "arms", 0, "checkpoint"]),
        ({"checkpoint": "../models/acc2026_authors.pt"}, ["body", "checkpoint"]),
        ({"checkpoint": "ccm_default.pt"}, ["body", "checkpoint"]),  # shipped, but not in this service's folder
        ({"noise": {"kind": "uniform", "scale": [0.5, 0.1]}}, ["body", "noise", "scale"]),
        ({"scenarios": LIMITS.scenarios, "duration": LIMITS.duration_s}, ["body"]),  # the work bound
    ],
)
def test_bad_documents_are_422_naming_the_field(api, change, loc):
    r = api.post("/campaigns", json={**TINY, **change})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert any(d["loc"] == loc for d in detail), detail
    if loc == ["body"]:
        assert "scenarios x arms x steps" in json.dumps(detail)
    assert api.get("/campaigns").json()["campaigns"] == []  # nothing started


def test_other_refusals(api):
    assert api.post("/campaigns", content=b"scenarios: 8", headers={"content-type": "application/yaml"}).status_code == 415
    assert api.post("/campaigns", content=b"{not json", headers={"content-type": "application/json"}).status_code == 422
    assert api.post("/campaigns", content=b"x" * (70 * 1024), headers={"content-type": "application/json"}).status_code == 413
    for method, path in [("GET", "/campaigns/0123456789ab"), ("GET", "/campaigns/0123456789ab/results"), ("DELETE", "/campaigns/0123456789ab")]:
        r = api.request(method, path)
        assert r.status_code == 404 and "no campaign" in r.json()["detail"], (method, path, r.text)
    assert api.get("/campaigns/not-an-id").status_code == 422
    assert api.get("/campaigns").json()["limits"]["scenarios"] == LIMITS.scenarios


def test_the_service_bounds_appear_in_the_schema(api):
    schema = api.get("/openapi.json").json()["paths"]["/campaigns"]["post"]["requestBody"]["content"]["application/json"]["schema"]
    assert schema["properties"]["scenarios"]["maximum"] == LIMITS.scenarios
    assert schema["properties"]["duration"]["maximum"] == LIMITS.duration_s
    assert "$ref" not in json.dumps(schema)  # self-contained


# ----- one at a time, cancelling -----


def test_second_post_is_409_and_delete_reaps_the_worker(svc, api):
    r = api.post("/campaigns", json=LONG)
    assert r.status_code == 202, r.text
    loc = r.headers["location"]
    job_id = r.json()["id"]
    assert loc == f"/campaigns/{job_id}" and r.json()["state"] in ("queued", "running")
    job = svc.campaigns.get(job_id)
    assert is_our_child(job.pid) and job.folder.is_dir()
    second = api.post("/campaigns", json=TINY)
    assert second.status_code == 409 and job_id in second.json()["detail"]
    assert api.get(loc + "/results").status_code == 409
    r = api.delete(loc)
    assert r.status_code == 200 and r.json()["state"] == "cancelled"
    assert not is_our_child(job.pid), "the worker is still there (or a zombie)"
    assert not job.folder.exists()
    assert api.get(loc).status_code == 404
    assert api.post("/campaigns", json=TINY).status_code == 202  # free again


def test_close_stops_the_worker_and_removes_the_folders(tmp_path):
    jobs = Campaigns(models_copy(tmp_path / "models"))
    job = jobs.submit(CampaignRequest.model_validate(LONG))
    assert is_our_child(job.pid)
    assert niceness(job.pid) == min(19, os.getpriority(os.PRIO_PROCESS, 0) + LIMITS.worker_nice)
    jobs.close()
    assert not is_our_child(job.pid) and not job.folder.exists()
    with pytest.raises(RuntimeError, match="stopping"):
        jobs.submit(CampaignRequest.model_validate(TINY))


# ----- flying one -----


@pytest.mark.slow
def test_a_campaign_flies_to_done_and_serves_its_table(svc, api):
    r = api.post("/campaigns", json=TINY)
    assert r.status_code == 202, r.text
    loc, pid = r.headers["location"], svc.campaigns.get(r.json()["id"]).pid
    assert niceness(pid) == min(19, os.getpriority(os.PRIO_PROCESS, 0) + svc.campaigns.limits.worker_nice)
    seen = []
    st = wait_until(
        lambda: seen.append(s := api.get(loc).json()) or (s["state"] not in ("queued", "running") and s),
        timeout=DONE_TIMEOUT_S, what="the campaign to end", every=0.25,
    )
    assert st["state"] == "done", st
    fractions = [s["progress"]["fraction"] for s in seen]
    assert fractions == sorted(fractions) and st["progress"] == {"done": 16, "total": 16, "fraction": 1.0}
    arms = st["summary"]["arms"]
    assert set(arms) == {"UDE on", "UDE off"}
    for a in arms.values():
        assert a["scenarios"] == 8 and 0.0 <= a["inside_bound_fraction"] <= 1.0
    wait_until(lambda: not is_our_child(pid), timeout=60, what="the finished worker to be reaped")

    table = pq.read_table(io.BytesIO((res := api.get(st["results"])).content)).to_pydict()
    assert res.headers["content-type"] == "application/vnd.apache.parquet"
    assert len(table["scenario"]) == 16 and set(table["arm"]) == {"UDE on", "UDE off"}
    rows = api.get(st["results"], params={"format": "json"}).json()
    assert [r["final_error_m"] for r in rows] == [None if math.isnan(v) else v for v in table["final_error_m"]]
    # the worker flew what the library flies for the same document
    local = run_campaign(spec.parse(TINY, models_dir=svc.models_dir), models_dir=svc.models_dir, figure=False)["rows"]
    np.testing.assert_array_equal(local["max_error_m"], table["max_error_m"])
    assert list(local["inside_bound"]) == table["inside_bound"]


@pytest.mark.slow
def test_delete_cancels_a_running_campaign(svc, api):
    r = api.post("/campaigns", json=LONG)
    loc, job = r.headers["location"], svc.campaigns.get(r.json()["id"])
    wait_state(api, loc, ("running",))  # the worker has read the document: it is flying
    assert api.delete(loc).json()["state"] == "cancelled"
    assert not is_our_child(job.pid) and not job.folder.exists()


# ----- the scene's panel -----


@pytest.mark.slow
def test_panel_starts_a_campaign_and_draws_its_bands(svc, api):
    msgs = listen(svc, 1.0)[0]
    uuid = {label: gui(msgs, kind, label)["uuid"] for kind, label in [
        ("GuiNumberMessage", "Scenarios"), ("GuiNumberMessage", "Duration [s]"), ("GuiButtonMessage", "Start campaign")]}
    listen(svc, 0.3, send=[
        {"type": "GuiUpdateMessage", "uuid": uuid["Scenarios"], "updates": {"value": 8}},
        {"type": "GuiUpdateMessage", "uuid": uuid["Duration [s]"], "updates": {"value": 1.0}},
    ])
    listen(svc, 0.3, send=[{"type": "GuiUpdateMessage", "uuid": uuid["Start campaign"], "updates": {"value": True}}])
    job = wait_until(svc.campaigns.latest, timeout=10, what="a campaign from the panel")
    assert job.campaign.scenarios == 8 and job.campaign.duration == 1.0 and [a.name for a in job.campaign.arms] == ["UDE on", "UDE off"]
    wait_until(lambda: job.state not in ("queued", "running"), timeout=DONE_TIMEOUT_S, what="the panel's campaign to end")
    assert job.state == "done", job.error

    def drawn():
        """A fresh client's view of the panel: (its messages, the bands chart) once it is there."""
        msgs = listen(svc, 1.0)[0]
        removed = {m["uuid"] for _, m in msgs if m["type"] == "GuiRemoveMessage"}
        charts = [m for _, m in msgs if m["type"] == "GuiUplotMessage" and "bound" in (m["props"].get("title") or "") and m["uuid"] not in removed]
        assert len(charts) <= 1, charts
        return charts and (msgs, charts[0])

    msgs, chart = wait_until(drawn, timeout=30, what="the bands chart", every=0.0)
    labels = [s["label"] for s in chart["props"]["series"]]
    assert {"UDE on p50", "UDE off p95", "UDE on bound", "UDE off max"} <= set(labels)
    data = chart["props"]["data"]
    assert len(data) == len(labels) and all(len(d) == len(data[0]) for d in data)
    # the chart draws the campaign's files: its bands, and the paper's bound (written out here) for
    # each arm's largest initial error with the bound's numbers from the summary
    import pyarrow.parquet as pq

    bands = pq.read_table(job.folder / "bands.parquet").to_pydict()
    e0 = pq.read_table(job.table_path(), columns=["arm", "e0_norm"]).to_pydict()
    for arm in ("UDE on", "UDE off"):
        rows = [i for i, a in enumerate(bands["arm"]) if a == arm]
        t = np.asarray(bands["t"])[rows]
        np.testing.assert_allclose(np.asarray(data[0], dtype=float), t)
        b = job.summary["bound"][arm]
        e_max = max(e for a, e in zip(e0["arm"], e0["e0_norm"]) if a == arm)
        decay = np.exp(-b["lam"] * t)
        want = np.sqrt(b["w_ub"] / b["w_lb"]) * (e_max * decay + b["d_bar"] * (1 - decay) / b["lam"])
        np.testing.assert_allclose(np.asarray(data[labels.index(f"{arm} bound")], dtype=float), want, rtol=1e-6)  # float32 on the wire
        p50 = np.asarray(bands["p50"], dtype=float)[rows]
        drawn = np.asarray(data[labels.index(f"{arm} p50")], dtype=float)
        ok = np.isfinite(p50) & (p50 > 0)
        assert ok.sum() > len(t) // 2
        np.testing.assert_allclose(drawn[ok], p50[ok], rtol=1e-6)
    texts = [m["props"].get("_markdown", "") for _, m in msgs if m["type"] == "GuiMarkdownMessage"]
    texts += [m["updates"]["_markdown"] for _, m in msgs if m["type"] == "GuiUpdateMessage" and "_markdown" in m["updates"]]
    assert any(f"campaign `{job.id}`" in t and "inside the bound" in t for t in texts), texts


def test_the_panel_says_no_bound_applies_to_an_arm_that_is_not_certified(tmp_path):
    from server.campaigns.jobs import Job
    from server.scene.campaign_panel import status_markdown

    doc = {"scenarios": 2, "duration": 1.0, "arms": [{"name": "ccm"}, {"name": "lqr", "controller": "lqr"}]}
    job = Job(id="c1", campaign=CampaignRequest.model_validate(doc), folder=tmp_path, steps_per_flight=100, state="done")
    arm = {"final_error_m": {"p50": 0.002, "p95": 0.004, "max": 0.005}, "left_domain": 0}
    job.summary = {"arms": {"ccm": {**arm, "inside_bound_fraction": 1.0}, "lqr": {**arm, "inside_bound_fraction": None}}}
    text = status_markdown(job)
    assert "**ccm**: 100.0 % inside the bound" in text
    assert "**lqr**: no bound applies" in text
