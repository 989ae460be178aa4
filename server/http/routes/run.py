"""The run itself: health, state, pause and resume, single steps, reset, speed and the UDE."""

from __future__ import annotations

from fastapi import APIRouter

from server.contract import RunStatus
from server.http.deps import SimDep, command
from server.http.schemas import Error, Health, ResetRequest, SpeedRequest, StateResponse, StepRequest, UdeRequest, UdeResponse
from server.http.views import state_response

router = APIRouter(tags=["run"])


@router.get("/health", response_model=Health)
async def health(sim: SimDep) -> Health:
    st = sim.latest.status
    return Health(sim=st.state, t=st.t)


@router.get("/state", response_model=StateResponse)
async def state(sim: SimDep) -> StateResponse:
    return state_response(sim.latest)


@router.post("/pause", response_model=RunStatus)
def pause(sim: SimDep) -> RunStatus:
    sim.pause()
    return sim.latest.status


@router.post("/resume", response_model=RunStatus, responses={409: {"model": Error, "description": "the run cannot resume"}})
def resume(sim: SimDep) -> RunStatus:
    sim.resume()
    return sim.latest.status


@router.post(
    "/step", response_model=RunStatus,
    responses={409: {"model": Error, "description": "the run is not paused, cannot fly on, or a build is running"}},
)
def step(sim: SimDep, req: StepRequest | None = None) -> RunStatus:
    """Fly a paused run a few steps (the twin beside it, a scenario's events at their steps)
    and stay paused: to look at a transient one step at a time. 409 while the run flies."""
    sim.step((req or StepRequest()).steps)
    return sim.latest.status


@router.post(
    "/reset", response_model=RunStatus,
    responses={409: {"model": Error, "description": "a build is running: the run starts when it is done"}},
)
def reset(sim: SimDep, req: ResetRequest | None = None) -> RunStatus:
    """Start over at t = 0, a new run and a new recording. An x0 outside the plant's domain,
    or with the cables in one plane (the force allocation is singular there), is refused with
    422 and the run is left alone. Another plant builds nothing (it is the flown step's input);
    a twin starts over with the main run, on the new plant. 409 while a build runs."""
    req = req or ResetRequest()
    plant = "keep" if req.plant is None else req.plant.params()
    loc = ("body", "x0") if req.x0 is not None or req.plant is None else ("body", "plant")
    command(sim.reset, trajectory=req.trajectory, seed=req.seed, x0=req.x0, plant=plant, loc=loc)
    return sim.latest.status


@router.post("/speed", response_model=RunStatus)
def speed(sim: SimDep, req: SpeedRequest) -> RunStatus:
    sim.set_speed(req.speed)
    return sim.latest.status


@router.post("/ude/toggle", response_model=UdeResponse)
def ude_toggle(sim: SimDep, req: UdeRequest | None = None) -> UdeResponse:
    """No body: flip the UDE. {"enabled": bool}: set it."""
    enabled = sim.toggle_ude() if req is None else sim.set_ude(req.enabled)
    return UdeResponse(ude_enabled=enabled)
