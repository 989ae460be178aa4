"""Jacobians the contraction conditions need, computed analytically or once per dataset.

- ``controller_jacobian``: K = d zeta / dx of the saturated law (x* and k* held), analytic through
  the MLPs; differentiable w.r.t. the parameters.
- ``dynamics_terms``: f, b = G[9:], and the non-zero parts of df/dx and dG/dx, by forward-mode
  JVPs of the batch (no vmap: ``vmap(jacfwd)`` through ``torch.linalg.solve`` is silently wrong
  on torch 2.13 CPU). They do not depend on the networks, so the trainer computes them once.
- ``loop_jacobian``: the plain loop of ``autograd.grad``, kept as the test oracle and the
  benchmark baseline.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

from sim_core.ccm.model import CCMModel
from sim_core.dynamics import control_affine
from sim_core.params import PhysicalParams
from sim_core.state import CABLE_PROJ, N_STATE, NET_INPUT, VELOCITIES

N_CABLE = CABLE_PROJ.stop - CABLE_PROJ.start  # 6
N_NET_IN = NET_INPUT.stop - NET_INPUT.start  # 15


def controller_jacobian(model: CCMModel, x: torch.Tensor, x_ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Saturated feedback and its Jacobian in x: x, x_ref (B, 18) -> u_fb (B, 9), K (B, 9, 18).

    With s = K1(z) e, t = tanh(s), p = K2(z) t and u = f_b tanh(a p):
    dp/dx = K2 diag(1 - t^2) (K1 + d(K1 e)/dz_x) + d(K2 t)/dz_x, where only the first 15 entries
    of z = [x[3:], x*[3:]] move with x. Contracting the last layers with e (and t) before the
    input Jacobian keeps the cost at one extra forward pass instead of 15, and applying
    K2 diag(1 - t^2) before the first layer's Jacobian works on 9 rows instead of 54.
    """
    z = torch.cat([x[:, NET_INPUT], x_ref[:, NET_INPUT]], -1)
    e = x - x_ref
    n1, n2 = model.model_u_w1, model.model_u_w2
    h1 = torch.tanh(n1[0](z))
    h2 = torch.tanh(n2[0](z))
    K1 = n1[2](h1).unflatten(-1, (-1, N_STATE))  # (B, 54, 18)
    K2 = n2[2](h2).unflatten(-1, (-1, K1.shape[1]))  # (B, 9, 54)
    s = (K1 @ e.unsqueeze(-1)).squeeze(-1)
    t = torch.tanh(s)
    p = (K2 @ t.unsqueeze(-1)).squeeze(-1)
    K2t = K2 * (1 - t * t).unsqueeze(-2)  # (B, 9, 54) = K2 diag(1 - t^2)
    # d(K1 e)/dh1 = sum_j W2[(i, j), :] e_j: (B, 54, 128), and d(K2 t)/dh2 likewise: (B, 9, 128)
    W2a = n1[2].weight.unflatten(0, K1.shape[1:])  # (54, 18, 128)
    E1 = (e @ W2a.permute(1, 0, 2).flatten(1)).unflatten(-1, (K1.shape[1], -1))
    W2b = n2[2].weight.unflatten(0, K2.shape[1:])  # (9, 54, 128)
    E2 = (t @ W2b.permute(1, 0, 2).flatten(1)).unflatten(-1, (K2.shape[1], -1))
    # through the first layers (the hidden scaling on the activations, so each is one GEMM
    # with the shared weight): (B, 9, 15)
    dp_dz = ((K2t @ E1) * (1 - h1 * h1).unsqueeze(-2)) @ n1[0].weight[:, :N_NET_IN]
    dp_dz = dp_dz + (E2 * (1 - h2 * h2).unsqueeze(-2)) @ n2[0].weight[:, :N_NET_IN]
    dp_dx = K2t @ K1 + torch.nn.functional.pad(dp_dz, (NET_INPUT.start, 0))
    th = torch.tanh(model.a * p)
    u_fb = model.f_b * th
    K = (model.f_b * model.a) * (1 - th * th).unsqueeze(-1) * dp_dx
    return u_fb, K


