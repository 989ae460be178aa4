"""The stateful closed loop: B scenarios on one reference, stepped by ``sim_core.step``.

It owns the run's state (``LoopState``), the reference stream, the disturbance set and the
controller, checks the model's domain after every step and records traces. The server and the
CLI only call ``step``, ``run``, ``reset``, ``set_ude``, ``set_model``, ``set_controller``,
``set_plant`` and ``snapshot``.

Compiled steps are shared: loops whose parameters differ only in the flown plant, flying the same
kind of built-in controller, fly one step (the plant and the networks' weights are the step's
inputs, ``step.Body``), built once per process (``shared_step``).
"""

from __future__ import annotations

import types
from dataclasses import dataclass, field

import torch

from sim_core import dynamics, ude
from sim_core.ccm.model import CCMModel
from sim_core.controllers import BUILT_IN, CCMController, Controller
from sim_core.disturbance import DisturbanceSet
from sim_core.params import PlantParams, SimParams
from sim_core.reference import ReferenceMode, ReferenceStream
from sim_core.snapshot import Snapshot, StepForces
from sim_core.state import N_STATE
from sim_core.step import Body, Flown, Stepper, StepOut, body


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


def _level(B: int) -> tuple[torch.Tensor, torch.Tensor]:
    q = torch.zeros(B, 3, 4, dtype=torch.float64)
    q[..., 0] = 1.0
    return q, torch.zeros(B, 3, 3, dtype=torch.float64)


