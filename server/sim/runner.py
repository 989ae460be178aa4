"""Real-time stepping of one ``ClosedLoop``: a sim thread, a command queue, published snapshots.

Only the sim thread touches the loop. Every change (a request, a GUI control) is a command
that the sim thread runs between two steps; readers never see a half-updated state because
they only read ``Runner.latest``, an immutable record replaced after each step or command.
"""

from __future__ import annotations

import collections
import hashlib
import itertools
import queue
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any, Callable, Literal, TypeVar

import numpy as np
import torch

from sim_core.ccm.model import CCMModel
from sim_core.closed_loop import ClosedLoop
from sim_core.controllers import CCMController, Controller, make_controller
from sim_core.disturbance import Disturbance, DisturbanceSet
from sim_core.params import PhysicalParams, PlantParams
from sim_core.recording import Record
from sim_core.traces import CERTIFICATE_SIGNALS, Traces
from sim_core.twin import Lockstep, fork, prepare

from server import checkpoints as ckpt
from server.contract import (
    COMMAND_TIMEOUT_S,
    RTF_WINDOW_S,
    SPEED_RANGE,
    STEP_RANGE,
    TRACE_CAPACITY,
    Building,
    BuildStatus,
    CheckpointFile,
    CheckpointInfo,
    Conflict,
    LoopNotRunning,
    Published,
    Run,
    RunStatus,
    ScenarioStatus,
    TwinInfo,
)
from server.rings import copy_rows, scenario0
from server.sim.liverun import LiveRun, RunPlan, plant_overrides
from server.sim.monitor import LiveMonitor, Watched
from server.priority import DUTY_CHECK_STEPS, FIFO_MAX_DUTY, FIFO_RETURN_DUTY, ask_realtime, check_priority, drop_realtime

T = TypeVar("T")