@dataclass
class DynamicsTerms:
    """Model terms at a batch of states (n = 9 inputs, rows 9:18 of the state).

    f: (B, 18) drift; b: (B, 9, 9) = G[9:18] (G[0:9] = 0);
    dfv: (B, 9, 15) = d f[9:18] / d x[3:18] (df/dx[0:9] = [0 I], and f ignores x_p);
    db: (B, 9, 6, 9) = d b[:, i] / d r, r = x[3:9] (b depends on the cable projections only).
    """

    f: torch.Tensor
    b: torch.Tensor
    dfv: torch.Tensor
    db: torch.Tensor

    def to(self, **kw) -> "DynamicsTerms":
        return DynamicsTerms(*(getattr(self, k).to(**kw) for k in ("f", "b", "dfv", "db")))

    def index(self, idx: torch.Tensor | slice) -> "DynamicsTerms":
        return DynamicsTerms(self.f[idx], self.b[idx], self.dfv[idx], self.db[idx])

    @staticmethod
    def cat(parts: list["DynamicsTerms"]) -> "DynamicsTerms":
        return DynamicsTerms(*(torch.cat([getattr(t, k) for t in parts]) for k in ("f", "b", "dfv", "db")))

    def drift_jacobian(self) -> torch.Tensor:
        """Full df/dx: (B, 18, 18)."""
        B = self.f.shape[0]
        top = self.f.new_zeros(B, 9, N_STATE)
        top[:, :, VELOCITIES] = torch.eye(9, dtype=self.f.dtype, device=self.f.device)
        return torch.cat([top, torch.nn.functional.pad(self.dfv, (NET_INPUT.start, 0))], 1)

    def control_jacobian(self) -> torch.Tensor:
        """Full dG/dx as (B, 18, 9, 18): [b, i, k] = d G[b, i] / d x_k."""
        B = self.f.shape[0]
        out = self.f.new_zeros(B, N_STATE, 9, N_STATE)
        out[:, 9:, :, CABLE_PROJ] = self.db.permute(0, 1, 3, 2)
        return out


