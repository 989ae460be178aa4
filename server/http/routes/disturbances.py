"""Disturbances added while the run flies: pushes, winds, noise and every sim_core kind."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Query

from server.http.deps import SimDep
from server.http.schemas import DisturbanceAdded, DisturbanceList, DisturbanceRequest
from server.http.views import active_disturbances

router = APIRouter(tags=["disturbances"])


@router.post("/disturbance", response_model=DisturbanceAdded)
def add_disturbance(sim: SimDep, req: DisturbanceRequest) -> DisturbanceAdded:
    """A push (``force``), a wind (``wind_velocity``), extra noise (``noise``), or any of
    sim_core's kinds by ``kind``: force, wind, noise, dryden (turbulence), gust (1-cosine),
    constant, with the kind's own fields; its start_t counts from now."""
    item_id = sim.add_disturbance(req.item())
    return DisturbanceAdded(id=item_id, active=active_disturbances(sim.latest))


@router.get("/disturbance", response_model=DisturbanceList)
async def list_disturbances(sim: SimDep) -> DisturbanceList:
    return DisturbanceList(active=active_disturbances(sim.latest))


@router.delete("/disturbance", response_model=DisturbanceList, responses={404: {"description": "no such id"}})
def clear_disturbances(
    sim: SimDep,
    id: int | None = Query(None, ge=1, le=2**62, description="remove only this one; default: all added"),
) -> DisturbanceList:
    """Remove the added disturbances (the preset's own constant and noise stay)."""
    if id is None:
        sim.clear_disturbances()
    elif not sim.remove_disturbance(id):
        raise HTTPException(404, f"no active disturbance with id {id}")
    return DisturbanceList(active=active_disturbances(sim.latest))
