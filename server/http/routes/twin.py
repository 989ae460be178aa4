"""The A/B twin: fork one from the running system, read it, end it."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException
from fastapi.responses import JSONResponse

from server import checkpoints as ckpt
from server.contract import Building
from server.http.deps import BUILDING, INVALID, ModelsDir, SimDep, command, loading
from server.http.schemas import Error, TwinEnded, TwinRequest, TwinResponse, TwinState
from server.http.views import twin_state

router = APIRouter(tags=["twin"])


@router.post(
    "/twin",
    response_model=TwinResponse,
    responses={
        400: {"model": Error, "description": "a checkpoint name that resolves outside models/, or a body that is not parsable"},
        404: {"model": Error, "description": "no such checkpoint in models/"},
        202: {"model": Building, "description": BUILDING},
        409: {"model": Error, "description": "the run left its domain or failed (reset first), or a build is already running"},
        422: {**INVALID, "description": "an empty variant, an unknown field, a file that is no checkpoint"},
    },
)
def fork_twin(sim: SimDep, models_dir: ModelsDir, req: TwinRequest) -> TwinResponse | JSONResponse:
    """Fork a twin from the running system at the next step: the exact state, estimator,
    attitudes, reference and noise stream, flown with the variant's changes. Both then fly
    in lockstep on the same pushes, winds and noise draws; reset, pause and speed act on
    both. A second fork replaces the first. A refused variant leaves everything as it was."""
    v, field = req.variant, ("variant", "checkpoint")
    file = None if v.checkpoint is None else loading(ckpt.read_named, models_dir, v.checkpoint, field=field)
    twin = loading(
        command, sim.fork_twin, checkpoint=file, controller=v.controller, ude_enabled=v.ude_enabled, attitude=v.attitude,
        loc=("body", "variant"), field=field,
    )
    if isinstance(twin, Building):
        return JSONResponse(twin.model_dump(), status_code=202)
    return TwinResponse(twin=twin)


@router.get("/twin", response_model=TwinState, responses={404: {"model": Error, "description": "no twin is flying"}})
async def get_twin(sim: SimDep) -> TwinState:
    """The twin flying beside the main run: its variant, where it forked and where it is."""
    twin = twin_state(sim.latest)
    if twin is None:
        raise HTTPException(404, "no twin is flying: POST /twin forks one")
    return twin


@router.delete("/twin", response_model=TwinEnded)
def end_twin(sim: SimDep) -> TwinEnded:
    """End the twin (the main run flies on); ended is false when none was flying."""
    return TwinEnded(ended=sim.end_twin())