def dynamics_terms(x: torch.Tensor, p: PhysicalParams, *, chunk: int = 16384) -> DynamicsTerms:
    """f, b, df/dx, dG/dx at x (B, 18), by one forward-mode JVP per moving input (15)."""
    parts = []
    for xc in x.split(chunk):
        def fg(xx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            f, G, _ = control_affine(xx, p)
            return f[:, 9:], G[:, 9:]

        cols_f, cols_b = [], []
        for k in range(NET_INPUT.start, N_STATE):
            tangent = torch.zeros_like(xc)
            tangent[:, k] = 1.0
            (fv, b), (dfk, dbk) = torch.func.jvp(fg, (xc,), (tangent,))
            cols_f.append(dfk)
            if k < CABLE_PROJ.stop:
                cols_b.append(dbk)
        f = torch.cat([xc[:, VELOCITIES], fv], -1)
        parts.append(DynamicsTerms(f, b, torch.stack(cols_f, -1), torch.stack(cols_b, -2)))
    return DynamicsTerms.cat(parts)


def loop_jacobian(fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, *, create_graph: bool = False) -> torch.Tensor:
    """Per-sample Jacobian by a loop of ``autograd.grad`` over the outputs (samples independent).

    fn: (B, n) -> (B, *out); returns (B, *out, n).
    """
    x = x.detach().requires_grad_(True)
    with torch.enable_grad():
        y = fn(x)
        flat = y.flatten(1)
        rows = []
        for i in range(flat.shape[1]):
            (g,) = torch.autograd.grad(
                flat[:, i].sum(), x, create_graph=create_graph, retain_graph=True, allow_unused=True
            )
            rows.append(torch.zeros_like(x) if g is None else g)
    return torch.stack(rows, 1).unflatten(1, y.shape[1:])



def _tension_form(x: torch.Tensor, p: PhysicalParams, *, with_input: bool) -> torch.Tensor:
    """Accelerations f[9:18] (B, 9) of the cable-tension form of ``dynamics.xdot``, or with
    with_input the input matrix b = G[9:18] (B, 9, 9) (xdot is affine in zeta: b is its
    zeta-part, one right-hand side per unit force).

    The tensions solve A T = ldot2 + l_j . F_j / m_q - l_j . F_p / m_p by 3x3 Cramer solves
    (pointwise work only, no LAPACK), which keeps forward-mode derivatives cheap.
    """
    from sim_core.dynamics import solve3

    r = x[:, CABLE_PROJ].unflatten(-1, (3, 2))
    z = torch.sqrt(p.l * p.l - (r * r).sum(-1))
    lvec = torch.cat([r, z.unsqueeze(-1)], -1)  # (B, 3, 3)
    n = lvec / p.l
    eye3 = torch.eye(3, dtype=x.dtype, device=x.device)
    A = (lvec @ n.transpose(-1, -2)) / p.m_p + (p.l / p.m_q) * eye3
    if with_input:
        # right-hand side 3j + c: a unit force on drone j along axis c
        rhs = (lvec.unsqueeze(-2) * eye3.view(1, 3, 3, 1)).flatten(-2) / p.m_q  # (B, 3, 9)
        T = solve3(A.unsqueeze(1), rhs.transpose(-1, -2))  # (B, 9, 3)
        a_p = (T @ n) / p.m_p  # (B, 9, 3)
        F = torch.eye(9, dtype=x.dtype, device=x.device).view(1, 9, 3, 3)
        ldd = (F - T.unsqueeze(-1) * n.unsqueeze(1)) / p.m_q - a_p.unsqueeze(-2)  # (B, 9, 3, 3)
        return torch.cat([a_p, ldd[..., :2].flatten(-2)], -1).transpose(-1, -2)
    v = x[:, 12:18].unflatten(-1, (3, 2))
    zd = -(r * v).sum(-1) / z
    g_p = -p.m_p * p.g  # F_p = [0, 0, g_p] without disturbance
    T = solve3(A, (v * v).sum(-1) + zd * zd - lvec[..., 2] * (g_p / p.m_p))  # (B, 3)
    a_p = (T.unsqueeze(-1) * n).sum(-2)
    a_p = torch.cat([a_p[:, :2], a_p[:, 2:] + g_p], -1) / p.m_p
    ldd = -T.unsqueeze(-1) * n / p.m_q - a_p.unsqueeze(-2)
    return torch.cat([a_p, ldd[..., :2].flatten(1)], -1)


def _batched_jvp(fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, cols: list[int]):
    """fn(x) and its derivatives along the unit vectors e_k, k in cols, in one call on the
    stacked batch: x (B, n) -> (fn(x), (len(cols), *fn(x).shape))."""
    B, k = x.shape[0], len(cols)
    tangent = x.new_zeros(k, B, x.shape[1])
    tangent[torch.arange(k, device=x.device), :, torch.tensor(cols, device=x.device)] = 1.0
    y, dy = torch.func.jvp(fn, (x.repeat(k, 1),), (tangent.flatten(0, 1),))
    return y[:B], dy.unflatten(0, (k, B))


def dynamics_terms_fast(x: torch.Tensor, p: PhysicalParams, *, chunk: int = 4096) -> DynamicsTerms:
    """``dynamics_terms`` by the cable-tension form: the same terms to rounding (about 1e-15
    relative) at a fraction of the cost. The certifier screens with it and decides the samples
    near a boundary with ``dynamics_terms``.

    x: (B, 18). b depends on the cable projections r only, f[9:] on r and the cable rates.
    """
    r_cols = list(range(CABLE_PROJ.start, CABLE_PROJ.stop))
    parts = []
    for xc in x.split(chunk):
        B = xc.shape[0]
        fv, dfk = _batched_jvp(lambda xx: _tension_form(xx, p, with_input=False), xc, r_cols + list(range(12, 18)))
        b, dbk = _batched_jvp(lambda xx: _tension_form(xx, p, with_input=True), xc, r_cols)
        dfk = dfk.permute(1, 2, 0)  # (B, 9, 12)
        dfv = torch.cat([dfk[..., :N_CABLE], xc.new_zeros(B, 9, 3), dfk[..., N_CABLE:]], -1)  # f ignores v_p
        f = torch.cat([xc[:, VELOCITIES], fv], -1)
        parts.append(DynamicsTerms(f, b, dfv, dbk.permute(1, 2, 0, 3)))
    return DynamicsTerms.cat(parts)
