"""External forces delta (B, 12) = [delta_p, delta_1, delta_2, delta_3]: constant, noise, pushes,
wind, Dryden turbulence and the 1-cosine gust.

Every kind is a pydantic model (a document a user or a request writes) with a ``kind`` tag, a
start time and an envelope, and computes its own contribution:

- ``body_force(t, x, v_bodies, gen) -> (B, 12) | None``: a force on the bodies, or
- ``air_velocity(t, x, gen) -> broadcastable to (B, 4, 3) | None``: an air velocity at the
  payload and the three drones.

``DisturbanceSet`` sums the forces and the air velocities of what is active, then turns the
total air velocity into quadratic drag once, with each body's own inertial velocity
(``DragParams``): drag is quadratic, so the drag of two winds is not the sum of their drags.
Items can be listed, changed and cleared between steps (the server does that).
"""

from __future__ import annotations

import itertools
from typing import Annotated, Literal, Union

import torch
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, model_validator

from sim_core import dynamics, wind
from sim_core.params import DisturbanceParams, DragParams, NoiseParams, PhysicalParams
from sim_core.state import N_DIST, payload_vel

TARGETS = ("payload", "drone1", "drone2", "drone3", "all")
Target = Literal["payload", "drone1", "drone2", "drone3", "all"]
_TARGET_ROWS = {"payload": [0], "drone1": [1], "drone2": [2], "drone3": [3], "all": [0, 1, 2, 3]}
_Speed = Annotated[float, Field(ge=-100, le=100)]
_Force = Annotated[float, Field(ge=-1e4, le=1e4)]
_Sigma = Annotated[float, Field(ge=0, le=20)]
_Component = Annotated[float, Field(ge=-1e3, le=1e3)]


class _Kind(BaseModel):
    """One disturbance item: when it acts, and what it contributes (none by default)."""

    # finite and bounded: the items come from documents and requests
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    start_t: float = Field(0.0, ge=0, le=1e7, description="sim time it starts [s]")

    def envelope(self, t: float) -> float:
        """Scale in [0, 1] at sim time t; 0 skips the item for that step."""
        return 0.0 if t < self.start_t else 1.0

    def expired(self, t: float) -> bool:
        return False

    def restart(self, seed: int) -> None:
        """Start any internal random stream over from ``seed`` (stateless kinds: nothing)."""

    def body_force(self, t: float, x: torch.Tensor, v_bodies: torch.Tensor, gen: torch.Generator) -> torch.Tensor | None:
        """Force (B, 12) at time t on states x (B, 18) with body velocities v_bodies (B, 4, 3)."""
        return None

    def air_velocity(self, t: float, x: torch.Tensor, gen: torch.Generator) -> torch.Tensor | None:
        """Air velocity [m/s] at the four bodies, broadcastable to (B, 4, 3)."""
        return None


class _Timed(_Kind):
    duration_s: float | None = Field(None, gt=0, le=1e6, description="how long it lasts; None: until cleared")
    ramp_s: float = Field(0.0, ge=0, le=600, description="linear ramp-in (and ramp-out) time [s]")

    def envelope(self, t: float) -> float:
        """Scale in [0, 1] at sim time t: ramps in, holds, ramps out before the end."""
        if t < self.start_t:
            return 0.0
        s = 1.0
        if self.ramp_s > 0:
            s = min(s, (t - self.start_t) / self.ramp_s)
        if self.duration_s is not None:
            left = self.start_t + self.duration_s - t
            if left <= 0:
                return 0.0
            if self.ramp_s > 0:
                s = min(s, left / self.ramp_s)
        return max(0.0, min(1.0, s))

    def expired(self, t: float) -> bool:
        return self.duration_s is not None and t >= self.start_t + self.duration_s


class ForceDisturbance(_Timed):
    kind: Literal["force"] = "force"
    target: Target = Field("payload", description="body the force acts on ('all': each of the four)")
    force: tuple[_Force, _Force, _Force] = Field(description="force on each targeted body [N]")

    def body_force(self, t, x, v_bodies, gen):
        f = self.envelope(t) * torch.tensor(self.force, dtype=x.dtype)
        out = x.new_zeros(x.shape[0], N_DIST)
        for row in _TARGET_ROWS[self.target]:
            out[:, 3 * row : 3 * row + 3] = f
        return out


