"""What the routes share: the running loop and the models folder as dependencies, the body
readers, and the mapping of the loop's refusals to HTTP statuses."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Callable, TypeVar

from fastapi import Depends, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError

from sim_core.ccm.checkpoint import CheckpointError

from server import checkpoints as ckpt
from server import scenarios
from server.campaigns.jobs import Campaigns
from server.contract import Sim
from server.http.encode import TraceBodies
from server.http.schemas import Error

T = TypeVar("T")


def _sim(request: Request) -> Sim:
    return request.app.state.sim


def _models_dir(request: Request) -> Path:
    return request.app.state.models_dir


def _campaigns(request: Request) -> Campaigns:
    return request.app.state.campaigns


def _bodies(request: Request) -> TraceBodies:
    return request.app.state.bodies


SimDep = Annotated[Sim, Depends(_sim)]
ModelsDir = Annotated[Path, Depends(_models_dir)]
CampaignsDep = Annotated[Campaigns, Depends(_campaigns)]
BodiesDep = Annotated[TraceBodies, Depends(_bodies)]

# Refusals every route with a body can give before its handler runs, or that command() gives;
# added to the routes once the app has them (server.http.app), as content, not as a model.
ERROR = {"application/json": {"schema": Error.model_json_schema()}}
BAD_BODY = {"description": "the body is not parsable (not UTF-8, not JSON, a broken form)", "content": ERROR}
NOT_RUNNING = {"description": "the sim loop is not running or did not answer", "content": ERROR}
INVALID = {"description": "Validation Error", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/HTTPValidationError"}}}}
BUILDING = (
    "accepted: the run needs a compiled step this service has not built (a preset or reference other than the"
    " served one). The run pauses while it builds (seconds from the compile cache, about a minute cold) and"
    " starts when it is ready; GET /state's build says what is building and when it is done. Plants,"
    " checkpoints, UDE and attitude switches of the served preset never build"
)


def command(fn: Callable[..., T], *args: Any, loc: tuple[str, ...] = ("body",), **kwargs: Any) -> T:
    """Run a command of the loop whose ValueError names the request's content at loc: 422, like
    any other invalid body. (Conflict and LoopNotRunning are the app's handlers': 409 and 503.)"""
    try:
        return fn(*args, **kwargs)
    except CheckpointError:
        raise  # loading()'s, at the checkpoint's own field
    except ValueError as e:
        raise RequestValidationError([{"type": "value_error", "loc": loc, "msg": str(e)}]) from None


def loading(fn: Callable[..., T], *args: Any, field: str | tuple[str, ...], **kwargs: Any) -> T:
    """Run what reads or loads a checkpoint (a reader here, a command whose sim process loads it),
    turning its refusals into 4xx: a file that is no checkpoint is well-formed content that cannot
    be processed, 422 at the body's field like any invalid body."""
    try:
        return fn(*args, **kwargs)
    except ckpt.BadCheckpointName as e:
        raise HTTPException(400, str(e)) from None
    except ckpt.CheckpointNotFound as e:
        raise HTTPException(404, str(e)) from None
    except CheckpointError as e:
        loc = ("body", *field) if isinstance(field, tuple) else ("body", field)
        raise RequestValidationError([{"type": "value_error", "loc": loc, "msg": str(e)}]) from None


def planning(fn: Callable[..., T], *args: Any) -> T:
    """Run a scenario planner, turning its refusals into 404 or a 422 at the field."""
    try:
        return fn(*args)
    except scenarios.PlanError as e:
        if e.status != 422:
            raise HTTPException(e.status, str(e)) from None
        raise RequestValidationError([{"type": "value_error", "loc": ("body", *e.loc), "msg": str(e)}]) from None


def validation_errors(e: ValidationError) -> list[dict]:
    return e.errors(include_url=False, include_context=False, include_input=False)


async def read_capped(request: Request, limit: int) -> bytes:
    """The request body, refusing (413) anything over limit bytes without reading it all."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise HTTPException(413, f"request body of {declared} bytes is over the {limit}-byte limit")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise HTTPException(413, f"request body is over the {limit}-byte limit")
        chunks.append(chunk)
    return b"".join(chunks)