class ClosedLoop:
    """B closed-loop scenarios on one reference trajectory.

    controller: a ``CCMModel`` (the N-CCM of a checkpoint) or any ``sim_core.controllers.Controller``.
    x0: (B, 18) or (18,) initial state; default is the reference's initial state.
    compile: run the step through ``torch.compile`` (faster per step, ~30 s to build once per
    process and structure, ``shared_step``).
    """

    def __init__(
        self,
        params: SimParams,
        controller: CCMModel | Controller,
        *,
        trajectory: str = "figure8",
        batch: int = 1,
        x0: torch.Tensor | None = None,
        seed: int = 0,
        reference_mode: ReferenceMode = "rk4",
        compile: bool = False,
    ) -> None:
        self.params = params
        self.compiled = compile
        self.model: CCMModel | None = None
        self._integrate_reference = reference_mode == "rk4"
        self.batch = batch
        self.set_controller(controller)
        self.trajectory = trajectory
        self.reference_mode = reference_mode
        self.seed = seed
        self.ude_enabled = params.ude.enabled
        self.plant = params.plant_physical()  # the flown bodies' PhysicalParams (``SimParams.plant``)
        self.body: Body = body(self.plant)  # the same numbers, as the step takes them
        self.disturbances = DisturbanceSet(params.disturbance, self.plant, params.plant_drag(), seed=seed)
        self.last_record: StepRecord | None = None
        self._gate_cache: dict[tuple, torch.Tensor] = {}
        self.reset(trajectory=trajectory, seed=seed, x0=x0)

    # ----- control of the run (the server calls these between steps) -----

    def reset(self, *, trajectory: str | None = None, seed: int | None = None, x0: torch.Tensor | None = None) -> None:
        """Start over at t = 0. Added disturbances stay; the noise stream restarts from the seed.

        Raises ValueError (and changes nothing) for an unknown trajectory or a bad x0.
        """
        trajectory = trajectory or self.trajectory
        p = self.params
        reference = ReferenceStream(
            trajectory, p.physical, p.dt, mode=self.reference_mode, staging=p.reference.feedforward_staging
        )
        if x0 is None:
            x = reference.at(0)[0].expand(self.batch, N_STATE).clone()
            if self.plant is not p.physical:  # the model's start may not fit the plant's cables
                check_initial_state(x, p)
        else:
            x = torch.as_tensor(x0, dtype=torch.float64)
            x = x.expand(self.batch, N_STATE).clone() if x.dim() == 1 else x.clone()
            check_initial_state(x, p)
        self.trajectory, self.reference = trajectory, reference
        self.seed = self.seed if seed is None else seed
        self.disturbances.reseed(self.seed)
        self.batch = B = x.shape[0]
        q, w = _level(B)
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
        self.last_record = None

    def set_model(self, model: CCMModel) -> None:
        """Fly ``model``'s controller with the run's control bound f_b, saturation a and network
        precision (the preset decides them, not the checkpoint).

        The loop keeps one flown module and copies new weights into it in place, so a swap
        between steps never triggers a recompile of a compiled step.
        """
        c = self.params.controller
        if getattr(self, "model", None) is None:
            self.model = CCMModel(f_b=c.f_b, a=c.a).to(getattr(torch, c.network_dtype))
            self.model.requires_grad_(False)
            self._ccm = CCMController(self.model)
        with torch.no_grad():
            for name in ("model_u_w1", "model_u_w2"):
                for dst, src in zip(getattr(self.model, name).parameters(), getattr(model, name).parameters()):
                    dst.copy_(src)
        self._fly(self._ccm)

    def set_controller(self, controller: CCMModel | Controller) -> None:
        """Fly ``controller`` from the next step: a ``CCMModel`` (or a ``CCMController``) goes
        through ``set_model``; any other ``Controller`` is flown as it is."""
        if isinstance(controller, CCMController):
            controller = controller.model
        if isinstance(controller, CCMModel):
            self.set_model(controller)
        elif callable(controller):
            self._fly(controller)
        else:
            raise TypeError(f"controller: expected a CCMModel or a Controller, got {type(controller).__name__}")

    def _fly(self, controller: Controller) -> None:
        """Fly controller with the step for its kind (``shared_step``): the step's guards do not
        tell two controllers apart (``_keep_guards``), so a kind never flies another's step."""
        self.controller = controller
        self._step_key = step_key(self.params, integrate_reference=self._integrate_reference, controller=controller)
        self.stepper, self._core = shared_step(
            self.params, integrate_reference=self._integrate_reference, compile=self.compiled, controller=controller
        )

    def set_plant(self, plant: PlantParams | None) -> None:
        """Fly the plant ``plant`` (overrides of the model; None: the model itself) from the next
        step. Nothing is rebuilt: the step takes the plant as its input. The run's state stays;
        a caller that changes the plant mid-flight should check it (``check_initial_state``)."""
        self.params = self.params.model_copy(update={"plant": plant})
        self.plant = self.params.plant_physical()
        self.body = body(self.plant)
        self.disturbances.physical, self.disturbances.drag = self.plant, self.params.plant_drag()

    @property
    def step_built(self) -> bool:
        """Whether a step now costs a step: eager, or compiled for this structure and batch in
        this process already (the first call of a compiled step builds it, seconds to minutes)."""
        return not self.compiled or (self._step_key, self.batch) in _BUILT

    def step_built_for(self, controller: CCMModel | Controller) -> bool:
        """``step_built``, were ``controller`` flown (a controller of another kind flies another step)."""
        if not self.compiled:
            return True
        return (step_key(self.params, integrate_reference=self._integrate_reference, controller=controller), self.batch) in _BUILT

    def build_step(self, controller: CCMModel | Controller | None = None) -> None:
        """Build now the compiled step that this loop flies, or would fly with ``controller``,
        unless it is built: seconds to minutes, so that no step of a run pays it. A throwaway
        loop of the same structure takes the step; this one's run is untouched."""
        controller = self.controller if controller is None else controller
        if not self.step_built_for(controller):
            structure = self.params.model_copy(update={"plant": None})  # the plant is the step's input
            ClosedLoop(
                structure, controller, trajectory=self.trajectory, batch=self.batch, seed=self.seed,
                reference_mode=self.reference_mode, compile=True,
            ).step()

    def set_ude(self, enabled: bool) -> None:
        self.ude_enabled = bool(enabled)

    # ----- one step -----

    def _gates(self, i: int) -> torch.Tensor:
        key = (self.ude_enabled, i >= self.params.ude.start_step, i >= 1, i >= 2)
        if key not in self._gate_cache:  # at most 16 small tensors, made once
            self._gate_cache[key] = torch.tensor([float(k) for k in key], dtype=torch.float64)
        return self._gate_cache[key]

    def step(self) -> StepRecord:
        """Advance every live scenario by dt; dead ones stay frozen at their last good state."""
        s, p = self.state, self.params
        x_ref, _ = self.reference.at(s.i)
        self.reference.forget_before(s.i)
        delta, _ = self.disturbances.sample(s.t, s.x)
        est = s.est
        if s.i == p.ude.start_step and p.ude.zero_initial_momentum:
            # the integral form's constant: delta_hat_T starts at 0, not at lambda_T p(0)
            est = ude.UDEState(est.delta_hat, ude.momentum(s.x, p.physical), est.delta_T_hat)
        out: StepOut = self._core(
            Flown(self.controller, torch.tensor(s.t, dtype=torch.float64)), self.body, s.alive, s.x, s.q, s.w, s.R_hist,
            est.delta_hat, est.integral, est.delta_T_hat,
            x_ref, self.reference.stage_feedforward(s.i), delta, self._gates(s.i),
        )
        if self.compiled:
            _BUILT.add((self._step_key, self.batch))
        if out.x_ref_next is not None:
            self.reference.push(s.i + 1, out.x_ref_next)
        rec = StepRecord(
            t=s.t,
            x=s.x,
            x_ref=x_ref.expand_as(s.x),
            zeta_nn=out.zeta_nn,
            zeta_cmd=out.zeta_cmd,
            zeta_applied=out.zeta_applied,
            delta=delta,
            q=s.q,
            w=s.w,
            ude_T_hat=out.delta_T_hat,
            ude_perp_hat=out.ude_perp_hat,
            ude_T_err=out.ude_T_err,
            ude_perp_err=out.ude_perp_err,
        )
        self._commit(s, out)
        self.last_record = rec
        return rec

    def _commit(self, s: LoopState, out: StepOut) -> None:
        if not bool(out.ok.all()):  # one check in the common case, all still flying
            for b in torch.nonzero(s.alive & ~out.ok).flatten().tolist():
                s.reason[b] = domain_reason(out.x_try[b], self.plant, s.t + self.params.dt)
        s.x, s.q, s.w, s.R_hist = out.x, out.q, out.w, out.R_hist
        s.est = ude.UDEState(out.delta_hat, out.integral, out.delta_T_hat)
        s.alive = out.ok
        s.i += 1
        s.t = s.i * self.params.dt
        self.disturbances.prune(s.t)

    def snapshot(self, b: int = 0) -> Snapshot:
        """Plain-number view of scenario b for displays: the current state, and the forces of the
        last step. Geometry comes from ``dynamics`` so no caller re-derives it."""
        s, P = self.state, self.plant
        x = s.x[b : b + 1]
        x_ref, _ = self.reference.at(s.i)
        rec = getattr(self, "last_record", None)
        last = None
        if rec is not None:
            last = StepForces(
                zeta_cmd=rec.zeta_cmd[b].tolist(),
                zeta_applied=rec.zeta_applied[b].tolist(),
                delta=rec.delta[b].tolist(),
                ude_T_hat=rec.ude_T_hat[b].tolist(),
                ude_perp_hat=rec.ude_perp_hat[b].tolist(),
                ude_T_err=float(rec.ude_T_err[b]),
                ude_perp_err=rec.ude_perp_err[b].tolist(),
                payload_error=(rec.x[b, :3] - rec.x_ref[b, :3]).tolist(),
            )
        return Snapshot(
            t=s.t,
            step=s.i,
            x=x[0].tolist(),
            x_ref=x_ref.tolist(),
            payload_pos=x[0, :3].tolist(),
            payload_ref=x_ref[:3].tolist(),
            drone_pos=dynamics.drone_positions(x, P)[0].tolist() if bool(s.alive[b]) else None,
            quaternions=s.q[b].tolist(),
            body_rates=s.w[b].tolist(),
            ude_enabled=self.ude_enabled,
            alive=bool(s.alive[b]),
            reason=s.reason[b],
            last=last,
        )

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


