"""One scenario of a ``ClosedLoop`` at one instant, in plain numbers, for displays and the
service (``ClosedLoop.snapshot``): frozen, so one snapshot can be shared by every reader."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class StepForces:
    """The forces and estimates of the step that led to the snapshot."""

    zeta_cmd: list[float]  # (9,) commanded drone forces, UDE compensation included [N]
    zeta_applied: list[float]  # (9,) after the attitude loop [N]
    delta: list[float]  # (12,) true disturbance on the payload, then drones 1-3 [N]
    ude_T_hat: list[float]  # (3,) the UDE's estimate on the payload [N]
    ude_perp_hat: list[list[float]]  # (3, 3) its estimates across the cables [N]
    ude_T_err: float  # |payload estimate error| [N]
    ude_perp_err: list[float]  # (3,) per cable [N]
    payload_error: list[float]  # (3,) x_p - x_p* [m]


@dataclass(frozen=True, slots=True)
class Snapshot:
    """Scenario b of the loop now: its state, its reference, where the bodies are."""

    t: float
    step: int
    x: list[float]  # (18,)
    x_ref: list[float]  # (18,)
    payload_pos: list[float]  # (3,)
    payload_ref: list[float]  # (3,)
    drone_pos: list[list[float]] | None  # (3, 3); None once the scenario left its domain
    quaternions: list[list[float]]  # (3, 4) drone attitudes, w x y z
    body_rates: list[list[float]]  # (3, 3) [rad/s]
    ude_enabled: bool
    alive: bool
    reason: str | None  # why it left its domain
    last: StepForces | None  # None before the first step


__all__ = ["Snapshot", "StepForces"]
