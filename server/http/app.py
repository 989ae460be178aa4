"""The REST control plane: FastAPI over a ``Sim`` (server.contract). Reads use the latest published snapshot;
changes go through the runner's command queue. Bad input is a 4xx with the reason."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, AsyncIterator, Literal

import numpy as np
from fastapi import FastAPI, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, StreamingResponse
from fastapi.routing import APIRoute
from pydantic import ValidationError
from starlette.datastructures import Headers, UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.formparsers import MultiPartException, MultiPartParser
from starlette.routing import Match

from sim_core.ccm.checkpoint import MAX_CHECKPOINT_BYTES, CheckpointError
from sim_core.params import error_line
from sim_core.recording import to_npz
from sim_core.traces import CERTIFICATE_SIGNALS, SIGNALS as STEP_SIGNALS

from server import checkpoints as ckpt
from server import scenarios
from server.http.routes import campaigns as campaign_routes
from server.http.routes import export
from server.campaigns.jobs import Campaigns
from server.http.deps import read_capped
from server.http.encode import TraceBodies
from server.contract import Building, Conflict, LoopNotRunning, Published, RunStatus, Sim
from server.http.schemas import (
    ActiveDisturbance,
    Attitudes,
    CheckpointEntry,
    CheckpointList,
    CheckpointLoaded,
    CheckpointLoadRequest,
    DisturbanceAdded,
    DisturbanceList,
    DisturbanceRequest,
    Error,
    Errors,
    Forces,
    Health,
    ResetRequest,
    ScenarioEntry,
    ScenarioList,
    SpeedRequest,
    StateResponse,
    StepRequest,
    TwinEnded,
    TwinRequest,
    TwinResponse,
    TwinState,
    UdeRequest,
    UdeResponse,
)

DEFAULT_SIGNALS = ("payload_error", "ude_T_err", "ude_perp_err")
SIGNALS = {**STEP_SIGNALS, **CERTIFICATE_SIGNALS}  # what /traces serves
_JSON_BODY_MAX = 64 * 1024
_SCENARIO_BODY_MAX = 8 * 1024 * 1024  # a recording of the most commands a run keeps, its timeline twice
_INLINE_ROWS = 1_000
_MULTIPART_OVERHEAD = 64 * 1024

_CHECKPOINT_BODY = {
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
_BUILDING = (
    "accepted: the run needs a compiled step this service has not built (a preset or reference other than the"
    " served one). The run pauses while it builds (seconds from the compile cache, about a minute cold) and"
    " starts when it is ready; GET /state's build says what is building and when it is done. Plants,"
    " checkpoints, UDE and attitude switches of the served preset never build"
)

# POST /scenario reads its body itself (strict JSON, three forms): its schema, and the models the
# schema refers to, go into the published components.
_SCENARIO_SCHEMA = scenarios.BODY.json_schema(ref_template="#/components/schemas/{model}")
_SCENARIO_DEFS = _SCENARIO_SCHEMA.pop("$defs")
_SCENARIO_REQUEST = {"required": True, "content": {"application/json": {"schema": _SCENARIO_SCHEMA}}}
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
}
# The signals parameter as a pattern, so the schema says which strings are valid.
_SIGNAL_NAME = "|".join(SIGNALS)
_SIGNALS_PATTERN = rf"^\s*({_SIGNAL_NAME})\s*(,\s*({_SIGNAL_NAME})\s*)*$"
_VALIDATION = {"$ref": "#/components/schemas/HTTPValidationError"}
# Refusals every route with a body can give before its handler runs, or that command() gives.
# Added to the routes after they are built, so as content, not as FastAPI's "model".
_ERROR = {"application/json": {"schema": Error.model_json_schema()}}
_BAD_BODY = {"description": "the body is not parsable (not UTF-8, not JSON, a broken form)", "content": _ERROR}
_NOT_RUNNING = {"description": "the sim loop is not running or did not answer", "content": _ERROR}
_INVALID = {"description": "Validation Error", "content": {"application/json": {"schema": _VALIDATION}}}
_TRACES_RESPONSES: dict[int | str, dict[str, Any]] = {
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


def create_app(runner: Sim, *, models_dir: Path, campaigns: Campaigns | None = None) -> FastAPI:
    """The API of one running service; ``campaigns`` serves /campaigns (the owner closes it; one
    of its own, for an app that starts none, when omitted)."""
    campaigns = campaigns or Campaigns(models_dir)
    bodies = TraceBodies()
    app = FastAPI(
        title="slungsim live service",
        description="Three quadrotors and a slung payload under N-CCM + UDE, flying in real time.",
        version="0.1.0",
    )

    @app.exception_handler(RequestValidationError)
    async def invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own handler echoes the input, which fails on NaN/inf (no such thing in JSON).
        errors = [_friendly(e) for e in jsonable_encoder(exc.errors())]
        return JSONResponse({"detail": _finite(errors)}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == 405:
            # Starlette names only the first route matching the path; a path has one per method.
            exc.headers = {**(exc.headers or {}), "Allow": ", ".join(_allowed(app, request))}
        return await http_exception_handler(request, exc)

    def command(fn, *args, loc: tuple[str, ...] = ("body",), **kwargs):
        """Run a runner command, turning its refusals into 4xx/503 (a ValueError: the request's
        content at loc, 422 like any other invalid body)."""
        try:
            return fn(*args, **kwargs)
        except Conflict as e:
            raise HTTPException(409, str(e)) from None
        except LoopNotRunning as e:
            raise HTTPException(503, str(e)) from None
        except ValueError as e:
            raise RequestValidationError([{"type": "value_error", "loc": loc, "msg": str(e)}]) from None

    @app.get("/health", response_model=Health)
    async def health() -> Health:
        st = runner.latest.status
        return Health(sim=st.state, t=st.t)

    @app.get("/state", response_model=StateResponse)
    async def state() -> StateResponse:
        return state_response(runner.latest)

    @app.post("/pause", response_model=RunStatus)
    def pause() -> RunStatus:
        command(runner.pause)
        return runner.latest.status

    @app.post("/resume", response_model=RunStatus, responses={409: {"model": Error, "description": "the run cannot resume"}})
    def resume() -> RunStatus:
        command(runner.resume)
        return runner.latest.status

    @app.post("/reset", response_model=RunStatus, responses={409: {"model": Error, "description": "a build is running: the run starts when it is done"}})
    def reset(req: ResetRequest | None = None) -> RunStatus:
        """Start over at t = 0, a new run and a new recording. An x0 outside the plant's domain,
        or with the cables in one plane (the force allocation is singular there), is refused with
        422 and the run is left alone. Another plant builds nothing (it is the flown step's input);
        a twin starts over with the main run, on the new plant. 409 while a build runs."""
        req = req or ResetRequest()
        plant = "keep" if req.plant is None else req.plant.params()
        loc = ("body", "x0") if req.x0 is not None or req.plant is None else ("body", "plant")
        command(runner.reset, trajectory=req.trajectory, seed=req.seed, x0=req.x0, plant=plant, loc=loc)
        return runner.latest.status

    @app.post("/step", response_model=RunStatus, responses={409: {"model": Error, "description": "the run is not paused, cannot fly on, or a build is running"}})
    def step(req: StepRequest | None = None) -> RunStatus:
        """Fly a paused run a few steps (the twin beside it, a scenario's events at their steps)
        and stay paused: to look at a transient one step at a time. 409 while the run flies."""
        command(runner.step, (req or StepRequest()).steps)
        return runner.latest.status

    @app.post("/speed", response_model=RunStatus)
    def speed(req: SpeedRequest) -> RunStatus:
        command(runner.set_speed, req.speed)
        return runner.latest.status

    @app.post("/ude/toggle", response_model=UdeResponse)
    def ude_toggle(req: UdeRequest | None = None) -> UdeResponse:
        """No body: flip the UDE. {"enabled": bool}: set it."""
        enabled = command(runner.toggle_ude) if req is None else command(runner.set_ude, req.enabled)
        return UdeResponse(ude_enabled=enabled)

    @app.post("/disturbance", response_model=DisturbanceAdded)
    def add_disturbance(req: DisturbanceRequest) -> DisturbanceAdded:
        """A push (``force``), a wind (``wind_velocity``), extra noise (``noise``), or any of
        sim_core's kinds by ``kind``: force, wind, noise, dryden (turbulence), gust (1-cosine),
        constant, with the kind's own fields; its start_t counts from now."""
        item_id = command(runner.add_disturbance, req.item())
        return DisturbanceAdded(id=item_id, active=active_disturbances(runner.latest))

    @app.get("/disturbance", response_model=DisturbanceList)
    async def list_disturbances() -> DisturbanceList:
        return DisturbanceList(active=active_disturbances(runner.latest))

    @app.delete("/disturbance", response_model=DisturbanceList, responses={404: {"description": "no such id"}})
    def clear_disturbances(
        id: int | None = Query(None, ge=1, le=2**62, description="remove only this one; default: all added"),
    ) -> DisturbanceList:
        """Remove the added disturbances (the preset's own constant and noise stay)."""
        if id is None:
            command(runner.clear_disturbances)
        elif not command(runner.remove_disturbance, id):
            raise HTTPException(404, f"no active disturbance with id {id}")
        return DisturbanceList(active=active_disturbances(runner.latest))

    @app.get("/traces", responses=_TRACES_RESPONSES)
    async def traces(
        since: float | None = Query(None, ge=-1e7, le=1e7, description="only rows with t > since [s]"),
        signals: str = Query(
            ",".join(DEFAULT_SIGNALS),
            max_length=1000,
            pattern=_SIGNALS_PATTERN,
            description=f"comma-separated: {', '.join(SIGNALS)}",
        ),
        format: Literal["json", "csv"] = Query("json"),
        run: Literal["main", "twin"] = Query("main", description="the main run, or the twin flying beside it"),
    ) -> Response:
        """The ring buffer (10 min at 100 Hz) of the current run, scenario 0 (the twin's: since its fork)."""
        names = parse_signals(signals)
        try:
            segments = runner.with_traces(lambda st: bodies.plan(st, since=since, names=names, format=format), run=run)
        except LookupError as e:
            raise HTTPException(404, str(e)) from None
        media = "text/csv" if format == "csv" else "application/json"
        chunks = bodies.csv(segments, names, SIGNALS) if format == "csv" else bodies.json(segments, names)
        # Pollers ask for a few new rows: encode inline. A long history streams from a worker
        # thread in pieces (server.http.encode says why), so neither the event loop's other requests
        # nor the sim thread wait for all of it.
        if sum(seg[-1] for seg in segments) <= _INLINE_ROWS:
            return Response(b"".join(chunks), media_type=media)
        return StreamingResponse(chunks, media_type=media)

    @app.post(
        "/twin",
        response_model=TwinResponse,
        responses={
            400: {"model": Error, "description": "a checkpoint name that resolves outside models/, or a body that is not parsable"},
            404: {"model": Error, "description": "no such checkpoint in models/"},
            202: {"model": Building, "description": _BUILDING},
            409: {"model": Error, "description": "the run left its domain or failed (reset first), or a build is already running"},
            422: {**_INVALID, "description": "an empty variant, an unknown field, a file that is no checkpoint"},
        },
    )
    def fork_twin(req: TwinRequest) -> TwinResponse | JSONResponse:
        """Fork a twin from the running system at the next step: the exact state, estimator,
        attitudes, reference and noise stream, flown with the variant's changes. Both then fly
        in lockstep on the same pushes, winds and noise draws; reset, pause and speed act on
        both. A second fork replaces the first. A refused variant leaves everything as it was."""
        v = req.variant
        model = info = None
        if v.checkpoint is not None:
            model, info = loading(ckpt.load_named, models_dir, v.checkpoint, field=("variant", "checkpoint"))
        twin = command(
            runner.fork_twin, model=model, info=info, controller=v.controller, ude_enabled=v.ude_enabled, attitude=v.attitude,
            loc=("body", "variant"),
        )
        if isinstance(twin, Building):
            return JSONResponse(twin.model_dump(), status_code=202)
        return TwinResponse(twin=twin)

    @app.get("/twin", response_model=TwinState, responses={404: {"model": Error, "description": "no twin is flying"}})
    async def get_twin() -> TwinState:
        """The twin flying beside the main run: its variant, where it forked and where it is."""
        twin = twin_state(runner.latest)
        if twin is None:
            raise HTTPException(404, "no twin is flying: POST /twin forks one")
        return twin

    @app.delete("/twin", response_model=TwinEnded)
    def end_twin() -> TwinEnded:
        """End the twin (the main run flies on); ended is false when none was flying."""
        return TwinEnded(ended=command(runner.end_twin))

    @app.get("/checkpoints", response_model=CheckpointList)
    def list_checkpoints() -> CheckpointList:
        active = runner.latest.status.checkpoint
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

    @app.post(
        "/checkpoints/load",
        response_model=CheckpointLoaded,
        openapi_extra={"requestBody": _CHECKPOINT_BODY},
        responses={
            400: {"model": Error, "description": "a name that resolves outside models/, or a body that is not parsable"},
            404: {"model": Error, "description": "no such checkpoint in models/"},
            413: {"model": Error, "description": "over the size limit"},
            415: {"model": Error, "description": "neither JSON nor multipart"},
            422: {**_INVALID, "description": "not a checkpoint, or a refused one (the reason in msg); a bad body"},
        },
    )
    async def load_checkpoint(request: Request) -> CheckpointLoaded:
        """{"name": ...} loads models/NAME; a multipart upload in field ``file`` loads that file.
        The controller swaps between two steps; a refused file leaves it untouched."""
        kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if kind == "application/json":
            name = parse_name(await read_capped(request, _JSON_BODY_MAX))
            model, info = await run_in_threadpool(lambda: loading(ckpt.load_named, models_dir, name, field="name"))
        elif kind == "multipart/form-data":
            data, filename = await read_upload(request)
            model, info = await run_in_threadpool(lambda: loading(ckpt.load_upload, data, filename, field="file"))
        else:
            raise HTTPException(415, "send application/json {\"name\": ...} or multipart/form-data with field 'file'")
        await run_in_threadpool(command, runner.set_model, model, info)
        return CheckpointLoaded(active=info)

    @app.get("/scenarios", response_model=ScenarioList)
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

    @app.post(
        "/scenario",
        response_model=RunStatus,
        openapi_extra={"requestBody": _SCENARIO_REQUEST},
        responses={
            202: {"model": Building, "description": _BUILDING},
            404: {"model": Error, "description": "a shipped name or a checkpoint the service does not have (for a recording: with the sha256 it needs)"},
            409: {"model": Error, "description": "a build is already running: GET /state's build says when it is done"},
            413: {"model": Error, "description": "over the size limit"},
            415: {"model": Error, "description": "not JSON"},
            422: {**_INVALID, "description": "the document is wrong at the named field (past the duration, out of range, an unknown kind...)"},
        },
    )
    async def fly_scenario(request: Request) -> RunStatus | JSONResponse:
        """Reset and fly a scenario in real time: a scenario document (the format of
        ``scenarios/*.yaml``, as JSON), ``{"name": "<shipped name>"}``, or a recording (GET
        /recording?format=json). Its events apply at their steps in the sim thread; at the end of
        its duration the run pauses, and /state says so under ``scenario``. A preset, plant or
        reference other than the flown one flies a loop of its own and ends the twin; if this service
        has no compiled step for it, 202: it is built first, the run paused meanwhile. A plant other than
        the flown one is the flown step's input: nothing is built, and a twin starts over beside it."""
        if request.headers.get("content-type", "").split(";")[0].strip().lower() != "application/json":
            raise HTTPException(415, "send the scenario as application/json")
        body = await read_capped(request, _SCENARIO_BODY_MAX)
        try:
            doc = scenarios.parse(body)
        except ValidationError as e:
            errors = e.errors(include_url=False, include_context=False, include_input=False)
            for err in errors:
                loc = tuple(err["loc"])
                err["loc"] = ("body", *(loc[1:] if loc[:1] and loc[0] in scenarios.TAGS else loc))
            raise RequestValidationError(errors) from None
        building = await run_in_threadpool(command, planning, runner.fly, doc, models_dir, loc=("body", "initial"))
        if isinstance(building, Building):
            return JSONResponse(building.model_dump(), status_code=202)
        return runner.latest.status

    @app.get("/recording", response_class=Response, responses={**_RECORDING_RESPONSES, 503: _NOT_RUNNING})
    def recording(
        format: Literal["npz", "json"] = Query("npz", description="npz: the recording and the traces; json: the recording alone"),
    ) -> Response:
        """The current run (since the last reset or scenario) as one file that ``slungsim replay
        FILE`` flies again headless, bit for bit: the seed, preset, start, plant, the sha256 of
        every checkpoint flown, the code version and every command with the step it took effect
        before; with format=npz also the run's traces (the last 10 minutes the ring holds), which
        the replay compares itself with."""
        rec, traces = command(runner.recording)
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

    app.include_router(export.router(runner))
    app.include_router(campaign_routes.router(campaigns))

    for route in app.routes:
        if isinstance(route, APIRoute) and route.methods & {"POST", "DELETE"}:
            route.responses.setdefault(503, _NOT_RUNNING)
            if route.body_field is not None or route.path in ("/checkpoints/load", "/scenario"):
                route.responses.setdefault(400, _BAD_BODY)

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            comps = FastAPI.openapi(app).setdefault("components", {}).setdefault("schemas", {})
            for name, d in _SCENARIO_DEFS.items():
                if comps.setdefault(name, d) != d:
                    raise RuntimeError(f"two different schemas are named {name!r}")
        return app.openapi_schema

    app.openapi = openapi
    return app


# ----- helpers -----


def _allowed(app: FastAPI, request: Request) -> list[str]:
    """Every method some route serves at the request's path."""
    methods: set[str] = set()
    for route in app.router.routes:
        match, _ = route.matches({**request.scope, "method": "GET"})
        if match != Match.NONE and getattr(route, "methods", None):
            methods |= route.methods
    return sorted(methods)


def _friendly(err: dict) -> dict:
    """A validation error, with the signals pattern replaced by the names it stands for."""
    if tuple(err.get("loc", ())) == ("query", "signals") and err.get("type") == "string_pattern_mismatch":
        unknown = [n.strip() for n in str(err.get("input", "")).split(",") if n.strip() not in SIGNALS]
        shown = ", ".join(map(repr, unknown))[:300] or "an empty name"
        err = {**err, "msg": f"unknown signal(s) {shown}; known: {', '.join(SIGNALS)}"}
        err.pop("ctx", None)
    return err


def _all_finite(s: dict, fields) -> bool:
    return all(np.isfinite(np.asarray(s[k], dtype=float)).all() for k in fields)


def _forces_errors(s: dict) -> tuple[Forces | None, Errors | None]:
    """A snapshot's forces and errors; a step that went NaN (the run failed on it) has none to
    report: null, not NaN."""
    if "zeta_cmd" in s and _all_finite(s, Forces.model_fields) and _all_finite(s, Errors.model_fields):
        return Forces(**{k: s[k] for k in Forces.model_fields}), Errors(**{k: s[k] for k in Errors.model_fields})
    return None, None


def state_response(p: Published) -> StateResponse:
    s = p.snapshot
    forces, errors = _forces_errors(s)
    return StateResponse(
        **dict(p.status),
        x=s["x"],
        x_ref=s["x_ref"],
        payload_pos=s["payload_pos"],
        payload_ref=s["payload_ref"],
        drone_pos=s["drone_pos"],
        attitudes=Attitudes(quaternions=s["quaternions"], body_rates=s["body_rates"]),
        forces=forces,
        errors=errors,
        disturbances=active_disturbances(p),
        twin=twin_state(p),
    )


def twin_state(p: Published) -> TwinState | None:
    if p.twin is None or p.twin_snapshot is None:
        return None
    s = p.twin_snapshot
    _, errors = _forces_errors(s)
    return TwinState(
        **dict(p.twin),
        alive=s["alive"],
        reason=s["reason"],
        x=s["x"],
        payload_pos=s["payload_pos"],
        drone_pos=s["drone_pos"],
        attitudes=Attitudes(quaternions=s["quaternions"], body_rates=s["body_rates"]),
        errors=errors,
    )


def active_disturbances(p: Published) -> list[ActiveDisturbance]:
    """The preset's constant and base noise, then what requests added."""
    t, dist = p.status.t, p.base_disturbance
    constant = {"delta": list(dist.constant)}
    out = [ActiveDisturbance(id=None, source="preset", kind="constant", params=constant, scale_now=1.0)]
    if dist.noise.kind != "none":
        on = dist.noise.off_at is None or t < dist.noise.off_at
        out.append(
            ActiveDisturbance(id=None, source="preset", kind="noise", params=dist.noise.model_dump(), scale_now=float(on))
        )
    for item_id, d in p.disturbances:
        params = d.model_dump(mode="json", exclude={"kind"})
        out.append(ActiveDisturbance(id=item_id, source="request", kind=d.kind, params=params, scale_now=d.envelope(t)))
    return out


def _finite(obj: Any) -> Any:
    """obj with every NaN/inf float replaced by its name as a string."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def parse_signals(spec: str) -> list[str]:
    names = [s.strip() for s in spec.split(",")]
    unknown = [n for n in names if n not in SIGNALS]
    if unknown:
        raise HTTPException(400, f"unknown signal(s) {', '.join(map(repr, unknown))}; known: {', '.join(SIGNALS)}")
    return list(dict.fromkeys(names))


def loading(fn, *args, field: str | tuple[str, ...]):
    """Run a checkpoint loader, turning its refusals into 4xx: a file that is no checkpoint is
    well-formed content that cannot be processed, 422 at the body's field like any invalid body."""
    try:
        return fn(*args)
    except ckpt.BadCheckpointName as e:
        raise HTTPException(400, str(e)) from None
    except ckpt.CheckpointNotFound as e:
        raise HTTPException(404, str(e)) from None
    except CheckpointError as e:
        loc = ("body", *field) if isinstance(field, tuple) else ("body", field)
        raise RequestValidationError([{"type": "value_error", "loc": loc, "msg": str(e)}]) from None


def planning(fn, *args):
    """Run a scenario planner, turning its refusals into 404 or a 422 at the field."""
    try:
        return fn(*args)
    except scenarios.PlanError as e:
        if e.status != 422:
            raise HTTPException(e.status, str(e)) from None
        raise RequestValidationError([{"type": "value_error", "loc": ("body", *e.loc), "msg": str(e)}]) from None


def parse_name(body: bytes) -> str:
    try:
        return CheckpointLoadRequest.model_validate_json(body).name
    except ValidationError as e:
        raise RequestValidationError(e.errors(include_url=False, include_context=False, include_input=False)) from None


async def read_upload(request: Request) -> tuple[bytes, str | None]:
    body = await read_capped(request, MAX_CHECKPOINT_BYTES + _MULTIPART_OVERHEAD)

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

