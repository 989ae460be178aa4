"""Request and response models of the REST API. Every number a request can set is bounded;
the bounds of disturbance timing and noise, of the disturbance kinds and of the plant are
sim_core's own (reused, not redefined)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Discriminator, Field, Tag, field_validator, model_validator
from pydantic.json_schema import SkipJsonSchema
from pydantic_core import PydanticCustomError

from sim_core.disturbance import (
    KINDS,
    ConstantDisturbance,
    Disturbance,
    DrydenTurbulence,
    ForceDisturbance,
    GustDisturbance,
    NoiseDisturbance,
    WindDisturbance,
)
from sim_core.params import DragOverrides, NoiseParams, PhysicalOverrides, PlantParams
from sim_core.reference import TRAJECTORIES
from sim_core.scenario import STATE_MAX
from sim_core.state import N_STATE

from server.checkpoints import NAME_PATTERN as CHECKPOINT_NAME_PATTERN
from server.checkpoints import check_name
from server.contract import SPEED_RANGE, STEP_RANGE, CheckpointInfo, RunState, RunStatus, TwinInfo

FORCE_MAX_N = 50.0  # per component; enough to push the run out of its domain on purpose
WIND_MAX_MS = 30.0
X0_MAX = STATE_MAX
SEED_MAX = 2**31 - 1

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


class _Arrays(BaseModel):
    """A sim_core model as a request gives it: strict validation takes tuples only, and a JSON
    body brings lists for them."""

    @model_validator(mode="before")
    @classmethod
    def _arrays(cls, v: Any) -> Any:
        return {k: tuple(x) if isinstance(x, list) else x for k, x in v.items()} if isinstance(v, dict) else v


_SIM_CONFIG = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class _Kind(_Arrays):
    """A disturbance kind of sim_core as a request gives it: strict JSON types, finite numbers,
    sim_core's fields and bounds; ``start_t`` counts from when it lands."""

    def item(self) -> Disturbance:
        """The sim_core item itself, of the kind class each request names second among its bases."""
        return type(self).__bases__[1].model_validate(self.model_dump())


class _Short(_Kind):
    """A kind with a short form, the body without ``kind`` ({"force": [...]}): the published
    spelling of a push, a wind and extra noise. It starts when it lands, so it has no start_t."""

    @model_validator(mode="before")
    @classmethod
    def _no_start_t(cls, v: Any) -> Any:
        if isinstance(v, dict) and "kind" not in v and "start_t" in v:
            raise PydanticCustomError("extra_forbidden", "start_t: a short form starts when it lands; give kind to delay it")
        return v


class ForceKind(_Short, ForceDisturbance):
    model_config = _SIM_CONFIG
    kind: Literal["force"] = "force"
    force: tuple[_F, _F, _F] = Field(description=f"[N], each component within +-{FORCE_MAX_N}")


class WindKind(_Short, WindDisturbance):
    model_config = _SIM_CONFIG
    kind: Literal["wind"] = "wind"
    wind_velocity: tuple[_W, _W, _W] = Field(description=f"air velocity [m/s], each component within +-{WIND_MAX_MS}")


class NoiseKind(_Short, NoiseDisturbance):
    model_config = _SIM_CONFIG
    kind: Literal["noise"] = "noise"
    noise: NoiseRequest


class DrydenKind(_Kind, DrydenTurbulence):
    model_config = _SIM_CONFIG
    kind: Literal["dryden"]


class GustKind(_Kind, GustDisturbance):
    model_config = _SIM_CONFIG
    kind: Literal["gust"]


class ConstantKind(_Kind, ConstantDisturbance):
    model_config = _SIM_CONFIG
    kind: Literal["constant"]


_SHORT = {"force": "force", "wind_velocity": "wind", "noise": "noise"}  # a short form's key: its kind
_KINDS = (ForceKind, WindKind, NoiseKind, DrydenKind, GustKind, ConstantKind)


def _kind(body: Any) -> str | None:
    """The kind a body asks for: its ``kind``, else the kind of the one short-form key it holds
    (None: zero, several, or an unknown kind)."""
    if isinstance(body, BaseModel):
        return body.kind if type(body) in _KINDS else None
    if not isinstance(body, dict):
        return None
    if "kind" in body:
        return body["kind"] if body["kind"] in KINDS else None
    given = [kind for key, kind in _SHORT.items() if key in body]
    return given[0] if len(given) == 1 else None


# The published schema is a oneOf of the kinds, each closed (additionalProperties: false), so
# "exactly one kind" is in the schema, not only in the validator.
DisturbanceRequest = Annotated[
    Annotated[ForceKind, Tag("force")]
    | Annotated[WindKind, Tag("wind")]
    | Annotated[NoiseKind, Tag("noise")]
    | Annotated[DrydenKind, Tag("dryden")]
    | Annotated[GustKind, Tag("gust")]
    | Annotated[ConstantKind, Tag("constant")],
    Discriminator(
        _kind,
        custom_error_type="one_kind",
        custom_error_message=(
            "give exactly one of force, wind_velocity, noise (target goes with force only),"
            f" or a kind: {', '.join(KINDS)}"
        ),
    ),
]