# Compiled steps by structure (the parameters less the plant, whether x* is integrated, the
# controller's kind), shared by every loop of the process; a handful of structures in practice.
_SHARED: dict[tuple, tuple[Stepper, object, object]] = {}
_BUILT: set[tuple[tuple, int]] = set()  # (structure, batch) whose graph a step has built
SHARED_STEPS_MAX = 16


def controller_key(controller) -> tuple:
    """What a compiled step bakes in of its controller. A built-in kind's law is a function of the
    loop's parameters, its weights and gains the step's inputs or the parameters' own functions:
    one step serves every controller of that kind. Any other object gets a step of its own."""
    if isinstance(controller, CCMModel):  # flown through the loop's CCMController
        return ("ccm",)
    kind = getattr(controller, "kind", None)
    if kind in BUILT_IN and type(controller).__module__.startswith("sim_core.controllers"):
        return (kind,)
    return ("object", id(controller))


def step_key(params: SimParams, *, integrate_reference: bool, controller) -> tuple:
    """What a compiled step bakes in: the parameters less the plant, whether x* is integrated, and
    the controller's kind (``controller_key``)."""
    return params.model_dump_json(exclude={"plant"}), integrate_reference, controller_key(controller)


def shared_step(params: SimParams, *, integrate_reference: bool, compile: bool, controller) -> tuple[Stepper, object]:
    """(stepper, the callable that steps): a new eager stepper, or the process's compiled one for
    params' structure and controller's kind, built on its first call (``torch.compile`` is lazy)."""
    if not compile:
        return (st := Stepper(params, integrate_reference=integrate_reference)), st
    key = step_key(params, integrate_reference=integrate_reference, controller=controller)
    if key not in _SHARED:
        if len(_SHARED) >= SHARED_STEPS_MAX:
            old = next(iter(_SHARED))  # the oldest; a loop that flies it keeps its own reference
            _SHARED.pop(old)
            _BUILT.difference_update({b for b in _BUILT if b[0] == old})
        st = Stepper(params.model_copy(update={"plant": None}), integrate_reference=integrate_reference)
        # the controller is kept with its step, so an object's id stays its own while it is listed
        _SHARED[key] = (st, _compiled(st), controller)
    return _SHARED[key][:2]


