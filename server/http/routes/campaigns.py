"""REST routes of the service's Monte-Carlo campaigns (``server.campaigns.jobs`` runs them).

POST /campaigns starts one (202, Location: /campaigns/{id}); GET /campaigns/{id} reports its
state and progress, and its summary once done; GET /campaigns/{id}/results gives the
per-scenario table (Parquet or JSON); DELETE /campaigns/{id} cancels it if it flies and forgets it.
"""

from __future__ import annotations

import json
import math
from typing import Any, BinaryIO, Iterator, Literal

from fastapi import APIRouter, HTTPException, Path, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, Field, ValidationError

from server.campaigns.jobs import Busy, CampaignLimits, CampaignRequest, Campaigns, Job, JobState, Refused, parse_request
from server.http.deps import CampaignsDep, read_capped, validation_errors
from server.http.schemas import Error

PARQUET = "application/vnd.apache.parquet"
BODY_MAX_BYTES = 64 * 1024  # a document is a few hundred bytes; the arms are bounded
JSON_ROWS = 500  # rows per piece of a JSON table: the sim thread gets the GIL between pieces
FILE_CHUNK = 256 * 1024
_ID = Path(pattern=r"^[0-9a-f]{12}$", description="the id POST /campaigns returned")
_UNKNOWN = {"model": Error, "description": "no campaign by that id (never started, or deleted)"}


class CampaignProgress(BaseModel):
    done: int = Field(description="flights finished (one flight: one scenario of one arm)")
    total: int = Field(description="scenarios x arms")
    fraction: float = Field(description="share of the scenario-steps flown, 0 to 1")


class CampaignStatus(BaseModel):
    id: str
    state: JobState = Field(description="queued | running | done | failed | cancelled")
    error: str | None = Field(description="why it failed, if it did")
    progress: CampaignProgress
    scenarios: int
    duration: float
    arms: list[str]
    created_at: float = Field(description="Unix time of the POST")
    finished_at: float | None = Field(description="Unix time it ended, if it has")
    results: str | None = Field(description="where the table is, once done")
    summary: dict[str, Any] | None = Field(
        description="once done: the summary `slungsim campaign` writes (per arm: inside_bound_fraction, error quantiles, ...), null for NaN"
    )


class CampaignList(BaseModel):
    campaigns: list[CampaignStatus] = Field(description="oldest first, without their summaries")
    limits: CampaignLimits = Field(description="the service's bounds on a campaign, and how it runs one")


def status(job: Job, *, summary: bool = True) -> CampaignStatus:
    c = job.campaign
    done = job.state == "done"
    return CampaignStatus(
        id=job.id,
        state=job.state,
        error=job.error,
        progress=CampaignProgress(done=job.flights if done else job.flights_done, total=job.flights, fraction=1.0 if done else job.fraction),
        scenarios=c.scenarios,
        duration=c.duration,
        arms=[a.name for a in c.arms],
        created_at=job.created,
        finished_at=job.finished,
        results=f"/campaigns/{job.id}/results" if done else None,
        summary=job.summary if summary else None,
    )


def _inline(schema: dict) -> dict:
    """A JSON schema with its $defs put in place of their references (the document has no
    recursion), so that it can stand inside the OpenAPI document as it is."""
    defs = schema.pop("$defs", {})

    def walk(node):
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                return walk({**defs[ref.removeprefix("#/$defs/")], **{k: v for k, v in node.items() if k != "$ref"}})
            return {k: walk(v) for k, v in node.items()}
        if isinstance(node, list):
            return [walk(v) for v in node]
        return node

    return walk(schema)


_BODY = {"required": True, "content": {"application/json": {"schema": _inline(CampaignRequest.model_json_schema())}}}
_RESULTS = {
    200: {
        "description": "one row per (arm, scenario): the draws, the errors, the settling time, the bound's verdict",
        "content": {PARQUET: {"schema": {"type": "string", "format": "binary"}}, "application/json": {"schema": {"type": "array", "items": {"type": "object"}}}},
    },
    404: _UNKNOWN,
    409: {"model": Error, "description": "not done yet (or it failed): no table"},
}


router = APIRouter(tags=["campaigns"])


def _find(campaigns: Campaigns, job_id: str) -> Job:
    try:
        return campaigns.get(job_id)
    except KeyError:
        raise HTTPException(404, f"no campaign {job_id!r}") from None


