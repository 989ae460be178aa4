"""A scenario is a document: the run (trajectory, preset, seed, duration, start, plant) and a
timeline of events at sim times. JSON or YAML; ``load_scenario`` reads it, ``run_scenario``
flies it headless.

Events apply between steps, before the step whose time they name (the step i nearest to
``at / dt``), exactly where a live command lands: ``apply_event`` is the one function that
changes a ``ClosedLoop`` for an event, for headless runs and the live service alike.

    >>> sc = Scenario.model_validate({"duration": 5, "events": [{"at": 2, "action": "ude", "enabled": False}]})
    >>> tr, log = run_scenario(sc)
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Callable, Literal, Union

import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from sim_core import assets
from sim_core.disturbance import AnyDisturbance
from sim_core.params import PRESET_NAMES, PlantParams, SimParams, error_line, preset, with_plant
from sim_core.reference import TRAJECTORIES, ReferenceStream
from sim_core.state import N_STATE

_Name = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
STATE_MAX = 100.0  # per state component; the domain check refuses anything unphysical
_State = Annotated[tuple[Annotated[float, Field(ge=-STATE_MAX, le=STATE_MAX)], ...], Field(min_length=N_STATE, max_length=N_STATE)]
MAX_DURATION_S = 3600.0
MAX_EVENTS = 10_000


class _Doc(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class _Event(_Doc):
    at: float = Field(ge=0, le=1e7, description="sim time it takes effect [s]")


class AddDisturbance(_Event):
    """Add a disturbance under ``name``; its ``start_t`` counts from the event (0: at once)."""

    action: Literal["add"] = "add"
    name: _Name
    disturbance: AnyDisturbance


class RemoveDisturbance(_Event):
    action: Literal["remove"] = "remove"
    name: _Name


class SetUDE(_Event):
    action: Literal["ude"] = "ude"
    enabled: bool


class SetNoise(_Event):
    """Switch the preset's noise on or off (added noise items keep their own timing)."""

    action: Literal["noise"] = "noise"
    enabled: bool


class SwapCheckpoint(_Event):
    """Fly another checkpoint from here on: a name in the models folder (``assets.checkpoint_path``)."""

    action: Literal["checkpoint"] = "checkpoint"
    name: Annotated[str, Field(min_length=1, max_length=255)]


class SetController(_Event):
    """Fly another controller from here on (``sim_core.controllers``): ``ccm``, ``ccm:NAME``,
    ``lqr``, ``geometric`` or a registered name. The flight's state, the UDE's estimates and the
    attitude loop carry over."""

    action: Literal["controller"] = "controller"
    controller: Annotated[str, Field(min_length=1, max_length=255)]

    _known = field_validator("controller")(classmethod(lambda cls, v: _spec(v)))


class Pause(_Event):
    """A marker only: a live run may pause here, a headless run notes it and flies on."""

    action: Literal["pause"] = "pause"
    note: str = Field("", max_length=500)


Event = Annotated[
    Union[AddDisturbance, RemoveDisturbance, SetUDE, SetNoise, SwapCheckpoint, SetController, Pause], Field(discriminator="action")
]


class InitialState(_Doc):
    """Where the run starts: ``x0`` (18) as given, or the reference's start plus ``error`` (18)."""

    x0: _State | None = None
    error: _State | None = None

    @model_validator(mode="after")
    def _one(self):
        if (self.x0 is None) == (self.error is None):
            raise ValueError("give exactly one of x0 or error")
        return self


