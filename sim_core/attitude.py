"""Per-drone attitude loop: desired rotation, AGAS torque law, quaternion rigid-body dynamics.

Paper eqs. "attitude_extraction" and "attitude_control". Leading dims are free, e.g.
q (B, 3, 4) as (w, x, y, z), omega (B, 3, 3) body rates, R (B, 3, 3, 3).
"""

from __future__ import annotations

import torch


def hat(w: torch.Tensor) -> torch.Tensor:
    """Skew matrix w^x: (..., 3) -> (..., 3, 3)."""
    z = torch.zeros_like(w[..., 0])
    return torch.stack(
        [
            torch.stack([z, -w[..., 2], w[..., 1]], -1),
            torch.stack([w[..., 2], z, -w[..., 0]], -1),
            torch.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def vee(S: torch.Tensor) -> torch.Tensor:
    """S^v = [S32, S13, S21]: (..., 3, 3) -> (..., 3)."""
    return torch.stack([S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]], -1)


def quat_to_rot(q: torch.Tensor) -> torch.Tensor:
    """Rotation body -> inertial of a quaternion (w, x, y, z), normalised here: (..., 4) -> (..., 3, 3).

    R = (w^2 - |v|^2) I + 2 v v^T + 2 w v^x, written with few ops for the hot path.
    """
    q = q / q.norm(dim=-1, keepdim=True)
    w, v = q[..., :1], q[..., 1:]
    eye = torch.eye(3, dtype=q.dtype, device=q.device)
    return (
        (w * w - (v * v).sum(-1, keepdim=True)).unsqueeze(-1) * eye
        + 2 * v.unsqueeze(-1) * v.unsqueeze(-2)
        + 2 * w.unsqueeze(-1) * hat(v)
    )


def rot_to_quat(R: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> unit quaternion (..., 4) with w >= 0 (Shepperd's method, branch-free)."""
    m = R
    t = torch.stack(
        [
            1 + m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2],
            1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
            1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
            1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
        ],
        -1,
    )
    cands = torch.stack(
        [
            torch.stack([t[..., 0], m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            torch.stack([m[..., 2, 1] - m[..., 1, 2], t[..., 1], m[..., 1, 0] + m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0]], -1),
            torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1], t[..., 2], m[..., 2, 1] + m[..., 1, 2]], -1),
            torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 2, 1] + m[..., 1, 2], t[..., 3]], -1),
        ],
        -2,
    )
    best = t.argmax(-1, keepdim=True).unsqueeze(-1).expand(*t.shape, 4)[..., :1, :]
    q = torch.gather(cands, -2, best).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return q * torch.where(q[..., :1] < 0, -1.0, 1.0)


def desired_rotation(f_lc: torch.Tensor, psi: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """R_d = [n_x n_y n_z] from the desired total lift and yaw: f_lc (..., 3) -> R_d (..., 3, 3), f (...)."""
    f = f_lc.norm(dim=-1)
    nz = f_lc / f.unsqueeze(-1)
    c, s = torch.cos(torch.tensor(psi, dtype=f_lc.dtype)), torch.sin(torch.tensor(psi, dtype=f_lc.dtype))
    nx_t = torch.stack([c.expand_as(f), s.expand_as(f), -(c * nz[..., 0] + s * nz[..., 1]) / nz[..., 2]], -1)
    nx = nx_t / nx_t.norm(dim=-1, keepdim=True)
    ny = torch.linalg.cross(nz, nx)
    ny = ny / ny.norm(dim=-1, keepdim=True)
    return torch.stack([nx, ny, nz], -1), f


def rates_from_history(
    R_d: torch.Tensor, R_prev: torch.Tensor, R_prev2: torch.Tensor, dt: float, valid: torch.Tensor, skew: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """omega_d and its rate by backward differences over the last three desired rotations.

    omega_d,k = (R_k^T (R_k - R_{k-1}) / dt)^v and its rate is the difference of two such
    values. valid (2,) holds 0/1 for "omega_d has history" (step >= 1) and "its rate has"
    (step >= 2): before that each is zero, as in the authors' code, which also spares the
    tracker a start-up kick. A tensor, not a branch, so one compiled step serves every step.

    ``skew``: omega_d,k = (skew part of (R_{k-1}^T R_k - I) / dt)^v instead, as the authors' code
    computes it. The two differ at second order in the rotation between steps, which matters
    where the desired rotation jumps, as it does at the UDE's first compensation.
    """

    def rate(R: torch.Tensor, R_before: torch.Tensor) -> torch.Tensor:
        if skew:
            A = R_before.transpose(-1, -2) @ R
            return vee(A - A.transpose(-1, -2)) / (2 * dt)
        return vee(R.transpose(-1, -2) @ (R - R_before)) / dt

    w_d, w_prev = rate(R_d, R_prev), rate(R_prev, R_prev2)
    return w_d * valid[0], (w_d - w_prev) * (valid[1] / dt)


def agas_torque(
    R: torch.Tensor,
    w: torch.Tensor,
    R_d: torch.Tensor,
    w_d: torch.Tensor,
    wdot_d: torch.Tensor,
    J: torch.Tensor,
    b_r: float,
    b_w: float,
) -> torch.Tensor:
    """Torque of paper eq. "attitude_control" (Roza & Maggiore's AGAS tracker): (..., 3).

    R, R_d (..., 3, 3); w, w_d, wdot_d (..., 3); J (3, 3).
    """
    Rt = R_d.transpose(-1, -2) @ R
    RtT = Rt.transpose(-1, -2)
    w_t = w - (RtT @ w_d.unsqueeze(-1)).squeeze(-1)
    # e_r = sum_i e_i^x R~ e_i = vee(R~ - R~^T), written without a Python loop
    e_r = vee(Rt - RtT)
    Jw = (J @ w.unsqueeze(-1)).squeeze(-1)
    Jwt = (J @ w_t.unsqueeze(-1)).squeeze(-1)
    inner = torch.linalg.cross(w_t, (RtT @ w_d.unsqueeze(-1)).squeeze(-1)) - (RtT @ wdot_d.unsqueeze(-1)).squeeze(-1)
    return (
        -b_w * w_t
        - b_r * e_r
        - torch.linalg.cross(w_t, Jwt)
        + torch.linalg.cross(w, Jw)
        - (J @ inner.unsqueeze(-1)).squeeze(-1)
    )


def quat_mul_vec(q: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """q (x) [0, w]: q (..., 4), w (..., 3) -> (..., 4)."""
    qw, qv = q[..., :1], q[..., 1:]
    return torch.cat([-(qv * w).sum(-1, keepdim=True), qw * w + torch.linalg.cross(qv, w)], -1)


def quat_deriv(q: torch.Tensor, w: torch.Tensor, k_norm: float) -> torch.Tensor:
    """dq/dt = q (x) [0, w] / 2 + k (1 - |q|^2) q; the second term pulls |q| back to 1."""
    return 0.5 * quat_mul_vec(q, w) + k_norm * (1 - (q * q).sum(-1, keepdim=True)) * q


def rate_deriv(w: torch.Tensor, tau: torch.Tensor, J: torch.Tensor, J_inv: torch.Tensor) -> torch.Tensor:
    """Euler's equation J wdot = tau - w x J w: (..., 3)."""
    Jw = (J @ w.unsqueeze(-1)).squeeze(-1)
    return (J_inv @ (tau - torch.linalg.cross(w, Jw)).unsqueeze(-1)).squeeze(-1)
