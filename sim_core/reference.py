"""Reference trajectories x*(t) and feed-forward k*(t): hover, circle, figure-8.

Two ways to build x*:
- ``rk4`` (the authors' way): integrate the undisturbed model under k*(t) from the initial
  reference state, with the same RK4 and dt as the closed loop. ``staging`` says which k* the
  RK4 stages see (``ReferenceParams.feedforward_staging``): k* at each stage's time, or, as the
  authors' code does, k*(t_i) held over the whole step.
- ``flat``: the exact differentially-flat reference; the payload follows the path exactly with
  the cables held at their nominal projections, and k* solves the model's equations for it.
"""

from __future__ import annotations

import math
from typing import Literal, get_args

import torch

from sim_core import dynamics
from sim_core.integrate import rk4
from sim_core.params import FeedforwardStaging, PhysicalParams
from sim_core.state import CABLE_PROJ, PAYLOAD_POS, PAYLOAD_VEL, N_STATE

TRAJECTORIES = ("hover", "circle", "figure8")
ReferenceMode = Literal["rk4", "flat"]
STAGINGS = get_args(FeedforwardStaging)
OMEGA = 0.1  # rad/s, both moving paths
CIRCLE_RADIUS = 2.0


def azimuths(p: PhysicalParams) -> torch.Tensor:
    """Unit azimuth vectors a_j of the drones (0, 120, 240 deg): (3, 2)."""
    ang = torch.tensor([0.0, 2 * math.pi / 3, 4 * math.pi / 3], dtype=torch.float64)
    return torch.stack([torch.cos(ang), torch.sin(ang)], -1)