def _compiled(fn):
    """``torch.compile`` for one scenario's step, where per-call overhead is most of the cost.

    - ``cpp_wrapper``: the generated wrapper is C++, not Python; the ~300 small buffer
      allocations and views of a step cost much less from there.
    - Guards: see ``_keep_guards``.
    Measured, one thread: the two options took a step from ~680 us to ~370 us (the kernels
    themselves take ~20 us).

    Dynamo keeps its compiled graphs per code object, so a graph built for one stepper would
    serve every other stepper's ``__call__`` of the same shapes: a second stepper with another
    preset or network precision in the same process would silently fly the first's constants.
    Each stepper gets its own copy of the code object, hence its own cache.
    """
    options = {"cpp_wrapper": True, "guard_filter_fn": _keep_guards}
    call = type(fn).__call__
    own = types.FunctionType(call.__code__.replace(), call.__globals__, call.__name__, call.__defaults__, call.__closure__)
    return torch.compile(types.MethodType(own, fn), dynamic=False, options=options)


def _keep_guards(entries) -> list[bool]:
    """Keep the tensor guards and the Python constants that the graph has baked in.

    Dynamo otherwise re-checks ~800 facts about the objects the step reads (types, the flown
    module's structure and hooks) on every call. Those cannot change under a ``ClosedLoop``:
    the params are frozen pydantic models, the stepper and the flown module live as long as the
    loop, and ``set_model`` copies weights in place (tensor data, not guarded). Shapes, dtypes
    and strides are still checked, so a reset to another batch size recompiles as it should.

    The constants the graph has baked in (the preset's numbers and choices, such as the
    reference's feed-forward staging, and the flown f_b and a) and the flown weights' dtypes and
    shapes stay guarded as well: each stepper has its own cache (``_compiled``), and these
    guards make a graph that no longer matches its stepper recompile rather than fly on. They
    cost ~15 us a step (best of five: 277 vs 262 us).
    """
    tensors = torch.compiler.keep_tensor_guards_unsafe(entries, keep_parameters=True)
    return [keep or e.guard_type in ("CONSTANT_MATCH", "EQUALS_MATCH") for keep, e in zip(tensors, entries)]


def domain_reason(x: torch.Tensor, p, t: float) -> str:
    """Why a state (18,) is outside the model's domain, in words."""
    if not bool(torch.isfinite(x).all()):
        return f"state became NaN/inf at t = {t:.2f} s"
    r = x[3:9].view(3, 2).norm(dim=-1)
    j = int(r.argmax())
    if float(r[j]) < p.l * (1 - 1e-6):
        return f"a drone's attitude became NaN/inf at t = {t:.2f} s"
    return f"cable {j + 1} reached |r| = {float(r[j]):.3f} m >= l = {p.l} m at t = {t:.2f} s (cable no longer below its drone)"


# Below this the allocation's solve amplifies the estimate > 20x per cable; measured on the
# paper preset, such starts go NaN within a second (the reference's own start has 0.32).
ALLOCATION_MIN_SV = 0.05


def check_initial_state(x: torch.Tensor, p: SimParams) -> None:
    """Raise ValueError unless x (B, 18) is finite, inside the flown plant's domain (|r_j| < l)
    and the UDE's force allocation [n_1 n_2 n_3] (the model's) is well away from singular
    (cables not coplanar)."""
    if x.dim() != 2 or x.shape[-1] != N_STATE:
        raise ValueError(f"initial state must have shape (18,) or (B, 18), got {tuple(x.shape)}")
    plant = p.plant_physical()
    ok = dynamics.in_domain(x, plant)
    if not bool(ok.all()):
        b = int((~ok).nonzero()[0])
        raise ValueError(f"initial state {b} is outside the model's domain: {domain_reason(x[b], plant, 0.0)}")
    sv = dynamics.allocation_sv(x, p.physical)
    bad = sv < ALLOCATION_MIN_SV
    if bool(bad.any()):
        b = int(bad.nonzero()[0])
        raise ValueError(
            f"initial state {b} has the three cables (nearly) in one plane, e.g. all vertical: the force"
            f" allocation [n_1 n_2 n_3] is singular (smallest singular value {float(sv[b]):.3g} <"
            f" {ALLOCATION_MIN_SV}); spread the cables' horizontal offsets x[3:9] as the reference's initial state does"
        )
