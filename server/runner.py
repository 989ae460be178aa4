"""Real-time stepping of one ``ClosedLoop``: a sim thread, a command queue, published snapshots.

Only the sim thread touches the loop. Every change (a request, a GUI control) is a command
that the sim thread runs between two steps; readers never see a half-updated state because
they only read ``Runner.latest``, an immutable record replaced after each step or command.
"""

from __future__ import annotations

import collections
import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Callable, Literal, TypeVar

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from sim_core.ccm.model import CCMModel
from sim_core.closed_loop import ClosedLoop
from sim_core.disturbance import Disturbance
from sim_core.params import DisturbanceParams
from sim_core.traces import CERTIFICATE_SIGNALS, Traces
from sim_core.twin import Lockstep, fork, prepare

from server.monitor import LiveMonitor, MonitorStatus

T = TypeVar("T")

TRACE_CAPACITY = 60_000  # 10 min at 100 Hz
SPEED_RANGE = (0.1, 10.0)
RTF_WINDOW_S = 2.0
COMMAND_TIMEOUT_S = 5.0
RunState = Literal["running", "paused", "out-of-domain", "failed", "stopped"]
Run = Literal["main", "twin"]

class LoopNotRunning(RuntimeError):
    """The sim thread is not there to apply a command."""


class Conflict(RuntimeError):
    """A command that the run's current state forbids (e.g. resuming a run that left its domain)."""


class CheckpointInfo(BaseModel):
    """The flown checkpoint, as the runner records it and the API reports it."""

    model_config = ConfigDict(frozen=True)

    name: str
    sha256: str
    format: str
    source: Literal["models/", "upload"]


class TwinInfo(BaseModel):
    """The twin flying beside the main run: what it changes and where it stands."""

    model_config = ConfigDict(frozen=True)

    variant: dict[str, bool | str] = Field(description="what the fork asked to change: ude_enabled, checkpoint, attitude")
    forked_at_t: float = Field(description="sim time of the fork (0 after a reset: both start over together)")
    checkpoint: CheckpointInfo
    ude_enabled: bool
    attitude: bool = Field(description="attitude loop on")


class RunStatus(BaseModel):
    """What the loop is doing, for the API (its response as is) and the scene's status line."""

    # frozen: a published status is shared by every reader; finite by construction, so no NaN here
    model_config = ConfigDict(frozen=True)

    state: RunState = Field(description="running | paused | out-of-domain | failed | stopped")
    reason: str | None = Field(description="why the run left its domain or failed, if it did")
    t: float
    step: int
    speed: float
    rtf: float = Field(description=f"sim seconds per wall second over the last {RTF_WINDOW_S:g} s of running")
    lag_s: float = Field(description="how far the sim is behind its schedule [wall s]")
    steps: int = Field(description="steps since the service started")
    missed_deadlines: int = Field(description="steps that finished after the next step was due")
    lag_resets: int = Field(description="times the loop gave up catching up and restarted its clock")
    step_ms: float = Field(description="mean compute time of one step (EMA) [ms]")
    trajectory: str
    seed: int
    preset: str
    ude_enabled: bool
    checkpoint: CheckpointInfo
    warnings: tuple[str, ...]
    monitor: MonitorStatus | None = Field(None, description="the live contraction certificate; None when it is off")


@dataclass(frozen=True)
class Published:
    """One consistent view of the run: the loop's snapshot, the status and the disturbances."""

    version: int
    snapshot: dict[str, Any]
    status: RunStatus
    disturbances: tuple[tuple[int, Disturbance], ...]  # the ones added while it flies
    base_disturbance: DisturbanceParams  # the preset's constant and noise
    run_id: int  # bumps on reset, so readers know the traces restarted
    twin: TwinInfo | None = None
    twin_snapshot: dict[str, Any] | None = None
    twin_id: int = 0  # bumps on every fork, end and reset of a twin