class WindDisturbance(_Timed):
    kind: Literal["wind"] = "wind"
    wind_velocity: tuple[_Speed, _Speed, _Speed] = Field(description="air velocity in the inertial frame [m/s]")

    def air_velocity(self, t, x, gen):
        return self.envelope(t) * torch.tensor(self.wind_velocity, dtype=x.dtype)


class NoiseDisturbance(_Timed):
    kind: Literal["noise"] = "noise"
    noise: NoiseParams

    def body_force(self, t, x, v_bodies, gen):
        if self.noise.off_at is not None and t >= self.noise.off_at:
            return None
        return self.envelope(t) * noise_sample(self.noise, (x.shape[0], N_DIST), gen, x.dtype)


class DrydenTurbulence(_Timed):
    """Mean wind plus Dryden turbulence (MIL-HDBK-1797, low altitude; ``sim_core.wind``), as an
    air velocity on every body.

    One field for all four bodies of a scenario: they are within about 1 m of each other, while
    the length scales at low altitude are L_w = h/2 (5 m at 10 m) to L_u (tens to hundreds of
    m), so the bodies see the same gust to within a few percent; separate streams would put
    uncorrelated gusts 1 m apart, which no real field does. Each of the B scenarios gets its own
    field. The stream is its own generator, seeded from the run's seed and the item's id (or
    ``seed``), so the same seed gives the same field and adding turbulence changes no other
    draw; a reset starts it over. The filters start in their steady state.
    """

    kind: Literal["dryden"] = "dryden"
    mean_wind: tuple[_Speed, _Speed, _Speed] = Field((0.0, 0.0, 0.0), description="mean air velocity, inertial frame [m/s]")
    altitude_m: float = Field(10.0, ge=1.0, le=wind.LOW_ALTITUDE_MAX_M, description="altitude for the length scales [m]")
    intensity: tuple[_Sigma, _Sigma, _Sigma] | None = Field(
        None, description="(sigma_u, sigma_v, sigma_w) [m/s]; None: the low-altitude rule from wind_speed_20ft"
    )
    wind_speed_20ft: float | None = Field(
        None, ge=0, le=50, description="W_20 [m/s] for the low-altitude intensities; None: |mean wind| horizontal"
    )
    airspeed: float | None = Field(
        None, ge=0.5, le=100, description="V through the field [m/s]; None: |mean wind| horizontal, at least 1"
    )
    seed: int | None = Field(None, ge=0, le=2**63 - 1, description="the field's own seed; None: from the run's")

    _gen: torch.Generator | None = PrivateAttr(None)
    _state: torch.Tensor | None = PrivateAttr(None)
    _last_t: float | None = PrivateAttr(None)
    _disc: tuple | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _check(self):
        if self.intensity is not None:
            if self.wind_speed_20ft is not None:
                raise ValueError("give intensity or wind_speed_20ft, not both")
        return self

    def design(self) -> dict:
        """The filters' numbers: sigma (3,), L (3,) [m], V [m/s], axes (3, 3)."""
        h_speed = (self.mean_wind[0] ** 2 + self.mean_wind[1] ** 2) ** 0.5
        V = self.airspeed if self.airspeed is not None else max(h_speed, 1.0)
        w20 = self.wind_speed_20ft if self.wind_speed_20ft is not None else h_speed
        sigma = self.intensity if self.intensity is not None else wind.low_altitude_intensities(w20, self.altitude_m)
        return {"sigma": sigma, "L": wind.low_altitude_scales(self.altitude_m), "V": V, "axes": wind.wind_axes(self.mean_wind)}

    def restart(self, seed: int) -> None:
        self._gen = torch.Generator().manual_seed(self.seed if self.seed is not None else seed)
        self._state, self._last_t = None, None
        self._disc = None  # a copy may have other fields than the item it was copied from

    def _filters(self):
        if self._disc is None:
            d = self.design()
            A, Bn, C = wind.state_space(d["sigma"], d["L"], d["V"])
            # output straight to the inertial frame: (B, 5) @ (5, 3)
            self._disc = {"A": A, "Bn": Bn, "out": C.T @ d["axes"].T, "S0": wind.stationary_cov_sqrt(A, Bn), "dt": None}
        return self._disc

    def turbulence(self, t: float, batch: int) -> torch.Tensor:
        """Advance the field to time t; its turbulent part (B, 3) in the inertial frame [m/s].

        The first call (and the first after ``restart`` or a change of B) draws the filters'
        state from their steady state; later calls advance it by the time since the last.
        """
        if self._gen is None:
            self.restart(0)
        f = self._filters()
        if self._state is None or self._state.shape[0] != batch:
            self._state = torch.randn(batch, 5, generator=self._gen, dtype=torch.float64) @ f["S0"].T
        elif t > self._last_t:
            dt = t - self._last_t
            if f["dt"] is None or abs(f["dt"] - dt) > 1e-9 * dt:
                f["dt"] = dt
                f["Ad"], f["S"] = wind.discretize(f["A"], f["Bn"], dt)
            noise = torch.randn(batch, 5, generator=self._gen, dtype=torch.float64)
            self._state = self._state @ f["Ad"].T + noise @ f["S"].T
        self._last_t = t
        return self._state @ f["out"]

    def air_velocity(self, t, x, gen):
        v = torch.tensor(self.mean_wind, dtype=x.dtype) + self.turbulence(t, x.shape[0]).to(x.dtype)
        return (self.envelope(t) * v).unsqueeze(-2)  # (B, 1, 3): one field for the four bodies


