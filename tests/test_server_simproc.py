"""The sim process: the service's copy of the rings, and a runner that steps in another process."""

from __future__ import annotations

import os

import httpx
import numpy as np
import pytest
import torch

from sim_core.closed_loop import StepRecord
from sim_core.traces import CERTIFICATE_SIGNALS, Traces

from server.app import Service
from server.rings import apply_part, ring_update
from server.testing import models_copy, wait_until


def _rec(t: float) -> StepRecord:
    g = torch.Generator().manual_seed(int(t * 100))

    def r(*shape):
        return torch.rand(*shape, generator=g, dtype=torch.float64)

    return StepRecord(t, r(1, 18), r(1, 18), r(1, 9), r(1, 9), r(1, 9), r(1, 12), r(1, 3, 4), r(1, 3, 3), r(1, 3), r(1, 3, 3), r(1), r(1, 3))


def _same(a: Traces, b: Traces) -> None:
    assert (a.count, a.settled) == (b.count, b.settled)
    x, y = a.arrays(), b.arrays()
    assert x.keys() == y.keys()
    for k in x:
        np.testing.assert_array_equal(x[k], y[k], err_msg=k)  # NaN where NaN: the late ones not in yet


def test_the_copy_of_a_ring_follows_appends_late_fills_and_wraps():
    src = Traces(8, 1, late=CERTIFICATE_SIGNALS)
    cur, copy = None, None
    held: list[int] = []
    for k in range(23):  # wraps the 8 rows twice
        src.append(_rec(0.01 * k))
        if k % 3 == 0:
            held.append(src.hold())
        if k % 5 == 4:  # the oldest held row gets its values, a few appends late
            row = held.pop(0)
            src.fill(row, {"ccm_max_eig": np.array([-0.1 * k]), "ccm_energy": np.array([float(k)])})
        if k % 2:  # a publish every other append: some messages carry two rows
            part, cur = ring_update(src, cur)
            copy = apply_part(copy, part)
            _same(src, copy[1])
    for row in held:
        src.fill(row, {"ccm_max_eig": np.array([1.0]), "ccm_energy": np.array([2.0])})
    part, cur = ring_update(src, cur)
    copy = apply_part(copy, part)
    _same(src, copy[1])
    assert np.isfinite(copy[1].arrays(signals=["ccm_max_eig"])["ccm_max_eig"]).any()
    # a new ring (a reset) replaces the copy
    fresh = Traces(8, 1, late=CERTIFICATE_SIGNALS)
    fresh.append(_rec(0.0))
    part, cur = ring_update(fresh, cur)
    again = apply_part(copy, part)
    assert again[1] is not copy[1]
    _same(fresh, again[1])


pytestmark = pytest.mark.xdist_group("server_simproc")  # its module-scoped service starts once, on one worker


@pytest.fixture(scope="module")
def svc(tmp_path_factory):
    with Service(api_port=0, viser_port=0, models_dir=models_copy(tmp_path_factory.mktemp("models")), monitor=False) as s:
        yield s


def test_the_loop_steps_in_a_process_of_its_own_and_commands_show_at_once(svc):
    pid = svc.runner.pid
    assert pid is not None and pid != os.getpid() and os.path.exists(f"/proc/{pid}")
    with httpx.Client(base_url=svc.api_url, timeout=30.0) as c:
        wait_until(lambda: c.get("/state").json()["t"] > 0.3, timeout=60, what="0.3 s of sim time")
        for enabled in (False, True):
            assert c.post("/ude/toggle", json={"enabled": enabled}).json()["ude_enabled"] is enabled
            assert c.get("/state").json()["ude_enabled"] is enabled  # the next read shows it
        assert c.post("/pause").json()["state"] == "paused"
        st = c.get("/state").json()
        tr = c.get("/traces", params={"signals": "x"}).json()
        # the copy holds every step up to the one the state shows, in order (a row's t is its step's start)
        assert len(tr["t"]) == st["step"] and tr["t"][-1] == pytest.approx(st["t"] - 0.01)
        assert np.all(np.diff(tr["t"]) > 0)
        c.post("/resume").raise_for_status()


def test_a_lost_sim_process_is_reported_not_hung(tmp_path):
    with Service(api_port=0, viser_port=0, models_dir=models_copy(tmp_path), monitor=False) as s:
        with httpx.Client(base_url=s.api_url, timeout=30.0) as c:
            os.kill(s.runner.pid, 9)
            wait_until(lambda: c.get("/state").json()["state"] == "stopped", timeout=30, what="the stopped state")
            r = c.post("/pause", timeout=15.0)  # a request left waiting on the lost process fails here, by timeout
            assert r.status_code == 503 and "sim process" in r.json()["detail"], r.text
            assert c.get("/traces").status_code == 200  # what was flown is still served
