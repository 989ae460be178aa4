"""The one RK4 used everywhere (closed loop, attitude sub-steps, reference)."""

from __future__ import annotations

from typing import Callable

import torch

Deriv = Callable[[torch.Tensor, float], torch.Tensor]


def rk4(x: torch.Tensor, dt: float, deriv: Deriv, k1: torch.Tensor | None = None) -> torch.Tensor:
    """Classic RK4 step. deriv(x, c) gets the stage's time as a fraction c of dt (0, 0.5, 1);
    k1 may be passed when the caller already has it."""
    k1 = deriv(x, 0.0) if k1 is None else k1
    k2 = deriv(x + 0.5 * dt * k1, 0.5)
    k3 = deriv(x + 0.5 * dt * k2, 0.5)
    k4 = deriv(x + dt * k3, 1.0)
    return x + dt * (k1 + 2 * k2 + 2 * k3 + k4) / 6