class GustDisturbance(_Kind):
    """The discrete 1-cosine gust: v = (A / 2)(1 - cos(pi tau / rise)) along ``direction`` for
    0 <= tau = t - start_t <= 2 rise, peaking at start_t + rise; rise = rise_s, or length_m /
    speed (the handbook's gust length d_m passing at speed V). An air velocity on the targeted
    bodies' drag."""

    kind: Literal["gust"] = "gust"
    amplitude: float = Field(ge=-50, le=50, description="peak air speed [m/s]")
    direction: tuple[_Component, _Component, _Component] = Field((1.0, 0.0, 0.0), description="direction of the gust (normalised) in the inertial frame")
    rise_s: float | None = Field(None, gt=0, le=600, description="time from start to peak [s]")
    length_m: float | None = Field(None, gt=0, le=1e4, description="gust length d_m (start to peak) [m]")
    speed: float | None = Field(None, gt=0, le=100, description="speed the gust passes at, with length_m [m/s]")
    target: Target = Field("all", description="bodies whose drag it enters")

    @model_validator(mode="after")
    def _check(self):
        if (self.rise_s is None) == (self.length_m is None):
            raise ValueError("give exactly one of rise_s or length_m")
        if self.length_m is not None and self.speed is None:
            raise ValueError("length_m needs speed (the speed the gust passes at)")
        if self.length_m is None and self.speed is not None:
            raise ValueError("speed applies to length_m only")
        if sum(c * c for c in self.direction) < 1e-12:
            raise ValueError("direction must be a non-zero vector")
        return self

    @property
    def rise(self) -> float:
        return self.rise_s if self.rise_s is not None else self.length_m / self.speed

    @property
    def peak_t(self) -> float:
        return self.start_t + self.rise

    def envelope(self, t: float) -> float:
        return 1.0 if self.start_t <= t <= self.start_t + 2 * self.rise else 0.0

    def expired(self, t: float) -> bool:
        return t > self.start_t + 2 * self.rise

    def speed_at(self, t: float) -> float:
        """The gust's air speed [m/s] at time t."""
        return wind.one_minus_cosine(t, self.start_t, self.rise, self.amplitude)

    def air_velocity(self, t, x, gen):
        d = torch.tensor(self.direction, dtype=x.dtype)
        v = self.speed_at(t) * d / d.norm()
        mask = torch.zeros(4, 1, dtype=x.dtype)
        mask[_TARGET_ROWS[self.target]] = 1.0
        return mask * v  # (4, 3)


class ConstantDisturbance(_Timed):
    """A constant delta (12) [N] on the four bodies, added to the run's own."""

    kind: Literal["constant"] = "constant"
    delta: tuple[_Force, ...] = Field(min_length=12, max_length=12, description="[delta_p, delta_1, delta_2, delta_3] [N]")

    def body_force(self, t, x, v_bodies, gen):
        return (self.envelope(t) * torch.tensor(self.delta, dtype=x.dtype)).expand(x.shape[0], N_DIST)


Disturbance = Union[ForceDisturbance, WindDisturbance, NoiseDisturbance, DrydenTurbulence, GustDisturbance, ConstantDisturbance]
# for documents: the ``kind`` tag picks the model, and an unknown kind names the tags it knows
AnyDisturbance = Annotated[Disturbance, Field(discriminator="kind")]
KINDS = ("force", "wind", "noise", "dryden", "gust", "constant")


