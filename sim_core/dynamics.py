"""The paper's 18-state slung-payload model (eqs. 2-9 and "system matrices").

Pure functions over batched tensors: x (B, 18), zeta (B, 9), delta (B, 12).
"""

from __future__ import annotations

import torch

from sim_core.params import PhysicalParams
from sim_core.state import N_DRONES, cable_proj, cable_vel, payload_pos, payload_vel, per_drone


_E3 = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)


def solve3(A: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Solve A y = b for 3x3 systems by Cramer's rule: A (..., 3, 3), b (..., 3) -> (..., 3).

    Pointwise arithmetic only, so a compiled step fuses it instead of calling LAPACK.
    """
    a0, a1, a2 = A[..., 0, :], A[..., 1, :], A[..., 2, :]
    c12, c20, c01 = torch.linalg.cross(a1, a2), torch.linalg.cross(a2, a0), torch.linalg.cross(a0, a1)
    det = (a0 * c12).sum(-1, keepdim=True)
    return (b[..., 0:1] * c12 + b[..., 1:2] * c20 + b[..., 2:3] * c01) / det


def per_row(v, ndim: int):
    """A plant parameter as given (a float), or one per scenario ((B,) tensor) shaped (B, 1, ...)
    with ndim dims to broadcast against a (B, ...) quantity: a campaign flies a different plant in
    every row of one batch."""
    return v.view(-1, *([1] * (ndim - 1))) if isinstance(v, torch.Tensor) else v


def cable_height(r: torch.Tensor, l: float) -> torch.Tensor:
    """r: (B, 3, 2) -> z_j = sqrt(l^2 - |r_j|^2): (B, 3). NaN outside the domain."""
    return torch.sqrt(l * l - (r * r).sum(-1))


def cable_vectors(x: torch.Tensor, p: PhysicalParams) -> torch.Tensor:
    """x: (B, 18) -> l_j = [r_j, z_j] from payload to drone j: (B, 3, 3)."""
    r = cable_proj(x)
    return torch.cat([r, cable_height(r, p.l).unsqueeze(-1)], -1)


def b_matrices(r: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """B_j = [[1, 0], [0, 1], -r_j^T / z_j]: r (B, 3, 2), z (B, 3) -> (B, 3, 3, 2)."""
    eye = torch.eye(2, dtype=r.dtype, device=r.device).expand(*r.shape[:-1], 2, 2)
    return torch.cat([eye, (-r / z.unsqueeze(-1)).unsqueeze(-2)], -2)


def b_dot(r: torch.Tensor, v: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """dB_j/dt: r, v (B, 3, 2), z (B, 3) -> (B, 3, 3, 2); only the last row is non-zero."""
    rv = (r * v).sum(-1, keepdim=True)
    z_ = z.unsqueeze(-1)
    last = -(z_ * z_ * v + rv * r) / z_**3
    return torch.cat([torch.zeros_like(r).unsqueeze(-2).expand(*r.shape[:-1], 2, 2), last.unsqueeze(-2)], -2)


def _hstack(blocks: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3, k) per-drone blocks -> (B, 3, 3k) side by side."""
    return blocks.permute(0, 2, 1, 3).flatten(2)


def _blockdiag(blocks: torch.Tensor) -> torch.Tensor:
    """(B, 3, a, b) per-drone blocks -> (B, 3a, 3b) block diagonal."""
    B, n, a, b = blocks.shape
    # a product with the identity, not an indexed write, so that it also works under vmap
    eye = torch.eye(n, dtype=blocks.dtype, device=blocks.device).view(1, n, 1, n, 1)
    return (blocks.unsqueeze(3) * eye).reshape(B, n * a, n * b)


def system_matrices(x: torch.Tensor, p: PhysicalParams) -> dict[str, torch.Tensor]:
    """M, C, H (B, 9, 9), H_delta (B, 9, 12), f_gp (B, 9) of eq. "system matrices"."""
    r, v = cable_proj(x), cable_vel(x)
    z = cable_height(r, p.l)
    Bj = b_matrices(r, z)
    Bd = b_dot(r, v, z)
    Bs = x.shape[0]
    eye3 = torch.eye(3, dtype=x.dtype, device=x.device).expand(Bs, 3, 3)
    BtB = Bj.transpose(-1, -2) @ Bj
    BtBd = Bj.transpose(-1, -2) @ Bd
    top = torch.cat([p.m_t * eye3, p.m_q * _hstack(Bj)], -1)
    bottom = torch.cat([p.m_q * _hstack(Bj).transpose(-1, -2), _blockdiag(p.m_q * BtB)], -1)
    M = torch.cat([top, bottom], -2)
    C = torch.cat(
        [
            torch.cat([x.new_zeros(Bs, 3, 3), p.m_q * _hstack(Bd)], -1),
            torch.cat([x.new_zeros(Bs, 6, 3), _blockdiag(p.m_q * BtBd)], -1),
        ],
        -2,
    )
    BjT = _blockdiag(Bj.transpose(-1, -2))  # (B, 6, 9)
    H = torch.cat([eye3.repeat(1, 1, 3), BjT], -2)
    H_delta = torch.cat(
        [torch.cat([eye3, eye3.repeat(1, 1, 3)], -1), torch.cat([x.new_zeros(Bs, 6, 3), BjT], -1)], -2
    )
    f_gp = x.new_tensor([0.0, 0.0, -p.m_p * p.g] + [0.0] * 6).expand(Bs, 9)
    return {"M": M, "C": C, "H": H, "H_delta": H_delta, "f_gp": f_gp}


def velocities(x: torch.Tensor) -> torch.Tensor:
    """u = [v_p, v_1, v_2, v_3]: (B, 9)."""
    return x[:, 9:]


def control_affine(x: torch.Tensor, p: PhysicalParams) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """f (B, 18), G (B, 18, 9), G_delta (B, 18, 12) of xdot = f + G zeta + G_delta delta."""
    s = system_matrices(x, p)
    u = velocities(x)
    rhs = torch.cat([(s["f_gp"] - (s["C"] @ u.unsqueeze(-1)).squeeze(-1)).unsqueeze(-1), s["H"], s["H_delta"]], -1)
    sol = torch.linalg.solve(s["M"], rhs)
    f = torch.cat([u, sol[..., 0]], -1)
    G = torch.cat([x.new_zeros(x.shape[0], 9, 9), sol[..., 1:10]], -2)
    G_delta = torch.cat([x.new_zeros(x.shape[0], 9, 12), sol[..., 10:]], -2)
    return f, G, G_delta


def xdot(x: torch.Tensor, zeta: torch.Tensor, delta: torch.Tensor, p: PhysicalParams) -> torch.Tensor:
    """xdot = f + G zeta + G_delta delta by the cable tensions (the simulator's hot path).

    Newton's laws with ideal cables give the same motion as the Kane's-method matrices with
    a 3x3 solve instead of a 9x9 one: drone j feels F_j - T_j n_j, the payload
    m_p g_I + delta_p + sum_j T_j n_j, and each cable keeps its length,
    l_j . (a_qj - a_p) = -|dl_j/dt|^2. x (B, 18), zeta (B, 9), delta (B, 12) -> (B, 18).
    """
    r, v = cable_proj(x), cable_vel(x)
    l1, l2 = per_row(p.l, 2), per_row(p.l, 3)
    m_p1, m_p2, m_q1, m_q2 = per_row(p.m_p, 2), per_row(p.m_p, 3), per_row(p.m_q, 2), per_row(p.m_q, 3)
    z = cable_height(r, l1)
    zd = -(r * v).sum(-1) / z
    lvec = torch.cat([r, z.unsqueeze(-1)], -1)  # (B, 3, 3)
    ldot2 = (v * v).sum(-1) + zd * zd  # |dl_j/dt|^2, (B, 3)
    n = lvec / l2
    F = per_drone(zeta + delta[:, 3:])  # weight already cancelled by f_L = -m g_I + df_L
    # the payload's weight by a product with e3, not an indexed write: the step stays functional
    # (torch.export / AOTInductor refuse in-place writes into views)
    F_p = delta[:, :3] - (m_p1 * p.g) * _E3.to(delta)
    A = (lvec @ n.transpose(-1, -2)) / m_p2 + (l2 / m_q2) * torch.eye(3, dtype=x.dtype, device=x.device)
    b = ldot2 + (lvec * F).sum(-1) / m_q1 - (lvec @ F_p.unsqueeze(-1)).squeeze(-1) / m_p1
    T = solve3(A, b).unsqueeze(-1)  # (B, 3, 1)
    a_p = (F_p + (T * n).sum(-2)) / m_p1
    ldd = (F - T * n) / m_q2 - a_p.unsqueeze(-2)  # = B_j vdot_j + Bdot_j v_j; Bdot's top rows are 0
    return torch.cat([x[:, 9:], a_p, ldd[..., :2].flatten(1)], -1)


def xdot_matrices(x: torch.Tensor, zeta: torch.Tensor, delta: torch.Tensor, p: PhysicalParams) -> torch.Tensor:
    """The same right-hand side straight from M, C, H, H_delta (eq. "system matrices"): (B, 18)."""
    s = system_matrices(x, p)
    u = velocities(x)
    rhs = (
        s["f_gp"]
        - (s["C"] @ u.unsqueeze(-1)).squeeze(-1)
        + (s["H"] @ zeta.unsqueeze(-1)).squeeze(-1)
        + (s["H_delta"] @ delta.unsqueeze(-1)).squeeze(-1)
    )
    udot = torch.linalg.solve(s["M"], rhs.unsqueeze(-1)).squeeze(-1)
    return torch.cat([u, udot], -1)


def drone_positions(x: torch.Tensor, p: PhysicalParams) -> torch.Tensor:
    """x_qj = x_p + l_j: (B, 3, 3)."""
    return payload_pos(x).unsqueeze(-2) + cable_vectors(x, p)


def drone_velocities(x: torch.Tensor, p: PhysicalParams) -> torch.Tensor:
    """v_qj = v_p + B_j v_j: (B, 3, 3)."""
    r, v = cable_proj(x), cable_vel(x)
    Bj = b_matrices(r, cable_height(r, per_row(p.l, 2)))
    return payload_vel(x).unsqueeze(-2) + (Bj @ v.unsqueeze(-1)).squeeze(-1)


def drone_accelerations(x: torch.Tensor, xd: torch.Tensor, p: PhysicalParams) -> torch.Tensor:
    """Inertial accelerations a_qj = vdot_p + B_j vdot_j + Bdot_j v_j (an ideal IMU): (B, 3, 3).

    x, xd: (B, 18), the state and its time derivative.
    """
    r, v = cable_proj(x), cable_vel(x)
    z = cable_height(r, p.l)
    Bj, Bd = b_matrices(r, z), b_dot(r, v, z)
    vdot = cable_vel(xd)
    return payload_vel(xd).unsqueeze(-2) + (Bj @ vdot.unsqueeze(-1) + Bd @ v.unsqueeze(-1)).squeeze(-1)


def in_domain(x: torch.Tensor, p: PhysicalParams, margin: float = 1e-6) -> torch.Tensor:
    """(B,) bool: finite and every cable strictly below its drone (|r_j| < l)."""
    r2 = (cable_proj(x) ** 2).sum(-1)
    return torch.isfinite(x).all(-1) & (r2 < (per_row(p.l, 2) * (1 - margin)) ** 2).all(-1)


def allocation_sv(x: torch.Tensor, p: PhysicalParams) -> torch.Tensor:
    """Smallest singular value of the UDE's allocation [n_1 n_2 n_3] (n_j = l_j / l): (B,).

    0 when the cables are coplanar (e.g. all vertical); 1/sv bounds how much the split of the
    payload disturbance onto the cables amplifies it.
    """
    n = cable_vectors(x, p) / p.l
    return torch.linalg.svdvals(n.transpose(-1, -2))[..., -1]


def total_energy(x: torch.Tensor, p: PhysicalParams) -> torch.Tensor:
    """Kinetic + potential energy of payload and drones, with the drones' weight cancelled: (B,).

    With zeta = 0 the drones' weight is compensated, so only the payload's potential counts.
    """
    vq = drone_velocities(x, p)
    ke = 0.5 * p.m_p * (payload_vel(x) ** 2).sum(-1) + 0.5 * p.m_q * (vq**2).sum((-1, -2))
    return ke + p.m_p * p.g * payload_pos(x)[:, 2]


__all__ = [
    "allocation_sv",
    "N_DRONES",
    "b_dot",
    "b_matrices",
    "cable_height",
    "cable_vectors",
    "control_affine",
    "drone_accelerations",
    "drone_positions",
    "drone_velocities",
    "in_domain",
    "system_matrices",
    "total_energy",
    "xdot",
    "xdot_matrices",
]