class Scenario(_Doc):
    """One headless or live run as a document."""

    name: str = Field("", max_length=120)
    description: str = Field("", max_length=4000)
    trajectory: Literal[TRAJECTORIES] = "figure8"  # type: ignore[valid-type]
    preset: Literal[PRESET_NAMES] = "paper"  # type: ignore[valid-type]
    seed: int = Field(0, ge=0, le=2**31 - 1)
    duration: float = Field(gt=0, le=MAX_DURATION_S, description="sim time flown [s]")
    checkpoint: str | None = Field(None, max_length=255, description="name in the models folder; None: the default")
    controller: str | None = Field(
        None, max_length=255, description="ccm, ccm:NAME, lqr, geometric or a registered name; None or ccm: the N-CCM of ``checkpoint``"
    )
    ude: bool | None = Field(None, description="UDE at the start; None: the preset's")
    noise: bool = Field(True, description="the preset's noise at the start")
    reference: Literal["rk4", "flat"] = "rk4"
    initial: InitialState | None = None
    plant: PlantParams | None = None
    events: list[Event] = Field(default_factory=list, max_length=MAX_EVENTS)

    _known = field_validator("controller")(classmethod(lambda cls, v: v if v is None else _spec(v)))

    @model_validator(mode="after")
    def _timeline(self):
        names: set[str] = set()
        for k, ev in sorted(enumerate(self.events), key=lambda ke: ke[1].at):
            if ev.at > self.duration:
                raise _field_error(f"events.{k}.at", f"{ev.at} s is past the duration ({self.duration} s)")
            if isinstance(ev, AddDisturbance):
                if ev.name in names:
                    raise _field_error(f"events.{k}.name", f"{ev.name!r} is already active at {ev.at} s")
                names.add(ev.name)
            elif isinstance(ev, RemoveDisturbance):
                if ev.name not in names:
                    raise _field_error(f"events.{k}.name", f"no disturbance {ev.name!r} is active at {ev.at} s")
                names.discard(ev.name)
        return self

    def params(self) -> SimParams:
        """The run's SimParams: the preset, the UDE switch, the plant."""
        p = preset(self.preset)
        if self.ude is not None:
            p = p.model_copy(update={"ude": p.ude.model_copy(update={"enabled": self.ude})})
        return with_plant(p, self.plant)

    def timeline(self, dt: float) -> list[tuple[int, Event]]:
        """(step index, event) in the order they apply; a stable sort keeps same-time events in document order."""
        return sorted(((round(ev.at / dt), ev) for ev in self.events), key=lambda ie: ie[0])


def _spec(v: str) -> str:
    from sim_core.controllers import parse_spec

    parse_spec(v)
    return v


class _FieldError(ValueError):
    pass


def _field_error(where: str, msg: str) -> ValueError:
    return _FieldError(f"{where}: {msg}")


class ScenarioError(ValueError):
    """A scenario that cannot be read or flown; the message is one line naming the field."""


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Read a scenario from a .json, .yaml or .yml file; ScenarioError (one line) if it is bad."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ScenarioError(f"scenario {str(path)!r}: {e.strerror or e}") from None
    return parse_scenario(text, source=str(path), yaml_syntax=path.suffix.lower() in (".yaml", ".yml"))


