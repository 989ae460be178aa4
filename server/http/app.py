"""The REST control plane: FastAPI over a ``Sim`` (server.contract), one router per resource
(``server.http.routes``). Reads use the latest published run; changes are the loop's commands.
Bad input is a 4xx with the reason."""

from __future__ import annotations

import math
import threading
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request, Response
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from server.campaigns.jobs import Campaigns
from server.contract import Conflict, LoopNotRunning, Sim
from server.http.deps import BAD_BODY, NOT_RUNNING
from server.http.encode import TraceBodies
from server.http.routes import campaigns as campaign_routes
from server.http.routes import checkpoints, disturbances, export, run, scenarios, traces, twin

# the routes that command the loop (503 when it is gone); the campaigns' run in processes of their own
LOOP_ROUTERS = (run.router, disturbances.router, traces.router, twin.router, checkpoints.router, scenarios.router, export.router)
# the routes that read their body themselves, so FastAPI does not know they have one
_OWN_BODY = ("/checkpoints/load", "/scenario")


def create_app(sim: Sim, *, models_dir: Path, campaigns: Campaigns | None = None) -> FastAPI:
    """The API of one running service; ``campaigns`` serves /campaigns (the owner closes it; one
    of its own, for an app that starts none, when omitted)."""
    app = FastAPI(
        title="slungsim live service",
        description="Three quadrotors and a slung payload under N-CCM + UDE, flying in real time.",
        version="0.1.0",
    )
    app.state.sim, app.state.models_dir = sim, models_dir
    app.state.campaigns = campaigns or Campaigns(models_dir)
    app.state.bodies, app.state.page_lock = TraceBodies(), threading.Lock()

    @app.exception_handler(RequestValidationError)
    async def invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
        # FastAPI's own handler echoes the input, which fails on NaN/inf (no such thing in JSON).
        errors = [_friendly(e) for e in jsonable_encoder(exc.errors())]
        return JSONResponse({"detail": _finite(errors)}, status_code=422)

    @app.exception_handler(Conflict)
    async def conflict(_request: Request, exc: Conflict) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(LoopNotRunning)
    async def not_running(_request: Request, exc: LoopNotRunning) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=503)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> Response:
        if exc.status_code == 405:
            # Starlette names only the first route matching the path; a path has one per method.
            exc.headers = {**(exc.headers or {}), "Allow": ", ".join(_allowed(request))}
        return await http_exception_handler(request, exc)

    for router in LOOP_ROUTERS:
        for route in router.routes:
            if isinstance(route, APIRoute) and route.methods & {"POST", "DELETE"}:
                route.responses.setdefault(503, NOT_RUNNING)
                if route.body_field is not None or route.path in _OWN_BODY:
                    route.responses.setdefault(400, BAD_BODY)
        app.include_router(router)
    app.include_router(campaign_routes.router)

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            comps = FastAPI.openapi(app).setdefault("components", {}).setdefault("schemas", {})
            for name, d in scenarios.SCHEMA_DEFS.items():
                if comps.setdefault(name, d) != d:
                    raise RuntimeError(f"two different schemas are named {name!r}")
        return app.openapi_schema

    app.openapi = openapi
    return app


def _allowed(request: Request) -> list[str]:
    """Every method some route serves at the request's path."""
    methods: set[str] = set()
    for route in (r for router in (*LOOP_ROUTERS, campaign_routes.router) for r in router.routes):
        match, _ = route.matches({**request.scope, "method": "GET"})
        if match != Match.NONE and getattr(route, "methods", None):
            methods |= route.methods
    return sorted(methods)


def _friendly(err: dict) -> dict:
    """A validation error, with the signals pattern replaced by the names it stands for."""
    if tuple(err.get("loc", ())) == ("query", "signals") and err.get("type") == "string_pattern_mismatch":
        known = traces.SIGNALS
        unknown = [n.strip() for n in str(err.get("input", "")).split(",") if n.strip() not in known]
        shown = ", ".join(map(repr, unknown))[:300] or "an empty name"
        err = {**err, "msg": f"unknown signal(s) {shown}; known: {', '.join(known)}"}
        err.pop("ctx", None)
    return err


def _finite(obj: Any) -> Any:
    """obj with every NaN/inf float replaced by its name as a string."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj
