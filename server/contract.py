"""What the HTTP process and the sim process agree on: the run as it is published, the
refusals, the command table and ``Sim``, the interface that ``server.sim.runner.Runner`` (stepping in
this process) and ``server.http.client.RemoteRunner`` (its client in the HTTP process, for a runner in
the sim process) both implement.

A command is written once: a row in ``COMMANDS``, a ``Runner`` method of that name that runs it
in the sim thread, and the route or panel control that calls it. ``RemoteRunner`` sends and
``server.sim.host`` runs every row without code of their own.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Literal, Protocol, TypeVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from sim_core.disturbance import Disturbance
from sim_core.params import DisturbanceParams, PhysicalParams, PlantParams
from sim_core.scenario import RecordedCheckpoint
from sim_core.snapshot import Snapshot

if TYPE_CHECKING:
    from sim_core.traces import Traces

T = TypeVar("T")

TRACE_CAPACITY = 60_000  # 10 min at 100 Hz
SPEED_RANGE = (0.1, 10.0)
STEP_RANGE = (1, 100)  # POST /step: at most a second of sim time in one command (~0.5 s of eager steps)
RTF_WINDOW_S = 2.0
RATE_WINDOW_S = 2.0  # of the certificate monitor's evaluation rate
COMMAND_TIMEOUT_S = 5.0
# commands that load checkpoints in the sim process first (a scenario's, a twin's); no command waits
# on a compiled build (``Runner.fly`` and ``fork_twin`` answer ``Building`` and go on)
PLAN_TIMEOUT_S = 30.0
EVALUATOR_NICE = 19  # the certificate monitor's: the lowest priority, so on a busy machine the steps come first


class CheckpointInfo(BaseModel):
    """The flown checkpoint, as the runner records it and the API reports it."""

    model_config = ConfigDict(frozen=True)

    name: str
    sha256: str
    format: str
    source: Literal["models/", "upload"]

    @property
    def recorded(self) -> RecordedCheckpoint:
        """The file as a run's record names it."""
        return RecordedCheckpoint(file=self.name, sha256=self.sha256)


class MonitorStatus(BaseModel):
    """The certificate as /state reports it; None where nothing was evaluated yet."""

    model_config = ConfigDict(frozen=True)

    t: float | None = Field(description="sim time of the latest evaluated step [s]")
    ccm_max_eig: float | None = Field(
        description="largest eigenvalue of the contraction matrix at lambda = 0.5 there; the condition holds where < 0"
    )
    ccm_energy: float | None = Field(description="metric energy e^T W(x)^-1 e of the error e = x - x* there")
    violations: int = Field(
        description="evaluations of this run where the condition failed (max eigenvalue not < 0, as slungsim certify counts)"
    )
    evaluations: int = Field(description="evaluated steps of this run")
    skipped: int = Field(description="steps due for evaluation that found the previous one still running")
    rate_hz: float = Field(description=f"evaluations per wall second over the last {RATE_WINDOW_S:g} s")
    every_steps: int = Field(description="one step in this many is evaluated (at the current speed)")
    error: str | None = Field(description="why the last evaluation failed, if it did")


RunState = Literal["running", "paused", "out-of-domain", "failed", "stopped"]
Run = Literal["main", "twin"]


class LoopNotRunning(RuntimeError):
    """The sim thread is not there to apply a command."""


class Conflict(RuntimeError):
    """A command that the run's current state forbids (e.g. resuming a run that left its domain)."""


class TwinInfo(BaseModel):
    """The twin flying beside the main run: what it changes and where it stands."""

    model_config = ConfigDict(frozen=True)

    variant: dict[str, bool | str] = Field(description="what the fork asked to change: ude_enabled, checkpoint, attitude, controller")
    forked_at_t: float = Field(description="sim time of the fork (0 after a reset: both start over together)")
    checkpoint: CheckpointInfo = Field(description="the N-CCM's weights the twin flies (its controller ccm), or would")
    controller: str = Field("ccm", description="the twin's control law: ccm, lqr or geometric")
    ude_enabled: bool
    attitude: bool = Field(description="attitude loop on")


class Building(BaseModel):
    """A command accepted whose run needs a compiled step the process does not have: it is being
    built, and the command takes effect when it is ready (``RunStatus.build`` follows it)."""

    model_config = ConfigDict(frozen=True)

    building: str = Field(description="what is being built, e.g. \"twin (attitude off)\"; GET /state's build says when it is done")


class BuildStatus(BaseModel):
    """The last build of a compiled step for a structure the process had none for."""

    model_config = ConfigDict(frozen=True)

    what: str = Field(description="the command that needed it, e.g. \"scenario 'x' (preset acc2026-code)\"")
    state: Literal["building", "done", "failed"]
    seconds: float = Field(description="since the build started; its length once done or failed")
    error: str | None = Field(None, description="why it failed (the command then did not take effect)")