def parse_scenario(text: str, *, source: str = "scenario", yaml_syntax: bool = True) -> Scenario:
    """A scenario from its text (YAML, a superset of JSON, unless ``yaml_syntax`` is False)."""
    try:
        if yaml_syntax:
            import yaml

            doc = yaml.safe_load(text)
        else:
            doc = json.loads(text)
    except Exception as e:  # noqa: BLE001 (yaml and json raise several kinds; all mean "unreadable")
        mark = getattr(e, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark is not None else f" line {e.lineno}" if hasattr(e, "lineno") else ""
        raise ScenarioError(f"{source}:{where} not valid {'YAML' if yaml_syntax else 'JSON'} ({getattr(e, 'problem', None) or type(e).__name__})") from None
    if not isinstance(doc, dict):
        raise ScenarioError(f"{source}: a scenario is a mapping of fields, got {type(doc).__name__}")
    try:
        return Scenario.model_validate(doc)
    except ValidationError as e:
        raise ScenarioError(f"{source}: {error_line(e)}") from None


def named(sc: Scenario) -> list[tuple[tuple, Literal["checkpoint", "controller"], str | None]]:
    """What a scenario flies by name, in document order: (where in the document, what, the name
    or spec), a checkpoint None for the models folder's default. A run loads each before anything
    flies (``build_loop``, the live service's planner), so that a bad name fails first, with its
    place."""
    out: list = [(("checkpoint",), "checkpoint", sc.checkpoint)]
    if sc.controller is not None:
        out.append((("controller",), "controller", sc.controller))
    for k, ev in enumerate(sc.events):
        if isinstance(ev, SwapCheckpoint):
            out.append((("events", k, "name"), "checkpoint", ev.name))
        elif isinstance(ev, SetController):
            out.append((("events", k, "controller"), "controller", ev.controller))
    return out


def checkpoint_names(sc: Scenario) -> set[str]:
    """The checkpoint names (keys of ``EventContext.models``; '' the default) a scenario flies:
    its start's, its swaps' and its controllers' ``ccm:NAME``."""
    from sim_core.controllers import parse_spec

    out = set()
    for _, what, name in named(sc):
        if what == "checkpoint":
            out.add(name or "")
        elif (spec := parse_spec(name))[0] == "ccm" and spec[1] is not None:
            out.add(spec[1])
    return out


# ----- applying events -----


class RecordedCheckpoint(_Doc):
    """A checkpoint as a run flew it: the file in the models folder and its bytes' sha256."""

    file: str = Field(min_length=1, max_length=255, description="file name in the models folder")
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")


def _load_any(models_dir: Path, name: str | None):
    """(CCMModel, RecordedCheckpoint) of a checkpoint name or path (None: the folder's default)."""
    from sim_core.ccm.checkpoint import load_checkpoint

    path = assets.checkpoint_path(name, models_dir)
    model, info = load_checkpoint(path)
    return model, RecordedCheckpoint(file=path.name, sha256=info["sha256"])


@dataclass
class EventContext:
    """What events refer to by name: the ids of added disturbances, the loaded checkpoints and
    controllers, and the checkpoint whose N-CCM a ``ccm`` controller means (the start's, or the
    last swap's).

    load: name -> (CCMModel, RecordedCheckpoint) for a checkpoint not loaded yet (default: by
    name or path, ``assets.checkpoint_path``). The live service loads everything a run names
    with the run's plan, from its models folder only, and then passes one that refuses."""

    models_dir: Path | None = None
    ids: dict[str, int] = field(default_factory=dict)
    models: dict[str, object] = field(default_factory=dict)  # name -> CCMModel, loaded once
    controllers: dict[str, object] = field(default_factory=dict)  # spec -> Controller, built once
    files: dict[str, RecordedCheckpoint] = field(default_factory=dict)  # name -> the file flown
    checkpoint: str | None = None
    load: Callable[[str | None], tuple[object, RecordedCheckpoint]] | None = None

    def model(self, name: str | None):
        """The CCMModel a checkpoint name means (None: the folder's default), loaded once."""
        key = "" if name is None else name
        if key not in self.models:
            load = self.load or (lambda n: _load_any(self.models_dir or assets.models_dir(), n))
            self.models[key], self.files[key] = load(name)
        return self.models[key]

    def controller(self, spec: str | None, params: SimParams):
        """The controller a spec means (None or ``ccm``: the N-CCM of ``checkpoint``), built once;
        an N-CCM's checkpoint is loaded through ``model``, so a recording names its file."""
        from sim_core.controllers import make_controller, parse_spec

        kind, arg = parse_spec(spec or "ccm")
        if kind == "ccm":
            return self.model(arg if arg is not None else self.checkpoint)
        if spec not in self.controllers:
            self.controllers[spec] = make_controller(spec, params=params, models_dir=self.models_dir)
        return self.controllers[spec]


def apply_event(loop, event, ctx: EventContext) -> str:
    """Change ``loop`` (a ``ClosedLoop``) as ``event`` says, between steps; returns a one-line
    description. Added disturbances start at the loop's current time plus their start_t."""
    t = loop.state.t
    if isinstance(event, AddDisturbance):
        d = event.disturbance
        ctx.ids[event.name] = loop.disturbances.add(d.model_copy(update={"start_t": d.start_t + t}))
        return f"add {event.name} ({d.kind})"
    if isinstance(event, RemoveDisturbance):
        i = ctx.ids.pop(event.name, None)
        loop.disturbances.remove(i) if i is not None else None  # an expired one is already gone
        return f"remove {event.name}"
    if isinstance(event, SetUDE):
        loop.set_ude(event.enabled)
        return f"UDE {'on' if event.enabled else 'off'}"
    if isinstance(event, SetNoise):
        loop.disturbances.noise_enabled = event.enabled
        return f"noise {'on' if event.enabled else 'off'}"
    if isinstance(event, SwapCheckpoint):
        loop.set_model(ctx.model(event.name))
        ctx.checkpoint = event.name
        return f"checkpoint {event.name}"
    if isinstance(event, SetController):
        loop.set_controller(ctx.controller(event.controller, loop.params))
        return f"controller {event.controller}"
    if isinstance(event, Pause):
        return f"pause {event.note}".rstrip()
    raise TypeError(f"not a scenario event: {type(event).__name__}")


# ----- flying a scenario headless -----


@dataclass
class LoggedEvent:
    step: int
    t: float
    event: Event
    what: str


def initial_state(sc: Scenario, params: SimParams) -> torch.Tensor | None:
    """x0 (18,) for the scenario's ``initial``, or None for the reference's start."""
    if sc.initial is None:
        return None
    if sc.initial.x0 is not None:
        return torch.tensor(sc.initial.x0, dtype=torch.float64)
    start = ReferenceStream(sc.trajectory, params.physical, params.dt, mode=sc.reference).at(0)[0]
    return start + torch.tensor(sc.initial.error, dtype=torch.float64)


def build_loop(sc: Scenario, *, models_dir=None, compile: bool = False, params: SimParams | None = None):
    """(ClosedLoop at t = 0, EventContext) for the scenario; every checkpoint and controller it
    names is loaded first, so a missing one fails before anything flies. Raises ScenarioError."""
    from sim_core.closed_loop import ClosedLoop

    p = params if params is not None else sc.params()
    ctx = EventContext(models_dir=assets.models_dir(models_dir), checkpoint=sc.checkpoint)
    try:
        # the start's checkpoint whatever flies first: a recording names the default's file
        for _, what, name in named(sc):
            ctx.model(name) if what == "checkpoint" else ctx.controller(name, p)
    except (FileNotFoundError, ValueError, RuntimeError) as e:
        raise ScenarioError(str(e).splitlines()[0]) from None
    first = ctx.controller(sc.controller, p)
    try:
        loop = ClosedLoop(p, first, trajectory=sc.trajectory, x0=initial_state(sc, p), seed=sc.seed, reference_mode=sc.reference, compile=compile)
    except ValueError as e:
        raise ScenarioError(f"initial: {e}") from None
    loop.disturbances.noise_enabled = sc.noise
    return loop, ctx


def run_scenario(
    sc: Scenario, *, duration: float | None = None, models_dir=None, compile: bool = False, progress: bool = False
):
    """Fly the scenario headless: (Traces, [LoggedEvent]). ``duration`` cuts it short (events
    past it do not apply)."""
    loop, ctx = build_loop(sc, models_dir=models_dir, compile=compile)
    dt = loop.params.dt
    T = sc.duration if duration is None else min(duration, sc.duration)
    n = int(round(T / dt))
    return fly(loop, ctx, n, sc.timeline(dt), progress=progress, label=sc.name or sc.trajectory)


class Timeline:
    """(step index, event) pairs in the order they apply, and how far a run has come through them."""

    def __init__(self, items) -> None:
        self.items: list[tuple[int, Event]] = list(items)
        self.applied = 0

    @property
    def next_step(self) -> int | None:
        """The step index of the next event (None: none left)."""
        return self.items[self.applied][0] if self.applied < len(self.items) else None

    def due(self, i: int) -> list[Event]:
        """The events to apply before step i that were not handed out yet."""
        start = self.applied
        while self.applied < len(self.items) and self.items[self.applied][0] <= i:
            self.applied += 1
        return [ev for _, ev in self.items[start : self.applied]]


def fly(loop, ctx: EventContext, n: int, timeline: list[tuple[int, Event]], *, progress: bool = False, label: str = ""):
    """Step ``loop`` n times, applying each (step index, event) of ``timeline`` just before that
    step: (Traces, [LoggedEvent])."""
    from sim_core.traces import Traces

    pending = Timeline(ie for ie in timeline if ie[0] < n)
    log: list[LoggedEvent] = []
    tr = Traces(n, loop.batch)
    it = range(n)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"scenario {label}", unit="step", mininterval=0.5)
    for i in it:
        for ev in pending.due(i):
            log.append(LoggedEvent(i, loop.state.t, ev, apply_event(loop, ev, ctx)))
        tr.append(loop.step())
    tr.alive = loop.state.alive.clone()
    tr.reason = list(loop.state.reason)
    return tr, log
