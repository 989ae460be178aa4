"""Turning a scenario document, a shipped name or a recording into a ``RunPlan`` for the runner
(the sim process): every checkpoint it names loaded from the models folder (plain file names
only) and, for a recording, checked by sha256; a loop of its own when its preset or reference is
not the flown one."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from sim_core.ccm.checkpoint import CheckpointError
from sim_core.closed_loop import ClosedLoop, check_initial_state
from sim_core.params import preset, with_plant
from sim_core.recording import Recording
from sim_core.reference import ReferenceStream
from sim_core.scenario import Scenario, SwapCheckpoint, initial_state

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
    p, dt = _plan(sc, runner, models_dir, _named(sc), pinned=None)
    p.steps = int(round(sc.duration / dt))
    p.timeline = sc.timeline(dt)
    return p


def plan_recording(rec: Recording, runner: Runner, models_dir: Path) -> RunPlan:
    """A recording: its commands at their steps, for the steps it flew, on the very checkpoints
    it flew (by sha256)."""
    named = [(("checkpoints", key, "file"), key) for key in rec.checkpoints]
    p, _ = _plan(rec.scenario, runner, models_dir, named, pinned=rec)
    p.steps = rec.steps
    p.timeline = [(c.step, c.event) for c in rec.commands]
    return p


def _named(sc: Scenario) -> list[tuple[tuple, str]]:
    """(where, ctx key) of every checkpoint a scenario names ('' the models folder's default)."""
    out = [(("checkpoint",), sc.checkpoint or "")]
    out += [(("events", k, "name"), ev.name) for k, ev in enumerate(sc.events) if isinstance(ev, SwapCheckpoint)]
    return out


def _plan(sc: Scenario, runner: Runner, models_dir: Path, named, *, pinned: Recording | None) -> tuple[RunPlan, float]:
    out = RunPlan(trajectory=sc.trajectory, seed=sc.seed, noise=sc.noise, name=sc.name or "scenario", description=sc.description)
    for loc, key in named:
        if key in out.ctx.models:
            continue
        if pinned is not None:
            need, label = pinned.checkpoints[key], key or "the default checkpoint"
            try:
                model, info = _load(models_dir, need.file, loc)
            except PlanError as e:
                why = f"models/ has no {need.file}" if e.status == 404 else str(e)
                raise PlanError(f"the recording needs {label!r} ({need.file}, sha256 {need.sha256}); {why}", status=e.status, loc=e.loc) from None
            if info.sha256 != need.sha256:
                raise PlanError(
                    f"the recording needs {label!r} ({need.file}) with sha256 {need.sha256}; models/{info.name} has sha256 {info.sha256}",
                    status=404,
                )
        else:
            model, info = _load(models_dir, key or ckpt.default_name(models_dir)[0], loc)
        out.ctx.models[key], out.ctx.files[key], out.infos[key] = model, (info.name, info.sha256), info
    out.checkpoint = sc.checkpoint or ""
    params = with_plant(preset(sc.preset), sc.plant)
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
            # its compiled step, if the process has none for it yet, is built by the runner (``Runner.fly``)
            out.loop = ClosedLoop(
                params, out.ctx.models[out.checkpoint], trajectory=sc.trajectory, x0=out.x0, seed=sc.seed,
                reference_mode=sc.reference, compile=cur.compiled,
            )
        except ValueError as e:
            raise PlanError(str(e), loc=("initial",) if sc.initial is not None else ("plant",)) from None
    return out, params.dt


def _load(models_dir: Path, name: str, loc: tuple):
    try:
        return ckpt.load_named(models_dir, name)
    except ckpt.BadCheckpointName as e:
        raise PlanError(str(e), loc=loc) from None
    except ckpt.CheckpointNotFound as e:
        raise PlanError(str(e), status=404) from None
    except CheckpointError as e:
        raise PlanError(str(e), loc=loc) from None
