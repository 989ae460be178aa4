"""The 18-state model: invariants, the authors' point samples, and an independent Lagrangian."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sim_core import dynamics
from sim_core.integrate import rk4
from sim_core.params import PhysicalParams
from sim_core.state import cable_proj, cable_vel, payload_pos, payload_vel

from support import DATA, random_states

P = PhysicalParams()


def test_b_annihilates_cable_vector():
    x = random_states(256)
    r = cable_proj(x)
    Bj = dynamics.b_matrices(r, dynamics.cable_height(r, P.l))
    lvec = dynamics.cable_vectors(x, P)
    assert (Bj.transpose(-1, -2) @ lvec.unsqueeze(-1)).abs().max() < 1e-14
    # and |l_j| = l
    assert (lvec.norm(dim=-1) - P.l).abs().max() < 1e-14


def test_mass_matrix_symmetric_positive_definite():
    M = dynamics.system_matrices(random_states(256), P)["M"]
    assert (M - M.transpose(-1, -2)).abs().max() < 1e-14
    assert torch.linalg.eigvalsh(M).min() > 0


def test_matches_authors_point_samples():
    d = np.load(DATA / "dynamics_samples.npz")
    f, G, Gd = dynamics.control_affine(torch.tensor(d["x"]), P)
    # the authors' g is a float32 9.81, hence 1e-6 rather than 1e-12
    np.testing.assert_allclose(f.numpy(), d["f"], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(G.numpy(), d["G"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Gd.numpy(), d["G_delta"], rtol=1e-12, atol=1e-12)


def test_tension_form_equals_matrix_form():
    x = random_states(128, seed=1)
    g = torch.Generator().manual_seed(2)
    zeta, delta = torch.randn(128, 9, generator=g, dtype=torch.float64), torch.randn(128, 12, generator=g, dtype=torch.float64)
    a = dynamics.xdot(x, zeta, delta, P)
    b = dynamics.xdot_matrices(x, zeta, delta, P)
    f, G, Gd = dynamics.control_affine(x, P)
    c = f + (G @ zeta.unsqueeze(-1)).squeeze(-1) + (Gd @ delta.unsqueeze(-1)).squeeze(-1)
    assert (a - b).abs().max() < 1e-12 and (a - c).abs().max() < 1e-12


def _lagrangian_xdot(x: torch.Tensor, zeta: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """Euler-Lagrange equations of L = T - V in q = (x_p, r_j), derived by autograd alone.

    T = m_p |v_p|^2 / 2 + sum_j m_j |d/dt (x_p + l_j(r_j))|^2 / 2, V = m_p g z_p (the drones'
    weight is cancelled by their thrust); a force F_j on drone j does virtual work through
    d x_qj / dq, a force on the payload through d x_p / dq.
    """

    def drone_pos(q):
        r = q[3:].view(3, 2)
        z = torch.sqrt(P.l**2 - (r * r).sum(-1))
        return q[:3] + torch.cat([r, z.unsqueeze(-1)], -1)  # (3, 3)

    def lagrangian(q, qd):
        vq = torch.func.jvp(drone_pos, (q,), (qd,))[1]
        T = 0.5 * P.m_p * (qd[:3] ** 2).sum() + 0.5 * P.m_q * (vq**2).sum()
        return T - P.m_p * P.g * q[2]

    out = []
    for xi, zi, di in zip(x, zeta, delta):
        q, qd = xi[:9], xi[9:]
        M = torch.func.hessian(lagrangian, argnums=1)(q, qd)
        dL_dq = torch.func.grad(lagrangian, argnums=0)(q, qd)
        mixed = torch.func.jacrev(torch.func.grad(lagrangian, argnums=1), argnums=0)(q, qd)  # d/dq (dL/dqd)
        Jq = torch.func.jacrev(drone_pos)(q)  # (3, 3, 9)
        F = zi.view(3, 3) + di[3:].view(3, 3)
        Q = torch.einsum("ja,jak->k", F, Jq)
        Q[:3] += di[:3]
        qdd = torch.linalg.solve(M, Q + dL_dq - mixed @ qd)
        out.append(torch.cat([qd, qdd]))
    return torch.stack(out)


def test_equations_of_motion_match_independent_lagrangian():
    x = random_states(16, seed=3)
    g = torch.Generator().manual_seed(4)
    zeta, delta = torch.randn(16, 9, generator=g, dtype=torch.float64), torch.randn(16, 12, generator=g, dtype=torch.float64)
    ref = _lagrangian_xdot(x, zeta, delta)
    assert (dynamics.xdot(x, zeta, delta, P) - ref).abs().max() < 1e-10
    assert (dynamics.xdot_matrices(x, zeta, delta, P) - ref).abs().max() < 1e-10


def test_energy_conserved_when_thrust_cancels_weight():
    x = random_states(8, seed=5)
    x[:, 3:9] *= 0.5
    zero_u, zero_d = torch.zeros(8, 9, dtype=torch.float64), torch.zeros(8, 12, dtype=torch.float64)
    e0 = dynamics.total_energy(x, P)
    for _ in range(2000):  # 2 s at dt = 1 ms
        x = rk4(x, 1e-3, lambda y, c: dynamics.xdot(y, zero_u, zero_d, P))
    drift = ((dynamics.total_energy(x, P) - e0) / e0.abs().clamp(min=1.0)).abs().max()
    assert drift < 1e-8, f"relative energy drift {drift:.2e}"
    assert bool(dynamics.in_domain(x, P).all())


def test_payload_position_does_not_enter_the_model():
    x = random_states(4, seed=6)
    shifted = x.clone()
    shifted[:, :3] += torch.tensor([5.0, -3.0, 2.0], dtype=torch.float64)
    f1, G1, D1 = dynamics.control_affine(x, P)
    f2, G2, D2 = dynamics.control_affine(shifted, P)
    assert torch.equal(f1, f2) and torch.equal(G1, G2) and torch.equal(D1, D2)


def test_domain_check():
    x = random_states(3)
    assert bool(dynamics.in_domain(x, P).all())
    x[0, 3:5] = torch.tensor([P.l, 0.0])
    x[1, 9] = float("nan")
    assert dynamics.in_domain(x, P).tolist() == [False, False, True]
    assert payload_pos(x).shape == (3, 3) and payload_vel(x).shape == (3, 3) and cable_vel(x).shape == (3, 3, 2)


@pytest.mark.parametrize("n", [1, 7])
def test_drone_kinematics_consistent(n):
    """Drone velocities are the time derivative of drone positions along the model's motion."""
    x = random_states(n, seed=7)
    xd = dynamics.xdot(x, torch.zeros(n, 9, dtype=torch.float64), torch.zeros(n, 12, dtype=torch.float64), P)
    v_fd = (dynamics.drone_positions(x + 1e-6 * xd, P) - dynamics.drone_positions(x - 1e-6 * xd, P)) / 2e-6
    assert (v_fd - dynamics.drone_velocities(x, P)).abs().max() < 1e-7


def test_control_affine_works_under_vmap_and_jacrev():
    """Others check our certificate with torch.func: the model terms must batch like the loop."""
    from sim_core.ccm.data import generator, sample_training
    from sim_core.ccm.jacobians import loop_jacobian

    p = PhysicalParams()
    x, _, _ = sample_training(4, generator("validate", 11), p)

    def one(xi):
        f, G, Gd = dynamics.control_affine(xi.unsqueeze(0), p)
        return f[0], G[0], Gd[0]

    for batched, mapped in zip(dynamics.control_affine(x, p), torch.func.vmap(one)(x)):
        torch.testing.assert_close(mapped, batched, rtol=0, atol=1e-12)
    J = torch.func.vmap(torch.func.jacrev(lambda xi: one(xi)[0]))(x)
    torch.testing.assert_close(J, loop_jacobian(lambda xx: dynamics.control_affine(xx, p)[0], x), rtol=1e-9, atol=1e-9)
