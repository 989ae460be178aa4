"""GET /traces: the run's trace ring (or the twin's), as JSON or CSV."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Query, Response
from fastapi.responses import StreamingResponse

from sim_core.traces import CERTIFICATE_SIGNALS, SIGNALS as STEP_SIGNALS

from server.http.deps import BodiesDep, SimDep
from server.http.schemas import Error

DEFAULT_SIGNALS = ("payload_error", "ude_T_err", "ude_perp_err")
SIGNALS = {**STEP_SIGNALS, **CERTIFICATE_SIGNALS}  # what /traces serves
INLINE_ROWS = 1_000
# The signals parameter as a pattern, so the schema says which strings are valid.
_SIGNAL_NAME = "|".join(SIGNALS)
SIGNALS_PATTERN = rf"^\s*({_SIGNAL_NAME})\s*(,\s*({_SIGNAL_NAME})\s*)*$"
_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "description": (
            "t (strictly increasing) and one array per signal; CSV with format=csv. ccm_max_eig and"
            " ccm_energy hold a value only at the steps the certificate monitor evaluated (about 10 a"
            " second, and none with serve --no-monitor or on run=twin): null in JSON, nan in CSV at the"
            " others, and at the newest evaluated step until its evaluation (a few ms) is done"
        ),
        "content": {
            "application/json": {"schema": {"type": "object", "additionalProperties": {"type": "array"}}},
            "text/csv": {"schema": {"type": "string"}},
        },
    },
    404: {"model": Error, "description": "run=twin while no twin is flying"},
}

router = APIRouter(tags=["traces"])


@router.get("/traces", responses=_RESPONSES)
async def traces(
    sim: SimDep,
    bodies: BodiesDep,
    since: float | None = Query(None, ge=-1e7, le=1e7, description="only rows with t > since [s]"),
    signals: str = Query(
        ",".join(DEFAULT_SIGNALS),
        max_length=1000,
        pattern=SIGNALS_PATTERN,
        description=f"comma-separated: {', '.join(SIGNALS)}",
    ),
    format: Literal["json", "csv"] = Query("json"),
    run: Literal["main", "twin"] = Query("main", description="the main run, or the twin flying beside it"),
) -> Response:
    """The ring buffer (10 min at 100 Hz) of the current run, scenario 0 (the twin's: since its fork)."""
    names = parse_signals(signals)
    try:
        segments = sim.with_traces(lambda st: bodies.plan(st, since=since, names=names, format=format), run=run)
    except LookupError as e:
        raise HTTPException(404, str(e)) from None
    media = "text/csv" if format == "csv" else "application/json"
    chunks = bodies.csv(segments, names, SIGNALS) if format == "csv" else bodies.json(segments, names)
    # Pollers ask for a few new rows: encode inline. A long history streams from a worker
    # thread in pieces (server.http.encode says why), so neither the event loop's other requests
    # nor the sim thread wait for all of it.
    if sum(seg[-1] for seg in segments) <= INLINE_ROWS:
        return Response(b"".join(chunks), media_type=media)
    return StreamingResponse(chunks, media_type=media)


def parse_signals(spec: str) -> list[str]:
    names = [s.strip() for s in spec.split(",")]
    unknown = [n for n in names if n not in SIGNALS]
    if unknown:
        raise HTTPException(400, f"unknown signal(s) {', '.join(map(repr, unknown))}; known: {', '.join(SIGNALS)}")
    return list(dict.fromkeys(names))