MODEL_CACHE = 8  # checkpoint files kept loaded (set_checkpoint, a twin's checkpoint)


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
    the contraction certificate of the main run's steps (``server.sim.monitor``). priority: the
    sim thread's SCHED_FIFO priority (``server.priority``; 0: normal scheduling). planner:
    what ``fly`` plans a scenario with (``server.sim.plan.plan``).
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
        priority: int = 0,
        planner: Callable[[Any, "Runner", Any], RunPlan] | None = None,
    ) -> None:
        self._loop = loop
        self._planner = planner
        self._priority = check_priority(priority)
        self._scheduling = "normal (not started)"
        self._fifo = self._fifo_granted = False
        self._monitor = monitor
        self._models: collections.OrderedDict[tuple, tuple] = collections.OrderedDict()
        self._models_lock = threading.Lock()
        self._watched_sha = checkpoint.sha256  # the controller the monitor evaluates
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
        self._api_ids = itertools.count(1)  # disturbance ids, unique over the runner's life
        self._build_lock = threading.Lock()
        self._build: tuple[str, float, float | None, str | None] | None = None  # what, start, end, error
        plan = RunPlan(infos={checkpoint.name: checkpoint})
        plan.ctx.files[checkpoint.name] = checkpoint.recorded
        self.changed = threading.Event()  # set at each publish: a reader in another process follows it
        self._live: LiveRun = self._begin(plan, checkpoint.name)
        self.latest = self._publish()

    @property
    def latest(self) -> Published:
        """The run as of the last step or command."""
        return self._latest

    @latest.setter
    def latest(self, p: Published) -> None:
        self._latest = p
        self.changed.set()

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

    @property
    def plant(self) -> PhysicalParams:
        """The flown bodies (their cable length places the drones of the traces' states)."""
        return self._loop.plant

    def traces(self, *, since: float | None, signals: list[str], run: Run = "main") -> dict[str, np.ndarray]:
        """Rows with t > since of the named signals, scenario 0: t (N,), each (N, *shape).
        run="twin": the twin's since its fork; LookupError when none flies."""
        return scenario0(self.with_traces(lambda st: st.arrays(since=since, signals=signals), run=run))

    def with_rings(self, fn: Callable[[Traces, Traces | None], T]) -> T:
        """fn(main ring, twin ring or None) under the rings' lock; keep fn short."""
        with self._trace_lock:
            return fn(self._traces, self._twin_traces)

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
        return self.call(lambda: self._live.set_ude(self._loop, enabled))

    def toggle_ude(self) -> bool:
        return self.call(lambda: self._live.set_ude(self._loop, not self._loop.ude_enabled))

    def pause(self) -> None:
        self.call(lambda: setattr(self, "_paused", True))

    def resume(self) -> None:
        def do() -> None:
            self._check_can_fly()
            self._check_no_build()
            self._paused = False
            self._clock.rebase(time.perf_counter())

        self.call(do)

    def step(self, steps: int = 1) -> None:
        """Fly ``steps`` steps of a paused run (STEP_RANGE), the twin beside it and the scenario's
        events at theirs, and stay paused. Conflict for a run that is not paused or cannot fly on."""
        lo, hi = STEP_RANGE
        if isinstance(steps, bool) or not isinstance(steps, int) or not lo <= steps <= hi:
            raise ValueError(f"steps {steps!r} outside [{lo}, {hi}]")

        def do() -> None:
            if not self._paused:
                raise Conflict("the run is flying: POST /pause first, then step it")
            self._check_can_fly()
            self._check_no_build()
            for _ in range(steps):
                # not against the clock: a step due at infinity is never a missed deadline
                self._step(float("inf"))
                if self._failure or not bool(self._loop.state.alive[0]):
                    break

        self.call(do)

    def set_speed(self, speed: float) -> float:
        speed = _check_speed(speed)

        def do() -> float:
            self._speed = speed
            self._clock.period = self._loop.params.dt / speed
            self._clock.rebase(time.perf_counter())
            return speed

        return self.call(do)

    def reset(
        self,
        *,
        trajectory: str | None = None,
        seed: int | None = None,
        x0: list[float] | None = None,
        plant: PlantParams | None | Literal["keep"] = "keep",
    ) -> None:
        """Start over at t = 0, unpaused, with the added disturbances cleared, the preset's noise
        on and fresh traces; trajectory, seed, x0 and plant (None: the model itself) replace the
        current ones. Another plant builds nothing (the step takes it as its input); a twin
        starts over with the main run, on its plant. ValueError (nothing changed) for a start
        outside the plant's domain."""
        x = None if x0 is None else torch.tensor(x0, dtype=torch.float64)
        keep = plant == "keep" or plant == self._loop.params.plant
        self.start_run(RunPlan(trajectory=trajectory, seed=seed, x0=x, plant="keep" if keep else plant))

    def start_run(self, plan: RunPlan) -> None:
        """Start the run ``plan`` describes at the next step boundary (a scenario's events then
        apply at their steps, and the run pauses at its end). ValueError: nothing changed;
        Conflict while a build runs (it starts a run of its own when done)."""
        self._check_no_build()
        self._start_run(plan)

    def _check_no_build(self) -> None:
        b = self._build
        if b is not None and b[2] is None:
            raise Conflict(f"a build is running ({b[0]}); the run stays paused until it is done (GET /state's build)")

    def _start_run(self, plan: RunPlan) -> None:
        traces = self._ring()  # allocated outside the sim thread
        twin_traces = self._ring() if self._twin is not None and plan.loop is None else None

        def do() -> None:
            key = plan.checkpoint
            if key is None:  # the flown controller goes on, under its own name
                info = self._live.checkpoint
                key = info.name
                plan.ctx.files.setdefault(key, info.recorded)
                plan.controller = plan.controller or self._live.controller
                plan.infos.setdefault(key, info)
            self._live = self._begin(plan, key)
            self._watch(self._live)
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

    def fly(self, doc, models_dir) -> Building | None:
        """Plan the scenario, shipped name or recording ``doc`` with the runner's planner
        (``server.sim.plan.plan``) against the flown loop and start it; its PlanError for one the
        service cannot fly. A plan whose loop needs a compiled step built returns ``Building`` at
        once and starts when it is ready."""
        if self._planner is None:
            raise LookupError("this runner was made without a scenario planner")
        plan = self._planner(doc, self, models_dir)
        loop = plan.loop or self._loop
        unbuilt = [c for c in plan.flies if not loop.step_built_for(c)]
        if unbuilt:
            p = loop.params
            what = f"scenario {plan.name!r} (preset {p.preset}, reference {loop.reference_mode})"

            def build() -> None:
                for c in unbuilt:
                    loop.build_step(c)

            return self._build_then(what, build, lambda was_paused: self._start_run(plan))
        self.start_run(plan)
        return None

    def _build_then(self, what: str, build: Callable[[], None], then: Callable[[bool], Any]) -> Building:
        """Call build() (``ClosedLoop.build_step``) in a thread of its own, the run paused
        meanwhile, then then(whether the run was paused before). A compiled build holds the GIL
        for seconds, in stretches that no switch interval breaks up: a sim thread stepping beside
        it misses deadlines by the score, so the run waits, paused, instead. Conflict while
        another build runs."""
        with self._build_lock:
            if self._build is not None and self._build[2] is None:
                raise Conflict(f"a build is already running ({self._build[0]}); GET /state's build says when it is done")
            self._build = (what, time.perf_counter(), None, None)
        was_paused = self.call(self._pause_for_build)

        def run() -> None:
            error = None
            try:
                build()
                then(was_paused)
            except Exception as e:  # noqa: BLE001 - reported in /state, the run goes on as it was
                error = f"{type(e).__name__}: {str(e)[:300]}"
            with self._build_lock:
                self._build = (what, self._build[1], time.perf_counter(), error)
            if error is not None and not was_paused:
                try:
                    self.resume()
                except Exception:  # noqa: BLE001 - a run that cannot resume says so in /state
                    pass
            try:
                self.call(lambda: None)  # publish the build's end
            except LoopNotRunning:
                pass

        threading.Thread(target=run, name="slungsim-build", daemon=True).start()
        return Building(building=what)

    def _pause_for_build(self) -> bool:
        was, self._paused = self._paused, True
        return was

    def _build_status(self, now: float) -> BuildStatus | None:
        b = self._build
        if b is None:
            return None
        what, t0, t1, error = b
        state = "building" if t1 is None else "failed" if error else "done"
        return BuildStatus.model_construct(what=what, state=state, seconds=(now if t1 is None else t1) - t0, error=error)

    def _begin(self, plan: RunPlan, key: str) -> LiveRun:
        """Make ``plan`` the run (its loop reset to t = 0), flying checkpoint ``key`` of its ctx,
        and return its record."""
        old = self._loop
        loop = plan.loop or old
        was = loop.params.plant
        if plan.plant != "keep":
            loop.set_plant(plan.plant)
        try:
            loop.reset(trajectory=plan.trajectory, seed=plan.seed, x0=plan.x0)  # ValueError: nothing changed
        except ValueError:
            loop.set_plant(was)
            raise
        ude = old.ude_enabled if plan.ude is None else plan.ude
        # a fresh set: its item ids (which seed the turbulence streams) count from 1, as a headless run's
        d = loop.disturbances
        loop.disturbances = DisturbanceSet(d.base, d.physical, d.drag, seed=loop.seed)
        loop.disturbances.noise_enabled = plan.noise
        loop.set_ude(ude)
        plan.ctx.checkpoint = key  # the N-CCM a ``ccm`` controller means
        if plan.checkpoint is not None:  # a scenario's start; a reset flies on with what flies
            loop.set_controller(plan.ctx.controller(plan.controller, loop.params))
        if loop is not old:
            self._loop = loop
            self._clock.period = loop.params.dt / self._speed
            if self._twin is not None:  # it forked from the loop that is gone
                self._twin, self._twin_info = None, None
                with self._trace_lock:
                    self._twin_traces = None
                self._twin_id += 1
        live = LiveRun(
            loop, plan.ctx, plan.infos, key, self._api_ids, controller=plan.controller,
            timeline=[ie for ie in plan.timeline if plan.steps is None or ie[0] < plan.steps],
            steps=plan.steps, name=plan.name, description=plan.description,
        )
        self._plant = plant_overrides(loop)
        self._scenario = None if plan.steps is None else self._scenario_status(live)
        return live

    def _scenario_status(self, live: LiveRun) -> ScenarioStatus:
        return ScenarioStatus(
            name=live.recorder.start.name, duration=live.end_step * live.dt, events=len(live.timeline.items),
            applied=live.timeline.applied, last=live.last, finished=live.finished,
        )

    def add_disturbance(self, item: Disturbance) -> int:
        """Add ``item`` (its start_t counts from the step it lands before); its id."""
        return self.call(lambda: self._live.add(self._loop, item))

    def remove_disturbance(self, item_id: int) -> bool:
        return self.call(lambda: self._live.remove(self._loop, item_id))

    def clear_disturbances(self) -> None:
        self.call(lambda: self._live.clear(self._loop))

    def set_checkpoint(self, file: CheckpointFile) -> CheckpointInfo:
        """Load ``file`` (here, not in the sim thread) and fly it from the next step; its info.
        CheckpointError, naming the file, for one that is no checkpoint: nothing changed."""
        model, info, watched = self._load(file)
        self.set_model(model, info, watched=watched)
        return info

    def _load(self, file: CheckpointFile) -> tuple[CCMModel, CheckpointInfo, Watched | None]:
        """The model, its info and the monitor's copy, of the last MODEL_CACHE files loaded: a
        swap back and forth loads each once (a load is ~10 ms of Python the sim thread would wait
        on for the GIL)."""
        key = (hashlib.sha256(file.data).hexdigest(), file.name, file.source)
        with self._models_lock:
            hit = self._models.get(key)
            if hit is not None:
                self._models.move_to_end(key)
                return hit
        model, info = ckpt.load_file(file)
        got = (model, info, None if self._monitor is None else self._monitor.prepare(model))
        with self._models_lock:
            self._models[key] = got
            while len(self._models) > MODEL_CACHE:
                self._models.popitem(last=False)
        return got

    def set_model(self, model: CCMModel, info: CheckpointInfo, *, watched: Watched | None = None) -> None:
        """Fly ``model`` from the next step; watched: its ``LiveMonitor.prepare``, if made already."""
        if self._monitor is None:
            watched = None
        elif watched is None:
            watched = self._monitor.prepare(model)  # a copy: not in the sim thread

        def do() -> None:
            self._live.swap(self._loop, model, info)
            if watched is not None:
                self._monitor.use(watched)
                self._watched_sha = info.sha256

        self.call(do)

    def _watch(self, live: LiveRun) -> None:
        """Keep the monitor on the flown controller after a scenario's start or swap. Its
        networks are serialised here, in the sim thread: a step's worth of time, at most once
        per scenario checkpoint."""
        sha = live.checkpoint.sha256
        if self._monitor is None or sha == self._watched_sha:
            return
        model = next((m for k, m in live.ctx.models.items() if k in live.ctx.files and live.ctx.files[k].sha256 == sha), None)
        if model is not None:
            self._monitor.use(self._monitor.prepare(model))
            self._watched_sha = sha

    @property
    def loop(self) -> ClosedLoop:
        """The flown loop, to read its setup (params, reference_mode, compiled, model) when
        preparing a run; only the sim thread changes it."""
        return self._loop

    def recording(self) -> tuple[Record, dict[str, np.ndarray]]:
        """The run's record and its traces (scenario 0: t (N,), each signal (N, *shape)), both up
        to the same step. The rows are copied a few at a time, so the sim thread never waits
        long for the ring; a ring that dropped the oldest rows gives the ones it holds."""
        rec, store = self.record()
        return rec, copy_rows(store, self._trace_lock, rec.steps)

    def record(self) -> tuple[Record, Traces]:
        """The run's record at the next step boundary, and the ring its rows are in."""
        return self.call(lambda: (self._live.recorder.record(self._loop.state.i), self._traces))

    def fork_twin(
        self,
        *,
        checkpoint: CheckpointFile | None = None,
        controller: str | None = None,
        ude_enabled: bool | None = None,
        attitude: bool | None = None,
    ) -> TwinInfo | Building:
        """Fork a twin from the run as it is at the next step boundary, replacing any twin.
        checkpoint: another checkpoint's N-CCM (CheckpointError for a file that is none);
        controller: another control law (``ccm``, ``lqr``, ``geometric``); ude_enabled,
        attitude: switched. ValueError for an empty variant, Conflict for a run that cannot fly
        on; ``Building`` when the variant's compiled step is built first (the twin forks when it
        is ready)."""
        if checkpoint is None and controller is None and ude_enabled is None and attitude is None:
            raise ValueError("an empty variant: give at least one of ude_enabled, checkpoint, attitude, controller")
        if checkpoint is not None and controller not in (None, "ccm"):
            raise ValueError(f"a checkpoint is the N-CCM's: it cannot fly with controller {controller!r}")
        model = info = None
        if checkpoint is not None:
            model, info, _ = self._load(checkpoint)
        variant: dict[str, bool | str] = {}
        if ude_enabled is not None:
            variant["ude_enabled"] = ude_enabled
        if info is not None:
            variant["checkpoint"] = info.name
        if attitude is not None:
            variant["attitude"] = attitude
        if controller is not None:
            variant["controller"] = controller
        flown: CCMModel | Controller | None = model
        if controller in ("lqr", "geometric"):
            flown = make_controller(controller, params=self._loop.params)
        elif controller == "ccm" and model is None and not isinstance(self._loop.controller, CCMController):
            flown = self._loop.model  # the N-CCM weights the main run flew last
            if flown is None:
                raise ValueError("the main run has flown no N-CCM whose weights the twin could take: name a checkpoint")
        prepared = prepare(self._loop, controller=flown, attitude=attitude)
        traces = self._ring()

        def do(resume: bool = False) -> TwinInfo:
            self._check_can_fly()
            twin = fork(self._loop, controller=flown, ude_enabled=ude_enabled, attitude=attitude, prepared=prepared)
            self._twin = Lockstep(self._loop, twin)
            with self._trace_lock:
                self._twin_traces = traces
            self._twin_info = TwinInfo(
                variant=variant,
                forked_at_t=self._loop.state.t,
                checkpoint=info or self._live.checkpoint,
                controller=getattr(twin.controller, "kind", "custom"),
                ude_enabled=twin.ude_enabled,
                attitude=twin.params.attitude.enabled,
            )
            self._twin_id += 1
            if resume:  # after a build that paused the run
                self._paused = False
                self._clock.rebase(time.perf_counter())
            return self._twin_info

        if not prepared.step_built:
            label = ", ".join(f"{k} {'on' if v is True else 'off' if v is False else v}" for k, v in variant.items())
            return self._build_then(f"twin ({label})", prepared.build_step, lambda was_paused: self.call(lambda: do(resume=not was_paused)))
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
        self._scheduling = ask_realtime(self._priority)
        self._fifo = self._fifo_granted = self._scheduling.startswith("SCHED_FIFO")  # a refusal is not asked again
        self._clock.rebase(time.perf_counter())
        while not self._stop.is_set():
            if self._paused:
                self._wait_command(0.05)
                m = self._monitor
                if m is not None and m.evaluations != self.latest.status.monitor.evaluations:
                    self.latest = self._publish()  # an evaluation that lands while paused reaches /state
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
        live = self._live
        try:
            if (due_at := live.timeline.next_step) is not None and due_at <= self._loop.state.i:
                live.apply_due(self._loop)
                self._watch(live)
                self._scenario = self._scenario_status(live)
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
            if self._monitor is not None and isinstance(self._loop.controller, CCMController):  # the N-CCM's certificate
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
        i = self._loop.state.i
        if live.end_step is not None and not live.finished and i >= live.end_step:
            live.finished, self._paused = True, True
            self._scenario = self._scenario_status(live)
        live.recorder.check_length(i)
        self._keep_duty()
        self.latest = self._publish()

    def _keep_duty(self) -> None:
        """SCHED_FIFO only while the steps leave most of the period free (``server.priority``)."""
        if self._priority == 0 or self._steps % DUTY_CHECK_STEPS or not self._fifo_granted:
            return
        duty = self._step_ms / (self._clock.period * 1e3)
        if self._fifo and duty > FIFO_MAX_DUTY:
            self._scheduling = drop_realtime(f"steps take {duty:.0%} of the period, over {FIFO_MAX_DUTY:.0%}")
            self._fifo = False
        elif not self._fifo and duty < FIFO_RETURN_DUTY:
            self._scheduling = ask_realtime(self._priority)
            self._fifo = self._scheduling.startswith("SCHED_FIFO")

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
        if self._scenario is not None and self._scenario.finished:
            warnings.append(f"scenario {self._scenario.name!r} ended at t = {self._scenario.duration:g} s; resume flies on without its timeline")
        if (stopped := self._live.recorder.stopped):
            warnings.append(f"no recording of this run: {stopped}; a reset starts a new one")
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
            scheduling=self._scheduling,
            trajectory=loop.trajectory,
            seed=loop.seed,
            preset=loop.params.preset,
            ude_enabled=loop.ude_enabled,
            checkpoint=self._live.checkpoint,
            controller=self._live.flying,
            plant=self._plant,
            scenario=self._scenario,
            reason=self._failure or s.reason[0],
            warnings=tuple(warnings),
            monitor=None if self._monitor is None else self._monitor.status(now),
            build=self._build_status(now),
        )
        self._version += 1
        return Published(
            version=self._version,
            snapshot=loop.snapshot(0),
            status=status,
            disturbances=self._live.active(loop),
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


__all__ = ["Runner"]
