"""Turning a scenario document, a shipped name or a recording into a ``RunPlan`` for the runner
(the sim process): every checkpoint it names loaded from the models folder (plain file names
only) and, for a recording, checked by sha256; every controller it names designed; a loop of
its own when its preset or reference is not the flown one. Nothing is loaded or designed later,
in the sim thread."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from sim_core.ccm.checkpoint import CheckpointError
from sim_core.closed_loop import ClosedLoop, check_initial_state
from sim_core.controllers import BUILT_IN, parse_spec
from sim_core.params import preset, with_plant
from sim_core.recording import Recording, refusal
from sim_core.reference import ReferenceStream
from sim_core.scenario import Scenario, initial_state, named

from server import checkpoints as ckpt
from server.scenarios import PlanError, ShippedName, shipped
from server.sim.liverun import RunPlan

if TYPE_CHECKING:
    from server.sim.runner import Runner


def plan(doc: Scenario | ShippedName | Recording, runner: Runner, models_dir: Path) -> RunPlan:
    """The run that flies ``doc`` on ``runner``: its checkpoints loaded, its loop built when the
    preset or reference is not the flown one (another plant is the flown loop's input). PlanError
    names what is wrong."""
    if isinstance(doc, ShippedName):
        table = shipped()
        if doc.name not in table:
            raise PlanError(f"no shipped scenario {doc.name!r} (available: {', '.join(table) or 'none'})", status=404)
        return plan_scenario(table[doc.name], runner, models_dir)
    if isinstance(doc, Recording):
        return plan_recording(doc, runner, models_dir)
    return plan_scenario(doc, runner, models_dir)


def plan_scenario(sc: Scenario, runner: Runner, models_dir: Path) -> RunPlan:
    """A scenario document: its events at their steps, paused at its duration."""
    p, dt = _plan(sc, runner, models_dir, pinned=None)
    p.steps = int(round(sc.duration / dt))
    p.timeline = sc.timeline(dt)
    return p


def plan_recording(rec: Recording, runner: Runner, models_dir: Path) -> RunPlan:
    """A recording: its commands at their steps, for the steps it flew, on the very checkpoints
    it flew (by sha256)."""
    p, _ = _plan(rec.scenario, runner, models_dir, pinned=rec)
    p.steps = rec.steps
    p.timeline = [(c.step, c.event) for c in rec.commands]
    return p


def _plan(sc: Scenario, runner: Runner, models_dir: Path, *, pinned: Recording | None) -> tuple[RunPlan, float]:
    out = RunPlan(trajectory=sc.trajectory, seed=sc.seed, noise=sc.noise, name=sc.name or "scenario", description=sc.description)
    out.checkpoint, out.controller = sc.checkpoint or "", sc.controller
    params = with_plant(preset(sc.preset), sc.plant)  # the UDE switch is the run's input, not its structure
    ctx = out.ctx
    ctx.checkpoint, ctx.load = out.checkpoint, _loaded_only  # loaded here, from models/, and never by a path
    if pinned is not None:
        for key in pinned.checkpoints:
            _pinned(out, models_dir, pinned, key)
    switches = []  # what flies after each swap or switch: with the start's, the steps a compiled run needs
    for loc, what, name in named(sc):  # a recording's scenario holds its commands as flown
        if what == "checkpoint":
            if (name or "") not in ctx.models:
                _checkpoint(out, models_dir, name or "", name or ckpt.default_name(models_dir)[0], loc)
        else:
            try:
                kind, arg = parse_spec(name)
            except ValueError as e:
                raise PlanError(str(e), loc=loc) from None
            if kind not in BUILT_IN:
                raise PlanError(f"controller {name!r}: the live service flies the built-in kinds only ({', '.join(BUILT_IN)})", loc=loc)
            if arg is not None and arg not in ctx.models:
                _checkpoint(out, models_dir, arg, arg, loc)
        flown = ctx.model(name) if what == "checkpoint" else ctx.controller(name, params)  # designed here, not in the sim thread
        if loc[0] == "events":
            switches.append(flown)
    out.flies = [ctx.controller(sc.controller, params), *switches]
    out.ude = params.ude.enabled if sc.ude is None else sc.ude
    out.x0 = initial_state(sc, params)
    cur = runner.loop
    if sc.reference == cur.reference_mode and params.model_copy(update={"plant": None}) == cur.params.model_copy(update={"plant": None}):
        if params.plant != cur.params.plant:  # the flown loop on another plant: its step's input
            start = out.x0 if out.x0 is not None else ReferenceStream(sc.trajectory, params.physical, params.dt, mode=sc.reference).at(0)[0]
            try:
                check_initial_state(start.unsqueeze(0), params)
            except ValueError as e:
                raise PlanError(str(e), loc=("initial",) if sc.initial is not None else ("plant",)) from None
            out.plant = params.plant
    else:
        try:
            # its compiled steps, if the process has none for them yet, are built by the runner (``Runner.fly``)
            out.loop = ClosedLoop(
                params, ctx.controller(sc.controller, params), trajectory=sc.trajectory, x0=out.x0, seed=sc.seed,
                reference_mode=sc.reference, compile=cur.compiled,
            )
        except ValueError as e:
            raise PlanError(str(e), loc=("initial",) if sc.initial is not None else ("plant",)) from None
    return out, params.dt


def _checkpoint(out: RunPlan, models_dir: Path, key: str, name: str, loc: tuple) -> None:
    model, info = _load(models_dir, name, loc)
    out.ctx.models[key], out.ctx.files[key], out.infos[key] = model, info.recorded, info


def _pinned(out: RunPlan, models_dir: Path, rec: Recording, key: str) -> None:
    need = rec.checkpoints[key]
    try:
        _checkpoint(out, models_dir, key, need.file, ("checkpoints", key, "file"))
    except PlanError as e:
        if e.status != 404:
            raise
        have = None
    else:
        have = out.infos[key].sha256
    if why := refusal(key, need, have, folder="models/", path=f"models/{need.file}"):
        raise PlanError(why, status=404)


def _loaded_only(name):
    """A run loads nothing in the sim thread: everything it names was loaded by its plan."""
    raise LookupError(f"checkpoint {name!r} was not loaded with the run's plan")


def _load(models_dir: Path, name: str, loc: tuple):
    try:
        return ckpt.load_named(models_dir, name)
    except ckpt.BadCheckpointName as e:
        raise PlanError(str(e), loc=loc) from None
    except ckpt.CheckpointNotFound as e:
        raise PlanError(str(e), status=404) from None
    except CheckpointError as e:
        raise PlanError(str(e), loc=loc) from None
