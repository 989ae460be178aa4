"""A twin: a second ``ClosedLoop`` forked from a running one, flown beside it in lockstep.

``fork`` builds the twin (another controller, the UDE or the attitude loop switched; ``prepare``
builds it ahead, outside the stepping thread) and copies
the running loop's exact state into it: payload and cables, drone attitudes and rates, the
desired-rotation history, the estimator, the reference stream and the noise generator.
``Lockstep.step`` advances both by one dt. The twin shares the main loop's disturbance items
(the same dict: a push or a wind added to the main loop acts on both) and draws its noise from
a copy of the main loop's generator, so both see the same draws; wind drag is computed from each
loop's own body velocities inside its own ``DisturbanceSet.sample``.
"""

from __future__ import annotations

import copy


from sim_core import ude
from sim_core.ccm.model import CCMModel
from sim_core.closed_loop import ClosedLoop, LoopState, StepRecord
from sim_core.controllers import CCMController, Controller
from sim_core.disturbance import DisturbanceSet


class SharedDisturbances(DisturbanceSet):
    """The twin's view of the main loop's disturbances: the same items, a copy of its noise stream."""

    def __init__(self, main: DisturbanceSet) -> None:
        super().__init__(main.base, main.physical, main.drag)
        self._main = main
        self.gen.set_state(main.gen.get_state())

    @property
    def items(self):  # the main loop's dict, whatever it rebinds it to
        return self._main.items

    @items.setter
    def items(self, _value) -> None:  # DisturbanceSet.__init__ assigns one; the main's is used
        pass

    def add(self, item) -> int:
        return self._main.add(item)

    def prune(self, t: float) -> None:
        pass  # the main loop prunes the shared items at the same sim time


def prepare(main: ClosedLoop, *, controller: CCMModel | Controller | None = None, attitude: bool | None = None) -> ClosedLoop:
    """The twin's loop for main's setup but for controller (a checkpoint's ``CCMModel`` or any
    ``Controller``; None: main's) and attitude (the attitude loop on/off), without touching
    main's state, so it may be built outside the thread that steps main. ``fork`` then gives it
    main's state.

    A compiled twin flies the process's compiled step for its structure (``shared_step``): main's
    own, or for another attitude setting or controller kind the one built for it, on its first
    step if no loop built it before (``ClosedLoop.step_built`` tells; a service builds its
    attitude variant ahead).
    """
    params = main.params
    if attitude is not None and attitude != params.attitude.enabled:
        params = params.model_copy(update={"attitude": params.attitude.model_copy(update={"enabled": attitude})})
    return ClosedLoop(
        params,
        controller if controller is not None else _flown(main),
        trajectory=main.trajectory,
        batch=main.batch,
        seed=main.seed,
        reference_mode=main.reference_mode,
        compile=main.compiled,
    )


def _flown(loop: ClosedLoop):
    """What loop flies, as ``ClosedLoop`` takes it: its N-CCM's weights, or its controller."""
    return loop.model if isinstance(loop.controller, CCMController) else loop.controller


def fork(
    main: ClosedLoop,
    *,
    controller: CCMModel | Controller | None = None,
    ude_enabled: bool | None = None,
    attitude: bool | None = None,
    prepared: ClosedLoop | None = None,
) -> ClosedLoop:
    """A twin of main, now: main's exact state, flown with controller, ude_enabled and attitude
    where given (main's otherwise). Call it between two of main's steps; ``prepared``: the
    loop ``prepare`` built for the same controller and attitude."""
    twin = prepared if prepared is not None else prepare(main, controller=controller, attitude=attitude)
    if controller is None:
        twin.set_controller(_flown(main))  # main's controller as it flies at the fork
    copy_state(main, twin)
    twin.set_ude(main.ude_enabled if ude_enabled is None else ude_enabled)
    return twin


def copy_state(src: ClosedLoop, dst: ClosedLoop) -> None:
    """Make dst's run src's, exactly: state, estimator, reference, noise stream, shared items.
    dst keeps its own controller, UDE switch and parameters."""
    s = src.state
    dst.state = LoopState(
        t=s.t,
        i=s.i,
        x=s.x.clone(),
        q=s.q.clone(),
        w=s.w.clone(),
        R_hist=s.R_hist.clone(),
        est=ude.UDEState(s.est.delta_hat.clone(), s.est.integral.clone(), s.est.delta_T_hat.clone()),
        alive=s.alive.clone(),
        reason=list(s.reason),
    )
    dst.trajectory, dst.seed, dst.batch = src.trajectory, src.seed, src.batch
    dst.reference = copy.deepcopy(src.reference)
    dst.disturbances = SharedDisturbances(src.disturbances)
    dst.last_record = src.last_record  # records are never written after a step returns them


class Lockstep:
    """A main loop and its twin, stepped together so that they stay at the same sim time."""

    def __init__(self, main: ClosedLoop, twin: ClosedLoop) -> None:
        if twin.state.i != main.state.i:
            raise ValueError(f"twin at step {twin.state.i}, main at {main.state.i}: fork it between two steps")
        if not isinstance(twin.disturbances, SharedDisturbances) or twin.disturbances._main is not main.disturbances:
            raise ValueError("the twin does not share the main loop's disturbances: make it with fork()")
        self.main, self.twin = main, twin

    def step(self) -> tuple[StepRecord, StepRecord]:
        """One dt for both: (main's record, twin's record)."""
        # the twin first: main.step prunes the shared items at t + dt, the twin must see them at t
        rt = self.twin.step()
        rm = self.main.step()
        return rm, rt

    def resync(self) -> None:
        """After a reset of main: the twin starts over from main's new state and plant, variant kept."""
        if self.twin.params.plant != self.main.params.plant:
            self.twin.set_plant(self.main.params.plant)
        copy_state(self.main, self.twin)


def divergence(a: ClosedLoop, b: ClosedLoop) -> float:
    """Largest absolute difference of the two loops' states (payload, cables, attitudes, estimator)."""
    sa, sb = a.state, b.state
    ea, eb = sa.est, sb.est
    pairs = [(sa.x, sb.x), (sa.q, sb.q), (sa.w, sb.w), (ea.delta_hat, eb.delta_hat), (ea.integral, eb.integral), (ea.delta_T_hat, eb.delta_T_hat)]
    return max(float((u - v).abs().max()) for u, v in pairs)


__all__ = ["Lockstep", "SharedDisturbances", "copy_state", "divergence", "fork", "prepare"]
