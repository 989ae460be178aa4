"""External forces delta (B, 12) = [delta_p, delta_1, delta_2, delta_3]: constant, noise, pushes, wind.

Every active item is a pydantic model with a start time, an optional duration and a linear
ramp, so the set can be listed, changed and cleared between steps (the server does that).
Wind is an air velocity; it becomes quadratic drag on the payload and on each drone, using
the body's own inertial velocity (``DragParams`` documents the coefficients).
"""

from __future__ import annotations

import itertools
from typing import Literal, Union

import torch
from pydantic import BaseModel, ConfigDict, Field

from sim_core import dynamics
from sim_core.params import DisturbanceParams, DragParams, NoiseParams, PhysicalParams
from sim_core.state import N_DIST, payload_vel

Vec3 = tuple[float, float, float]
TARGETS = ("payload", "drone1", "drone2", "drone3", "all")
_TARGET_ROWS = {"payload": [0], "drone1": [1], "drone2": [2], "drone3": [3], "all": [0, 1, 2, 3]}


class _Timed(BaseModel):
    model_config = ConfigDict(extra="forbid")

    start_t: float = Field(0.0, ge=0, le=1e7, description="sim time it starts [s]")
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
    target: Literal["payload", "drone1", "drone2", "drone3", "all"] = "payload"
    force: Vec3 = Field(description="force on each targeted body [N]")


class WindDisturbance(_Timed):
    kind: Literal["wind"] = "wind"
    wind_velocity: Vec3 = Field(description="air velocity in the inertial frame [m/s]")


class NoiseDisturbance(_Timed):
    kind: Literal["noise"] = "noise"
    noise: NoiseParams


Disturbance = Union[ForceDisturbance, WindDisturbance, NoiseDisturbance]


def drag_forces(x: torch.Tensor, wind: torch.Tensor, p: PhysicalParams, d: DragParams) -> torch.Tensor:
    """Quadratic drag of an air velocity on each body: x (B, 18), wind (3,) -> delta (B, 12)."""
    v_bodies = torch.cat([payload_vel(x).unsqueeze(-2), dynamics.drone_velocities(x, p)], -2)  # (B, 4, 3)
    rel = wind.to(x) - v_bodies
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
    """

    def __init__(self, base: DisturbanceParams, physical: PhysicalParams, drag: DragParams, *, seed: int = 0):
        self.base, self.physical, self.drag = base, physical, drag
        self.items: dict[int, Disturbance] = {}
        self._ids = itertools.count(1)
        self.gen = torch.Generator().manual_seed(seed)
        self._constant = torch.tensor(base.constant, dtype=torch.float64)

    def add(self, item: Disturbance) -> int:
        i = next(self._ids)
        self.items[i] = item
        return i

    def remove(self, i: int) -> bool:
        return self.items.pop(i, None) is not None

    def clear(self) -> None:
        self.items.clear()

    def prune(self, t: float) -> None:
        """Forget items whose time is over."""
        for i in [i for i, d in self.items.items() if d.expired(t)]:
            del self.items[i]

    def sample(self, t: float, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(delta (B, 12), wind (3,)) at time t for states x (B, 18)."""
        B = x.shape[0]
        n = self.base.noise
        if n.kind != "none" and (n.off_at is None or t < n.off_at):
            delta = noise_sample(n, (B, N_DIST), self.gen, x.dtype).add_(self._constant)
        else:
            delta = self._constant.to(x.dtype).expand(B, N_DIST).clone()
        wind = None
        for d in self.items.values():
            s = d.envelope(t)
            if s == 0.0:
                continue
            if isinstance(d, ForceDisturbance):
                f = s * torch.tensor(d.force, dtype=x.dtype)
                for row in _TARGET_ROWS[d.target]:
                    delta[:, 3 * row : 3 * row + 3] += f
            elif isinstance(d, WindDisturbance):
                w = s * torch.tensor(d.wind_velocity, dtype=x.dtype)
                wind = w if wind is None else wind + w
            elif d.noise.off_at is None or t < d.noise.off_at:
                delta += s * noise_sample(d.noise, (B, N_DIST), self.gen, x.dtype)
        if wind is None:
            return delta, torch.zeros(3, dtype=x.dtype)
        return delta + drag_forces(x, wind, self.physical, self.drag), wind