class UdeRequest(_Request):
    enabled: bool


class SpeedRequest(_Request):
    speed: float = Field(description="sim seconds per wall second", ge=SPEED_RANGE[0], le=SPEED_RANGE[1])


def _integral(v: Any) -> Any:
    """39.0 is the integer 39 to JSON Schema; pydantic's strict int would refuse it."""
    return int(v) if isinstance(v, float) and v.is_integer() else v


class StepRequest(_Request):
    steps: Annotated[int, BeforeValidator(_integral)] = Field(
        1, description="steps of dt to fly (at 100 Hz: 10 ms each)", ge=STEP_RANGE[0], le=STEP_RANGE[1]
    )


class PhysicalRequest(_Arrays, PhysicalOverrides):
    model_config = _SIM_CONFIG


class DragRequest(_Arrays, DragOverrides):
    model_config = _SIM_CONFIG


class PlantRequest(_Request):
    """The flown plant's overrides of the model, sim_core's ``PlantParams``: nested, e.g.
    {"physical": {"m_p": 2.0}}, or by the dotted keys of ``--plant``, e.g. {"physical.m_p": 2.0}.
    Unset fields keep the model's value; {} flies the model itself."""

    physical: PhysicalRequest = PhysicalRequest()
    drag: DragRequest = DragRequest()

    @model_validator(mode="before")
    @classmethod
    def _dotted(cls, v: Any) -> Any:
        if not isinstance(v, dict) or not any(isinstance(k, str) and "." in k for k in v):
            return v
        out: dict[str, Any] = {k: dict(x) if isinstance(x, dict) else x for k, x in v.items() if "." not in k}
        for key, value in v.items():
            if "." in key:
                group, _, name = key.partition(".")
                node = out.setdefault(group, {})
                if not isinstance(node, dict):
                    raise ValueError(f"{group} is given both as a value and by the dotted key {key!r}")
                node[name] = value
        return out

    def params(self) -> PlantParams | None:
        """sim_core's PlantParams (None when nothing is overridden: the model itself)."""
        p = PlantParams(physical=PhysicalOverrides(**self.physical.model_dump()), drag=DragOverrides(**self.drag.model_dump()))
        return p if p.model_dump(exclude_none=True) != {"physical": {}, "drag": {}} else None


class ResetRequest(_Request):
    trajectory: Trajectory | None = Field(None, description="default: the current one")
    seed: int | None = Field(None, ge=0, le=SEED_MAX, description="noise seed; default: the current one")
    x0: list[Annotated[float, Field(ge=-X0_MAX, le=X0_MAX)]] | None = Field(
        None,
        min_length=N_STATE,
        max_length=N_STATE,
        description="initial state (18); default: the reference's initial state. Must lie in the model's domain",
    )
    plant: PlantRequest | None = Field(None, description="the flown plant's overrides; default: the current ones, {}: the model itself")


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
    controller: Literal["ccm", "lqr", "geometric"] | SkipJsonSchema[None] = Field(
        None,
        description=(
            "the twin's control law: ccm (the N-CCM: the main run's weights, or checkpoint's), lqr (LQR at hover)"
            " or geometric (Lee, Sreenath and Kumar, CDC 2013); docs/model.md derives both baselines. A kind no"
            " loop of the service has flown yet builds its compiled step first (202)"
        ),
    )

    @field_validator("ude_enabled", "checkpoint", "attitude", "controller", mode="before")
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
        if self.ude_enabled is None and self.checkpoint is None and self.attitude is None and self.controller is None:
            raise ValueError("an empty variant: give at least one of ude_enabled, checkpoint, attitude, controller")
        if self.checkpoint is not None and self.controller not in (None, "ccm"):
            raise ValueError(f"a checkpoint is the N-CCM's: it cannot fly with controller {self.controller!r}")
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
    kind: Literal[KINDS]  # type: ignore[valid-type]
    params: dict[str, Any] = Field(description="the kind's own fields (sim_core.disturbance), start_t in sim time")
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


class ScenarioEntry(_Response):
    name: str = Field(description="what POST /scenario {\"name\": ...} takes")
    title: str = Field(description="the document's own name")
    description: str
    trajectory: str
    duration: float = Field(description="sim time it flies [s]")
    events: int


class ScenarioList(_Response):
    scenarios: list[ScenarioEntry]


class Error(_Response):
    """A refusal: the reason in words."""

    detail: str


class CheckpointLoaded(_Response):
    active: CheckpointInfo