@dataclass
class _Clock:
    """Schedule of the real-time loop: step n since ``anchor`` is due at anchor + n * period."""

    period: float
    anchor: float = 0.0
    n: int = 0
    samples: collections.deque = field(default_factory=collections.deque)  # (wall, sim t)

    def rebase(self, now: float, *, keep_rtf: bool = False) -> None:
        """Restart the schedule at now; keep_rtf: the run goes on, so does its RTF window."""
        self.anchor, self.n = now, 0
        if not keep_rtf:
            self.samples.clear()

    def due(self) -> float:
        return self.anchor + self.n * self.period

    def window(self) -> float:
        return self.samples[-1][0] - self.samples[0][0] if self.samples else 0.0

    def rtf(self) -> float:
        if len(self.samples) < 2:
            return 0.0
        (w0, s0), (w1, s1) = self.samples[0], self.samples[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else 0.0


class Runner:
    """Steps ``loop`` at dt against the wall clock in its own thread.

    speed: sim seconds per wall second. max_lag_s: past this much delay the loop stops
    trying to catch up and restarts its clock (counted in ``lag_resets``). monitor: evaluates
    the contraction certificate of the main run's steps (``server.monitor``).
    """

    def __init__(
        self,
        loop: ClosedLoop,
        *,
        checkpoint: CheckpointInfo,
        speed: float = 1.0,
        trace_capacity: int = TRACE_CAPACITY,
        max_lag_s: float = 0.5,
        warnings: tuple[str, ...] = (),
        monitor: LiveMonitor | None = None,
    ) -> None:
        self._loop = loop
        self._monitor = monitor
        self._checkpoint = checkpoint
        self._trace_capacity = trace_capacity
        self._traces = self._ring()
        self._trace_lock = threading.Lock()
        self._commands: queue.Queue[tuple[Callable[[], Any], Future]] = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._speed = _check_speed(speed)
        self._clock = _Clock(period=loop.params.dt / self._speed)
        self._max_lag = max_lag_s
        self._paused = False
        self._failure: str | None = None  # a step raised: the run is stopped until a reset
        self._steps = self._missed = self._lag_resets = 0
        self._step_ms = 0.0
        self._base_warnings = tuple(warnings)
        self._version = 0
        self._run_id = 0
        self._twin: Lockstep | None = None
        self._twin_info: TwinInfo | None = None
        self._twin_traces: Traces | None = None
        self._twin_id = 0
        self.latest = self._publish()

    def _ring(self) -> Traces:
        # the certificate's columns in every ring: NaN in a twin's, which the monitor does not watch
        return Traces(self._trace_capacity, self._loop.batch, late=CERTIFICATE_SIGNALS)

    # ----- lifecycle -----

    def start(self) -> None:
        if self._monitor is not None:
            self._monitor.start(self._trace_lock)
        self._thread = threading.Thread(target=self._run, name="slungsim-sim", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        if self._monitor is not None:
            self._monitor.stop()
        # Whoever still waits on a command gets an answer instead of a hang.
        while True:
            try:
                _, fut = self._commands.get_nowait()
            except queue.Empty:
                break
            if fut.set_running_or_notify_cancel():
                fut.set_exception(LoopNotRunning("the sim loop stopped"))
        self.latest = self._publish(state="stopped")

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and not self._stop.is_set()

    # ----- reading -----

    @property
    def trace_capacity(self) -> int:
        return self._trace_capacity

    def traces(self, *, since: float | None, signals: list[str], run: Run = "main") -> dict[str, np.ndarray]:
        """Rows with t > since of the named signals, scenario 0: t (N,), each (N, *shape).
        run="twin": the twin's since its fork; LookupError when none flies."""
        with self._trace_lock:
            store = self._traces if run == "main" else self._twin_traces
            if store is None:
                raise LookupError("no twin is flying: POST /twin forks one")
            a = store.arrays(since=since, signals=signals)
        return {k: v if k == "t" else v[:, 0] for k, v in a.items()}

    def with_traces(self, fn: Callable[[Traces], T], *, run: Run = "main") -> T:
        """fn(the run's trace ring) under the ring's lock, which the sim thread takes to append
        a row: keep fn short. LookupError for run="twin" while none flies."""
        with self._trace_lock:
            store = self._traces if run == "main" else self._twin_traces
            if store is None:
                raise LookupError("no twin is flying: POST /twin forks one")
            return fn(store)

    # ----- commands: each runs in the sim thread between two steps -----

    def call(self, fn: Callable[[], T], *, timeout: float = COMMAND_TIMEOUT_S) -> T:
        """Run fn in the sim thread between steps and return its result (or raise its error)."""
        if not self.running:
            raise LoopNotRunning("the sim loop is not running")
        fut: Future = Future()
        self._commands.put((fn, fut))
        try:
            return fut.result(timeout)
        except TimeoutError:
            fut.cancel()
            raise LoopNotRunning(f"the sim loop did not answer within {timeout} s") from None

    def set_ude(self, enabled: bool) -> bool:
        return self.call(lambda: self._loop.set_ude(enabled) or self._loop.ude_enabled)

    def toggle_ude(self) -> bool:
        return self.call(lambda: self._loop.set_ude(not self._loop.ude_enabled) or self._loop.ude_enabled)

    def pause(self) -> None:
        self.call(lambda: setattr(self, "_paused", True))

    def resume(self) -> None:
        def do() -> None:
            self._check_can_fly()
            self._paused = False
            self._clock.rebase(time.perf_counter())

        self.call(do)

    def set_speed(self, speed: float) -> float:
        speed = _check_speed(speed)

        def do() -> float:
            self._speed = speed
            self._clock.period = self._loop.params.dt / speed
            self._clock.rebase(time.perf_counter())
            return speed

        return self.call(do)

    def reset(self, *, trajectory: str | None = None, seed: int | None = None, x0: list[float] | None = None) -> None:
        """Start over at t = 0, unpaused, with the added disturbances cleared and fresh traces."""
        x = None if x0 is None else torch.tensor(x0, dtype=torch.float64)
        traces = self._ring()  # allocated outside the sim thread
        twin_traces = self._ring() if self._twin is not None else None

        def do() -> None:
            self._loop.reset(trajectory=trajectory, seed=seed, x0=x)  # ValueError: nothing changed
            self._loop.disturbances.clear()
            with self._trace_lock:
                self._traces = traces
                if self._twin is not None:  # the twin starts over with the main run, variant kept
                    self._twin.resync()
                    self._twin_traces = twin_traces or self._ring()
                    self._twin_info = self._twin_info.model_copy(update={"forked_at_t": 0.0})
                    self._twin_id += 1
            self._paused, self._failure = False, None
            if self._monitor is not None:
                self._monitor.restart()
            self._run_id += 1
            self._clock.rebase(time.perf_counter())

        self.call(do)

    def add_disturbance(self, make: Callable[[float], Disturbance]) -> int:
        """Add make(t_now): the item is built in the sim thread so it starts at the current sim time."""
        return self.call(lambda: self._loop.disturbances.add(make(self._loop.state.t)))

    def remove_disturbance(self, item_id: int) -> bool:
        return self.call(lambda: self._loop.disturbances.remove(item_id))

    def clear_disturbances(self) -> None:
        self.call(self._loop.disturbances.clear)

    def set_model(self, model: CCMModel, info: CheckpointInfo) -> None:
        watched = None if self._monitor is None else self._monitor.prepare(model)  # a copy: not in the sim thread

        def do() -> None:
            self._loop.set_model(model)
            self._checkpoint = info
            if watched is not None:
                self._monitor.use(watched)

        self.call(do)

    def fork_twin(
        self,
        *,
        model: CCMModel | None = None,
        info: CheckpointInfo | None = None,
        ude_enabled: bool | None = None,
        attitude: bool | None = None,
    ) -> TwinInfo:
        """Fork a twin from the run as it is at the next step boundary, replacing any twin.
        model/info: another controller; ude_enabled, attitude: switched. ValueError for an
        empty variant, Conflict for a run that cannot fly on."""
        if model is None and ude_enabled is None and attitude is None:
            raise ValueError("an empty variant: give at least one of ude_enabled, checkpoint, attitude")
        variant: dict[str, bool | str] = {}
        if ude_enabled is not None:
            variant["ude_enabled"] = ude_enabled
        if info is not None:
            variant["checkpoint"] = info.name
        if attitude is not None:
            variant["attitude"] = attitude
        # built here, in the caller's thread: a compiled attitude variant builds its own step
        prepared = prepare(self._loop, model=model, attitude=attitude)
        traces = self._ring()

        def do() -> TwinInfo:
            self._check_can_fly()
            twin = fork(self._loop, model=model, ude_enabled=ude_enabled, attitude=attitude, prepared=prepared)
            self._twin = Lockstep(self._loop, twin)
            with self._trace_lock:
                self._twin_traces = traces
            self._twin_info = TwinInfo(
                variant=variant,
                forked_at_t=self._loop.state.t,
                checkpoint=info or self._checkpoint,
                ude_enabled=twin.ude_enabled,
                attitude=twin.params.attitude.enabled,
            )
            self._twin_id += 1
            return self._twin_info

        return self.call(do)

    def end_twin(self) -> bool:
        """End the twin; False when none was flying."""

        def do() -> bool:
            had = self._twin is not None
            self._twin, self._twin_info = None, None
            with self._trace_lock:
                self._twin_traces = None
            self._twin_id += had
            return had

        return self.call(do)

    def _check_can_fly(self) -> None:
        if not bool(self._loop.state.alive[0]):
            raise Conflict(f"the run left its domain ({self._loop.state.reason[0]}); reset to recover")
        if self._failure:
            raise Conflict(f"the run failed ({self._failure}); reset to recover")

    # ----- the sim thread -----

    def _run(self) -> None:
        torch.set_num_threads(1)  # one core for the sim; intra-op threads only add overhead here
        self._clock.rebase(time.perf_counter())
        while not self._stop.is_set():
            if self._paused:
                self._wait_command(0.05)
                continue
            now = time.perf_counter()
            due = self._clock.due()
            if now < due:
                self._wait_command(due - now)
                continue
            if not self._commands.empty():  # a loop behind schedule must still take commands
                self._wait_command(0.0)
                continue
            if now - due > self._max_lag:
                # Racing to catch up a long stall would fast-forward the sim; give the lag up.
                self._lag_resets += 1
                self._clock.rebase(now, keep_rtf=True)
                due = now
            self._step(due)

    def _step(self, due: float) -> None:
        t0 = time.perf_counter()
        twin_rec = None
        try:
            if self._twin is not None:
                rec, twin_rec = self._twin.step()
            else:
                rec = self._loop.step()
        except Exception as e:  # a numerical failure of one run must not take the service down
            self._failure = f"step at t = {self._loop.state.t:.2f} s raised {type(e).__name__}: {str(e)[:300]}"
            self._paused = True
            self.latest = self._publish()
            return
        with self._trace_lock:
            self._traces.append(rec)
            if twin_rec is not None:
                self._twin_traces.append(twin_rec)
            if self._monitor is not None:
                self._monitor.offer(self._loop, rec, self._traces, self._clock.period)
        t1 = time.perf_counter()
        c = self._clock
        c.n += 1
        self._steps += 1
        if t1 > due + c.period:
            self._missed += 1
        self._step_ms = (t1 - t0) * 1e3 if self._steps == 1 else 0.98 * self._step_ms + 0.02 * (t1 - t0) * 1e3
        c.samples.append((t1, self._loop.state.t))
        while c.samples and c.samples[0][0] < t1 - RTF_WINDOW_S:
            c.samples.popleft()
        if not bool(self._loop.state.alive[0]):
            self._paused = True  # keep serving; reset recovers
        self.latest = self._publish()

    def _wait_command(self, timeout: float) -> None:
        """Sleep up to timeout, waking at once to run a command."""
        try:
            fn, fut = self._commands.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return
        if not fut.set_running_or_notify_cancel():
            return
        try:
            result, error = fn(), None
        except Exception as e:  # the caller gets it; the loop goes on
            result, error = None, e
        self.latest = self._publish()  # before answering: the caller's next read sees the change
        if error is None:
            fut.set_result(result)
        else:
            fut.set_exception(error)

    def _publish(self, state: str | None = None) -> Published:
        loop, s = self._loop, self._loop.state
        alive = bool(s.alive[0])
        if state is None:
            state = "failed" if self._failure else "out-of-domain" if not alive else "paused" if self._paused else "running"
        now = time.perf_counter()
        running = state == "running"
        rtf = self._clock.rtf() if running else 0.0
        warnings = list(self._base_warnings)
        if not alive:
            warnings.append(f"left the domain: {s.reason[0]}; paused, reset to recover")
        if self._failure:
            warnings.append(f"{self._failure}; paused, reset to recover")
        if running and self._clock.window() > 0.9 * RTF_WINDOW_S and rtf < 0.99 * self._speed:
            warnings.append(
                f"behind real time: {rtf:.2f}x of the requested {self._speed:g}x"
                f" (a step takes {self._step_ms:.1f} ms, the period is {self._clock.period * 1e3:.1f} ms)"
            )
        # model_construct: every field is the runner's own, typed; skip validating it 100 times a second
        status = RunStatus.model_construct(
            state=state,
            t=s.t,
            step=s.i,
            speed=self._speed,
            rtf=rtf,
            lag_s=max(0.0, now - self._clock.due()) if running else 0.0,
            steps=self._steps,
            missed_deadlines=self._missed,
            lag_resets=self._lag_resets,
            step_ms=self._step_ms,
            trajectory=loop.trajectory,
            seed=loop.seed,
            preset=loop.params.preset,
            ude_enabled=loop.ude_enabled,
            checkpoint=self._checkpoint,
            reason=self._failure or s.reason[0],
            warnings=tuple(warnings),
            monitor=None if self._monitor is None else self._monitor.status(now),
        )
        self._version += 1
        return Published(
            version=self._version,
            snapshot=loop.snapshot(0),
            status=status,
            disturbances=tuple(loop.disturbances.items.items()),
            base_disturbance=loop.disturbances.base,
            run_id=self._run_id,
            twin=self._twin_info,
            twin_snapshot=None if self._twin is None else self._twin.twin.snapshot(0),
            twin_id=self._twin_id,
        )


def _check_speed(speed: float) -> float:
    lo, hi = SPEED_RANGE
    if not lo <= speed <= hi:
        raise ValueError(f"speed {speed} outside [{lo}, {hi}]")
    return float(speed)


__all__ = ["CheckpointInfo", "Conflict", "LoopNotRunning", "Published", "Run", "RunStatus", "Runner", "TwinInfo"]
