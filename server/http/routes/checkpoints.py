"""The checkpoints in models/, and swapping the flown N-CCM for one of them or an upload."""

from __future__ import annotations

from typing import AsyncIterator

from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from starlette.datastructures import Headers, UploadFile
from starlette.formparsers import MultiPartException, MultiPartParser

from sim_core.ccm.checkpoint import MAX_CHECKPOINT_BYTES

from server import checkpoints as ckpt
from server.http.deps import INVALID, ModelsDir, SimDep, loading, read_capped, validation_errors
from server.http.schemas import CheckpointEntry, CheckpointList, CheckpointLoaded, CheckpointLoadRequest, Error

JSON_BODY_MAX = 64 * 1024
MULTIPART_OVERHEAD = 64 * 1024
_BODY = {
    "required": True,
    "content": {
        "application/json": {"schema": CheckpointLoadRequest.model_json_schema()},
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "properties": {"file": {"type": "string", "format": "binary"}},
                "required": ["file"],
                "additionalProperties": False,
            }
        },
    },
}

router = APIRouter(tags=["checkpoints"])


@router.get("/checkpoints", response_model=CheckpointList)
def list_checkpoints(sim: SimDep, models_dir: ModelsDir) -> CheckpointList:
    active = sim.latest.status.checkpoint
    entries = [
        CheckpointEntry(**c, active=active.source == "models/" and c["name"] == active.name)
        for c in ckpt.list_checkpoints(models_dir)
    ]
    return CheckpointList(
        checkpoints=entries,
        default=ckpt.default_name(models_dir)[0],
        active=active,
        max_upload_bytes=MAX_CHECKPOINT_BYTES,
    )


@router.post(
    "/checkpoints/load",
    response_model=CheckpointLoaded,
    openapi_extra={"requestBody": _BODY},
    responses={
        400: {"model": Error, "description": "a name that resolves outside models/, or a body that is not parsable"},
        404: {"model": Error, "description": "no such checkpoint in models/"},
        413: {"model": Error, "description": "over the size limit"},
        415: {"model": Error, "description": "neither JSON nor multipart"},
        422: {**INVALID, "description": "not a checkpoint, or a refused one (the reason in msg); a bad body"},
    },
)
async def load_checkpoint(sim: SimDep, models_dir: ModelsDir, request: Request) -> CheckpointLoaded:
    """{"name": ...} loads models/NAME; a multipart upload in field ``file`` loads that file.
    The controller swaps between two steps; a refused file leaves it untouched."""
    kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if kind == "application/json":
        field = "name"
        name = parse_name(await read_capped(request, JSON_BODY_MAX))
        file = await run_in_threadpool(loading, ckpt.read_named, models_dir, name, field=field)
    elif kind == "multipart/form-data":
        field = "file"
        file = ckpt.uploaded(*await read_upload(request))
    else:
        raise HTTPException(415, "send application/json {\"name\": ...} or multipart/form-data with field 'file'")
    info = await run_in_threadpool(loading, sim.set_checkpoint, file, field=field)
    return CheckpointLoaded(active=info)


def parse_name(body: bytes) -> str:
    try:
        return CheckpointLoadRequest.model_validate_json(body).name
    except ValidationError as e:
        raise RequestValidationError(validation_errors(e)) from None


async def read_upload(request: Request) -> tuple[bytes, str | None]:
    body = await read_capped(request, MAX_CHECKPOINT_BYTES + MULTIPART_OVERHEAD)

    async def once() -> AsyncIterator[bytes]:
        yield body

    try:
        form = await MultiPartParser(Headers(raw=request.headers.raw), once(), max_files=1, max_fields=8).parse()
    except MultiPartException as e:
        raise HTTPException(400, f"bad multipart body: {e.message}") from None
    part = form.get("file")
    if not isinstance(part, UploadFile):
        msg = "multipart upload needs the checkpoint file in field 'file'"
        raise RequestValidationError([{"type": "missing", "loc": ("body", "file"), "msg": msg}])
    extra = sorted(k for k in form.keys() if k != "file")
    if extra:  # the schema says additionalProperties: false; ignoring them would break that
        msg = f"unexpected form field(s) {', '.join(map(repr, extra))[:200]}; send only field 'file'"
        raise RequestValidationError([{"type": "extra_forbidden", "loc": ("body", extra[0]), "msg": msg}])
    data = await part.read()
    if len(data) > MAX_CHECKPOINT_BYTES:
        raise HTTPException(413, f"{len(data)} bytes is over the {MAX_CHECKPOINT_BYTES}-byte checkpoint limit")
    return data, part.filename
