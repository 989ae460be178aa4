"""The published run (``server.contract.Published``) as the API's responses: /state, the twin,
the disturbances."""

from __future__ import annotations

import numpy as np

from sim_core.snapshot import Snapshot, StepForces

from server.contract import Published
from server.http.schemas import ActiveDisturbance, Attitudes, Errors, Forces, StateResponse, TwinState


def _all_finite(f: StepForces, fields) -> bool:
    return all(np.isfinite(np.asarray(getattr(f, k), dtype=float)).all() for k in fields)


def _forces_errors(s: Snapshot) -> tuple[Forces | None, Errors | None]:
    """A snapshot's forces and errors; a step that went NaN (the run failed on it) has none to
    report: null, not NaN."""
    f = s.last
    if f is not None and _all_finite(f, Forces.model_fields) and _all_finite(f, Errors.model_fields):
        return Forces(**{k: getattr(f, k) for k in Forces.model_fields}), Errors(**{k: getattr(f, k) for k in Errors.model_fields})
    return None, None


def _bodies(s: Snapshot) -> dict:
    """What /state shows of the main run and of the twin alike."""
    attitudes = Attitudes(quaternions=s.quaternions, body_rates=s.body_rates)
    return {"x": s.x, "payload_pos": s.payload_pos, "drone_pos": s.drone_pos, "attitudes": attitudes}


def state_response(p: Published) -> StateResponse:
    s = p.snapshot
    forces, errors = _forces_errors(s)
    return StateResponse(
        **dict(p.status), **_bodies(s), x_ref=s.x_ref, payload_ref=s.payload_ref, forces=forces, errors=errors,
        disturbances=active_disturbances(p), twin=twin_state(p),
    )


def twin_state(p: Published) -> TwinState | None:
    if p.twin is None or p.twin_snapshot is None:
        return None
    s = p.twin_snapshot
    return TwinState(**dict(p.twin), **_bodies(s), alive=s.alive, reason=s.reason, errors=_forces_errors(s)[1])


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