def payload_path(name: str, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Position, velocity, acceleration of the payload's path: t (N,) -> three (N, 3)."""
    w = OMEGA
    z = torch.zeros_like(t)
    if name == "hover":
        return torch.stack([z, z, z], -1), torch.stack([z, z, z], -1), torch.stack([z, z, z], -1)
    if name == "circle":
        c, s, R = torch.cos(w * t), torch.sin(w * t), CIRCLE_RADIUS
        return (
            torch.stack([R * c, R * s, z], -1),
            torch.stack([-R * w * s, R * w * c, z], -1),
            torch.stack([-R * w * w * c, -R * w * w * s, z], -1),
        )
    if name == "figure8":
        s1, c1, s2, c2 = torch.sin(w * t), torch.cos(w * t), torch.sin(2 * w * t), torch.cos(2 * w * t)
        return (
            torch.stack([3 * s1, 1.5 * s2, z], -1),
            torch.stack([3 * w * c1, 3 * w * c2, z], -1),
            torch.stack([-3 * w * w * s1, -6 * w * w * s2, z], -1),
        )
    raise ValueError(f"unknown trajectory {name!r}; choose one of {', '.join(TRAJECTORIES)}")


def nominal_state(p: PhysicalParams) -> torch.Tensor:
    """Hover state with nominal cables at the origin: (18,)."""
    x = torch.zeros(N_STATE, dtype=torch.float64)
    x[CABLE_PROJ] = (p.r_nominal * azimuths(p)).flatten()
    return x


def initial_reference(name: str, p: PhysicalParams) -> torch.Tensor:
    """x*(0): nominal cables, the path's position and velocity at t = 0: (18,)."""
    x = nominal_state(p)
    pos, vel, _ = payload_path(name, torch.zeros(1, dtype=torch.float64))
    x[PAYLOAD_POS], x[PAYLOAD_VEL] = pos[0], vel[0]
    return x


def feedforward(name: str, t: torch.Tensor, p: PhysicalParams) -> torch.Tensor:
    """k*(t): hover share of the payload's weight plus (m_t / 3) a_p*(t): t (N,) -> (N, 9)."""
    _, _, acc = payload_path(name, t)
    a = azimuths(p)
    hover = (p.m_p * p.g / 3) * torch.cat([math.tan(math.radians(p.theta_z_deg)) * a, torch.ones(3, 1)], -1)
    return (hover.unsqueeze(0) + (p.m_t / 3) * acc.unsqueeze(1)).flatten(1)


def flat_reference(name: str, t: torch.Tensor, p: PhysicalParams) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact reference: x*(t) (N, 18) and the k*(t) (N, 9) that makes it a solution of the model.

    With v_j = 0 the model reduces to k_j = m_j a_p + T_j n_j and sum_j T_j n_j = m_p (a_p - g_I).
    """
    pos, vel, acc = payload_path(name, t)
    x = nominal_state(p).expand(t.shape[0], N_STATE).clone()
    x[:, PAYLOAD_POS], x[:, PAYLOAD_VEL] = pos, vel
    n = dynamics.cable_vectors(x[:1], p)[0] / p.l  # (3 drones, 3)
    g_I = torch.tensor([0.0, 0.0, -p.g], dtype=torch.float64)
    tensions = torch.linalg.solve(n.T, (p.m_p * (acc - g_I)).T).T  # (N, 3)
    k = p.m_q * acc.unsqueeze(1) + tensions.unsqueeze(-1) * n.unsqueeze(0)
    return x, k.flatten(1)


def reference_feedforward(name: str, t: torch.Tensor, p: PhysicalParams, mode: ReferenceMode = "rk4") -> torch.Tensor:
    """The k*(t) a ``ReferenceStream`` of that mode feeds the loop: t (N,) -> (N, 9)."""
    if mode == "flat":
        return flat_reference(name, t, p)[1]
    return feedforward(name, t, p)


def reference_step(p: PhysicalParams, dt: float, staging: FeedforwardStaging = "stage-times"):
    """One RK4 step of the undisturbed model under k*: step(x (1, 18), k (3, 9) at t_i,
    t_i + dt/2, t_i + dt) -> (1, 18), or several references at once with x (R, 18) and
    k (R, 3, 9). With ``zoh`` every stage uses k[..., 0, :].

    Holding k* lags the forcing by dt/2 on average, so the held x* trails the path by
    |v_p*| dt/2 and, on the circle, gains a velocity offset a_p*(0) dt/2 = 1e-4 m/s that the
    undisturbed model never corrects: 6 mm of drift from the stage-times x* after 63 s.
    """
    if staging not in STAGINGS:
        raise ValueError(f"unknown feed-forward staging {staging!r}; choose one of {', '.join(STAGINGS)}")
    zero_d = torch.zeros(1, 12, dtype=torch.float64)
    hold = staging == "zoh"

    def step(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
        # k (3, 9) for one reference; (R, 3, 9) with x (R, 18) steps R references at once
        rows = k.unsqueeze(0) if k.dim() == 2 else k
        d = zero_d if x.shape[0] == 1 else x.new_zeros(x.shape[0], 12)
        return rk4(x, dt, lambda y, c: dynamics.xdot(y, rows[:, 0 if hold else int(2 * c)], d, p))

    return step


def rollouts(
    names: tuple[str, ...], p: PhysicalParams, dt: float, n_steps: int, *, staging: FeedforwardStaging = "stage-times"
) -> tuple[torch.Tensor, torch.Tensor]:
    """x* (R, n_steps, 18) and k* (R, n_steps, 9) of R rk4 references integrated as one batch:
    each row is what ``ReferenceStream(name, p, dt, staging=staging).rollout(n_steps)`` gives,
    at a fraction of the time (the cost of a step is mostly per call, not per row).
    """
    step = reference_step(p, dt, staging)
    t = (torch.arange(n_steps, dtype=torch.float64).unsqueeze(-1) + torch.tensor([0.0, 0.5, 1.0])) * dt
    ff = torch.stack([feedforward(name, t.flatten(), p).view(n_steps, 3, 9) for name in names])  # (R, n, 3, 9)
    x = torch.stack([initial_reference(name, p) for name in names])
    xs = [x]
    for i in range(n_steps - 1):
        x = step(x, ff[:, i])
        xs.append(x)
    return torch.stack(xs, 1), ff[:, :, 0]


class ReferenceStream:
    """x*_i and k*_i on the dt grid, produced as the loop asks for them.

    The feed-forward k* (at every RK4 stage time) is computed ahead, vectorised, in blocks of
    ``block`` steps, which is cheap; x* is integrated one RK4 step per new index, so no call
    stalls the real-time loop. A closed loop integrates x* inside its own step and ``push``es
    it, so the stream integrates only what nobody pushed. ``at(i)`` returns (x* (18,), k* (9,));
    steps before the last ``forget_before`` are dropped. ``staging`` is passed to
    ``reference_step``; a pushing loop must integrate with the same one.
    """

    def __init__(
        self,
        name: str,
        p: PhysicalParams,
        dt: float,
        *,
        mode: ReferenceMode = "rk4",
        staging: FeedforwardStaging = "stage-times",
        block: int = 1024,
    ) -> None:
        if name not in TRAJECTORIES:
            raise ValueError(f"unknown trajectory {name!r}; choose one of {', '.join(TRAJECTORIES)}")
        if mode not in ("rk4", "flat"):
            raise ValueError(f"unknown reference mode {mode!r}; choose rk4 or flat")
        self.name, self.p, self.dt, self.mode, self.staging, self.block = name, p, dt, mode, staging, block
        self._start = 0  # step index of self._x[0]
        self._xs = [initial_reference(name, p)]  # x*_i for i = start, start + 1, ...
        self._k_start = 0  # step index of self._k[0]
        self._k = torch.empty(0, 3, 9, dtype=torch.float64)  # k* at t_i, t_i + dt/2, t_i + dt
        self._rk4 = reference_step(p, dt, staging)

    def _ff(self, t: torch.Tensor) -> torch.Tensor:
        return reference_feedforward(self.name, t, self.p, self.mode)

    def stage_feedforward(self, i: int) -> torch.Tensor:
        """k* at the three stage times of step i: (3, 9)."""
        j = i - self._k_start
        if not 0 <= j < self._k.shape[0]:
            self._k_start = i
            t = (torch.arange(i, i + self.block, dtype=torch.float64).unsqueeze(-1) + torch.tensor([0.0, 0.5, 1.0])) * self.dt
            self._k = self._ff(t.flatten()).view(self.block, 3, 9)
            j = 0
        return self._k[j]

    def at(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        """x*_i (18,), k*_i (9,) at step i (t = i dt)."""
        if i < self._start:
            raise IndexError(f"reference step {i} was already dropped (window starts at {self._start})")
        if self.mode == "flat":
            x, k = flat_reference(self.name, torch.tensor([i * self.dt], dtype=torch.float64), self.p)
            return x[0], k[0]
        while i - self._start >= len(self._xs):
            n = self._start + len(self._xs) - 1
            self._xs.append(self._rk4(self._xs[-1].unsqueeze(0), self.stage_feedforward(n))[0])
        return self._xs[i - self._start], self.stage_feedforward(i)[0]

    def push(self, i: int, x: torch.Tensor) -> None:
        """Take x*_i (18,), integrated by the caller from x*_{i-1} and ``stage_feedforward(i - 1)``
        with ``reference_step``; ignored unless i is the next index the stream lacks."""
        if self.mode == "rk4" and i == self._start + len(self._xs):
            self._xs.append(x)

    def forget_before(self, i: int) -> None:
        """Drop cached steps before i, keeping memory bounded in an endless run."""
        drop = min(i - self._start, len(self._xs) - 1)
        if drop > 0:
            del self._xs[:drop]
            self._start += drop

    def rollout(self, n_steps: int) -> tuple[torch.Tensor, torch.Tensor]:
        """x* (n_steps, 18), k* (n_steps, 9) for steps 0..n_steps-1 (from the window's start)."""
        pairs = [self.at(i) for i in range(self._start, self._start + n_steps)]
        return torch.stack([x for x, _ in pairs]), torch.stack([k for _, k in pairs])
