"""The real-time runner on its own: commands between steps, consistent snapshots, accounting."""

from __future__ import annotations

import threading
import time

import pytest

from sim_core.closed_loop import ClosedLoop
from sim_core.params import preset

from server import checkpoints as ckpt
from server.contract import Conflict, LoopNotRunning
from server.sim.runner import Runner
from server.testing import wait_until


pytestmark = pytest.mark.xdist_group("server_runner")  # its module-scoped service starts once, on one worker


@pytest.fixture(scope="module")
def model_and_info():
    return ckpt.load_named(ckpt.MODELS_DIR, ckpt.FALLBACK_NAME)


@pytest.fixture
def runner(model_and_info):
    model, info = model_and_info
    r = Runner(ClosedLoop(preset("paper"), model, trajectory="hover"), checkpoint=info)
    r.start()
    yield r
    r.stop()


def test_commands_need_a_running_loop(model_and_info):
    model, info = model_and_info
    r = Runner(ClosedLoop(preset("paper"), model), checkpoint=info)
    with pytest.raises(LoopNotRunning):
        r.toggle_ude()
    r.start()
    assert r.toggle_ude() is False
    r.stop()
    with pytest.raises(LoopNotRunning):
        r.pause()
    assert r.latest.status.state == "stopped"


def test_snapshots_are_never_half_updated(runner):
    """Readers racing the sim thread always get one step's worth of consistent fields."""
    end = time.monotonic() + 1.0
    seen = 0
    while time.monotonic() < end:
        p = runner.latest
        assert p.snapshot.step == p.status.step and p.snapshot.t == p.status.t
        assert p.snapshot.ude_enabled == p.status.ude_enabled
        seen += 1
        time.sleep(0.0005)  # a reader spinning flat out would starve the sim thread of the GIL
    assert seen > 100 and runner.latest.status.step > 20


def test_a_command_error_reaches_the_caller_and_the_loop_goes_on(runner):
    def bad():
        raise ValueError("nope")

    with pytest.raises(ValueError, match="nope"):
        runner.call(bad)
    step = runner.latest.status.step
    wait_until(lambda: runner.latest.status.step > step + 5, timeout=5, what="steps after the error")


def test_commands_from_many_threads_all_apply(runner):
    flips = []

    def flip():
        for _ in range(10):
            flips.append(runner.toggle_ude())

    threads = [threading.Thread(target=flip) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(flips) == 80 and flips.count(True) == 40  # 80 flips from on: half end on, half off
    assert runner.latest.status.ude_enabled is True


@pytest.mark.realtime
def test_behind_real_time_is_counted_and_said(runner):
    runner.set_speed(10.0)  # a 1 ms period: no step is that fast
    s0 = runner.latest.status
    time.sleep(2.5)
    s = runner.latest.status
    steps = s.steps - s0.steps
    assert steps > 50
    assert s.missed_deadlines - s0.missed_deadlines >= 0.9 * steps
    assert s.rtf < 9.0 and any("behind real time" in w for w in s.warnings), s.warnings


def test_pause_and_resume(runner):
    runner.pause()
    t = runner.latest.status.t
    time.sleep(0.2)
    assert runner.latest.status.t == t and runner.latest.status.state == "paused"
    runner.resume()
    wait_until(lambda: runner.latest.status.t > t, timeout=5, what="resumed flight")


def test_a_step_that_raises_fails_the_run_until_a_reset(runner):
    loop = runner._loop
    real_step = loop.step

    def broken():
        loop.step = real_step  # once
        raise RuntimeError("singular matrix")

    runner.call(lambda: setattr(loop, "step", broken))
    wait_until(lambda: runner.latest.status.state == "failed", timeout=5, what="the failed state")
    st = runner.latest.status
    assert "singular matrix" in st.reason and any("reset to recover" in w for w in st.warnings)
    t = st.t
    time.sleep(0.2)
    assert runner.latest.status.t == t
    with pytest.raises(Conflict, match="reset"):
        runner.resume()
    runner.reset()
    assert runner.latest.status.state == "running" and runner.latest.status.reason is None
    wait_until(lambda: runner.latest.status.t > 0.1, timeout=5, what="flight after the reset")


def test_speed_bounds(runner):
    for bad in (0.0, 0.05, 11.0):
        with pytest.raises(ValueError, match="speed"):
            runner.set_speed(bad)
    assert runner.set_speed(2.0) == 2.0


def test_published_disturbances_are_copies_without_the_flown_state(runner):
    """The sim process's publisher pickles what is published while the sim thread steps: a
    turbulence field that changes its filters under it broke the pickle (dict changed size)."""
    from sim_core.disturbance import DrydenTurbulence

    api_id = runner.add_disturbance(DrydenTurbulence(mean_wind=(2.0, 0.0, 0.0), altitude_m=5.0, seed=3))
    step = runner.latest.status.step
    wait_until(lambda: runner.latest.status.step > step + 5, timeout=10, what="steps with the field")
    flown = runner.call(lambda: list(runner._loop.disturbances.items.values()))[0]
    shown = dict(runner.latest.disturbances)[api_id]
    assert shown is not flown and shown.model_dump() == flown.model_dump()  # the same fields
    assert flown._state is not None and flown._disc is not None  # the field advanced
    assert shown._state is None and shown._disc is None and shown._gen is None
    assert dict(runner.latest.disturbances)[api_id] is shown  # one copy per item, not one per publish
