"""Request and response models of the REST API. Every number a request can set is bounded;
the bounds of disturbance timing and noise are sim_core's own (reused, not redefined)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, field_validator, model_validator
from pydantic.json_schema import SkipJsonSchema

from sim_core.disturbance import TARGETS, ForceDisturbance, NoiseDisturbance, WindDisturbance
from sim_core.params import NoiseParams
from sim_core.reference import TRAJECTORIES
from sim_core.state import N_STATE

from server.checkpoints import check_name
from server.runner import SPEED_RANGE, CheckpointInfo, RunState, RunStatus, TwinInfo

FORCE_MAX_N = 50.0  # per component; enough to push the run out of its domain on purpose
WIND_MAX_MS = 30.0
X0_MAX = 100.0  # per state component; the domain check refuses anything unphysical
SEED_MAX = 2**31 - 1
CHECKPOINT_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"

_F = Annotated[float, Field(ge=-FORCE_MAX_N, le=FORCE_MAX_N)]
_W = Annotated[float, Field(ge=-WIND_MAX_MS, le=WIND_MAX_MS)]
Trajectory = Literal[TRAJECTORIES]  # type: ignore[valid-type]


class _Request(BaseModel):
    # strict: a bool is not a number, a string is not a number (JSON's own types only)
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)


class _Response(BaseModel):
    # JSON has no NaN: a stray one goes out as null (state_response drops a failed step's forces
    # whole, so that a number field never holds null).
    model_config = ConfigDict(ser_json_inf_nan="null")


# ----- requests -----


class NoiseRequest(NoiseParams):
    """NoiseParams as a request gives it: strict types, and a kind that adds noise."""

    model_config = ConfigDict(strict=True, allow_inf_nan=False)

    kind: Literal["uniform", "gaussian"]


class _Timing(_Request):
    duration_s: float | None = ForceDisturbance.model_fields["duration_s"]
    ramp_s: float = ForceDisturbance.model_fields["ramp_s"]

    def _timing(self, start_t: float) -> dict:
        return {"start_t": start_t, "duration_s": self.duration_s, "ramp_s": self.ramp_s}


class ForceRequest(_Timing):
    """A force on one body (or each of the four)."""

    target: Literal[TARGETS] = Field(  # type: ignore[valid-type]
        "payload", description="body the force acts on ('all': each of the four)"
    )
    force: list[_F] = Field(min_length=3, max_length=3, description=f"[N], each component within +-{FORCE_MAX_N}")

    def build(self, start_t: float) -> ForceDisturbance:
        return ForceDisturbance(target=self.target, force=tuple(self.force), **self._timing(start_t))


class WindRequest(_Timing):
    """Wind: drag on every body."""

    wind_velocity: list[_W] = Field(
        min_length=3, max_length=3, description=f"air velocity [m/s], each component within +-{WIND_MAX_MS}"
    )

    def build(self, start_t: float) -> WindDisturbance:
        return WindDisturbance(wind_velocity=tuple(self.wind_velocity), **self._timing(start_t))


class ExtraNoiseRequest(_Timing):
    """Extra random force on every body."""

    noise: NoiseRequest = Field(description="kind and scale [N]")

    def build(self, start_t: float) -> NoiseDisturbance:
        return NoiseDisturbance(noise=NoiseParams(**self.noise.model_dump()), **self._timing(start_t))


_KINDS = {"force": "force", "wind_velocity": "wind", "noise": "noise"}


def _kind(body: Any) -> str | None:
    """The variant a body asks for: the one kind key it holds (None: zero or several)."""
    if isinstance(body, BaseModel):
        return {ForceRequest: "force", WindRequest: "wind", ExtraNoiseRequest: "noise"}.get(type(body))
    given = [tag for key, tag in _KINDS.items() if isinstance(body, dict) and key in body]
    return given[0] if len(given) == 1 else None


# The published schema is a oneOf of the three, each closed (additionalProperties: false), so
# "exactly one of force, wind_velocity, noise" is in the schema, not only in the validator.
DisturbanceRequest = Annotated[
    Annotated[ForceRequest, Tag("force")]
    | Annotated[WindRequest, Tag("wind")]
    | Annotated[ExtraNoiseRequest, Tag("noise")],
    Discriminator(
        _kind,
        custom_error_type="one_kind",
        custom_error_message="give exactly one of force, wind_velocity, noise (target goes with force only)",
    ),
]


class UdeRequest(_Request):
    enabled: bool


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
    # 125: room for the '.pt' added to a bare name within check_name's 128
    name: str = Field(
        max_length=125,
        pattern=CHECKPOINT_NAME_PATTERN,
        description="file name in models/, e.g. acc2026_authors.pt ('.pt' may be left out)",
    )

    @field_validator("name", mode="before")
    @classmethod
    def _plain_name(cls, v: Any) -> Any:
        if isinstance(v, str):
            check_name(v)  # its reason ("points outside models/") before the pattern's generic one
        return v

    @field_validator("name")
    @classmethod
    def _with_suffix(cls, v: str) -> str:
        return check_name(v)


class TwinVariant(_Request):
    """What the twin changes; at least one field. A field equal to the main run's flies the same."""

    # minProperties: "at least one" is in the schema, not only in the validator
    model_config = ConfigDict(json_schema_extra={"minProperties": 1})

    # absent, not null: a null would say nothing about the twin
    ude_enabled: bool | SkipJsonSchema[None] = Field(None, description="the twin's UDE on/off")
    checkpoint: Annotated[str, Field(max_length=125, pattern=CHECKPOINT_NAME_PATTERN)] | SkipJsonSchema[None] = Field(
        None,
        description="the twin's controller: a file name in models/ ('.pt' may be left out)",
    )
    attitude: bool | SkipJsonSchema[None] = Field(None, description="the twin's attitude loop on/off")

    @field_validator("ude_enabled", "checkpoint", "attitude", mode="before")
    @classmethod
    def _given(cls, v: Any, info) -> Any:
        if v is None:
            raise ValueError(f"{info.field_name} is null: leave it out to keep the main run's")
        if info.field_name == "checkpoint" and isinstance(v, str):
            check_name(v)
        return v

    @field_validator("checkpoint")
    @classmethod
    def _with_suffix(cls, v: str | None) -> str | None:
        return None if v is None else check_name(v)

    @model_validator(mode="after")
    def _not_empty(self) -> "TwinVariant":
        if self.ude_enabled is None and self.checkpoint is None and self.attitude is None:
            raise ValueError("an empty variant: give at least one of ude_enabled, checkpoint, attitude")
        return self


