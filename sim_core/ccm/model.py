"""The N-CCM networks: controller gains K1, K2 and the dual metric W.

K1 (B, 54, 18) and K2 (B, 9, 54) come from MLPs of z = [x[3:18], x*[3:18]] (B, 30).
The hidden layers have 128 units (the authors' width); the metric's width is a setting
(``metric_hidden``), the controller's is not. Two metric architectures (``arch``):
- ``acc2026`` (the authors'): L (B, 18, 18) from an MLP of x[3:18], W = L^T L + w_lb I.
- ``c3m-structured``: L = [[L_qq(r), L_qv(x)], [0, L_vv(x)]] (9x9 blocks), so the position block
  W_qq = L_qq^T L_qq + w_lb I depends on the cable projections r = x[3:9] only. Since G = [0; b(x)]
  with b invertible, the annihilator of G is the constant [I_9; 0] and this makes the dual
  condition C2 hold by construction (C3M's construction).
"""

from __future__ import annotations

import torch
from torch import nn

from sim_core.state import CABLE_PROJ, N_INPUT, N_STATE, NET_INPUT, POSITIONS

HIDDEN = 128  # the authors' width; the controller always has it, the metric by default
MAX_METRIC_HIDDEN = 1024
N_NET_IN = NET_INPUT.stop - NET_INPUT.start  # 15
N_POS = POSITIONS.stop - POSITIONS.start  # 9
K1_ROWS = 3 * N_STATE  # 54
ARCHS = ("acc2026", "c3m-structured")


def mlp(n_in: int, n_out: int, *, bias_out: bool = True, hidden: int = HIDDEN) -> nn.Sequential:
    """Linear-Tanh-Linear, the authors' network shape."""
    return nn.Sequential(nn.Linear(n_in, hidden), nn.Tanh(), nn.Linear(hidden, n_out, bias=bias_out))


