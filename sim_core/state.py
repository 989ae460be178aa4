"""Named slices of the 18-state vector, the 9-input and the 12-disturbance vectors.

x (..., 18) = [x_p(3), r_1(2), r_2(2), r_3(2), v_p(3), v_1(2), v_2(2), v_3(2)]
zeta (..., 9) = [df_L1(3), df_L2(3), df_L3(3)]
delta (..., 12) = [delta_p(3), delta_1(3), delta_2(3), delta_3(3)]
"""

from __future__ import annotations

import torch

N_STATE, N_INPUT, N_DIST, N_DRONES = 18, 9, 12, 3

PAYLOAD_POS = slice(0, 3)
CABLE_PROJ = slice(3, 9)
PAYLOAD_VEL = slice(9, 12)
CABLE_VEL = slice(12, 18)
POSITIONS = slice(0, 9)
VELOCITIES = slice(9, 18)
# The inputs of the networks: everything but the payload position, which f, G, G_delta ignore.
NET_INPUT = slice(3, 18)


def payload_pos(x: torch.Tensor) -> torch.Tensor:
    """x: (..., 18) -> (..., 3)."""
    return x[..., PAYLOAD_POS]


def payload_vel(x: torch.Tensor) -> torch.Tensor:
    """x: (..., 18) -> (..., 3)."""
    return x[..., PAYLOAD_VEL]


def cable_proj(x: torch.Tensor) -> torch.Tensor:
    """x: (..., 18) -> r (..., 3, 2), one row per cable."""
    return x[..., CABLE_PROJ].unflatten(-1, (N_DRONES, 2))


def cable_vel(x: torch.Tensor) -> torch.Tensor:
    """x: (..., 18) -> v (..., 3, 2), one row per cable."""
    return x[..., CABLE_VEL].unflatten(-1, (N_DRONES, 2))


def per_drone(v: torch.Tensor) -> torch.Tensor:
    """(..., 9) -> (..., 3, 3): split a stacked per-drone force into rows."""
    return v.unflatten(-1, (N_DRONES, 3))


def split_disturbance(delta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """delta: (..., 12) -> (delta_p (..., 3), delta_j (..., 3, 3))."""
    return delta[..., :3], per_drone(delta[..., 3:])