class TwinRequest(_Request):
    variant: TwinVariant


# ----- responses -----


class Health(_Response):
    status: Literal["ok"] = "ok"
    sim: RunState
    t: float


class ActiveDisturbance(_Response):
    id: int | None = Field(description="None for the preset's own disturbance (not removable)")
    source: Literal["preset", "request"]
    kind: Literal["constant", "noise", "force", "wind"]
    params: dict[str, Any]
    scale_now: float = Field(description="ramp envelope at the current sim time, 0..1")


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


class TwinState(TwinInfo):
    """The twin, as /state shows it beside the main run (same sim time)."""

    model_config = ConfigDict(frozen=True, ser_json_inf_nan="null")

    alive: bool
    reason: str | None = Field(description="why the twin left its domain, if it did (the main run flies on)")
    x: list[float]
    payload_pos: list[float]
    drone_pos: list[list[float]] | None = Field(description="None once the twin left its domain")
    attitudes: Attitudes
    errors: Errors | None = Field(description="None before the twin's first step and when its forces were not finite")


class TwinResponse(_Response):
    twin: TwinInfo


class TwinEnded(_Response):
    ended: bool = Field(description="False when no twin was flying")


class StateResponse(RunStatus):
    x: list[float]
    x_ref: list[float]
    payload_pos: list[float]
    payload_ref: list[float]
    drone_pos: list[list[float]] | None = Field(description="None once the run left its domain")
    attitudes: Attitudes
    # null, not NaN: JSON has no NaN, and a number field holding null would break the schema
    forces: Forces | None = Field(
        description="None before the first step of a run, and when that step's forces were not finite (a failed run)"
    )
    errors: Errors | None = Field(description="None under the same conditions as forces")
    disturbances: list[ActiveDisturbance]
    twin: TwinState | None = Field(None, description="the twin flying beside the run (POST /twin), if any")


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
    active: CheckpointInfo
    max_upload_bytes: int


class Error(_Response):
    """A refusal: the reason in words."""

    detail: str


class CheckpointLoaded(_Response):
    active: CheckpointInfo
