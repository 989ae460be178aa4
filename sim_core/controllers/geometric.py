"""The cooperative geometric controller for a point-mass payload carried by n quadrotors on
cables, after T. Lee, K. Sreenath and V. Kumar, "Geometric control of cooperating multiple
quadrotor UAVs with a suspended payload", IEEE CDC 2013 (docs/model.md, "Baseline controllers").

A cascade, written in this model's forces (zeta_j = df_L,j, weight compensated apart):

1. payload position PD -> the corrective force on the whole system,
   F = -k_x e_x - k_v e_v (e_x = x_p - x_p*, e_v = v_p - v_p*), an acceleration da = F / m_t;
2. split into cable forces: the reference's cable forces mu_j* = T_j* n_j* (T* solves
   sum_j T_j n_j = m_p (a_p* - g_I) on x*), plus the payload's share m_p da spread evenly
   (the minimum-norm split of Lee et al. with the null-space term that keeps the reference
   formation): mu_j = mu_j* + m_p da / 3, so the desired cable direction is n_j^d = mu_j / |mu_j|;
3. per drone: zeta_j = k*_j + m_q da + m_p da / 3 + m_q l P_j (-k_q e_qj - k_w e_wj), with
   P_j = I - n_j n_j^T, e_qj = P_j (n_j - n_j^d) the cable-direction error on S^2 and
   e_wj = P_j (dn_j/dt - dn_j*/dt) its rate error.

Gains by pole placement, critically damped: k_x = m_t w_x^2, k_v = 2 m_t w_x for the payload,
k_q = w_q^2, k_w = 2 w_q for the cables, with w_q = SEPARATION w_x (the inner loop faster than
the outer, as the cascade's analysis assumes). The feedback is clipped to f_b per component, as
the N-CCM's is.
"""

from __future__ import annotations

import torch

from sim_core import dynamics
from sim_core.controllers import saturate
from sim_core.params import SimParams
from sim_core.state import N_DIST, cable_proj, cable_vel, payload_pos, payload_vel

OMEGA_X = 1.0  # rad/s: payload loop; twice the N-CCM's certified contraction rate lambda = 0.5
SEPARATION = 4.0  # cable loop / payload loop bandwidth


def gains(params: SimParams) -> dict[str, float]:
    """k_x, k_v [N/m, N s/m] and k_q, k_w [1/s^2, 1/s] of the pole-placement design."""
    m_t, w_q = params.physical.m_t, SEPARATION * OMEGA_X
    return {"k_x": m_t * OMEGA_X**2, "k_v": 2 * m_t * OMEGA_X, "k_q": w_q**2, "k_w": 2 * w_q}


def _directions(x: torch.Tensor, l: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit cable vectors n_j and their rates dn_j/dt: x (B, 18) -> two (B, 3, 3)."""
    r, v = cable_proj(x), cable_vel(x)
    z = dynamics.cable_height(r, l)
    zd = -(r * v).sum(-1) / z
    return torch.cat([r, z.unsqueeze(-1)], -1) / l, torch.cat([v, zd.unsqueeze(-1)], -1) / l


class GeometricController:
    """Lee, Sreenath and Kumar's cooperative geometric law (CDC 2013) on this model; see the
    module's docstring for the equations and ``gains`` for the design."""

    certified = False
    kind = "geometric"

    def __init__(self, params: SimParams) -> None:
        self.P = params.physical
        self.f_b = params.controller.f_b
        self.gains = gains(params)
        self.g_I = torch.tensor([0.0, 0.0, -self.P.g], dtype=torch.float64)

    def __call__(self, x, x_ref, k_ref, t, error=None):
        P, g = self.P, self.gains
        e = x - x_ref if error is None else error
        x_ref = x - e  # the reference the error is taken from (the held one, where held)
        B = x.shape[0]
        k_ref = k_ref.expand(B, -1)
        x_ref = x_ref.expand(B, -1)
        F = -g["k_x"] * payload_pos(e) - g["k_v"] * payload_vel(e)  # (B, 3)
        da = F / P.m_t
        # the reference's cable forces from its payload acceleration (undisturbed model)
        a_ref = dynamics.xdot(x_ref, k_ref, x.new_zeros(B, N_DIST), P)[:, 9:12]
        n_ref, nd_ref = _directions(x_ref, P.l)
        T_ref = dynamics.solve3(n_ref.transpose(-1, -2), P.m_p * (a_ref - self.g_I))  # (B, 3)
        share = (P.m_p / 3) * da.unsqueeze(-2)  # (B, 1, 3)
        mu = T_ref.unsqueeze(-1) * n_ref + share
        n_d = mu / mu.norm(dim=-1, keepdim=True)
        n, nd = _directions(x, P.l)
        perp = torch.eye(3, dtype=x.dtype) - n.unsqueeze(-1) * n.unsqueeze(-2)  # (B, 3, 3, 3)
        e_q = (perp @ (n - n_d).unsqueeze(-1)).squeeze(-1)
        e_w = (perp @ (nd - nd_ref).unsqueeze(-1)).squeeze(-1)
        lateral = P.m_q * P.l * (perp @ (-g["k_q"] * e_q - g["k_w"] * e_w).unsqueeze(-1)).squeeze(-1)
        fb = P.m_q * da.unsqueeze(-2) + share + lateral  # (B, 3, 3)
        return k_ref + saturate(fb.flatten(1), self.f_b)
