"""The one stepping object: N-CCM -> UDE compensation -> attitude loop -> RK4, batched.

Two stagings of one step (``SimParams.attitude.staging``):
- ``zoh`` (paper preset): a 100 Hz digital controller. The command (zeta_c, R_d, omega_d,
  thrust) is computed at the step's start and held; payload, cables, quaternions and body
  rates integrate together in one RK4 step, with the torque law evaluated at every stage.
- ``per-stage`` (acc2026-code preset): the authors' order, reproduced for their traces
  (``../shared/reference/README.md``, "How the authors' loop orders one step").
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import torch

from sim_core import attitude as att
from sim_core import dynamics, ude
from sim_core.ccm.model import CCMModel
from sim_core.disturbance import DisturbanceSet
from sim_core.params import SimParams
from sim_core.reference import ReferenceMode, ReferenceStream
from sim_core.state import N_STATE, per_drone


@dataclass
class LoopState:
    """Everything that evolves, for B scenarios."""

    t: float
    i: int
    x: torch.Tensor  # (B, 18)
    q: torch.Tensor  # (B, 3, 4) drone attitudes (w, x, y, z)
    w: torch.Tensor  # (B, 3, 3) body rates
    R_hist: torch.Tensor  # (B, 2, 3, 3, 3) desired rotations of the last two steps
    est: ude.UDEState
    alive: torch.Tensor  # (B,) bool
    reason: list[str | None] = field(default_factory=list)


@dataclass
class StepRecord:
    """What one step saw, at its start (t_i): the traces' rows."""

    t: float
    x: torch.Tensor  # (B, 18) state at t_i
    x_ref: torch.Tensor  # (B, 18)
    zeta_nn: torch.Tensor  # (B, 9) N-CCM output
    zeta_cmd: torch.Tensor  # (B, 9) commanded force zeta_c (after UDE compensation)
    zeta_applied: torch.Tensor  # (B, 9) force after the attitude loop (first stage)
    delta: torch.Tensor  # (B, 12) true disturbance
    q: torch.Tensor  # (B, 3, 4)
    w: torch.Tensor  # (B, 3, 3)
    ude_T_hat: torch.Tensor  # (B, 3) estimates available after this step
    ude_perp_hat: torch.Tensor  # (B, 3, 3)
    ude_T_err: torch.Tensor  # (B,)
    ude_perp_err: torch.Tensor  # (B, 3)


def _level(B: int, dtype) -> tuple[torch.Tensor, torch.Tensor]:
    q = torch.zeros(B, 3, 4, dtype=dtype)
    q[..., 0] = 1.0
    return q, torch.zeros(B, 3, 3, dtype=dtype)


