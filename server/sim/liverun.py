"""The live run: how it started, what a scenario still has to apply (a ``sim_core.scenario.Timeline``),
and every command applied with the index of the step it took effect before, in the
``sim_core.recording.Recorder`` a headless run keeps, so that ``slungsim replay`` flies the run
again bit for bit.

Every change a request or the panel makes to the run is a scenario event applied through
``sim_core.scenario.apply_event``, the function a headless run uses, and noted. The sim thread
owns the ``LiveRun`` (``Runner``); readers get a ``Record`` copy and make the ``Recording`` from
it in their own thread.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterator, Literal, Sequence

import torch

from sim_core.closed_loop import ClosedLoop
from sim_core.controllers import parse_spec
from sim_core.disturbance import Disturbance
from sim_core.params import PlantParams
from sim_core.recording import Recorder
from sim_core.scenario import (
    AddDisturbance,
    Event,
    EventContext,
    InitialState,
    RemoveDisturbance,
    Scenario,
    SetController,
    SetUDE,
    SwapCheckpoint,
    Timeline,
    apply_event,
)

if TYPE_CHECKING:
    from server.contract import CheckpointInfo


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
    checkpoint: str | None = None  # key in ctx of the N-CCM to start with; None: the flown one
    controller: str | None = None  # the controller to start with, as ``sim_core.controllers`` names it; None: that N-CCM
    ctx: EventContext = field(default_factory=EventContext)
    flies: list = field(default_factory=list)  # every controller the run flies, its first one first
    infos: dict[str, CheckpointInfo] = field(default_factory=dict)  # ctx key -> what /state shows
    timeline: list[tuple[int, Event]] = field(default_factory=list)  # (step index, event)
    steps: int | None = None  # a scenario's length in steps; None: a free run
    name: str = "live"
    description: str = ""


class LiveRun:
    """The current run's timeline and record; every method runs in the sim thread, between steps.

    A disturbance has three ids, each for its own reader: its name in events (``live3``...),
    which the recording replays by; the loop's item id, which restarts with each run as a
    headless run's does (the turbulence streams are seeded from it); and the API id from
    ``api_ids``, a counter the runner keeps for its whole life, so that an id a client holds
    never names an item of a later run.
    """

    def __init__(
        self,
        loop: ClosedLoop,
        ctx: EventContext,
        infos: dict[str, CheckpointInfo],
        key: str,
        api_ids: Iterator[int],
        *,
        controller: str | None = None,
        timeline: Sequence[tuple[int, Event]] = (),
        steps: int | None = None,
        name: str = "live",
        description: str = "",
    ) -> None:
        self.ctx, self.infos = ctx, infos
        self.checkpoint = infos[key]  # the N-CCM's weights: flown, or flown again by a ``ccm`` switch
        self.controller = controller  # the controller flown, by name; None: that N-CCM
        start = Scenario(
            name=name,
            description=description,
            trajectory=loop.trajectory,
            preset=loop.params.preset,
            seed=loop.seed,
            duration=loop.params.dt,
            checkpoint=key or None,
            controller=controller,
            ude=loop.ude_enabled,
            noise=loop.disturbances.noise_enabled,
            reference=loop.reference_mode,
            initial=InitialState(x0=tuple(loop.state.x[0].tolist())),
            plant=loop.params.plant,
        )
        self.dt = loop.params.dt
        self.recorder = Recorder(start, ctx.files, dt=self.dt, compiled=loop.compiled)
        self.timeline = Timeline(timeline)
        self.end_step = steps
        self.finished = False
        self.last: str | None = None  # the last timeline event applied, in words
        self._api_ids = api_ids
        self.api_of: dict[int, int] = {}  # the loop's item id -> API id
        self._shown: dict[int, Disturbance] = {}  # the loop's item id -> its published copy
        self._names: dict[int, str] = {}  # API id -> event name
        self._taken = {ev.name for _, ev in self.timeline.items if isinstance(ev, AddDisturbance)}
        self._fresh = 0
        self._preloaded = set(ctx.models)  # the timeline's checkpoints, kept until the run ends

    # ----- the scenario's timeline -----

    def apply_due(self, loop: ClosedLoop) -> None:
        """Apply the timeline's events for the step the loop is about to take."""
        for event in self.timeline.due(loop.state.i):
            self.last = self.apply(loop, event)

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
            self.checkpoint, self.controller = self.infos[event.name], None
        elif isinstance(event, SetController):
            kind, arg = parse_spec(event.controller)
            self.controller = None if event.controller == "ccm" else event.controller
            if kind == "ccm":
                self.checkpoint = self.infos[arg if arg is not None else self.ctx.checkpoint or ""]
        self.recorder.note(loop.state.i, event)
        return what

    def add(self, loop: ClosedLoop, item: Disturbance) -> int:
        """Add ``item`` (its start_t counts from now); its API id."""
        while (name := f"live{self._fresh}") in self._taken or name in self.ctx.ids:
            self._fresh += 1
        event = AddDisturbance(at=loop.state.t, name=name, disturbance=item)
        apply_event(loop, event, self.ctx)
        self.recorder.note(loop.state.i, event)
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
        while key in self.ctx.files and self.ctx.files[key].sha256 != info.sha256:
            key, n = f"{info.name}#{n}", n + 1
        self.ctx.models[key] = model
        self.ctx.files[key] = info.recorded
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

    @property
    def flying(self) -> str:
        """The controller flown, as a spec: ``ccm`` for the N-CCM of ``checkpoint``."""
        return self.controller or "ccm"


def plant_overrides(loop: ClosedLoop) -> dict[str, dict]:
    """The flown plant's overrides of the model, as /state shows them ({}: none)."""
    plant = loop.params.plant
    d = {} if plant is None else plant.model_dump(mode="json", exclude_none=True)
    return {group: v for group, v in d.items() if v}
