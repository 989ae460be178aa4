"""The live contraction certificate: ``sim_core.ccm.monitor.certificate`` at flown steps of the
main run, evaluated in a process of its own.

One evaluation takes about 11 ms of CPU, more than the 10 ms period of a step, so it cannot run
in the sim thread; nor well in a thread beside it: its thousands of small torch calls take and
drop the GIL, and on a loaded machine the sim thread then wakes late for its steps
(docs/benchmarks.md has the figures). So the sim thread offers every step and, about
``rate_hz`` times a wall second (every n-th step, n from the speed), hands one over: copies of
that step's x, x* and k* (the feed-forward it flew) and its trace row, held open until the
result fills in ``ccm_max_eig`` and ``ccm_energy``. The other rows keep NaN. A step offered
while the previous evaluation still runs is skipped and counted, so an overloaded machine
lowers the rate instead of queueing work. A thread of the service relays each job to the
evaluator process and writes its result.
"""

from __future__ import annotations

import collections
import json
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection

import numpy as np
import torch

from sim_core.ccm.checkpoint import checkpoint_bytes, load_checkpoint
from sim_core.ccm.model import CCMModel
from sim_core.ccm.monitor import certificate
from sim_core.params import PhysicalParams, SimParams
from sim_core.traces import Traces
from server.contract import EVALUATOR_NICE, RATE_WINDOW_S, MonitorStatus
from server.priority import freeze_startup_objects

RATE_HZ = 10.0


@dataclass(frozen=True)
class Watched:
    """A checkpoint's networks as the evaluator process loads them (``LiveMonitor.prepare``)."""

    data: bytes


@dataclass(frozen=True)
class _Job:
    run: int
    t: float
    x: np.ndarray  # (1, 18)
    x_ref: np.ndarray  # (1, 18)
    u_ref: np.ndarray  # (1, 9) the feed-forward k*(t) the step flew
    model: Watched
    ring: Traces
    row: int


def _evaluate(conn, physical: dict, f_b: float, a: float) -> None:
    """The evaluator process: ("model", bytes) and ("eval", x, x_ref, u_ref) in, one reply per
    evaluation out, until the service closes its end of the socket."""
    torch.set_num_threads(1)
    freeze_startup_objects()
    p, model, why = PhysicalParams(**physical), None, "no checkpoint loaded"
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        try:
            if msg[0] == "model":
                model = None  # a refused one evaluates nothing rather than the previous one
                model, _ = load_checkpoint(msg[1], f_b=f_b, a=a)  # float64, as certify evaluates
                continue
            if model is None:
                raise RuntimeError(why)
            cert = certificate(model, *(torch.from_numpy(v) for v in msg[1:]), p=p)
            reply = ("ok", cert.max_eig.numpy(), cert.energy.numpy(), cert.violated.numpy())
        except Exception as e:  # noqa: BLE001 - the service gets the reason; the process goes on
            reply = ("error", f"{type(e).__name__}: {str(e)[:200]}")
            if msg[0] == "model":
                why = f"the checkpoint could not be loaded: {reply[1]}"
        if msg[0] == "eval":
            conn.send(reply)