class ScenarioStatus(BaseModel):
    """The scenario the run flies (POST /scenario): its timeline's progress."""

    model_config = ConfigDict(frozen=True)

    name: str
    duration: float = Field(description="sim time it flies; the run pauses there [s]")
    events: int = Field(description="events on its timeline")
    applied: int = Field(description="events applied so far")
    last: str | None = Field(description="the last event applied, in words")
    finished: bool = Field(description="its duration is flown and the run paused there (resume flies on without a timeline)")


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
    scheduling: str = Field(
        "normal", description="how the sim thread is scheduled: 'SCHED_FIFO N', or 'normal' and why (server.priority)"
    )
    trajectory: str
    seed: int
    preset: str
    ude_enabled: bool
    checkpoint: CheckpointInfo = Field(description="the N-CCM's weights: flown, or flown again by a switch to controller ccm")
    controller: str = Field(
        "ccm", description="the control law flown: ccm (the N-CCM of checkpoint), ccm:NAME, lqr or geometric (a scenario's)"
    )
    plant: dict[str, dict[str, Any]] = Field(
        description="the flown plant's overrides of the model, e.g. {'physical': {'m_p': 2.0}}; {} when it is the model"
    )
    scenario: ScenarioStatus | None = Field(description="the scenario being flown (POST /scenario), if any")
    warnings: tuple[str, ...]
    monitor: MonitorStatus | None = Field(
        None, description="the live contraction certificate of the flown N-CCM (not evaluated while another controller flies); None when it is off"
    )
    build: BuildStatus | None = Field(
        None,
        description=(
            "the last build of a compiled step (a scenario with another preset or reference, a twin of such a run"
            " with the attitude loop switched); None when none was needed. While one runs the run is paused"
        ),
    )


@dataclass(frozen=True)
class Published:
    """One consistent view of the run: the loop's snapshot, the status and the disturbances."""

    version: int
    snapshot: Snapshot
    status: RunStatus
    disturbances: tuple[tuple[int, Disturbance], ...]  # (API id, item) of the ones added while it flies
    base_disturbance: DisturbanceParams  # the preset's constant and noise
    run_id: int  # bumps on reset, so readers know the traces restarted
    twin: TwinInfo | None = None
    twin_snapshot: Snapshot | None = None
    twin_id: int = 0  # bumps on every fork, end and reset of a twin


class HostSetup(BaseModel):
    """What the sim process builds its runner from (``build_runner``'s arguments)."""

    model_config = ConfigDict(extra="forbid")

    models_dir: str
    checkpoint: str
    trajectory: str
    preset: str
    compile: bool
    trace_capacity: int
    speed: float
    warnings: tuple[str, ...] = ()
    monitor: bool = True
    monitor_nice: int = EVALUATOR_NICE
    priority: int = 0


# ----- the commands -----


@dataclass(frozen=True)
class Command:
    """One row of the command table.

    name: the ``Sim`` method (``Runner``'s runs it in the sim thread); timeout_s: how long the
    client waits for the answer; attribute: a property, read rather than called.
    """

    name: str
    timeout_s: float = COMMAND_TIMEOUT_S
    attribute: bool = False


COMMANDS: dict[str, Command] = {
    c.name: c
    for c in (
        Command("set_ude"),
        Command("toggle_ude"),
        Command("pause"),
        Command("resume"),
        Command("step"),
        Command("set_speed"),
        Command("reset"),
        Command("fly", timeout_s=PLAN_TIMEOUT_S),
        Command("add_disturbance"),
        Command("remove_disturbance"),
        Command("clear_disturbances"),
        Command("set_checkpoint"),
        Command("fork_twin", timeout_s=PLAN_TIMEOUT_S),
        Command("end_twin"),
        Command("record"),
        Command("plant", attribute=True),
    )
}


@dataclass(frozen=True)
class CheckpointFile:
    """A checkpoint file as the HTTP process read it, unopened: the sim process loads it (and
    refuses a bad one with a CheckpointError naming the file)."""

    data: bytes
    name: str  # the file name shown (models/NAME, or the upload's own name)
    source: Literal["models/", "upload"]


class Sim(Protocol):
    """The running service's loop, as the routes and the scene use it (``Runner`` or
    ``RemoteRunner``). Reads are of the latest published run; each command returns once the run
    published shows its effect, and raises LoopNotRunning, Conflict or ValueError (the request's
    content is wrong) on refusal."""

    @property
    def latest(self) -> Published: ...
    @property
    def running(self) -> bool: ...
    @property
    def trace_capacity(self) -> int: ...
    @property
    def plant(self) -> PhysicalParams: ...

    def traces(self, *, since: float | None, signals: list[str], run: Run = "main") -> dict[str, np.ndarray]: ...
    def with_traces(self, fn: Callable[[Traces], T], *, run: Run = "main") -> T: ...
    def recording(self) -> tuple[Any, dict[str, np.ndarray]]:
        """(the run's ``server.sim.liverun.RunRecord``, its traces up to the same step)."""

    def set_ude(self, enabled: bool) -> bool: ...
    def toggle_ude(self) -> bool: ...
    def pause(self) -> None: ...
    def resume(self) -> None: ...
    def step(self, steps: int = 1) -> None: ...
    def set_speed(self, speed: float) -> float: ...
    def reset(
        self, *, trajectory: str | None = None, seed: int | None = None, x0: list[float] | None = None,
        plant: PlantParams | None | Literal["keep"] = "keep",
    ) -> None: ...
    def fly(self, doc: Any, models_dir: Any) -> Building | None: ...
    def add_disturbance(self, item: Disturbance) -> int: ...
    def remove_disturbance(self, item_id: int) -> bool: ...
    def clear_disturbances(self) -> None: ...
    def set_checkpoint(self, file: CheckpointFile) -> CheckpointInfo: ...
    def fork_twin(
        self, *, checkpoint: CheckpointFile | None = None, controller: str | None = None,
        ude_enabled: bool | None = None, attitude: bool | None = None,
    ) -> TwinInfo | Building: ...
    def end_twin(self) -> bool: ...


__all__ = [
    "COMMANDS", "BuildStatus", "Building", "CheckpointFile", "CheckpointInfo", "Command", "Conflict", "HostSetup", "LoopNotRunning",
    "MonitorStatus", "Published", "Run", "RunState", "RunStatus", "ScenarioStatus", "Sim", "TwinInfo",
]
