"""One closed-loop step as a pure function of tensors: N-CCM -> UDE compensation -> attitude
-> RK4 -> UDE update. ``ClosedLoop`` holds the state; this module holds the arithmetic, so
that the same code can run eagerly or under ``torch.compile``.

Two stagings (``AttitudeParams.staging``):
- ``zoh`` (paper preset): a 100 Hz digital controller. The command (zeta_c, R_d, omega_d,
  thrust) is computed at the step's start and held; payload, cables, quaternions and body
  rates integrate together in one RK4 step, with the torque law evaluated at every stage.
- ``per-stage`` (acc2026-code preset): the order of the authors' code, reproduced for their
  recorded runs: networks re-evaluated at every stage with the step-start error, an attitude
  sub-step per stage.

Shapes: x (B, 18), q (B, 3, 4), w (B, 3, 3), R_hist (B, 2, 3, 3, 3), est_* as ``UDEState``,
x_ref (18,), k_stages (3, 9) = k* at t_i, t_i + dt/2, t_i + dt, delta (B, 12), gates (4,) =
[UDE on, UDE updates, omega_d valid, its rate valid] as 0/1.

The flown plant (``SimParams.plant_physical()``) may differ from the model: the rigid bodies
(payload and cable dynamics, drone weight and inertia) and the domain check use the plant's
parameters; the controller, the reference, the thrust and torque laws and the UDE use the
model's, as a real controller would. ``zeta_applied`` is the applied force as the controller
sees it (the thrust it commands with the model's weight compensation).

The plant enters the step as tensors (``Body``), not as constants: a compiled step bakes the
model's numbers into its graph, and takes the plant's as inputs, so one compiled step flies
every plant (a reset to a heavier payload builds nothing).

The reference's own RK4 step (x*_i -> x*_{i+1}, ``reference.reference_step``, staged as
``ReferenceParams.feedforward_staging`` says) runs here too, so that a compiled loop pays one
call per step, not two.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from sim_core import attitude as att
from sim_core import dynamics, ude
from sim_core.controllers import Controller
from sim_core.integrate import rk4
from sim_core.params import PhysicalParams, SimParams
from sim_core.reference import reference_step
from sim_core.state import per_drone


class Flown(NamedTuple):
    """The controller a step flies (``sim_core.controllers.Controller``) and the step's start time t_i ()."""

    controller: Controller
    t: torch.Tensor


class StepOut(NamedTuple):
    """The next state (scenarios that left the domain keep their old one) and the step's signals."""

    ok: torch.Tensor  # (B,) bool: alive and still inside the model's domain
    x_try: torch.Tensor  # (B, 18) the integrated state, before refusing scenarios that left
    x: torch.Tensor  # (B, 18) state at t + dt
    q: torch.Tensor  # (B, 3, 4)
    w: torch.Tensor  # (B, 3, 3)
    R_hist: torch.Tensor  # (B, 2, 3, 3, 3) with this step's desired rotation first
    delta_hat: torch.Tensor  # UDE state after the step
    integral: torch.Tensor
    delta_T_hat: torch.Tensor
    zeta_nn: torch.Tensor  # (B, 9) the controller's command (the N-CCM's output), before the UDE's
    zeta_cmd: torch.Tensor  # (B, 9) zeta_c = zeta_nn + f_delta
    zeta_applied: torch.Tensor  # (B, 9) force after the attitude loop (first stage)
    ude_perp_hat: torch.Tensor  # (B, 3, 3)
    ude_T_err: torch.Tensor  # (B,)
    ude_perp_err: torch.Tensor  # (B, 3)
    x_ref_next: torch.Tensor | None  # (18,) x*_{i+1}; None when the stepper does not integrate x*


class Body(NamedTuple):
    """The flown rigid bodies' numbers, as the step's tensor inputs (float64). Each mass and the
    cable length is () for one plant, or (B,) where every scenario flies its own
    (``dynamics.per_row``); ``mg`` is then (B, 1, 3)."""

    m_p: torch.Tensor  # payload mass
    m_q: torch.Tensor  # each drone's mass
    l: torch.Tensor  # cable length
    g: torch.Tensor  # ()
    mg: torch.Tensor  # (3,) m_j g_I, the drones' weight
    J: torch.Tensor  # (3, 3) drone inertia
    J_inv: torch.Tensor  # (3, 3)


def body(p: PhysicalParams) -> Body:
    """The step's ``Body`` for one plant."""
    f = lambda v: torch.tensor(v, dtype=torch.float64)  # noqa: E731
    J = torch.diag(f(p.J))
    return Body(f(p.m_p), f(p.m_q), f(p.l), f(p.g), f([0.0, 0.0, -p.m_q * p.g]), J, torch.linalg.inv(J))


