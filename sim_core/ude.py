"""Uncertainty and disturbance estimator (paper eqs. "hat_delta_j", "detla_T_hat_int_form",
"delta_T_allocation").

State per scenario: drone estimates delta_hat_j (B, 3, 3), the integral term of the
payload-effective estimate (B, 3) and delta_hat_T (B, 3). The estimator runs as a discrete
filter at the loop's rate (explicit Euler of dt), as the authors' code does.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from sim_core import dynamics
from sim_core.params import PhysicalParams, UDEParams
from sim_core.state import cable_proj, cable_vel, payload_vel, per_drone, split_disturbance


@dataclass
class UDEState:
    delta_hat: torch.Tensor  # (B, 3, 3) drone estimates
    integral: torch.Tensor  # (B, 3) the integral in the delta_hat_T formula
    delta_T_hat: torch.Tensor  # (B, 3)

    @classmethod
    def zeros(cls, B: int, dtype=torch.float64) -> "UDEState":
        return cls(torch.zeros(B, 3, 3, dtype=dtype), torch.zeros(B, 3, dtype=dtype), torch.zeros(B, 3, dtype=dtype))


def perp_projector(lvec: torch.Tensor, l: float) -> torch.Tensor:
    """1 - l_j l_j^T / l^2: lvec (B, 3, 3) -> (B, 3, 3, 3)."""
    eye = torch.eye(3, dtype=lvec.dtype, device=lvec.device)
    return eye - lvec.unsqueeze(-1) * lvec.unsqueeze(-2) / (l * l)


def perp_estimates(s: UDEState, lvec: torch.Tensor, l: float) -> torch.Tensor:
    """delta_hat_perp,j (B, 3, 3)."""
    return (perp_projector(lvec, l) @ s.delta_hat.unsqueeze(-1)).squeeze(-1)


def effective_disturbance(delta: torch.Tensor, lvec: torch.Tensor, l: float) -> tuple[torch.Tensor, torch.Tensor]:
    """True delta_T (B, 3) and delta_perp,j (B, 3, 3) of a disturbance delta (B, 12)."""
    d_p, d_j = split_disturbance(delta)
    perp = (perp_projector(lvec, l) @ d_j.unsqueeze(-1)).squeeze(-1)
    return d_p + (d_j - perp).sum(-2), perp


def momentum(x: torch.Tensor, p: PhysicalParams) -> torch.Tensor:
    """m_t v_p + sum_j m_j B_j v_j: (B, 3)."""
    r, v = cable_proj(x), cable_vel(x)
    Bj = dynamics.b_matrices(r, dynamics.cable_height(r, p.l))
    return p.m_t * payload_vel(x) + p.m_q * (Bj @ v.unsqueeze(-1)).squeeze(-1).sum(-2)


def compensation(s: UDEState, lvec: torch.Tensor, p: PhysicalParams, u: UDEParams) -> torch.Tensor:
    """f_delta,j = -n_j delta_hat_T,j - delta_hat_perp,j: (B, 9).

    The split of delta_hat_T solves [n_1 n_2 n_3] c = delta_hat_T; the authors' code uses l_j
    in place of n_j in the product (allocation 'l'), a factor l too large.
    """
    n = lvec / p.l
    c = dynamics.solve3(n.transpose(-1, -2), s.delta_T_hat)  # (B, 3)
    axis = n if u.allocation == "n" else lvec
    return (-c.unsqueeze(-1) * axis - perp_estimates(s, lvec, p.l)).flatten(1)


def update(
    s: UDEState, x: torch.Tensor, xd: torch.Tensor, zeta: torch.Tensor, p: PhysicalParams, u: UDEParams, dt: float
) -> UDEState:
    """One Euler step of the estimator from the measured state x (B, 18), its derivative xd
    (the IMU, B x 18) and the applied force zeta (B, 9)."""
    lvec = dynamics.cable_vectors(x, p)
    # Bfrak_j = B_j (B_j^T B_j)^-1 B_j^T projects onto the columns of B_j, which span the plane
    # normal to l_j (B_j^T l_j = 0, rank 2): it is the same matrix as 1 - l_j l_j^T / l^2.
    bfrak = perp_projector(lvec, p.l)
    a_q = dynamics.drone_accelerations(x, xd, p)
    df = per_drone(zeta)
    resid = p.m_q * a_q - df - s.delta_hat
    delta_hat = s.delta_hat + dt * u.kappa * (bfrak @ resid.unsqueeze(-1)).squeeze(-1)
    g_I = x.new_tensor([0.0, 0.0, -p.g])
    # the fresh drone estimates enter the payload-effective integral at once
    fresh = UDEState(delta_hat, s.integral, s.delta_T_hat)
    integrand = (df + perp_estimates(fresh, lvec, p.l)).sum(-2) + s.delta_T_hat + p.m_p * g_I
    integral = s.integral + dt * integrand
    return UDEState(delta_hat, integral, u.lambda_T * (momentum(x, p) - integral))
