"""Convergence claims: the UDE under a constant disturbance, the attitude tracker to a command."""

from __future__ import annotations

import pytest

import math

import numpy as np
import torch

from sim_core import attitude as att
from sim_core import dynamics, ude
from sim_core.ccm.checkpoint import load_checkpoint
from sim_core.closed_loop import ClosedLoop
from sim_core.integrate import rk4
from sim_core.params import NoiseParams, PhysicalParams, UDEParams, preset

from support import REPO
from support import random_states

P = PhysicalParams()


def test_bfrak_is_the_perpendicular_projector():
    x = random_states(64)
    r = x[:, 3:9].view(-1, 3, 2)
    Bj = dynamics.b_matrices(r, dynamics.cable_height(r, P.l))
    bfrak = Bj @ torch.linalg.inv(Bj.transpose(-1, -2) @ Bj) @ Bj.transpose(-1, -2)
    assert (bfrak - ude.perp_projector(dynamics.cable_vectors(x, P), P.l)).abs().max() < 1e-12


def test_effective_disturbance_identity():
    """delta_p + sum delta_j = delta_T + sum delta_perp,j (paper's Assumption 1 identity)."""
    x = random_states(32, seed=1)
    delta = torch.randn(32, 12, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    dT, dperp = ude.effective_disturbance(delta, dynamics.cable_vectors(x, P), P.l)
    total = delta[:, :3] + delta[:, 3:].view(-1, 3, 3).sum(1)
    assert (dT + dperp.sum(1) - total).abs().max() < 1e-12


def test_compensation_cancels_a_known_disturbance():
    """With exact estimates, f_delta removes the disturbance's effect on the model."""
    x = random_states(16, seed=2)
    lvec = dynamics.cable_vectors(x, P)
    delta = torch.randn(16, 12, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    dT, _ = ude.effective_disturbance(delta, lvec, P.l)
    est = ude.UDEState(delta[:, 3:].view(-1, 3, 3).clone(), torch.zeros(16, 3), dT)
    comp = ude.compensation(est, lvec, P, UDEParams(allocation="n"))
    zeta = torch.randn(16, 9, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    with_d = dynamics.xdot(x, zeta + comp, delta, P)
    without = dynamics.xdot(x, zeta, torch.zeros_like(delta), P)
    assert (with_d - without).abs().max() < 1e-10


@pytest.mark.slow
def test_ude_errors_converge_under_constant_disturbance():
    model, _ = load_checkpoint(REPO / "models" / "acc2026_authors.pt")
    p = preset("paper")
    p = p.model_copy(update={"disturbance": p.disturbance.model_copy(update={"noise": NoiseParams(kind="none")})})
    cl = ClosedLoop(p, model, trajectory="hover", compile=True)
    tr = cl.run(4000).to_npz_dict()  # 40 s
    T_err, perp = tr["ude_T_err"], tr["ude_perp_err"].max(-1)
    assert T_err[:100].max() > 0.3  # it starts far off: the estimates start at zero
    for e in (T_err, perp):
        assert e[-1] < 1e-2 * e[:100].max()
        assert e[-500:].max() < e[1500:2000].max()  # still decreasing late in the run
    assert np.linalg.norm(tr["payload_error"][-1]) < 1e-2


def _so3_angle(R):
    return math.acos(max(-1.0, min(1.0, (float(torch.diagonal(R, dim1=-2, dim2=-1).sum()) - 1) / 2)))


def test_attitude_tracker_converges_to_commanded_attitude():
    J = torch.diag(torch.tensor(P.J, dtype=torch.float64))
    J_inv = torch.linalg.inv(J)
    R_d, _ = att.desired_rotation(torch.tensor([[2.0, -1.0, 14.0]], dtype=torch.float64))
    q = torch.tensor([[math.cos(0.6), math.sin(0.6) * 0.6, math.sin(0.6) * 0.8, 0.0]], dtype=torch.float64)
    w = torch.tensor([[0.5, -0.3, 0.2]], dtype=torch.float64)
    zero = torch.zeros(1, 3, dtype=torch.float64)
    start = _so3_angle(R_d[0].T @ att.quat_to_rot(q)[0])
    for _ in range(3000):  # 30 s
        tau = att.agas_torque(att.quat_to_rot(q), w, R_d, zero, zero, J, 0.5, 2.0)
        y = torch.cat([q, w], -1)
        y = rk4(y, 0.01, lambda v, c: torch.cat([att.quat_deriv(v[:, :4], v[:, 4:], 100.0), att.rate_deriv(v[:, 4:], tau, J, J_inv)], -1))
        q, w = y[:, :4], y[:, 4:]
    end = _so3_angle(R_d[0].T @ att.quat_to_rot(q)[0])
    assert start > 0.5 and end < 1e-4, (start, end)
    assert w.abs().max() < 1e-4
    assert abs(float(q.norm()) - 1) < 1e-9


def test_quaternion_rotation_roundtrip():
    q = torch.randn(64, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    q = q / q.norm(dim=-1, keepdim=True)
    q = q * torch.where(q[:, :1] < 0, -1.0, 1.0)
    R = att.quat_to_rot(q)
    assert (R @ R.transpose(-1, -2) - torch.eye(3)).abs().max() < 1e-12
    assert (torch.linalg.det(R) - 1).abs().max() < 1e-12
    assert (att.rot_to_quat(R) - q).abs().max() < 1e-10
