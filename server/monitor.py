"""The live contraction certificate: ``sim_core.ccm.monitor.certificate`` at flown steps of the
main run, evaluated in a thread of its own.

One evaluation takes about 11 ms of CPU, more than the 10 ms period of a step, so it runs beside
the sim thread rather than in it. The sim thread offers every step; about ``rate_hz`` times a
wall second (every n-th step, n from the speed) it hands one over: copies of that step's x, x*
and k* (the feed-forward it flew) and its trace row, held open until the worker fills in
``ccm_max_eig`` and ``ccm_energy``. The other rows keep NaN. A step offered while the previous
evaluation still runs is skipped and counted, so an overloaded machine lowers the rate instead
of queueing work.
"""

from __future__ import annotations

import collections
import math
import queue
import threading
import time
from dataclasses import dataclass

import torch
from pydantic import BaseModel, ConfigDict, Field

from sim_core.ccm.model import CCMModel
from sim_core.ccm.monitor import certificate, flown_model
from sim_core.params import SimParams
from sim_core.traces import Traces

RATE_HZ = 10.0
RATE_WINDOW_S = 2.0


class MonitorStatus(BaseModel):
    """The certificate as /state reports it; None where nothing was evaluated yet."""

    model_config = ConfigDict(frozen=True)

    t: float | None = Field(description="sim time of the latest evaluated step [s]")
    ccm_max_eig: float | None = Field(
        description="largest eigenvalue of the contraction matrix at lambda = 0.5 there; the condition holds where < 0"
    )
    ccm_energy: float | None = Field(description="metric energy e^T W(x)^-1 e of the error e = x - x* there")
    violations: int = Field(description="evaluations of this run where the condition failed (max eigenvalue >= 0)")
    evaluations: int = Field(description="evaluated steps of this run")
    skipped: int = Field(description="steps due for evaluation that found the previous one still running")
    rate_hz: float = Field(description=f"evaluations per wall second over the last {RATE_WINDOW_S:g} s")
    every_steps: int = Field(description="one step in this many is evaluated (at the current speed)")
    error: str | None = Field(description="why the last evaluation failed, if it did")


@dataclass(frozen=True)
class _Job:
    run: int
    t: float
    x: torch.Tensor  # (1, 18)
    x_ref: torch.Tensor  # (1, 18)
    u_ref: torch.Tensor  # (1, 9) the feed-forward k*(t) the step flew
    model: CCMModel
    ring: Traces
    row: int


class LiveMonitor:
    """Evaluates the certificate of ``model`` under ``params``' control law (f_b, a), float64."""

    def __init__(self, model: CCMModel, params: SimParams, *, rate_hz: float = RATE_HZ) -> None:
        if not 0 < rate_hz <= 100:
            raise ValueError(f"rate_hz {rate_hz} outside (0, 100]")
        self.params, self.rate_hz = params, rate_hz
        self._model = self.prepare(model)
        self._jobs: queue.Queue[_Job] = queue.Queue()
        self._idle = threading.Event()
        self._idle.set()
        self._lock = threading.Lock()  # the counts, between the worker and readers
        self._ring_lock: threading.Lock | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._run = 0
        self._every = 1
        self._reset_counts()

    def _reset_counts(self) -> None:
        self._latest: tuple[float, float, float] | None = None
        self._evaluations = self._violations = self._skipped = 0
        self._done: collections.deque[float] = collections.deque()
        self._error: str | None = None

    # ----- called by the runner -----

    def start(self, ring_lock: threading.Lock) -> None:
        """Start the worker; it fills rows under ring_lock, the lock the sim thread appends under."""
        self._ring_lock = ring_lock
        self._thread = threading.Thread(target=self._work, name="slungsim-monitor", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def prepare(self, model: CCMModel) -> CCMModel:
        """The float64 copy of a checkpoint's networks that ``use`` takes (any thread: it copies)."""
        c = self.params.controller
        return flown_model(model, f_b=c.f_b, a=c.a)

    def use(self, prepared: CCMModel) -> None:
        """Evaluate the steps from now on with ``prepare``'s result (sim thread, with the swap)."""
        self._model = prepared

    def restart(self) -> None:
        """A new run (sim thread, at a reset): counts start over, pending results are dropped."""
        with self._lock:
            self._run += 1
            self._reset_counts()

    def offer(self, loop, rec, ring: Traces, period: float) -> None:
        """The step ``rec`` of ``loop``, just appended to ``ring`` (sim thread, under the ring's
        lock); taken when due and the worker is free. period: wall seconds per step."""
        self._every = max(1, math.floor(1.0 / (self.rate_hz * period) + 1e-9))
        i = loop.state.i - 1  # rec's step
        if i % self._every:
            return
        if not self._idle.is_set():
            self._skipped += 1
            return
        self._idle.clear()
        u_ref = loop.reference.at(i)[1]
        job = _Job(self._run, rec.t, rec.x[:1].clone(), rec.x_ref[:1].clone(), u_ref[None].clone(), self._model, ring, ring.hold())
        self._jobs.put(job)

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

    # ----- the worker -----

    def _work(self) -> None:
        torch.set_num_threads(1)
        while not self._stop.is_set():
            try:
                job = self._jobs.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                cert = certificate(job.model, job.x, job.x_ref, job.u_ref)
                values, error = {"ccm_max_eig": cert.max_eig.numpy(), "ccm_energy": cert.energy.numpy()}, None
            except Exception as e:  # noqa: BLE001 - a failed evaluation leaves its row NaN; the sim flies on
                cert, values, error = None, {}, f"{type(e).__name__}: {str(e)[:200]}"
            with self._ring_lock:
                job.ring.fill(job.row, values)
            with self._lock:
                if job.run == self._run:
                    self._error = error
                    if cert is not None:
                        eig, energy = float(cert.max_eig[0]), float(cert.energy[0])
                        # None, not NaN: /state is JSON
                        self._latest = (job.t, eig if math.isfinite(eig) else None, energy if math.isfinite(energy) else None)
                        self._evaluations += 1
                        self._violations += bool(cert.violated[0])
                        self._done.append(time.perf_counter())
            self._idle.set()


__all__ = ["LiveMonitor", "MonitorStatus", "RATE_HZ"]
