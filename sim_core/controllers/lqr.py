"""LQR on the model linearized at hover, with k* as feed-forward (docs/model.md, "Baseline
controllers").

    zeta = k* + sat_{f_b}(-K (x - x*)),   K = R^-1 B^T S,   A^T S + S A - S B R^-1 B^T S + Q = 0

A = d xdot / dx and B = d xdot / d zeta at the hover equilibrium (``reference.nominal_state``,
k* of ``hover``), taken through ``torch.autograd.functional.jacobian`` of ``dynamics.xdot``;
S from ``scipy.linalg.solve_continuous_are``. Q and R by Bryson's rule: Q = diag(1 / x_max^2),
R = diag(1 / f_b^2), with the largest acceptable deviations ``X_MAX``.
"""

from __future__ import annotations

import numpy as np
import torch

from sim_core import dynamics
from sim_core.controllers import saturate
from sim_core.params import PhysicalParams, SimParams
from sim_core.reference import feedforward, nominal_state
from sim_core.state import CABLE_PROJ, CABLE_VEL, N_DIST, N_INPUT, N_STATE, PAYLOAD_POS, PAYLOAD_VEL

# Bryson's rule: the largest deviation accepted in each state block (payload position [m], cable
# projections [m], payload velocity [m/s], cable velocities [m/s])
X_MAX = ((PAYLOAD_POS, 0.05), (CABLE_PROJ, 0.05), (PAYLOAD_VEL, 0.2), (CABLE_VEL, 0.2))


def hover_linearization(p: PhysicalParams) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(A (18, 18), B (18, 9), x_h (18,), k_h (9,)) of xdot = f(x, zeta) at hover, where
    f(x_h, k_h) = 0."""
    x_h = nominal_state(p)
    k_h = feedforward("hover", torch.zeros(1, dtype=torch.float64), p)[0]
    d0 = torch.zeros(1, N_DIST, dtype=torch.float64)
    rest = dynamics.xdot(x_h[None], k_h[None], d0, p)[0]
    if float(rest.abs().max()) > 1e-9:
        raise RuntimeError(f"hover is not an equilibrium of the model (|xdot| = {float(rest.abs().max()):.3g})")
    A = torch.autograd.functional.jacobian(lambda x: dynamics.xdot(x[None], k_h[None], d0, p)[0], x_h)
    B = torch.autograd.functional.jacobian(lambda u: dynamics.xdot(x_h[None], u[None], d0, p)[0], k_h)
    return A, B, x_h, k_h


def bryson_weights(f_b: float) -> tuple[np.ndarray, np.ndarray]:
    """Q (18, 18) and R (9, 9) by Bryson's rule from ``X_MAX`` and the control bound f_b."""
    q = np.zeros(N_STATE)
    for sl, m in X_MAX:
        q[sl] = 1.0 / m**2
    return np.diag(q), np.eye(N_INPUT) / f_b**2


def lqr_gain(params: SimParams) -> tuple[torch.Tensor, dict]:
    """K (9, 18) and the design's facts (closed-loop eigenvalues' slowest and fastest real parts)."""
    from scipy.linalg import solve_continuous_are

    A, B, _, _ = hover_linearization(params.physical)
    Q, R = bryson_weights(params.controller.f_b)
    A_, B_ = A.numpy(), B.numpy()
    S = solve_continuous_are(A_, B_, Q, R)
    K = np.linalg.solve(R, B_.T @ S)
    eig = np.linalg.eigvals(A_ - B_ @ K)
    if not (eig.real < 0).all():
        raise RuntimeError("the LQR closed loop of the hover linearization is not stable")
    info = {"slowest_real": float(eig.real.max()), "fastest_real": float(eig.real.min())}
    return torch.as_tensor(K, dtype=torch.float64), info


class LQRController:
    """zeta = k* + sat_{f_b}(-K (x - x*)) with the hover LQR gain K (9, 18) of ``lqr_gain``."""

    certified = False
    kind = "lqr"

    def __init__(self, params: SimParams) -> None:
        self.K, self.design = lqr_gain(params)
        self.f_b = params.controller.f_b

    def __call__(self, x, x_ref, k_ref, t, error=None):
        e = x - x_ref if error is None else error
        return k_ref + saturate(-(e @ self.K.T), self.f_b)
