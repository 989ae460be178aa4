"""Per-scenario disturbance streams: a stand-in for ``DisturbanceSet`` whose every row has its own
constant, noise level, mean wind and Dryden field, drawn from that scenario's own generators.

``DisturbanceSet`` draws one generator's noise for the whole batch, so a row's noise depends on
its place in the batch; here row b's noise is the stream of (seed, index_b) whatever the batch
holds. Noise and turbulence are drawn ahead in blocks of steps (numpy, one call per row per
block) and consumed one step at a time.
"""

from __future__ import annotations

import numpy as np
import torch

from sim_core import wind
from sim_core.campaign.spec import NOISE_STREAM, TURBULENCE_STREAM, Campaign, rng
from sim_core.disturbance import drag_forces
from sim_core.params import DragParams, PhysicalParams
from sim_core.state import N_DIST

BLOCK = 256  # steps drawn ahead; any value gives the same streams


class ScenarioDisturbances:
    """delta (B, 12) per step for the scenarios ``indices`` of campaign ``c``.

    draws: ``spec.draws`` of the same indices. Implements what ``ClosedLoop`` calls on its
    disturbance set: ``sample(t, x)``, ``prune(t)``, ``reseed(seed)``.
    """

    def __init__(self, c: Campaign, indices, draws: dict, physical: PhysicalParams, drag: DragParams, dt: float) -> None:
        self.c, self.dt = c, dt
        self.indices = [int(i) for i in indices]
        self.physical, self.drag = physical, drag
        self.B = len(self.indices)
        self.constant = torch.as_tensor(draws["delta_c"], dtype=torch.float64)  # (B, 12)
        self.noise_scale = torch.as_tensor(draws["noise_scale"], dtype=torch.float64).view(-1, 1)
        self.wind_mean = torch.as_tensor(draws["wind_mean"], dtype=torch.float64)  # (B, 3)
        w = c.wind
        self.has_wind = w.active
        self.has_turbulence = w.wind_speed_20ft != (0.0, 0.0)
        self.noise_kind = c.noise.kind
        self._noise_gens = [rng(c.seed, i, NOISE_STREAM) for i in self.indices]
        self._noise = None
        self._k = 0
        if self.has_turbulence:
            L = wind.low_altitude_scales(w.altitude_m)
            A, Bn, C = wind.state_space((1.0, 1.0, 1.0), L, w.airspeed)  # unit sigma, scaled per row
            self._Ad, self._S = wind.discretize(A, Bn, dt)
            self._C = C  # (3, 5)
            sig = np.array([wind.low_altitude_intensities(v, w.altitude_m) for v in draws["w20"]])
            self._sigma = torch.as_tensor(sig, dtype=torch.float64)  # (B, 3)
            self._axes = torch.stack([wind.wind_axes(tuple(m)) for m in draws["wind_mean"].tolist()])  # (B, 3, 3)
            self._turb_gens = [rng(c.seed, i, TURBULENCE_STREAM) for i in self.indices]
            self._S0 = S0 = wind.stationary_cov_sqrt(A, Bn)
            z0 = torch.as_tensor(np.stack([g.standard_normal(5) for g in self._turb_gens]))
            self._state = z0 @ S0.T  # (B, 5), the filters' steady state
            self._turb = None

    def reseed(self, seed: int) -> None:  # the streams are the scenarios' own; a loop reset keeps them
        pass

    def prune(self, t: float) -> None:
        pass

    def _refill(self) -> None:
        if self.noise_kind == "uniform":
            self._noise = torch.as_tensor(np.stack([g.random((BLOCK, N_DIST)) for g in self._noise_gens]))
        elif self.noise_kind == "gaussian":
            self._noise = torch.as_tensor(np.stack([g.standard_normal((BLOCK, N_DIST)) for g in self._noise_gens]))
        if self.has_turbulence:
            self._turb = torch.as_tensor(np.stack([g.standard_normal((BLOCK, 5)) for g in self._turb_gens]))
        self._k = 0

    def sample(self, t: float, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(delta (B, 12), air velocity (B, 1, 3) or None) for one step at time t; x (B, 18)."""
        if self._k % BLOCK == 0:
            self._refill()
        k = self._k
        self._k += 1
        delta = self.constant
        n = self.c.noise
        if self.noise_kind != "none" and (n.off_at is None or t < n.off_at):
            delta = delta + self.noise_scale * self._noise[:, k]
        if not self.has_wind:
            return delta, None
        air = self.wind_mean
        if self.has_turbulence:
            if t > 0:  # the first step sees the steady-state draw
                self._state = self._state @ self._Ad.T + self._turb[:, k] @ self._S.T
            u = (self._state @ self._C.T) * self._sigma  # (B, 3) in wind axes
            air = air + (self._axes @ u.unsqueeze(-1)).squeeze(-1)
        air = air.unsqueeze(-2)
        return delta + drag_forces(x, air, self.physical, self.drag), air

    def restart(self, rows, indices, draws: dict) -> None:
        """Give rows ``rows`` the streams of scenarios ``indices`` from here on (``draws``:
        ``spec.draws`` of those indices), as ``sim_core.envs`` restarts a finished episode.

        The noise continues exactly as a campaign's scenario starts it; the turbulence starts
        from its steady-state draw and takes its first propagation step on the next sample.
        """
        c = self.c
        pending = self._noise is None or self._k == BLOCK  # the next sample refills every row
        for j, (b, i) in enumerate(zip(rows, indices)):
            self.indices[b] = int(i)
            self.constant[b] = torch.as_tensor(draws["delta_c"][j])
            self.noise_scale[b, 0] = float(draws["noise_scale"][j])
            self.wind_mean[b] = torch.as_tensor(draws["wind_mean"][j])
            self._noise_gens[b] = g = rng(c.seed, int(i), NOISE_STREAM)
            if not pending and self.noise_kind != "none":
                draw = g.random if self.noise_kind == "uniform" else g.standard_normal
                self._noise[b, self._k :] = torch.as_tensor(draw((BLOCK - self._k, N_DIST)))
            if self.has_turbulence:
                w = c.wind
                self._sigma[b] = torch.as_tensor(wind.low_altitude_intensities(float(draws["w20"][j]), w.altitude_m))
                self._axes[b] = wind.wind_axes(tuple(draws["wind_mean"][j].tolist()))
                self._turb_gens[b] = tg = rng(c.seed, int(i), TURBULENCE_STREAM)
                self._state[b] = torch.as_tensor(tg.standard_normal(5)) @ self._S0.T
                if not pending:
                    self._turb[b, self._k :] = torch.as_tensor(tg.standard_normal((BLOCK - self._k, 5)))