class LiveMonitor:
    """Evaluates the certificate of ``model`` under ``params``' control law (f_b, a)."""

    def __init__(self, model: CCMModel, params: SimParams, *, rate_hz: float = RATE_HZ, nice: int = EVALUATOR_NICE) -> None:
        if not 0 < rate_hz <= 100:
            raise ValueError(f"rate_hz {rate_hz} outside (0, 100]")
        if not 0 <= nice <= 19:
            raise ValueError(f"nice {nice} outside 0..19")
        self.params, self.rate_hz, self.nice = params, rate_hz, nice
        self._model = self.prepare(model)
        self._jobs: queue.Queue[_Job] = queue.Queue()
        self._idle = threading.Event()
        self._idle.set()
        self._lock = threading.Lock()  # the counts, between the relay thread and readers
        self._ring_lock: threading.Lock | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._proc = self._conn = None
        self._broken: str | None = None  # the evaluator process is gone: no more jobs
        self._run = 0
        self._every = 1
        self._reset_counts()

    def _reset_counts(self) -> None:
        self._latest: tuple[float, float | None, float | None] | None = None
        self._evaluations = self._violations = self._skipped = 0
        self._done: collections.deque[float] = collections.deque()
        self._error: str | None = self._broken

    # ----- called by the runner -----

    def start(self, ring_lock: threading.Lock) -> None:
        """Start the evaluator process and the relay thread, which fills rows under ring_lock
        (the lock the sim thread appends under)."""
        self._ring_lock = ring_lock
        # A fresh interpreter on a socket pair, not multiprocessing: its spawn re-imports the
        # caller's main script (a script without a main guard would start a second service),
        # and a fork would copy the service's threads' locks.
        ours, theirs = socket.socketpair()
        c = self.params.controller
        setup = json.dumps({"physical": self.params.physical.model_dump(), "f_b": c.f_b, "a": c.a})
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}  # the modules the service sees
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "server.sim.monitor", str(theirs.fileno()), setup],
            pass_fds=(theirs.fileno(),),
            stdin=subprocess.DEVNULL,
            env=env,
        )
        theirs.close()
        try:  # raising a child's niceness needs no privilege
            nice = min(19, os.getpriority(os.PRIO_PROCESS, 0) + self.nice)
            os.setpriority(os.PRIO_PROCESS, self._proc.pid, nice)
        except OSError:
            pass  # it exited already: the relay reports it
        self._conn = Connection(ours.detach())
        self._thread = threading.Thread(target=self._relay, name="slungsim-monitor", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._proc is not None:  # first: a relay blocked on the socket then returns
            self._proc.terminate()
            try:
                self._proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout)
        if self._thread is not None:
            self._thread.join(timeout)
        if self._conn is not None:
            self._conn.close()

    def prepare(self, model: CCMModel) -> Watched:
        """What ``use`` takes (any thread: it serialises the networks)."""
        return Watched(checkpoint_bytes(model))

    def use(self, prepared: Watched) -> None:
        """Evaluate the steps from now on with ``prepare``'s result (sim thread, with the swap)."""
        self._model = prepared

    def restart(self) -> None:
        """A new run (sim thread, at a reset): counts start over, pending results are dropped."""
        with self._lock:
            self._run += 1
            self._reset_counts()

    def offer(self, loop, rec, ring: Traces, period: float) -> None:
        """The step ``rec`` of ``loop``, just appended to ``ring`` (sim thread, under the ring's
        lock); taken when due and the evaluator is free. period: wall seconds per step."""
        self._every = max(1, math.floor(1.0 / (self.rate_hz * period) + 1e-9))
        i = loop.state.i - 1  # rec's step
        if i % self._every or self._broken:
            return
        if not self._idle.is_set():
            self._skipped += 1
            return
        self._idle.clear()
        u_ref = loop.reference.at(i)[1]
        rows = (rec.x[:1], rec.x_ref[:1], u_ref[None])
        self._jobs.put(_Job(self._run, rec.t, *(v.numpy().copy() for v in rows), self._model, ring, ring.hold()))

    @property
    def evaluations(self) -> int:
        with self._lock:
            return self._evaluations

    def status(self, now: float | None = None) -> MonitorStatus:
        now = time.perf_counter() if now is None else now
        with self._lock:
            while self._done and self._done[0] < now - RATE_WINDOW_S:
                self._done.popleft()
            d = self._done
            rate = (len(d) - 1) / (d[-1] - d[0]) if len(d) >= 2 and d[-1] > d[0] else 0.0
            t, eig, energy = self._latest or (None, None, None)
            return MonitorStatus.model_construct(
                t=t,
                ccm_max_eig=eig,
                ccm_energy=energy,
                violations=self._violations,
                evaluations=self._evaluations,
                skipped=self._skipped,
                rate_hz=rate,
                every_steps=self._every,
                error=self._error,
            )

    # ----- the relay thread -----

    def _relay(self) -> None:
        loaded: Watched | None = None
        while not self._stop.is_set():
            try:
                job = self._jobs.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                if job.model is not loaded:
                    self._conn.send(("model", job.model.data))
                    loaded = job.model
                self._conn.send(("eval", job.x, job.x_ref, job.u_ref))
                reply = self._reply()
            except (EOFError, OSError, ConnectionError) as e:
                if self._stop.is_set():  # stopping: the evaluator was ended on purpose
                    return
                reply = ("error", f"the evaluator process is gone ({type(e).__name__}); the monitor stopped")
                self._broken = reply[1]
            ok = reply[0] == "ok"
            with self._lock:  # counted before its row is filled: a settled ring has every count in
                if job.run == self._run:
                    self._error = None if ok else reply[1]
                    if ok:
                        eig, energy = float(reply[1][0]), float(reply[2][0])
                        # None, not NaN: /state is JSON
                        self._latest = (job.t, eig if math.isfinite(eig) else None, energy if math.isfinite(energy) else None)
                        self._evaluations += 1
                        self._violations += bool(reply[3][0])
                        self._done.append(time.perf_counter())
            with self._ring_lock:
                job.ring.fill(job.row, {"ccm_max_eig": reply[1], "ccm_energy": reply[2]} if ok else {})
            self._idle.set()

    def _reply(self):
        while not self._conn.poll(0.1):  # the first reply waits for the process to import torch
            if self._stop.is_set() or self._proc.poll() is not None:
                raise ConnectionError("no reply")
        return self._conn.recv()


__all__ = ["LiveMonitor", "RATE_HZ", "Watched"]

if __name__ == "__main__":  # the evaluator process: python -m server.sim.monitor FD SETUP_JSON
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C reaches the whole group: the service stops us
    _setup = json.loads(sys.argv[2])
    _evaluate(Connection(int(sys.argv[1])), _setup["physical"], _setup["f_b"], _setup["a"])
