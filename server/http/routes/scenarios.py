"""Scenarios and recordings: the shipped list, flying a document live, the run's recording."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError

from sim_core.params import error_line
from sim_core.recording import to_npz

from server import scenarios
from server.contract import Building, RunStatus
from server.http.deps import BUILDING, INVALID, NOT_RUNNING, ModelsDir, SimDep, command, planning, read_capped, validation_errors
from server.http.schemas import Error, ScenarioEntry, ScenarioList

BODY_MAX = 8 * 1024 * 1024  # a recording of the most commands a run keeps, its timeline twice
# POST /scenario reads its body itself (strict JSON, three forms): its schema, and the models the
# schema refers to, go into the published components (server.http.app).
_SCHEMA = scenarios.BODY.json_schema(ref_template="#/components/schemas/{model}")
SCHEMA_DEFS = _SCHEMA.pop("$defs")
_REQUEST = {"required": True, "content": {"application/json": {"schema": _SCHEMA}}}
_RECORDING_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "description": "format=npz: the traces.npz arrays of the run and its recording (JSON) under 'recording';"
        " format=json: the recording alone. `slungsim replay FILE` flies either",
        "content": {
            "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
            "application/json": {"schema": {"$ref": "#/components/schemas/Recording"}},
        },
    },
    409: {"model": Error, "description": "the run is past what a recording keeps (an hour, 10,000 commands): reset"},
    503: NOT_RUNNING,
}

router = APIRouter(tags=["scenarios"])


@router.get("/scenarios", response_model=ScenarioList)
def list_scenarios() -> ScenarioList:
    """The shipped scenarios; POST /scenario {"name": ...} flies one."""
    return ScenarioList(
        scenarios=[
            ScenarioEntry(
                name=name, title=sc.name, description=sc.description, trajectory=sc.trajectory,
                duration=sc.duration, events=len(sc.events),
            )
            for name, sc in scenarios.shipped().items()
        ]
    )


@router.post(
    "/scenario",
    response_model=RunStatus,
    openapi_extra={"requestBody": _REQUEST},
    responses={
        202: {"model": Building, "description": BUILDING},
        404: {"model": Error, "description": "a shipped name or a checkpoint the service does not have (for a recording: with the sha256 it needs)"},
        409: {"model": Error, "description": "a build is already running: GET /state's build says when it is done"},
        413: {"model": Error, "description": "over the size limit"},
        415: {"model": Error, "description": "not JSON"},
        422: {**INVALID, "description": "the document is wrong at the named field (past the duration, out of range, an unknown kind...)"},
    },
)
async def fly_scenario(sim: SimDep, models_dir: ModelsDir, request: Request) -> RunStatus | JSONResponse:
    """Reset and fly a scenario in real time: a scenario document (the format of
    ``scenarios/*.yaml``, as JSON), ``{"name": "<shipped name>"}``, or a recording (GET
    /recording?format=json). Its events apply at their steps in the sim thread; at the end of
    its duration the run pauses, and /state says so under ``scenario``. A preset, plant or
    reference other than the flown one flies a loop of its own and ends the twin; if this service
    has no compiled step for it, 202: it is built first, the run paused meanwhile. A plant other than
    the flown one is the flown step's input: nothing is built, and a twin starts over beside it."""
    if request.headers.get("content-type", "").split(";")[0].strip().lower() != "application/json":
        raise HTTPException(415, "send the scenario as application/json")
    body = await read_capped(request, BODY_MAX)
    try:
        doc = scenarios.parse(body)
    except ValidationError as e:
        errors = validation_errors(e)
        for err in errors:
            loc = tuple(err["loc"])
            err["loc"] = ("body", *(loc[1:] if loc[:1] and loc[0] in scenarios.TAGS else loc))
        raise RequestValidationError(errors) from None
    building = await run_in_threadpool(command, planning, sim.fly, doc, models_dir, loc=("body", "initial"))
    if isinstance(building, Building):
        return JSONResponse(building.model_dump(), status_code=202)
    return sim.latest.status


@router.get("/recording", response_class=Response, responses=_RECORDING_RESPONSES)
def recording(
    sim: SimDep,
    format: Literal["npz", "json"] = Query("npz", description="npz: the recording and the traces; json: the recording alone"),
) -> Response:
    """The current run (since the last reset or scenario) as one file that ``slungsim replay
    FILE`` flies again headless, bit for bit: the seed, preset, start, plant, the sha256 of
    every checkpoint flown, the code version and every command with the step it took effect
    before; with format=npz also the run's traces (the last 10 minutes the ring holds), which
    the replay compares itself with."""
    rec, traces = sim.recording()
    if rec.stopped:
        raise HTTPException(409, f"no recording of this run: {rec.stopped}; POST /reset starts a new one")
    try:
        doc = rec.recording()
    except ValidationError as e:  # the record is checked as a recording before it goes out
        raise HTTPException(409, f"this run's record is not a valid recording ({error_line(e)})") from None
    if format == "json":
        body, media, name = doc.model_dump_json().encode(), "application/json", "recording.json"
    else:
        body, media, name = to_npz(doc, traces), "application/octet-stream", "recording.npz"
    return Response(body, media_type=media, headers={"content-disposition": f'attachment; filename="{name}"'})
