"""Request and response models of the REST API. Every number a request can set is bounded;
the bounds of disturbance timing and noise are sim_core's own (reused, not redefined)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictBool, field_validator, model_validator

from sim_core.disturbance import TARGETS, ForceDisturbance, NoiseDisturbance, WindDisturbance
from sim_core.params import NoiseParams
from sim_core.reference import TRAJECTORIES
from sim_core.state import N_STATE

from server.checkpoints import check_name
from server.runner import SPEED_RANGE

FORCE_MAX_N = 50.0  # per component; enough to push the run out of its domain on purpose
WIND_MAX_MS = 30.0
X0_MAX = 100.0  # per state component; the domain check refuses anything unphysical
SEED_MAX = 2**31 - 1

_F = Annotated[float, Field(ge=-FORCE_MAX_N, le=FORCE_MAX_N)]
_W = Annotated[float, Field(ge=-WIND_MAX_MS, le=WIND_MAX_MS)]
Trajectory = Literal[TRAJECTORIES]  # type: ignore[valid-type]


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class _Response(BaseModel):
    # A run that blew up can hold NaN in its last forces; JSON has no NaN, so send null.
    model_config = ConfigDict(ser_json_inf_nan="null")


# ----- requests -----


class DisturbanceRequest(_Request):
    """Exactly one of force, wind_velocity or noise; it starts at the current sim time."""

    target: Literal[TARGETS] = Field(  # type: ignore[valid-type]
        "payload", description="body the force acts on ('all': each of the four); force only"
    )
    force: tuple[_F, _F, _F] | None = Field(None, description=f"force [N], each component within +-{FORCE_MAX_N}")
    wind_velocity: tuple[_W, _W, _W] | None = Field(
        None, description=f"air velocity [m/s] (drag on every body), each component within +-{WIND_MAX_MS}"
    )
    noise: NoiseParams | None = Field(None, description="extra random force on every body: kind and scale [N]")
    duration_s: float | None = ForceDisturbance.model_fields["duration_s"]
    ramp_s: float = ForceDisturbance.model_fields["ramp_s"]

    @model_validator(mode="after")
    def _one_kind(self) -> DisturbanceRequest:
        given = [k for k in ("force", "wind_velocity", "noise") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of force, wind_velocity, noise (got {', '.join(given) or 'none'})")
        if "target" in self.model_fields_set and self.force is None:
            raise ValueError("target applies to force only (wind and noise act on every body)")
        if self.noise is not None and self.noise.kind == "none":
            raise ValueError("noise.kind must be 'uniform' or 'gaussian'")
        return self

    def build(self, start_t: float) -> ForceDisturbance | WindDisturbance | NoiseDisturbance:
        timing = {"start_t": start_t, "duration_s": self.duration_s, "ramp_s": self.ramp_s}
        if self.force is not None:
            return ForceDisturbance(target=self.target, force=self.force, **timing)
        if self.wind_velocity is not None:
            return WindDisturbance(wind_velocity=self.wind_velocity, **timing)
        return NoiseDisturbance(noise=self.noise, **timing)


class UdeRequest(_Request):
    enabled: StrictBool


class SpeedRequest(_Request):
    speed: float = Field(description="sim seconds per wall second", ge=SPEED_RANGE[0], le=SPEED_RANGE[1])


class ResetRequest(_Request):
    trajectory: Trajectory | None = Field(None, description="default: the current one")
    seed: int | None = Field(None, ge=0, le=SEED_MAX, description="noise seed; default: the current one")
    x0: list[Annotated[float, Field(ge=-X0_MAX, le=X0_MAX)]] | None = Field(
        None,
        min_length=N_STATE,
        max_length=N_STATE,
        description="initial state (18); default: the reference's initial state. Must lie in the model's domain",
    )


class CheckpointLoadRequest(_Request):
    name: str = Field(max_length=128, description="file name in models/, e.g. acc2026_authors.pt")

    @field_validator("name")
    @classmethod
    def _plain_name(cls, v: str) -> str:
        return check_name(v)


# ----- responses -----


class Health(_Response):
    status: Literal["ok"] = "ok"
    sim: str = Field(description="running | paused | out-of-domain | failed | stopped")
    t: float


class CheckpointOut(_Response):
    name: str
    sha256: str
    format: str
    source: str = Field(description="'models/' or 'upload'")


class ActiveDisturbance(_Response):
    id: int | None = Field(description="None for the preset's own disturbance (not removable)")
    source: Literal["preset", "request"]
    kind: Literal["constant", "noise", "force", "wind"]
    params: dict[str, Any]
    scale_now: float = Field(description="ramp envelope at the current sim time, 0..1")


class RunStatus(_Response):
    state: str = Field(description="running | paused | out-of-domain | failed | stopped")
    reason: str | None = Field(description="why the run left its domain or failed, if it did")
    t: float
    step: int
    speed: float
    rtf: float = Field(description="real-time factor over the last 2 s of running")
    lag_s: float
    steps: int
    missed_deadlines: int
    lag_resets: int
    step_ms: float
    trajectory: str
    seed: int
    preset: str
    ude_enabled: bool
    checkpoint: CheckpointOut
    warnings: list[str]


class Attitudes(_Response):
    quaternions: list[list[float]] = Field(description="per drone (w, x, y, z)")
    body_rates: list[list[float]] = Field(description="per drone [rad/s]")


class Forces(_Response):
    zeta_cmd: list[float] = Field(description="commanded force (9) after UDE compensation [N]")
    zeta_applied: list[float] = Field(description="force after the attitude loop (9) [N]")
    delta: list[float] = Field(description="true disturbance on payload and drones (12) [N]")
    ude_T_hat: list[float]
    ude_perp_hat: list[list[float]]


class Errors(_Response):
    payload_error: list[float]
    ude_T_err: float
    ude_perp_err: list[float]


class StateResponse(RunStatus):
    x: list[float]
    x_ref: list[float]
    payload_pos: list[float]
    payload_ref: list[float]
    drone_pos: list[list[float]] | None = Field(description="None once the run left its domain")
    attitudes: Attitudes
    forces: Forces | None = Field(description="None before the first step of a run")
    errors: Errors | None
    disturbances: list[ActiveDisturbance]


class DisturbanceAdded(_Response):
    id: int
    active: list[ActiveDisturbance]


class DisturbanceList(_Response):
    active: list[ActiveDisturbance]


class UdeResponse(_Response):
    ude_enabled: bool


class CheckpointEntry(_Response):
    name: str
    size_bytes: int
    description: str | None
    active: bool


class CheckpointList(_Response):
    checkpoints: list[CheckpointEntry]
    default: str
    active: CheckpointOut
    max_upload_bytes: int


class CheckpointLoaded(_Response):
    active: CheckpointOut