class ClosedLoop:
    """B closed-loop scenarios on one reference trajectory.

    x0: (B, 18) or (18,) initial state; default is the reference's initial state.
    """

    def __init__(
        self,
        params: SimParams,
        model: CCMModel,
        *,
        trajectory: str = "figure8",
        batch: int = 1,
        x0: torch.Tensor | None = None,
        seed: int = 0,
        reference_mode: ReferenceMode = "rk4",
    ) -> None:
        self.params = params
        self.set_model(model)
        self.trajectory = trajectory
        self.reference_mode = reference_mode
        self.seed = seed
        self.batch = batch
        self.ude_enabled = params.ude.enabled
        p = params.physical
        self._J = torch.diag(torch.tensor(p.J, dtype=torch.float64))
        self._J_inv = torch.linalg.inv(self._J)
        self._mg = torch.tensor([0.0, 0.0, -p.m_q * p.g], dtype=torch.float64)  # m_j g_I
        self.reset(trajectory=trajectory, seed=seed, x0=x0)

    # ----- control of the run (the server calls these between steps) -----

    def reset(self, *, trajectory: str | None = None, seed: int | None = None, x0: torch.Tensor | None = None) -> None:
        """Start over at t = 0 (keeps added disturbances; clear them through ``disturbances``)."""
        self.trajectory = trajectory or self.trajectory
        self.seed = self.seed if seed is None else seed
        p = self.params
        self.reference = ReferenceStream(self.trajectory, p.physical, p.dt, mode=self.reference_mode)
        old_items = getattr(self, "disturbances", None)
        self.disturbances = DisturbanceSet(p.disturbance, p.physical, p.drag, seed=self.seed)
        if old_items is not None:
            self.disturbances.items = old_items.items
            self.disturbances._ids = old_items._ids
        x_ref0, _ = self.reference.at(0)
        if x0 is None:
            x = x_ref0.expand(self.batch, N_STATE).clone()
        else:
            x = torch.as_tensor(x0, dtype=torch.float64)
            x = x.expand(self.batch, N_STATE).clone() if x.dim() == 1 else x.clone()
            check_initial_state(x, p)
            self.batch = x.shape[0]
        B = self.batch
        q, w = _level(B, torch.float64)
        self.state = LoopState(
            t=0.0,
            i=0,
            x=x,
            q=q,
            w=w,
            R_hist=torch.zeros(B, 2, 3, 3, 3, dtype=torch.float64),
            est=ude.UDEState.zeros(B),
            alive=torch.ones(B, dtype=torch.bool),
            reason=[None] * B,
        )

    def set_model(self, model: CCMModel) -> None:
        """Fly ``model``'s networks with the run's control bound f_b and saturation a (the
        preset decides them, not the checkpoint)."""
        flown = copy.copy(model)  # shares the weights; only the two scalars differ
        flown.f_b, flown.a = self.params.controller.f_b, self.params.controller.a
        self.model = flown

    def set_ude(self, enabled: bool) -> None:
        self.ude_enabled = bool(enabled)

    # ----- one step -----

    def step(self) -> StepRecord:
        """Advance every live scenario by dt; dead ones stay frozen at their last good state."""
        s, p = self.state, self.params
        P, dt = p.physical, p.dt
        x_ref, k_ref = self.reference.at(s.i)
        self.reference.forget_before(s.i)
        B = s.x.shape[0]
        x_ref_b, k_ref_b = x_ref.expand(B, N_STATE), k_ref.expand(B, 9)
        delta, _ = self.disturbances.sample(s.t, s.x)
        lvec = dynamics.cable_vectors(s.x, P)
        comp = ude.compensation(s.est, lvec, P, p.ude) if self.ude_enabled else torch.zeros_like(k_ref_b)

        if p.attitude.staging == "per-stage":
            out = self._step_per_stage(s, x_ref_b, k_ref_b, comp, delta)
        else:
            out = self._step_zoh(s, x_ref_b, k_ref_b, comp, delta)
        x_new, q_new, w_new, R_d, k1, zeta_nn, zeta_c, applied = out

        est = s.est
        if s.i >= p.ude.start_step:
            if s.i == p.ude.start_step and p.ude.zero_initial_momentum:
                est = ude.UDEState(est.delta_hat, ude.momentum(s.x, P), est.delta_T_hat)
            est = ude.update(est, s.x, k1, applied, P, p.ude, dt)
        dT_true, dperp_true = ude.effective_disturbance(delta, lvec, P.l)
        perp_hat = ude.perp_estimates(est, lvec, P.l)
        rec = StepRecord(
            t=s.t,
            x=s.x,
            x_ref=x_ref_b,
            zeta_nn=zeta_nn,
            zeta_cmd=zeta_c,
            zeta_applied=applied,
            delta=delta,
            q=s.q,
            w=s.w,
            ude_T_hat=est.delta_T_hat,
            ude_perp_hat=perp_hat,
            ude_T_err=(est.delta_T_hat - dT_true).norm(dim=-1),
            ude_perp_err=(perp_hat - dperp_true).norm(dim=-1),
        )
        self._commit(s, x_new, q_new, w_new, R_d, est)
        self.last_record = rec
        return rec

    def _commit(self, s: LoopState, x, q, w, R_d, est) -> None:
        P = self.params.physical
        ok = s.alive & dynamics.in_domain(x, P) & torch.isfinite(q).flatten(1).all(-1) & torch.isfinite(w).flatten(1).all(-1)
        newly_dead = s.alive & ~ok
        for b in torch.nonzero(newly_dead).flatten().tolist():
            s.reason[b] = domain_reason(x[b], P, s.t + self.params.dt)
        k1, k2 = ok.view(-1, 1), ok.view(-1, 1, 1)
        R_hist = torch.stack([R_d, s.R_hist[:, 0]], 1)
        s.x = torch.where(k1, x, s.x)
        s.q = torch.where(k2, q, s.q)
        s.w = torch.where(k2, w, s.w)
        s.R_hist = torch.where(ok.view(-1, 1, 1, 1, 1), R_hist, s.R_hist)
        s.est = est.select(ok, s.est)
        s.alive = ok
        s.i += 1
        s.t = s.i * self.params.dt
        self.disturbances.prune(s.t)

    def _command(self, zeta_c: torch.Tensor, s: LoopState):
        """Desired rotation, thrust and rates of each drone: (B, 3, 3, 3), (B, 3), (B, 3, 3) x 2."""
        f_lc = per_drone(zeta_c) - self._mg
        R_d, f = att.desired_rotation(f_lc)
        w_d, wdot_d = att.rates_from_history(R_d, s.R_hist[:, 0], s.R_hist[:, 1], self.params.dt, s.i)
        return R_d, f, w_d, wdot_d

    def _applied(self, q: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        """zeta_j = R_j e3 f_j + m_j g_I: (B, 9)."""
        return (att.quat_to_rot(q)[..., :, 2] * f.unsqueeze(-1) + self._mg).flatten(1)

    def _attitude_derivs(self, q, w, R_d, w_d, wdot_d):
        a = self.params.attitude
        tau = att.agas_torque(att.quat_to_rot(q), w, R_d, w_d, wdot_d, self._J, a.b_r, a.b_omega)
        return att.quat_deriv(q, w, a.quat_norm_gain), att.rate_deriv(w, tau, self._J, self._J_inv)

    def _step_zoh(self, s: LoopState, x_ref, k_ref, comp, delta):
        p, dt = self.params, self.params.dt
        P = p.physical
        zeta_nn = self.model.control(s.x, x_ref, k_ref)
        zeta_c = zeta_nn + comp
        if not p.attitude.enabled:
            k1 = dynamics.xdot(s.x, zeta_c, delta, P)
            x_new = _rk4_from(s.x, k1, dt, lambda x: dynamics.xdot(x, zeta_c, delta, P))
            return x_new, s.q, s.w, s.R_hist[:, 0], k1, zeta_nn, zeta_c, zeta_c
        R_d, f, w_d, wdot_d = self._command(zeta_c, s)

        def deriv(y):
            x, q, w = y
            qd, wd = self._attitude_derivs(q, w, R_d, w_d, wdot_d)
            return dynamics.xdot(x, self._applied(q, f), delta, P), qd, wd

        y0 = (s.x, s.q, s.w)
        k1 = deriv(y0)
        k2 = deriv(_axpy(y0, 0.5 * dt, k1))
        k3 = deriv(_axpy(y0, 0.5 * dt, k2))
        k4 = deriv(_axpy(y0, dt, k3))
        x_new, q_new, w_new = (a + dt * (b1 + 2 * b2 + 2 * b3 + b4) / 6 for a, b1, b2, b3, b4 in zip(y0, k1, k2, k3, k4))
        return x_new, q_new, w_new, R_d, k1[0], zeta_nn, zeta_c, self._applied(s.q, f)

    def _step_per_stage(self, s: LoopState, x_ref, k_ref, comp, delta):
        p, dt = self.params, self.params.dt
        P = p.physical
        e = s.x - x_ref
        first: dict = {}

        def stage(xs):
            if p.controller.error_hold:
                zeta_nn = self.model.feedback(xs, xs - e, error=e) + k_ref
            else:
                zeta_nn = self.model.control(xs, x_ref, k_ref)
            zeta_c = zeta_nn + comp
            if p.attitude.enabled:
                R_d, f, w_d, wdot_d = self._command(zeta_c, s)
                q_new, w_new = self._attitude_substep(s.q, s.w, R_d, w_d, wdot_d)
                applied = self._applied(q_new, f)
            else:
                R_d, q_new, w_new, applied = s.R_hist[:, 0], s.q, s.w, zeta_c
            if not first:
                first.update(q=q_new, w=w_new, R_d=R_d, zeta_nn=zeta_nn, zeta_c=zeta_c, applied=applied)
            return dynamics.xdot(xs, applied, delta, P)

        k1 = stage(s.x)
        x_new = _rk4_from(s.x, k1, dt, stage)
        return x_new, first["q"], first["w"], first["R_d"], k1, first["zeta_nn"], first["zeta_c"], first["applied"]

    def _attitude_substep(self, q, w, R_d, w_d, wdot_d):
        """The authors' rotation update: torque at the step's start, then RK4 of the rate with
        that torque and of the quaternion with the old rate."""
        a, dt = self.params.attitude, self.params.dt
        tau = att.agas_torque(att.quat_to_rot(q), w, R_d, w_d, wdot_d, self._J, a.b_r, a.b_omega)
        w_new = _rk4_from(w, None, dt, lambda v: att.rate_deriv(v, tau, self._J, self._J_inv))
        q_new = _rk4_from(q, None, dt, lambda v: att.quat_deriv(v, w, a.quat_norm_gain))
        return q_new, w_new

    def snapshot(self, b: int = 0) -> dict:
        """Plain-number view of scenario b for displays: the current state, and the forces of the
        last step. Geometry comes from ``dynamics`` so no caller re-derives it."""
        s, P = self.state, self.params.physical
        x = s.x[b : b + 1]
        x_ref, _ = self.reference.at(s.i)
        rec = getattr(self, "last_record", None)
        out = {
            "t": s.t,
            "step": s.i,
            "x": x[0].tolist(),
            "x_ref": x_ref.tolist(),
            "payload_pos": x[0, :3].tolist(),
            "payload_ref": x_ref[:3].tolist(),
            "drone_pos": dynamics.drone_positions(x, P)[0].tolist() if bool(s.alive[b]) else None,
            "quaternions": s.q[b].tolist(),
            "body_rates": s.w[b].tolist(),
            "ude_enabled": self.ude_enabled,
            "alive": bool(s.alive[b]),
            "reason": s.reason[b],
        }
        if rec is not None:
            out.update(
                zeta_cmd=rec.zeta_cmd[b].tolist(),
                zeta_applied=rec.zeta_applied[b].tolist(),
                delta=rec.delta[b].tolist(),
                ude_T_hat=rec.ude_T_hat[b].tolist(),
                ude_perp_hat=rec.ude_perp_hat[b].tolist(),
                ude_T_err=float(rec.ude_T_err[b]),
                ude_perp_err=rec.ude_perp_err[b].tolist(),
                payload_error=(rec.x[b, :3] - rec.x_ref[b, :3]).tolist(),
            )
        return out

    # ----- headless runs -----

    def run(self, n_steps: int, *, progress: bool = False, stop_when_all_dead: bool = True):
        """Step n_steps times; returns a ``Traces`` of every step's record."""
        from sim_core.traces import Traces

        tr = Traces(n_steps, self.state.x.shape[0])
        it = range(n_steps)
        if progress:
            from tqdm import tqdm

            it = tqdm(it, desc=f"simulate {self.trajectory}", unit="step", mininterval=0.5)
        for _ in it:
            tr.append(self.step())
            if stop_when_all_dead and not bool(self.state.alive.any()):
                break
        tr.alive = self.state.alive.clone()
        tr.reason = list(self.state.reason)
        return tr


def _axpy(y, a, k):
    return tuple(yi + a * ki for yi, ki in zip(y, k))


def _rk4_from(x: torch.Tensor, k1: torch.Tensor | None, dt: float, deriv) -> torch.Tensor:
    """RK4 of an autonomous deriv(x); k1 may be given when the caller already has it."""
    k1 = deriv(x) if k1 is None else k1
    k2 = deriv(x + 0.5 * dt * k1)
    k3 = deriv(x + 0.5 * dt * k2)
    k4 = deriv(x + dt * k3)
    return x + dt * (k1 + 2 * k2 + 2 * k3 + k4) / 6


def domain_reason(x: torch.Tensor, p, t: float) -> str:
    """Why a state (18,) is outside the model's domain, in words."""
    if not bool(torch.isfinite(x).all()):
        return f"state became NaN/inf at t = {t:.2f} s"
    r = x[3:9].view(3, 2).norm(dim=-1)
    j = int(r.argmax())
    return f"cable {j + 1} reached |r| = {float(r[j]):.3f} m >= l = {p.l} m at t = {t:.2f} s (cable no longer below its drone)"


def check_initial_state(x: torch.Tensor, p: SimParams) -> None:
    """Raise ValueError unless x is (B, 18), finite and inside the model's domain."""
    if x.dim() != 2 or x.shape[-1] != N_STATE:
        raise ValueError(f"initial state must have shape (18,) or (B, 18), got {tuple(x.shape)}")
    ok = dynamics.in_domain(x, p.physical)
    if not bool(ok.all()):
        b = int((~ok).nonzero()[0])
        raise ValueError(f"initial state {b} is outside the model's domain: {domain_reason(x[b], p.physical, 0.0)}")
