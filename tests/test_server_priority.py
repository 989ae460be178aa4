"""The sim thread's real-time scheduling: granted where the OS allows, reported either way, and
not handed on to the threads and processes it starts."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from server import priority
from server.testing import ROOT, wait_until

FIFO_ALLOWED = hasattr(os, "sched_setscheduler") and os.geteuid() == 0 and (os.cpu_count() or 1) >= priority.MIN_CPUS


def _policy(tid: int = 0) -> int:
    return os.sched_getscheduler(tid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)


def _in_thread(fn):
    out = {}

    def run():
        try:
            out["value"] = fn()
        except BaseException as e:  # noqa: BLE001 - re-raised in the test
            out["error"] = e

    t = threading.Thread(target=run)
    t.start()
    t.join(30)
    if "error" in out:
        raise out["error"]
    return out["value"]


def test_priority_bounds_and_environment(monkeypatch):
    assert priority.check_priority(0) == 0 and priority.check_priority(99) == 99
    for bad in (-1, 100):
        with pytest.raises(ValueError, match="outside 0-99"):
            priority.check_priority(bad)
    monkeypatch.delenv(priority.ENV, raising=False)
    assert priority.default_priority() == priority.SIM_PRIORITY
    monkeypatch.setenv(priority.ENV, "0")
    assert priority.default_priority() == 0
    monkeypatch.setenv(priority.ENV, "high")
    with pytest.raises(ValueError, match=priority.ENV):
        priority.default_priority()


def test_priority_zero_leaves_the_thread_alone():
    before = _policy()
    assert _in_thread(lambda: (priority.ask_realtime(0), _policy())) == ("normal (sim priority 0)", before)


@pytest.mark.skipif(not FIFO_ALLOWED, reason="SCHED_FIFO needs root (or CAP_SYS_NICE) and two CPUs")
def test_fifo_for_the_thread_only_not_its_children():
    def fifo_then_children():
        said = priority.ask_realtime(3)
        mine = _policy()
        child = _in_thread(_policy)  # a thread this one starts
        proc = subprocess.run(
            [sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"], capture_output=True, text=True, check=True
        )
        return said, mine, child, int(proc.stdout) & ~os.SCHED_RESET_ON_FORK

    said, mine, child, proc = _in_thread(fifo_then_children)
    assert said == "SCHED_FIFO 3"
    assert mine == os.SCHED_FIFO
    assert child == os.SCHED_OTHER and proc == os.SCHED_OTHER
    assert _policy() == os.SCHED_OTHER  # the test's own thread was never touched


# The child drops root's rights once its modules are loaded (the interpreter may live where a
# plain user cannot read): no groups, uid and gid nobody, so no CAP_SYS_NICE, and an
# RLIMIT_RTPRIO of 0, so that no real-time priority is allowed either.
REFUSED = """
import os, resource, threading
from server import priority
resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
if os.geteuid() == 0:
    os.setgroups([])
    os.setgid(65534)
    os.setuid(65534)
out = {}
def run():
    out["said"] = priority.ask_realtime(3)
    out["policy"] = os.sched_getscheduler(0)
t = threading.Thread(target=run)
t.start()
t.join()
print(os.geteuid(), out["said"], out["policy"], sep="\\n")
"""


def test_fifo_refused_is_said():
    """Where SCHED_FIFO is refused (a user's process): said, and the thread left at normal priority.
    Run in a child without root's rights, so that it runs as root (CI) too."""
    r = subprocess.run(
        [sys.executable, "-c", REFUSED], capture_output=True, text=True, timeout=120, cwd="/",
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )
    assert r.returncode == 0, r.stderr
    uid, said, policy = r.stdout.splitlines()
    assert int(uid) != 0
    if (os.cpu_count() or 1) >= priority.MIN_CPUS:
        assert said == "normal (SCHED_FIFO refused: needs root or CAP_SYS_NICE)"
    else:
        assert said.startswith("normal (one CPU")
    assert int(policy) & ~os.SCHED_RESET_ON_FORK == os.SCHED_OTHER


def test_runner_reports_how_its_sim_thread_is_scheduled():
    from sim_core.assets import models_dir
    from sim_core.closed_loop import ClosedLoop
    from sim_core.params import preset

    from server import checkpoints as ckpt
    from server.sim.runner import Runner

    model, info = ckpt.load_named(models_dir(), ckpt.default_name(models_dir())[0])
    r = Runner(ClosedLoop(preset("paper"), model, trajectory="hover"), checkpoint=info, priority=2)
    r.start()
    try:
        wait_until(lambda: not r.latest.status.scheduling.endswith("(not started)"), timeout=10, what="a publish")
        said = r.latest.status.scheduling
        tid = r._thread.native_id
        if FIFO_ALLOWED:
            assert said == "SCHED_FIFO 2"
            assert _policy(tid) == os.SCHED_FIFO
        else:
            assert said.startswith("normal (")
    finally:
        r.stop()


@pytest.mark.skipif(not FIFO_ALLOWED, reason="SCHED_FIFO needs root (or CAP_SYS_NICE) and two CPUs")
def test_a_loop_that_takes_most_of_its_period_leaves_fifo():
    """An eager step at 10x speed (a 1 ms period) runs flat out: at real-time priority it would
    hold a core; it drops to normal scheduling within DUTY_CHECK_STEPS steps."""
    from sim_core.assets import models_dir
    from sim_core.closed_loop import ClosedLoop
    from sim_core.params import preset

    from server import checkpoints as ckpt
    from server.sim.runner import Runner

    model, info = ckpt.load_named(models_dir(), ckpt.default_name(models_dir())[0])
    r = Runner(ClosedLoop(preset("paper"), model, trajectory="hover"), checkpoint=info, priority=2, speed=10.0)
    r.start()
    try:
        wait_until(
            lambda: r.latest.status.scheduling.startswith("normal (steps take"), timeout=60, what="the loop leaving SCHED_FIFO"
        )
        assert r.latest.status.steps >= priority.DUTY_CHECK_STEPS
        assert _policy(r._thread.native_id) == os.SCHED_OTHER
    finally:
        r.stop()


def test_frozen_start_up_objects_leave_later_garbage_collectable():
    """After the freeze the start-up objects are out of the collector's reach, and a cycle made
    later is still collected (in a process of its own: the freeze is process-wide)."""
    code = """
import gc, sys
from server.priority import freeze_startup_objects
import fastapi, pydantic  # the start-up: modules, classes, their cycles
n = freeze_startup_objects()
assert n > 10_000 and gc.get_freeze_count() == n, n
class Node: pass
a, b = Node(), Node()
a.other, b.other = b, a
del a, b
found = gc.collect()
assert found >= 2, found
assert gc.get_freeze_count() == n
print("ok", n, found)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.startswith("ok"), r.stdout + r.stderr
