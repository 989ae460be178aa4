"""The record of the live run: how it started, what a scenario still has to apply, and every
command applied with the index of the step it took effect before, as ``sim_core.recording``
keeps them, so that ``slungsim replay`` flies the run again bit for bit.

Every change a request or the panel makes to the run is a scenario event applied through
``sim_core.scenario.apply_event``, the function a headless run uses, and noted here. The sim
thread owns the ``LiveRun`` (``Runner``); readers get a ``RunRecord`` copy and make the
``Recording`` from it in their own thread.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterator, Literal, Sequence

import torch

from sim_core.closed_loop import ClosedLoop
from sim_core.disturbance import Disturbance
from sim_core.params import PlantParams
from sim_core.recording import Command, RecordedCheckpoint, Recording, code_version
from sim_core.scenario import (
    MAX_DURATION_S,
    MAX_EVENTS,
    AddDisturbance,
    Event,
    EventContext,
    InitialState,
    RemoveDisturbance,
    Scenario,
    SetUDE,
    SwapCheckpoint,
    apply_event,
)

if TYPE_CHECKING:
    from server.contract import CheckpointInfo

_code_version = functools.cache(code_version)  # a git call; the code does not change under a running service


@dataclass
class RunPlan:
    """A new run, prepared outside the sim thread: checkpoints loaded, a new loop built when the
    preset or reference differs from the flown one (another plant is the same loop's input).
    ``Runner.start_run`` starts it."""

    trajectory: str | None = None  # None: the current one
    seed: int | None = None
    x0: torch.Tensor | None = None  # (18,); None: the reference's start
    loop: ClosedLoop | None = None  # None: the current loop, reset
    plant: PlantParams | None | Literal["keep"] = "keep"  # the current loop's new plant (None: the model)
    ude: bool | None = None  # None: as it is
    noise: bool = True  # the preset's noise
    checkpoint: str | None = None  # key in ctx of the controller to start with; None: the flown one
    ctx: EventContext = field(default_factory=EventContext)
    infos: dict[str, CheckpointInfo] = field(default_factory=dict)  # ctx key -> what /state shows
    timeline: list[tuple[int, Event]] = field(default_factory=list)  # (step index, event)
    steps: int | None = None  # a scenario's length in steps; None: a free run
    name: str = "live"
    description: str = ""


@dataclass(frozen=True)
class RunRecord:
    """A copy of the run's record at one step boundary."""

    header: Scenario  # the start; its duration and events are filled in by ``recording``
    files: dict[str, tuple[str, str]]  # checkpoint key -> (file name, sha256)
    commands: tuple[tuple[int, Event], ...]
    steps: int
    dt: float
    compiled: bool  # the step kind that flew it
    stopped: str | None  # why the record stopped (too long, too many commands); None: complete

    def recording(self) -> Recording:
        """The run as a ``Recording``: its scenario holds the timeline as flown (each event at
        its step's time), its commands the same events at their step indices."""
        sc = Scenario.model_validate(
            {
                **self.header.model_dump(exclude={"duration", "events"}),
                "duration": max(self.steps, 1) * self.dt,
                "events": [ev.model_copy(update={"at": i * self.dt}) for i, ev in self.commands],
            }
        )
        used = {"" if sc.checkpoint is None else sc.checkpoint}
        used |= {ev.name for _, ev in self.commands if isinstance(ev, SwapCheckpoint)}
        return Recording(
            code_version=_code_version(),
            seed=sc.seed,
            preset=sc.preset,
            steps=self.steps,
            scenario=sc,
            checkpoints={k: RecordedCheckpoint(file=f, sha256=h) for k, (f, h) in self.files.items() if k in used},
            commands=[Command(step=i, event=ev) for i, ev in self.commands],
            compiled=self.compiled,
        )


class LiveRun:
    """The current run's timeline and record; every method runs in the sim thread, between steps.

    Disturbances are named in events (``live3``...) and numbered for the API by ``api_ids``, a
    counter the runner keeps for its whole life: an id a client holds never names an item of a
    later run, while the loop's own item ids restart with each run as a headless run's do (the
    turbulence streams are seeded from them).
    """

    def __init__(
        self,
        loop: ClosedLoop,
        ctx: EventContext,
        infos: dict[str, CheckpointInfo],
        key: str,
        api_ids: Iterator[int],
        *,
        timeline: Sequence[tuple[int, Event]] = (),
        steps: int | None = None,
        name: str = "live",
        description: str = "",
    ) -> None:
        self.ctx, self.infos = ctx, infos
        self.checkpoint = infos[key]
        self.header = Scenario(
            name=name,
            description=description,
            trajectory=loop.trajectory,
            preset=loop.params.preset,
            seed=loop.seed,
            duration=loop.params.dt,
            checkpoint=key or None,
            ude=loop.ude_enabled,
            noise=loop.disturbances.noise_enabled,
            reference=loop.reference_mode,
            initial=InitialState(x0=tuple(loop.state.x[0].tolist())),
            plant=loop.params.plant,
        )
        self.dt, self.compiled = loop.params.dt, loop.compiled
        self.timeline = list(timeline)
        self.end_step = steps
        self.finished = False
        self.applied = 0  # timeline events applied
        self.last: str | None = None  # the last timeline event applied, in words
        self.commands: list[tuple[int, Event]] = []
        self.stopped: str | None = None
        self._next = 0
        self._max_steps = int(MAX_DURATION_S / self.dt)
        self._api_ids = api_ids
        self.api_of: dict[int, int] = {}  # the loop's item id -> API id
        self._shown: dict[int, Disturbance] = {}  # the loop's item id -> its published copy
        self._names: dict[int, str] = {}  # API id -> event name
        self._taken = {ev.name for _, ev in self.timeline if isinstance(ev, AddDisturbance)}
        self._fresh = 0
        self._preloaded = set(ctx.models)  # the timeline's checkpoints, kept until the run ends

    # ----- the scenario's timeline -----

    @property
    def next_step(self) -> int | None:
        """The step index of the next timeline event (None: none left)."""
        return self.timeline[self._next][0] if self._next < len(self.timeline) else None

    def apply_due(self, loop: ClosedLoop) -> None:
        """Apply the timeline's events for the step the loop is about to take."""
        i = loop.state.i
        while self._next < len(self.timeline) and self.timeline[self._next][0] <= i:
            self.last = self.apply(loop, self.timeline[self._next][1])
            self._next += 1
            self.applied += 1

    # ----- changes, each applied as an event and noted -----

    def apply(self, loop: ClosedLoop, event: Event) -> str:
        """Apply ``event`` to ``loop`` and note it; a one-line description."""
        if isinstance(event, RemoveDisturbance):
            if event.name not in self.ctx.ids:  # a request removed it already (and that is noted)
                return f"remove {event.name} (removed before)"
            api = self.api_of.pop(self.ctx.ids[event.name], None)
            self._names.pop(api, None)
        what = apply_event(loop, event, self.ctx)
        if isinstance(event, AddDisturbance):
            self._register(event.name)
        elif isinstance(event, SwapCheckpoint):
            self.checkpoint = self.infos[event.name]
        self._note(loop.state.i, event)
        return what

    def add(self, loop: ClosedLoop, item: Disturbance) -> int:
        """Add ``item`` (its start_t counts from now); its API id."""
        while (name := f"live{self._fresh}") in self._taken or name in self.ctx.ids:
            self._fresh += 1
        event = AddDisturbance(at=loop.state.t, name=name, disturbance=item)
        apply_event(loop, event, self.ctx)
        self._note(loop.state.i, event)
        return self._register(name)

    def _register(self, name: str) -> int:
        """The API id of the item just added as ``name``."""
        api = next(self._api_ids)
        self.api_of[self.ctx.ids[name]] = api
        self._names[api] = name
        return api

    def remove(self, loop: ClosedLoop, api: int) -> bool:
        """Remove the item with API id ``api``; False when no such item is active."""
        name = self._names.get(api)
        if name is None or self.ctx.ids.get(name) not in loop.disturbances.items:
            return False
        self.apply(loop, RemoveDisturbance(at=loop.state.t, name=name))
        return True

    def clear(self, loop: ClosedLoop) -> None:
        for item_id in list(loop.disturbances.items):
            self.remove(loop, self.api_of[item_id])

    def set_ude(self, loop: ClosedLoop, enabled: bool) -> bool:
        self.apply(loop, SetUDE(at=loop.state.t, enabled=enabled))
        return loop.ude_enabled

    def swap(self, loop: ClosedLoop, model, info: CheckpointInfo) -> None:
        """Fly ``model`` from now on. A name already flown with other bytes (a replaced file, an
        upload under the same name) gets a key of its own, so the record keeps both sha256."""
        key, n = info.name, 2
        while key in self.ctx.files and self.ctx.files[key][1] != info.sha256:
            key, n = f"{info.name}#{n}", n + 1
        self.ctx.models[key] = model
        self.ctx.files[key] = (info.name, info.sha256)
        self.infos[key] = info
        self.apply(loop, SwapCheckpoint(at=loop.state.t, name=key))
        if key not in self._preloaded:  # flown (its weights copied into the loop): the record needs only its sha256
            del self.ctx.models[key]

    def active(self, loop: ClosedLoop) -> tuple[tuple[int, Disturbance], ...]:
        """(API id, item) of what flies now; each item a copy of its fields alone. The flown
        one keeps state that its steps change (a turbulence field's filters and generator):
        a reader in another thread or process (the sim process's publisher pickles it) must
        not see it change under it, nor carry it."""
        items = loop.disturbances.items
        for i in [i for i in self._shown if i not in items]:
            del self._shown[i]
        for i, d in items.items():
            if i not in self._shown:
                self._shown[i] = type(d).model_construct(**{k: getattr(d, k) for k in type(d).model_fields})
        return tuple((self.api_of[i], self._shown[i]) for i in items)

    # ----- the record -----

    def _note(self, step: int, event: Event) -> None:
        if self.stopped is None and len(self.commands) >= MAX_EVENTS:
            self.stopped = f"the run applied more than {MAX_EVENTS} commands"
        if self.stopped is None:
            self.commands.append((step, event))

    def check_length(self, step: int) -> None:
        if self.stopped is None and step > self._max_steps:
            self.stopped = f"the run is longer than {MAX_DURATION_S:g} s"

    def record(self, steps: int) -> RunRecord:
        return RunRecord(self.header, dict(self.ctx.files), tuple(self.commands), steps, self.dt, self.compiled, self.stopped)


def plant_overrides(loop: ClosedLoop) -> dict[str, dict]:
    """The flown plant's overrides of the model, as /state shows them ({}: none)."""
    plant = loop.params.plant
    d = {} if plant is None else plant.model_dump(mode="json", exclude_none=True)
    return {group: v for group, v in d.items() if v}