def row_body(p: PhysicalParams, m_p: torch.Tensor, m_q: torch.Tensor, l: torch.Tensor) -> Body:
    """A ``Body`` with one payload mass, drone mass and cable length per scenario ((B,) each);
    gravity and inertia are p's."""
    one = body(p)
    mg = torch.zeros(len(m_q), 1, 3, dtype=torch.float64)
    mg[..., 2] = -m_q.view(-1, 1) * p.g
    return one._replace(m_p=m_p.to(torch.float64), m_q=m_q.to(torch.float64), l=l.to(torch.float64), mg=mg)


class Stepper:
    """The step arithmetic for one ``SimParams``; ``control`` (a ``Flown``) names the controller,
    whose command (B, 9) the UDE's compensation is added to. ``integrate_reference``: also
    return x*_{i+1} by RK4 of the undisturbed model (off for the exact flat reference, which needs no integration).
    """

    def __init__(self, params: SimParams, *, integrate_reference: bool = True) -> None:
        self.p = params
        staging = params.reference.feedforward_staging
        self._ref_step = reference_step(params.physical, params.dt, staging) if integrate_reference else None
        P = params.physical
        # the controller side (torque law, thrust, UDE) uses the model's J and m_q; the rigid
        # bodies integrate with the plant's, which come in as ``Body``
        self.J = torch.diag(torch.tensor(P.J, dtype=torch.float64))
        self.mg = torch.tensor([0.0, 0.0, -P.m_q * P.g], dtype=torch.float64)  # m_j g_I

    def __call__(self, control: Flown, plant: Body, alive, x, q, w, R_hist, dh, integ, dT, x_ref, k_stages, delta, gates) -> StepOut:
        p, P, dt = self.p, self.p.physical, self.p.dt
        x_ref_next = None if self._ref_step is None else self._ref_step(x_ref.unsqueeze(0), k_stages)[0]
        x_ref, k_ref = x_ref.expand_as(x), k_stages[0].expand(x.shape[0], -1)
        est = ude.UDEState(dh, integ, dT)
        lvec = dynamics.cable_vectors(x, P)
        comp = ude.compensation(est, lvec, P, p.ude) * gates[0]
        if p.attitude.staging == "per-stage":
            x_new, q_new, w_new, R_d, k1, zeta_nn, zeta_c, applied = self._per_stage(control, plant, x, q, w, R_hist, x_ref, k_ref, comp, delta, gates)
        else:
            x_new, q_new, w_new, R_d, k1, zeta_nn, zeta_c, applied = self._zoh(control, plant, x, q, w, R_hist, x_ref, k_ref, comp, delta, gates)
        upd = ude.update(est, x, k1, applied, P, p.ude, dt)
        on = gates[1] > 0
        est = ude.UDEState(
            torch.where(on, upd.delta_hat, est.delta_hat),
            torch.where(on, upd.integral, est.integral),
            torch.where(on, upd.delta_T_hat, est.delta_T_hat),
        )
        dT_true, dperp_true = ude.effective_disturbance(delta, lvec, P.l)
        perp_hat = ude.perp_estimates(est, lvec, P.l)
        finite = torch.isfinite(q_new).flatten(1).all(-1) & torch.isfinite(w_new).flatten(1).all(-1)
        ok = alive & dynamics.in_domain(x_new, plant) & finite
        k1, k2, k3 = ok.view(-1, 1), ok.view(-1, 1, 1), ok.view(-1, 1, 1, 1, 1)
        return StepOut(
            ok,
            x_new,
            torch.where(k1, x_new, x),
            torch.where(k2, q_new, q),
            torch.where(k2, w_new, w),
            torch.where(k3, torch.stack([R_d, R_hist[:, 0]], 1), R_hist),
            torch.where(k2, est.delta_hat, dh),
            torch.where(k1, est.integral, integ),
            torch.where(k1, est.delta_T_hat, dT),
            zeta_nn, zeta_c, applied,
            perp_hat, (est.delta_T_hat - dT_true).norm(dim=-1), (perp_hat - dperp_true).norm(dim=-1),
            x_ref_next,
        )

    def _command(self, zeta_c, R_hist, gates):
        """Desired rotation (B, 3, 3, 3), thrust (B, 3), omega_d and its rate (B, 3, 3)."""
        R_d, f = att.desired_rotation(per_drone(zeta_c) - self.mg)
        skew = self.p.attitude.omega_d_formula == "skew"
        w_d, wdot_d = att.rates_from_history(R_d, R_hist[:, 0], R_hist[:, 1], self.p.dt, gates[2:], skew)
        return R_d, f, w_d, wdot_d

    def _applied(self, R, f, plant: Body):
        """zeta_j = R_j e3 f_j + m_j g_I from the drones' rotations R (B, 3, 3, 3) and thrusts f
        (B, 3): (plant's (B, 9), model's (B, 9)). The plant feels its own weight; the UDE
        knows the thrust and assumes the model's weight."""
        lift = R[..., :, 2] * f.unsqueeze(-1)
        return (lift + plant.mg).flatten(1), (lift + self.mg).flatten(1)

    def _plant_force(self, zeta_c, plant: Body):
        """The commanded force (B, 9) as the plant feels it without an attitude loop: the drone
        lifts -m_j g_I + zeta_c with the model's m_j, and weighs the plant's (a sum of zeros
        when the two agree)."""
        return zeta_c + (plant.mg - self.mg).expand(*zeta_c.shape[:-1], 3, 3).flatten(-2)

    def _torque(self, R, w, R_d, w_d, wdot_d):
        a = self.p.attitude
        return att.agas_torque(R, w, R_d, w_d, wdot_d, self.J, a.b_r, a.b_omega)

    def _zoh(self, control: Flown, P: Body, x, q, w, R_hist, x_ref, k_ref, comp, delta, gates):
        p, dt = self.p, self.p.dt
        a = p.attitude
        zeta_nn = control.controller(x, x_ref, k_ref, control.t)
        zeta_c = zeta_nn + comp
        if not a.enabled:
            zeta_p = self._plant_force(zeta_c, P)
            k1 = dynamics.xdot(x, zeta_p, delta, P)
            x_new = rk4(x, dt, lambda y, c: dynamics.xdot(y, zeta_p, delta, P), k1)
            return x_new, q, w, R_hist[:, 0], k1, zeta_nn, zeta_c, zeta_c
        R_d, f, w_d, wdot_d = self._command(zeta_c, R_hist, gates)

        first_applied: list[torch.Tensor] = []

        def deriv(y):
            xs, qs, ws = y
            R = att.quat_to_rot(qs)
            applied, applied_model = self._applied(R, f, P)
            if not first_applied:
                first_applied.append(applied_model)
            return (
                dynamics.xdot(xs, applied, delta, P),
                att.quat_deriv(qs, ws, a.quat_norm_gain),
                att.rate_deriv(ws, self._torque(R, ws, R_d, w_d, wdot_d), P.J, P.J_inv),
            )

        y0 = (x, q, w)
        k1 = deriv(y0)
        k2 = deriv(_axpy(y0, 0.5 * dt, k1))
        k3 = deriv(_axpy(y0, 0.5 * dt, k2))
        k4 = deriv(_axpy(y0, dt, k3))
        x_new, q_new, w_new = (y + dt * (b1 + 2 * b2 + 2 * b3 + b4) / 6 for y, b1, b2, b3, b4 in zip(y0, k1, k2, k3, k4))
        return x_new, q_new, w_new, R_d, k1[0], zeta_nn, zeta_c, first_applied[0]

    def _per_stage(self, control: Flown, P: Body, x, q, w, R_hist, x_ref, k_ref, comp, delta, gates):
        p, dt = self.p, self.p.dt
        a = p.attitude
        e = x - x_ref
        first: dict = {}

        def stage(xs, c=0.0):
            if p.controller.error_hold:
                zeta_nn = control.controller(xs, xs - e, k_ref, control.t, e)
            else:
                zeta_nn = control.controller(xs, x_ref, k_ref, control.t)
            zeta_c = zeta_nn + comp
            if a.enabled:
                R_d, f, w_d, wdot_d = self._command(zeta_c, R_hist, gates)
                # the authors' rotation update: torque at the step's start, then RK4 of the rate
                # with that torque and of the quaternion with the old rate
                tau = self._torque(att.quat_to_rot(q), w, R_d, w_d, wdot_d)
                w_new = rk4(w, dt, lambda v, c: att.rate_deriv(v, tau, P.J, P.J_inv))
                q_new = rk4(q, dt, lambda v, c: att.quat_deriv(v, w, a.quat_norm_gain))
                applied, applied_model = self._applied(att.quat_to_rot(q_new), f, P)
            else:
                R_d, q_new, w_new = R_hist[:, 0], q, w
                applied, applied_model = self._plant_force(zeta_c, P), zeta_c
            if not first:
                first.update(q=q_new, w=w_new, R_d=R_d, zeta_nn=zeta_nn, zeta_c=zeta_c, applied=applied_model)
            return dynamics.xdot(xs, applied, delta, P)

        k1 = stage(x)
        x_new = rk4(x, dt, stage, k1)
        f = first
        return x_new, f["q"], f["w"], f["R_d"], k1, f["zeta_nn"], f["zeta_c"], f["applied"]


def _axpy(y, a, k):
    return tuple(yi + a * ki for yi, ki in zip(y, k))
