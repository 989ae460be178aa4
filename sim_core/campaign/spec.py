"""The campaign document: what to fly, how the scenarios are spread, and the arms flown on them.

A campaign is N scenarios on one reference. Scenario i's initial error, constant disturbance,
noise level, wind and plant are drawn from ``draw(campaign, i)``, and its noise and turbulence
streams from generators seeded by (seed, i) only, so every arm flies the same draws (common
random numbers) and a scenario's result does not depend on how the campaign is split.

Documents are JSON or YAML; ``load(path)`` raises ``CampaignError`` with one line naming the
field for anything it refuses.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator

from sim_core import assets
from sim_core.params import PRESET_NAMES, error_line
from sim_core.reference import TRAJECTORIES
from sim_core.state import CABLE_PROJ, CABLE_VEL, N_STATE, PAYLOAD_POS, PAYLOAD_VEL

MAX_SCENARIOS = 1_000_000
BLOCKS = {"payload_pos": PAYLOAD_POS, "cable_proj": CABLE_PROJ, "payload_vel": PAYLOAD_VEL, "cable_vel": CABLE_VEL}


class CampaignError(ValueError):
    """A campaign document that cannot be flown; the message is one line."""


class _Doc(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _range(lo: float, hi: float):
    """A (low, high) pair with lo <= low <= high <= hi."""
    Bounded = Annotated[float, Field(ge=lo, le=hi)]
    return tuple[Bounded, Bounded]


def _ordered(v):
    if v is not None and v[0] > v[1]:
        raise ValueError(f"low {v[0]} is above high {v[1]}")
    return v


class InitialError(_Doc):
    """x(0) = x*(0) + e0: per state block a half-width (box) or radius (ball), times ``scale``.

    Ball: uniform in the ball of that radius within each block (the block's dimension counts).
    """

    shape: Literal["box", "ball"] = "box"
    scale: float = Field(1.0, ge=0, le=10, description="multiplies every block's size")
    payload_pos: float = Field(0.1, ge=0, le=2.0, description="payload position [m]")
    cable_proj: float = Field(0.02, ge=0, le=0.3, description="cable projections r_j [m]")
    payload_vel: float = Field(0.1, ge=0, le=5.0, description="payload velocity [m/s]")
    cable_vel: float = Field(0.05, ge=0, le=5.0, description="cable velocities v_j [m/s]")

    @model_validator(mode="after")
    def _fits(self):
        # keeps |r_j| < l for the nominal cable (r = 0.25 m of l = 0.98 m) in every draw
        if self.cable_proj * self.scale > 0.45:
            raise ValueError(f"cable_proj x scale = {self.cable_proj * self.scale:.3g} m exceeds 0.45 m (cables would leave the domain)")
        return self


class BodyForce(_Doc):
    """A constant force on one body, uniform in the box center +- half_width per component [N]."""

    center: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="[N]")
    half_width: float = Field(0.0, ge=0, le=100, description="[N]")

    @field_validator("center")
    @classmethod
    def _finite(cls, v):
        if not all(abs(c) <= 100 for c in v):
            raise ValueError("each component must be within [-100, 100] N")
        return v


class ConstantSpread(_Doc):
    """The constant disturbance delta_c: one box for the payload and one used by each drone
    (drawn separately per drone). The default centres are the paper's delta_c."""

    payload: BodyForce = BodyForce(center=(0.3, -0.2, 0.5))
    drones: BodyForce = BodyForce(center=(0.3, 0.3, 0.3))


class NoiseSpread(_Doc):
    """Per-step noise on all 12 entries: 'uniform' s U(0, 1), 'gaussian' s N(0, 1), with the level
    s drawn per scenario from ``scale``."""

    kind: Literal["none", "uniform", "gaussian"] = "uniform"
    scale: _range(0.0, 50.0) = (0.3, 0.3)
    off_at: float | None = Field(None, ge=0, le=1e6, description="noise is zero from this time on [s]")

    _order = field_validator("scale")(classmethod(lambda cls, v: _ordered(v)))


class WindSpread(_Doc):
    """Mean wind (per axis, uniform in a range) plus Dryden turbulence (MIL-HDBK-1797 low
    altitude, ``sim_core.wind``) whose intensities follow from W_20, drawn per scenario; the air
    velocity acts through each body's quadratic drag. All zero: no wind."""

    mean: tuple[_range(-30.0, 30.0), _range(-30.0, 30.0), _range(-30.0, 30.0)] = ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    wind_speed_20ft: _range(0.0, 30.0) = Field((0.0, 0.0), description="W_20 for the turbulence intensities [m/s]")
    altitude_m: float = Field(10.0, ge=1.0, le=300.0, description="altitude for the length scales [m]")
    airspeed: float = Field(5.0, ge=0.5, le=100.0, description="speed through the frozen field [m/s]")

    @field_validator("mean")
    @classmethod
    def _mean_order(cls, v):
        for r in v:
            _ordered(r)
        return v

    _w20 = field_validator("wind_speed_20ft")(classmethod(lambda cls, v: _ordered(v)))

    @property
    def active(self) -> bool:
        return any(r != (0.0, 0.0) for r in self.mean) or self.wind_speed_20ft != (0.0, 0.0)


class PlantSpread(_Doc):
    """The flown plant apart from the model, as factors on the nominal values (``SimParams.plant``):
    each drawn uniformly in its range per scenario. None: the nominal value."""

    m_p: _range(0.2, 5.0) | None = Field(None, description="payload mass factor")
    m_q: _range(0.2, 5.0) | None = Field(None, description="drone mass factor (all three drones)")
    l: _range(0.8, 1.25) | None = Field(None, description="cable length factor")

    @field_validator("m_p", "m_q", "l")
    @classmethod
    def _order(cls, v):
        return _ordered(v)

    @property
    def active(self) -> bool:
        return any(v is not None for v in (self.m_p, self.m_q, self.l))


class Arm(_Doc):
    """One variant flown on every scenario; None keeps the preset's (or the campaign's) setting."""

    name: str = Field(min_length=1, max_length=40, pattern=r"^[A-Za-z0-9_.+-]+( [A-Za-z0-9_.+-]+)*$")
    ude: bool | None = None
    attitude: bool | None = None
    checkpoint: str | None = Field(None, max_length=200, description="a name in the models folder or a path")
    controller: str | None = Field(
        None,
        max_length=255,
        description="ccm, ccm:NAME, lqr, geometric or a registered name; None or ccm: the N-CCM of the checkpoint",
    )

    @field_validator("controller")
    @classmethod
    def _known(cls, v):
        if v is not None:
            from sim_core.controllers import parse_spec

            parse_spec(v)
        return v

    @property
    def kind(self) -> str:
        """The controller's kind: ccm, lqr, geometric or a registered name."""
        from sim_core.controllers import kind_of

        return kind_of(self.controller)

    @property
    def certified(self) -> bool:
        """Whether the arm flies a contraction-certified law (the N-CCM), whose bound applies."""
        return self.kind == "ccm"


class Campaign(_Doc):
    """N seeded scenarios of one reference, flown once per arm."""

    trajectory: Literal[TRAJECTORIES] = "figure8"  # type: ignore[valid-type]
    preset: Literal[PRESET_NAMES] = "paper"  # type: ignore[valid-type]
    duration: float = Field(10.0, gt=0, le=600, description="seconds flown")
    scenarios: int = Field(ge=1, le=MAX_SCENARIOS, description="N")
    seed: int = Field(0, ge=0, le=2**63 - 1)
    checkpoint: str | None = Field(None, max_length=200, description="default for the arms; None: the models folder's default")
    initial_error: InitialError = InitialError()
    constant: ConstantSpread = ConstantSpread()
    noise: NoiseSpread = NoiseSpread()
    wind: WindSpread = WindSpread()
    plant: PlantSpread = PlantSpread()
    arms: list[Arm] = Field(default_factory=lambda: [Arm(name="default")], min_length=1, max_length=8)
    grid_dt: float = Field(0.1, gt=0, le=10, description="spacing of the error bands' time grid [s]")
    settle_tol_m: float = Field(0.01, gt=0, le=1.0, description="the tolerance of 'time to enter and stay within' [m]")

    @field_validator("arms")
    @classmethod
    def _unique(cls, v):
        names = [a.name for a in v]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"arm names must be unique; repeated: {', '.join(dup)}")
        return v

    @model_validator(mode="after")
    def _checkpoints(self, info: ValidationInfo):
        folder = (info.context or {}).get("models_dir")
        folder = assets.models_dir(folder)
        for k, arm in enumerate(self.arms):
            if arm.kind != "ccm":
                if arm.checkpoint:
                    raise ValueError(f"arms.{k}.checkpoint: the {arm.kind} controller has no checkpoint")
                continue
            if arm.controller and ":" in arm.controller and arm.checkpoint:
                raise ValueError(f"arms.{k}.checkpoint: already named by controller {arm.controller!r}; give it once")
            name = self.ccm_checkpoint(arm)
            try:
                path = assets.checkpoint_path(name, folder)
            except FileNotFoundError as e:
                where = f"arms.{k}.checkpoint" if arm.checkpoint else "checkpoint"
                raise ValueError(f"{where}: {e}") from None
            if not path.is_file():
                raise ValueError(f"{'arms.%d.checkpoint' % k if arm.checkpoint else 'checkpoint'}: no file {str(path)!r}")
        steps = round(self.duration / 0.01)
        if self.scenarios * len(self.arms) * steps > 10**11:
            raise ValueError("scenarios x arms x steps exceeds 1e11 scenario-steps")
        return self

    def ccm_checkpoint(self, arm: Arm) -> str | None:
        """The checkpoint an N-CCM arm names (ccm:NAME, its checkpoint, the campaign's)."""
        spec = arm.controller or ""
        return spec.partition(":")[2] or arm.checkpoint or self.checkpoint

    def checkpoint_of(self, arm: Arm, models_dir: str | os.PathLike | None = None) -> Path:
        return assets.checkpoint_path(self.ccm_checkpoint(arm), assets.models_dir(models_dir))


