"""The N-CCM networks: controller gains K1, K2 and the dual metric W (authors' architecture).

K1 (B, 54, 18) and K2 (B, 9, 54) come from MLPs of z = [x[3:18], x*[3:18]] (B, 30);
L (B, 18, 18) comes from an MLP of x[3:18], W = L^T L + w_lb I.
"""

from __future__ import annotations

import torch
from torch import nn

from sim_core.state import N_INPUT, N_STATE, NET_INPUT

HIDDEN = 128
N_NET_IN = NET_INPUT.stop - NET_INPUT.start  # 15
K1_ROWS = 3 * N_STATE  # 54


def mlp(n_in: int, n_out: int, *, bias_out: bool = True, hidden: int = HIDDEN) -> nn.Sequential:
    """Linear-Tanh-Linear, the authors' network shape."""
    return nn.Sequential(nn.Linear(n_in, hidden), nn.Tanh(), nn.Linear(hidden, n_out, bias=bias_out))


class CCMModel(nn.Module):
    """Controller and dual metric of one checkpoint.

    ``control`` is the saturated law of paper eq. "saturated control":
    zeta = tanh(a K2 tanh(K1 (x - x*))) f_b + k*.
    """

    def __init__(self, *, f_b: float = 3.0, a: float = 0.3, w_lb: float = 0.1) -> None:
        super().__init__()
        self.model_u_w1 = mlp(2 * N_NET_IN, K1_ROWS * N_STATE)
        self.model_u_w2 = mlp(2 * N_NET_IN, N_INPUT * K1_ROWS)
        self.model_W = mlp(N_NET_IN, N_STATE * N_STATE, bias_out=False)
        self.f_b, self.a, self.w_lb = float(f_b), float(a), float(w_lb)

    def gains(self, x: torch.Tensor, x_ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x, x_ref: (B, 18) -> K1 (B, 54, 18), K2 (B, 9, 54)."""
        z = torch.cat([x[..., NET_INPUT], x_ref[..., NET_INPUT]], -1)
        K1 = self.model_u_w1(z).unflatten(-1, (K1_ROWS, N_STATE))
        K2 = self.model_u_w2(z).unflatten(-1, (N_INPUT, K1_ROWS))
        return K1, K2

    def feedback(
        self, x: torch.Tensor, x_ref: torch.Tensor, error: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Saturated feedback part tanh(a K2 tanh(K1 e)) f_b: (B, 9).

        error: (B, 18), defaults to x - x_ref; the authors' RK4 staging passes a held error.
        """
        e = x - x_ref if error is None else error
        K1, K2 = self.gains(x, x_ref)
        inner = torch.tanh(K1 @ e.unsqueeze(-1))
        return torch.tanh(self.a * (K2 @ inner)).squeeze(-1) * self.f_b

    def control(self, x: torch.Tensor, x_ref: torch.Tensor, u_ref: torch.Tensor) -> torch.Tensor:
        """zeta_nn,sat: x, x_ref (B, 18), u_ref (B, 9) -> (B, 9)."""
        return self.feedback(x, x_ref) + u_ref

    def metric(self, x: torch.Tensor) -> torch.Tensor:
        """Dual metric W(x) = L^T L + w_lb I: x (B, 18) -> (B, 18, 18)."""
        L = self.model_W(x[..., NET_INPUT]).unflatten(-1, (N_STATE, N_STATE))
        eye = torch.eye(N_STATE, dtype=x.dtype, device=x.device)
        return L.transpose(-1, -2) @ L + self.w_lb * eye