def body_velocities(x: torch.Tensor, p: PhysicalParams) -> torch.Tensor:
    """Inertial velocities of the payload and the drones: x (B, 18) -> (B, 4, 3)."""
    return torch.cat([payload_vel(x).unsqueeze(-2), dynamics.drone_velocities(x, p)], -2)


def drag_forces(x: torch.Tensor, air: torch.Tensor, p: PhysicalParams, d: DragParams, v_bodies: torch.Tensor | None = None) -> torch.Tensor:
    """Quadratic drag of an air velocity on each body: x (B, 18), air broadcastable to (B, 4, 3)
    -> delta (B, 12)."""
    if v_bodies is None:
        v_bodies = body_velocities(x, p)
    rel = air.to(x) - v_bodies
    cda = torch.tensor([d.cda_payload] + [d.cda_drone] * 3, dtype=x.dtype, device=x.device)
    return (0.5 * d.rho * cda.unsqueeze(-1) * rel.norm(dim=-1, keepdim=True) * rel).flatten(1)


def noise_sample(n: NoiseParams, shape: tuple[int, ...], gen: torch.Generator, dtype=torch.float64) -> torch.Tensor:
    """One draw of the stochastic part: 'uniform' scale U(0, 1), 'gaussian' scale N(0, 1)."""
    if n.kind == "uniform":
        return torch.rand(shape, generator=gen, dtype=dtype).mul_(n.scale)
    if n.kind == "gaussian":
        return torch.randn(shape, generator=gen, dtype=dtype).mul_(n.scale)
    return torch.zeros(shape, dtype=dtype)


class DisturbanceSet:
    """The constant disturbance and base noise of the run, plus items added while it flies.

    ``sample(t, x)`` draws once per step; the loop holds the result over the RK4 stages.
    ``physical`` and ``drag`` are the flown plant's (body velocities and drag).
    """

    def __init__(self, base: DisturbanceParams, physical: PhysicalParams, drag: DragParams, *, seed: int = 0):
        self.base, self.physical, self.drag = base, physical, drag
        self.items: dict[int, Disturbance] = {}
        self._ids = itertools.count(1)
        self.seed = seed
        self.noise_enabled = True  # the base noise's switch; what was added is not affected
        self.gen = torch.Generator().manual_seed(seed)
        self._constant = torch.tensor(base.constant, dtype=torch.float64)

    def _item_seed(self, i: int) -> int:
        return (self.seed * 1_000_003 + i * 7919 + 0x5EED) % 2**63

    def add(self, item: Disturbance) -> int:
        """Add a copy of item (its random stream is the set's, not shared); returns its id."""
        i = next(self._ids)
        item = item.model_copy()
        item.restart(self._item_seed(i))
        self.items[i] = item
        return i

    def remove(self, i: int) -> bool:
        return self.items.pop(i, None) is not None

    def clear(self) -> None:
        self.items.clear()

    def reseed(self, seed: int) -> None:
        """Restart the noise stream and every item's own stream from seed."""
        self.seed = seed
        self.gen.manual_seed(seed)
        for i, d in self.items.items():
            d.restart(self._item_seed(i))

    def prune(self, t: float) -> None:
        """Forget items whose time is over."""
        for i in [i for i, d in self.items.items() if d.expired(t)]:
            del self.items[i]

    def sample(self, t: float, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(delta (B, 12), air velocity at the bodies (B, 4, 3) or None) at time t for states x (B, 18)."""
        B = x.shape[0]
        n = self.base.noise
        if self.noise_enabled and n.kind != "none" and (n.off_at is None or t < n.off_at):
            delta = noise_sample(n, (B, N_DIST), self.gen, x.dtype).add_(self._constant)
        else:
            delta = self._constant.to(x.dtype).expand(B, N_DIST).clone()
        if not self.items:
            return delta, None
        v_bodies = None
        air = None
        for d in self.items.values():
            if d.envelope(t) == 0.0:
                continue  # draws nothing, as an inactive item should
            if v_bodies is None:
                v_bodies = body_velocities(x, self.physical)
            f = d.body_force(t, x, v_bodies, self.gen)
            if f is not None:
                delta += f
            a = d.air_velocity(t, x, self.gen)
            if a is not None:
                air = a if air is None else air + a
        if air is None:
            return delta, None
        return delta + drag_forces(x, air, self.physical, self.drag, v_bodies), torch.broadcast_to(air, v_bodies.shape)