def parse(data: dict, *, models_dir: str | os.PathLike | None = None, source: str = "campaign") -> Campaign:
    """A validated ``Campaign`` from a plain dict; ``CampaignError`` names the first bad field."""
    if not isinstance(data, dict):
        raise CampaignError(f"{source}: expected a mapping of fields, got {type(data).__name__}")
    try:
        return Campaign.model_validate(data, context={"models_dir": models_dir})
    except ValidationError as e:
        raise CampaignError(f"{source}: {error_line(e)}") from None
    except NotADirectoryError as e:
        raise CampaignError(f"{source}: {e}") from None


def load(path: str | os.PathLike, *, models_dir: str | os.PathLike | None = None) -> Campaign:
    """Read a JSON (.json) or YAML (.yaml/.yml) campaign document."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise CampaignError(f"{p}: cannot read ({e.strerror or e})") from None
    try:
        if p.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as e:  # noqa: BLE001 - a parse error of either format is one line
        raise CampaignError(f"{p}: not valid {'YAML' if p.suffix.lower() in ('.yaml', '.yml') else 'JSON'} ({str(e).splitlines()[0][:160]})") from None
    return parse(data, models_dir=models_dir, source=str(p))


# ----- the draws -----

PARAM_STREAM, NOISE_STREAM, TURBULENCE_STREAM = 0, 1, 2


def rng(seed: int, index: int, stream: int) -> np.random.Generator:
    """The generator of scenario ``index``'s ``stream``: a SeedSequence of (seed, index, stream),
    so it depends on nothing else (not the shard, the worker, the arm or the other scenarios)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), int(index), int(stream)])))