def mlp_jvp(net: nn.Sequential, z: torch.Tensor, dz: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Output and analytic directional derivatives of a Linear-Tanh-Linear net.

    z: (B, n), dz: (B, k, n) -> y (B, m), dy (B, k, m) (None when dz is None).
    """
    lin1, _, lin2 = net
    h = torch.tanh(lin1(z))
    y = lin2(h)
    if dz is None:
        return y, None
    dh = (1 - h * h).unsqueeze(-2) * (dz @ lin1.weight.T)
    return y, dh @ lin2.weight.T


class CCMModel(nn.Module):
    """Controller and dual metric of one checkpoint (the authors' architecture).

    ``control`` is the saturated law of paper eq. "saturated control":
    zeta = tanh(a K2 tanh(K1 (x - x*))) f_b + k*.
    """

    arch = "acc2026"
    c2_by_construction = False

    def __init__(self, *, f_b: float = 3.0, a: float = 0.3, w_lb: float = 0.1, metric_hidden: int = HIDDEN) -> None:
        super().__init__()
        if not 1 <= int(metric_hidden) <= MAX_METRIC_HIDDEN:
            raise ValueError(f"metric_hidden must be in [1, {MAX_METRIC_HIDDEN}] (got {metric_hidden})")
        self.model_u_w1 = mlp(2 * N_NET_IN, K1_ROWS * N_STATE)
        self.model_u_w2 = mlp(2 * N_NET_IN, N_INPUT * K1_ROWS)
        self.metric_hidden = int(metric_hidden)
        self._build_metric()
        self.f_b, self.a, self.w_lb = float(f_b), float(a), float(w_lb)

    def _build_metric(self) -> None:
        self.model_W = mlp(N_NET_IN, N_STATE * N_STATE, bias_out=False, hidden=self.metric_hidden)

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
        The error is formed in the caller's precision before any cast to the networks'.
        """
        e = x - x_ref if error is None else error
        # the networks run in their weights' precision; the state stays in the caller's
        net = self.model_u_w1[0].weight.dtype
        K1, K2 = self.gains(x.to(net), x_ref.to(net))
        inner = torch.tanh(K1 @ e.to(net).unsqueeze(-1))
        return (torch.tanh(self.a * (K2 @ inner)).squeeze(-1) * self.f_b).to(x.dtype)

    def control(self, x: torch.Tensor, x_ref: torch.Tensor, u_ref: torch.Tensor) -> torch.Tensor:
        """zeta_nn,sat: x, x_ref (B, 18), u_ref (B, 9) -> (B, 9)."""
        return self.feedback(x, x_ref) + u_ref

    def metric_factor(
        self, x: torch.Tensor, dx: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """L(x) with W = L^T L + w_lb I, and its directional derivatives.

        x: (B, 18), dx: (B, k, 18) -> L (B, 18, 18), dL (B, k, 18, 18) (None when dx is None).
        """
        y, dy = mlp_jvp(self.model_W, x[..., NET_INPUT], None if dx is None else dx[..., NET_INPUT])
        shape = (N_STATE, N_STATE)
        return y.unflatten(-1, shape), None if dy is None else dy.unflatten(-1, shape)

    def metric_jvp(self, x: torch.Tensor, dx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """W(x) and its derivatives along k directions: x (B, 18), dx (B, k, 18) -> (B, 18, 18), (B, k, 18, 18)."""
        L, dL = self.metric_factor(x, dx)
        LtdL = L.transpose(-1, -2).unsqueeze(1) @ dL
        return self._from_factor(L), LtdL + LtdL.transpose(-1, -2)

    def metric(self, x: torch.Tensor) -> torch.Tensor:
        """Dual metric W(x) = L^T L + w_lb I: x (B, 18) -> (B, 18, 18)."""
        return self._from_factor(self.metric_factor(x)[0])

    def _from_factor(self, L: torch.Tensor) -> torch.Tensor:
        eye = torch.eye(N_STATE, dtype=L.dtype, device=L.device)
        return L.transpose(-1, -2) @ L + self.w_lb * eye


class StructuredCCMModel(CCMModel):
    """Same controller; metric factor L = [[L_qq(r), L_qv(x)], [0, L_vv(x)]] so C2 holds exactly.

    ``model_Wbot`` (r (6) -> 81) gives L_qq, as in C3M and the authors' unused net of that name;
    ``model_W`` (x[3:18] (15) -> 162) gives the right block column [L_qv; L_vv] (18 x 9).
    """

    arch = "c3m-structured"
    c2_by_construction = True

    def _build_metric(self) -> None:
        h = self.metric_hidden
        self.model_Wbot = mlp(CABLE_PROJ.stop - CABLE_PROJ.start, N_POS * N_POS, bias_out=False, hidden=h)
        self.model_W = mlp(N_NET_IN, N_STATE * N_POS, bias_out=False, hidden=h)

    def metric_factor(
        self, x: torch.Tensor, dx: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        bot, dbot = mlp_jvp(self.model_Wbot, x[..., CABLE_PROJ], None if dx is None else dx[..., CABLE_PROJ])
        right, dright = mlp_jvp(self.model_W, x[..., NET_INPUT], None if dx is None else dx[..., NET_INPUT])
        L = self._assemble(bot, right)
        return L, None if dx is None else self._assemble(dbot, dright)

    @staticmethod
    def _assemble(bot: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """bot (..., 81), right (..., 162) -> L (..., 18, 18) with a zero lower-left block."""
        top_left = bot.unflatten(-1, (N_POS, N_POS))
        left = torch.cat([top_left, torch.zeros_like(top_left)], -2)
        return torch.cat([left, right.unflatten(-1, (N_STATE, N_POS))], -1)


def build_model(arch: str = "acc2026", **kw: float) -> CCMModel:
    """A fresh model of the named metric architecture; kw: f_b, a, w_lb, metric_hidden."""
    if arch == "acc2026":
        return CCMModel(**kw)
    if arch == "c3m-structured":
        return StructuredCCMModel(**kw)
    raise ValueError(f"unknown metric architecture {arch!r}; choose one of {', '.join(ARCHS)}")
