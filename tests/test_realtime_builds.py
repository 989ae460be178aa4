"""The shipped service (compiled step, sim process, SCHED_FIFO where granted, the shipped default)
takes the commands that once built a compiled step in the sim process, while it flies, without
missing its deadlines: attitude-off twins (their step is built at start-up), resets to a 30 %
heavier payload and the heavy-payload scenario (the plant is the step's input).

A scenario with another preset needs a step the service has not built: it answers 202 at once,
the run pauses while the step builds, a second such request meanwhile gets 409, and the scenario
flies when the step is ready.
"""

from __future__ import annotations

import time

import httpx
import pytest

from server.testing import models_copy, wait_until
from support import shipped_service

pytestmark = [pytest.mark.slow, pytest.mark.realtime, pytest.mark.xdist_group("realtime_builds")]

ANSWER_S = 1.0  # every command answers within this, build or not
MISSED_MAX = 0.005  # of the steps flown over the commands
HEAVY = {"physical": {"m_p": 1.69}}  # 30 % over the model's 1.3 kg, as scenarios/heavy_payload.yaml
# Flight between two commands. A structural command costs the loop about 0.7 missed deadlines
# (11 of 1,603 steps over 15 commands a second apart on a quiet 2-core EPYC): the missed
# fraction is set by how often they come. Here one every 2.5 s, the churn load generator's rate.
GAP_S = 2.5


@pytest.fixture(scope="module")
def svc(tmp_path_factory):
    with shipped_service(models_copy(tmp_path_factory.mktemp("models"), default=True)) as s:
        yield s


def timed(c: httpx.Client, method: str, url: str, **kw) -> tuple[httpx.Response, float]:
    t0 = time.perf_counter()
    r = c.request(method, url, **kw)
    return r, time.perf_counter() - t0


def flying_twin(state: dict, forked: float) -> bool:
    tw = state.get("twin")
    return tw is not None and tw["errors"] is not None and state["t"] > forked + 0.05


def test_twins_plants_and_scenarios_change_without_a_missed_deadline(svc):
    with httpx.Client(base_url=svc.api_url, timeout=30.0) as c:
        time.sleep(2.0)  # past the start
        st0 = c.get("/state").json()
        assert st0["state"] == "running" and st0["checkpoint"]["name"] == "ccm_default.pt"
        answers: list[tuple[str, float]] = []
        to_twin: list[float] = []
        for _ in range(5):
            t0 = time.perf_counter()
            r, s = timed(c, "POST", "/twin", json={"variant": {"attitude": False}})
            answers.append(("twin", s))
            assert r.status_code == 200, r.text
            assert r.json()["twin"]["attitude"] is False
            forked = r.json()["twin"]["forked_at_t"]
            wait_until(lambda: flying_twin(c.get("/state").json(), forked), timeout=5, what="the twin flying")
            to_twin.append(time.perf_counter() - t0)
            time.sleep(GAP_S)
            r, s = timed(c, "POST", "/reset", json={"plant": HEAVY})
            answers.append(("reset", s))
            assert r.status_code == 200, r.text
            assert r.json()["plant"] == {"physical": {"m_p": 1.69}}
            time.sleep(GAP_S)
            r, s = timed(c, "POST", "/scenario", json={"name": "heavy_payload"})
            answers.append(("scenario", s))
            assert r.status_code == 200, r.text
            assert r.json()["scenario"]["name"] == "heavy-payload" and r.json()["plant"] == {"physical": {"m_p": 1.69}}
            time.sleep(GAP_S)
            c.delete("/twin").raise_for_status()
        st1 = c.get("/state").json()
    steps = st1["steps"] - st0["steps"]
    missed = st1["missed_deadlines"] - st0["missed_deadlines"]
    print(f"\n{steps} steps, {missed} missed; answers (s): {[(k, round(v, 3)) for k, v in answers]}; fork to flying twin (s): {[round(v, 3) for v in to_twin]}")
    assert steps > 1000
    assert missed <= MISSED_MAX * steps, f"{missed} of {steps} deadlines missed"
    assert st1["lag_resets"] == st0["lag_resets"]
    slow = [(k, v) for k, v in answers if v > ANSWER_S]
    assert not slow, f"answers over {ANSWER_S} s: {slow}"


def test_a_scenario_that_needs_a_build_is_accepted_paused_and_flown_when_ready(svc):
    doc = {"name": "other-preset", "trajectory": "hover", "preset": "acc2026-code", "seed": 0, "duration": 5}
    with httpx.Client(base_url=svc.api_url, timeout=30.0) as c:
        c.post("/reset").raise_for_status()
        r, s = timed(c, "POST", "/scenario", json=doc)
        assert r.status_code == 202, r.text
        assert s < ANSWER_S
        assert "acc2026-code" in r.json()["building"]
        st = c.get("/state").json()
        assert st["build"]["state"] == "building" and st["state"] == "paused"
        again, s2 = timed(c, "POST", "/scenario", json=doc)
        assert again.status_code == 409 and "already running" in again.json()["detail"], again.text
        assert s2 < ANSWER_S
        assert c.post("/resume").status_code == 409  # flying beside the build would miss deadlines
        wait_until(lambda: c.get("/state").json()["build"]["state"] != "building", timeout=600, what="the build", every=0.5)
        st = c.get("/state").json()
        assert st["build"]["state"] == "done", st["build"]
        assert st["preset"] == "acc2026-code" and st["scenario"]["name"] == "other-preset"
        t = st["t"]
        wait_until(lambda: c.get("/state").json()["t"] > t + 0.5, timeout=10, what="the scenario flying")
        # the same request again finds the step built: done at once
        r, s = timed(c, "POST", "/scenario", json=doc)
        assert r.status_code == 200 and s < ANSWER_S, r.text


def test_a_scenario_of_another_controller_builds_its_step_first(svc):
    """A controller of another kind flies another compiled step: the scenario waits for it, paused,
    and flies that controller from its start."""
    doc = {"name": "lqr-hover", "trajectory": "hover", "seed": 0, "duration": 5, "controller": "lqr"}
    with httpx.Client(base_url=svc.api_url, timeout=30.0) as c:
        r, s = timed(c, "POST", "/scenario", json=doc)
        assert r.status_code == 202 and s < ANSWER_S, r.text
        wait_until(lambda: c.get("/state").json()["build"]["state"] != "building", timeout=600, what="the build", every=0.5)
        st = c.get("/state").json()
        assert st["build"]["state"] == "done", st["build"]
        assert st["controller"] == "lqr" and st["scenario"]["name"] == "lqr-hover"
        t, missed = st["t"], st["missed_deadlines"]
        st = wait_until(lambda: (s := c.get("/state").json())["t"] > t + 1.0 and s, timeout=10, what="the scenario flying")
        assert st["missed_deadlines"] - missed <= 2, st
