"""The paper's robustness bound for a contracting closed loop, evaluated for a campaign
(docs/model.md, "The error bound of a campaign"):

    |x(t) - x*(t)| <= sqrt(w_ub / w_lb) (|x(0) - x*(0)| e^{-lam t} + d_bar (1 - e^{-lam t}) / lam)

in the Euclidean norm of the 18-state, with w_lb I <= W(x) <= w_ub I the dual metric's range,
lam the contraction rate and d_bar >= |G_delta(x) delta| the disturbance as it enters the state.
The payload position error is a part of the state error, so the same curve bounds it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class Bound:
    w_lb: float
    w_ub: float
    lam: float
    d_bar: float  # sup |G_delta delta| [m/s^2 in the velocity rows]

    @property
    def gain(self) -> float:
        return math.sqrt(self.w_ub / self.w_lb)

    def at(self, t: float, e0):
        """The bound [m] at time t for initial errors e0 (n,) (tensor or array)."""
        decay = math.exp(-self.lam * t)
        return self.gain * (e0 * decay + self.d_bar * (1.0 - decay) / self.lam)

    def curve(self, t: np.ndarray, e0: float) -> np.ndarray:
        decay = np.exp(-self.lam * t)
        return self.gain * (e0 * decay + self.d_bar * (1.0 - decay) / self.lam)

    def asdict(self) -> dict:
        return asdict(self) | {"gain": self.gain, "steady_state_m": self.gain * self.d_bar / self.lam}


def disturbance_norm_bound(c, *, body_speed: float, drag) -> dict:
    """An upper bound on |delta|_2 [N] over the campaign's draws: the constant box, the noise
    (uniform: every entry at its top; Gaussian: 3 sigma per entry, which a draw exceeds with
    probability 0.27 % per entry and step) and the drag of the strongest wind plus turbulence
    at 3 sigma against a body moving at ``body_speed``."""
    from sim_core import wind

    cs = c.constant
    top = [abs(v) + cs.payload.half_width for v in cs.payload.center] + [abs(v) + cs.drones.half_width for v in cs.drones.center] * 3
    const = math.sqrt(sum(v * v for v in top))
    n = c.noise
    s = n.scale[1] if n.kind != "none" else 0.0
    noise = s * math.sqrt(12) * (3.0 if n.kind == "gaussian" else 1.0)
    w = c.wind
    air = 0.0
    if w.active:
        mean = math.sqrt(sum(max(abs(r[0]), abs(r[1])) ** 2 for r in w.mean))
        sig = max(wind.low_altitude_intensities(w.wind_speed_20ft[1], w.altitude_m))
        air = mean + 3.0 * math.sqrt(3.0) * sig
    v = air + body_speed if air > 0 else 0.0
    cda = math.sqrt(drag.cda_payload**2 + 3 * drag.cda_drone**2)
    drag_n = 0.5 * drag.rho * cda * v * v
    return {"constant_N": const, "noise_N": noise, "drag_N": drag_n, "total_N": const + noise + drag_n}


def evaluate(c, model, params, *, samples: int = 4096, seed: int = 0) -> tuple[Bound, dict]:
    """The bound for campaign c flown with ``model`` under ``params``: W's eigenvalue range and
    |G_delta|_2 measured on the operating envelope of the three references over the campaign's
    duration (``sim_core.ccm.data.sample_envelope``), lam from ``params.ccm``."""
    import copy

    from sim_core import dynamics
    from sim_core.ccm.data import generator, sample_envelope
    from sim_core.disturbance import body_velocities

    P = params.physical
    gen = generator("certify", seed)
    x, _, _ = sample_envelope(samples, gen, P, horizon_s=max(c.duration, 1.0))
    m = copy.deepcopy(model).to(torch.float64)
    with torch.no_grad():
        eig = torch.linalg.eigvalsh(m.metric(x))
        _, _, G_delta = dynamics.control_affine(x, P)
        g_norm = torch.linalg.matrix_norm(G_delta, ord=2)
        speed = body_velocities(x, P).norm(dim=-1).max()
    delta = disturbance_norm_bound(c, body_speed=float(speed), drag=params.plant_drag())
    b = Bound(w_lb=float(eig.min()), w_ub=float(eig.max()), lam=float(params.ccm.lam), d_bar=float(g_norm.max()) * delta["total_N"])
    info = {
        **b.asdict(),
        "metric_range_source": f"eigenvalues of W(x) on {samples} envelope states",
        "architecture_w_lb": float(model.w_lb),
        "training_w_ub": float(params.ccm.w_ub),
        "G_delta_norm_max": float(g_norm.max()),
        "delta_bound": delta,
        "envelope_body_speed_max": float(speed),
    }
    return b, info
