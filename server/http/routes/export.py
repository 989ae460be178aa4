"""``GET /recording.html``: the live run's last seconds as a self-contained flight page
(``server.scene.page``)."""

from __future__ import annotations

import numpy as np
from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import HTMLResponse

from server.http.deps import SimDep
from server.scene.page import flight_page, sample_flight

LAST_S_RANGE = (1.0, 600.0)  # what GET /recording.html may ask for: up to the ring's 10 minutes


router = APIRouter(tags=["scenarios"])


@router.get(
    "/recording.html",
    response_class=HTMLResponse,
    responses={
        200: {"description": "a self-contained HTML page that plays the flight back", "content": {"text/html": {}}},
        429: {"description": "another page is being built"},
    },
)
def recording(
    sim: SimDep,
    request: Request,
    last_s: float = Query(60.0, ge=LAST_S_RANGE[0], le=LAST_S_RANGE[1], description="seconds of sim time, up to now"),
) -> HTMLResponse:
    """The last ``last_s`` seconds of the running flight (since its last reset, at most the
    trace ring's 10 minutes) as a 3D page with a timeline; it needs no server to open."""
    busy = request.app.state.page_lock  # one page at a time: each one costs the sim thread GIL time
    if not busy.acquire(blocking=False):
        raise HTTPException(429, "another recording is being built; try again when it is done")
    try:
        p = sim.latest
        tr = sim.traces(since=p.status.t - last_s, signals=["x", "x_ref", "attitude"])
        if len(tr["t"]) == 0:  # nothing flown since the reset yet: the state as it stands
            s = p.snapshot
            tr = {"t": np.array([s.t]), "x": np.array([s.x]), "x_ref": np.array([s.x_ref]),
                  "attitude": np.array([np.r_[np.ravel(s.quaternions), np.ravel(s.body_rates)]])}
        title = f"slungsim {p.status.trajectory}, t = {tr['t'][0]:.1f}-{tr['t'][-1]:.1f} s"
        page = flight_page(sample_flight(tr, sim.plant), title=title)
    finally:
        busy.release()
    name = f"slungsim_{p.status.trajectory}_{tr['t'][-1]:.0f}s.html"
    return HTMLResponse(page, headers={"Content-Disposition": f'inline; filename="{name}"'})