@router.post(
    "/campaigns",
    status_code=202,
    response_model=CampaignStatus,
    openapi_extra={"requestBody": _BODY},
    responses={
        202: {"description": "accepted: it flies in a worker process", "headers": {"Location": {"description": "/campaigns/{id}", "schema": {"type": "string"}}}},
        409: {"model": Error, "description": "another campaign is queued or running"},
        413: {"model": Error, "description": f"a body over {BODY_MAX_BYTES} bytes"},
        415: {"model": Error, "description": "not application/json"},
        422: {"description": "a field out of bounds or unknown, a checkpoint not in the models folder", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/HTTPValidationError"}}}},
    },
)
async def start(campaigns: CampaignsDep, request: Request, response: Response) -> CampaignStatus:
    """Fly a campaign document (as `slungsim campaign` reads, within the service's bounds:
    see GET /campaigns) in a worker process at a low priority; one at a time."""
    if request.headers.get("content-type", "").split(";")[0].strip().lower() != "application/json":
        raise HTTPException(415, "send the campaign document as application/json")
    body = await read_capped(request, BODY_MAX_BYTES)
    try:
        c = parse_request(body)
    except ValidationError as e:
        raise RequestValidationError([{**err, "loc": ("body", *err["loc"])} for err in validation_errors(e)]) from None
    try:
        job = await run_in_threadpool(campaigns.submit, c)  # starts a process: off the event loop
    except Refused as e:
        raise RequestValidationError([{"type": "value_error", "loc": ("body", *e.loc), "msg": str(e)}]) from None
    except Busy as e:
        raise HTTPException(409, str(e)) from None
    response.headers["Location"] = f"/campaigns/{job.id}"
    return status(job)


@router.get("/campaigns", response_model=CampaignList)
def list_campaigns(campaigns: CampaignsDep) -> CampaignList:
    return CampaignList(campaigns=[status(j, summary=False) for j in campaigns.jobs()], limits=campaigns.limits)


@router.get("/campaigns/{job_id}", response_model=CampaignStatus, responses={404: _UNKNOWN})
def get_campaign(campaigns: CampaignsDep, job_id: str = _ID) -> CampaignStatus:
    return status(_find(campaigns, job_id))


@router.get("/campaigns/{job_id}/results", responses=_RESULTS)
def results(campaigns: CampaignsDep, job_id: str = _ID, format: Literal["parquet", "json"] = Query("parquet")) -> Response:
    """The per-scenario table of a done campaign; JSON: an array of rows, null for NaN."""
    job = _find(campaigns, job_id)
    if job.state != "done":
        why = f": {job.error}" if job.error else ""
        raise HTTPException(409, f"campaign {job_id} is {job.state}{why}; its table comes once it is done")
    try:  # opened here: a DELETE meanwhile removes the name, not what is being sent
        f = open(job.table_path(), "rb")
    except FileNotFoundError:
        raise HTTPException(404, f"no campaign {job_id!r}") from None
    if format == "json":
        return StreamingResponse(json_rows(f), media_type="application/json")
    headers = {"Content-Disposition": f'attachment; filename="campaign-{job_id}.parquet"'}
    return StreamingResponse(file_chunks(f), media_type=PARQUET, headers=headers)


@router.delete("/campaigns/{job_id}", response_model=CampaignStatus, responses={404: _UNKNOWN})
def delete_campaign(campaigns: CampaignsDep, job_id: str = _ID) -> CampaignStatus:
    """Cancel it if it flies (its worker is stopped) and forget it; its files are removed."""
    try:
        job = campaigns.delete(job_id)
    except KeyError:
        raise HTTPException(404, f"no campaign {job_id!r}") from None
    return status(job, summary=False)


def file_chunks(f: BinaryIO) -> Iterator[bytes]:
    with f:
        while chunk := f.read(FILE_CHUNK):
            yield chunk


def _value(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


def json_rows(f: BinaryIO) -> Iterator[bytes]:
    """The Parquet table in ``f`` as a JSON array of row objects, ``JSON_ROWS`` rows a piece."""
    import pyarrow.parquet as pq

    with f:
        table = pq.ParquetFile(f)
        yield b"["
        sep = ""
        for batch in table.iter_batches(batch_size=JSON_ROWS):
            names = batch.schema.names
            columns = [[_value(v) for v in col.to_pylist()] for col in batch.columns]
            rows = [dict(zip(names, vals)) for vals in zip(*columns)]
            if rows:
                yield (sep + json.dumps(rows, separators=(",", ":"))[1:-1]).encode()
                sep = ","
        yield b"]"