def draw(c: Campaign, index: int) -> dict:
    """Scenario ``index``'s parameters: e0 (18,), delta_c (12,), noise_scale, wind_mean (3,), w20,
    and the plant factors m_p, m_q, l (1.0 where not spread).

    Every quantity is drawn in the same order whatever the spreads, so changing one spread leaves
    the others' draws as they were.
    """
    g = rng(c.seed, index, PARAM_STREAM)
    ie = c.initial_error
    e0 = np.zeros(N_STATE)
    u_box = g.uniform(-1.0, 1.0, N_STATE)
    u_dir = g.standard_normal(N_STATE)
    u_rad = g.uniform(0.0, 1.0, len(BLOCKS))
    for k, (name, sl) in enumerate(BLOCKS.items()):
        size = getattr(ie, name) * ie.scale
        if ie.shape == "box":
            e0[sl] = size * u_box[sl]
        else:
            d = u_dir[sl]
            n = sl.stop - sl.start
            e0[sl] = size * u_rad[k] ** (1.0 / n) * d / max(np.linalg.norm(d), 1e-300)
    u_c = g.uniform(-1.0, 1.0, 12)
    cs = c.constant
    centers = np.array(cs.payload.center + cs.drones.center * 3)
    halves = np.array([cs.payload.half_width] * 3 + [cs.drones.half_width] * 9)
    delta_c = centers + halves * u_c
    u = g.uniform(0.0, 1.0, 8)
    lerp = lambda r, x: r[0] + (r[1] - r[0]) * x  # noqa: E731
    noise_scale = lerp(c.noise.scale, u[0]) if c.noise.kind != "none" else 0.0
    wind_mean = np.array([lerp(r, x) for r, x in zip(c.wind.mean, u[1:4])])
    w20 = lerp(c.wind.wind_speed_20ft, u[4])
    pl = c.plant
    factors = {k: (1.0 if getattr(pl, k) is None else lerp(getattr(pl, k), x)) for k, x in zip(("m_p", "m_q", "l"), u[5:8])}
    return {"e0": e0, "delta_c": delta_c, "noise_scale": noise_scale, "wind_mean": wind_mean, "w20": w20, **{f"{k}_factor": v for k, v in factors.items()}}


def draws(c: Campaign, indices) -> dict[str, np.ndarray]:
    """``draw`` for each index, stacked: each entry (n, ...)."""
    rows = [draw(c, int(i)) for i in indices]
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}
