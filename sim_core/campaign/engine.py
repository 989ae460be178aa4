"""Flying a campaign: shards of scenarios as batched closed loops, reduced as they fly.

``run_shard(campaign, arm, indices, bound)`` is a pure function of its arguments: it builds a
``ClosedLoop`` for those scenarios, steps it, and returns per-scenario rows plus the shard's
share of the error bands (``results.BandAccumulator``); no trace is kept. The local engine calls
it in this process; the Ray engine (``sim_core.campaign.ray_engine``) calls it in tasks.
"""

from __future__ import annotations

import math
import os
from typing import Callable, Iterator

import numpy as np
import torch

from sim_core.campaign import results
from sim_core.campaign.bound import Bound
from sim_core.campaign.spec import Campaign, draws
from sim_core.campaign.streams import ScenarioDisturbances

SATURATION_LEVEL = 0.95  # a feedback component at >= 95 % of f_b: tanh's argument >= 1.83
# CPU GEMM takes another kernel below ~6 rows, whose float32 sums differ in the last bits;
# shorter shards fly padded so that a row's result never depends on its shard's size
MIN_ROWS = 8


def shards(n: int, size: int) -> list[np.ndarray]:
    """Scenario indices 0..n-1 in consecutive shards of ``size`` (the last may be shorter)."""
    return [np.arange(a, min(a + size, n)) for a in range(0, n, size)]


def arm_params(c: Campaign, arm_index: int):
    """The arm's ``SimParams``: the preset with its switches, no built-in disturbance (the
    scenarios bring their own)."""
    from sim_core.params import DisturbanceParams, NoiseParams, preset
    from sim_core.run import with_switches

    arm = c.arms[arm_index]
    p = with_switches(preset(c.preset), ude=arm.ude, attitude=arm.attitude)
    return p.model_copy(update={"disturbance": DisturbanceParams(constant=(0.0,) * 12, noise=NoiseParams(kind="none"))})


_MODELS: dict[str, object] = {}


def _model(path: str):
    if path not in _MODELS:
        from sim_core.ccm.checkpoint import load_checkpoint

        _MODELS[path] = load_checkpoint(path)[0]
    return _MODELS[path]


_CONTROLLERS: dict[tuple, object] = {}


def arm_controller(c: Campaign, arm_index: int, models_dir: str | None = None):
    """What the arm flies: the N-CCM's ``CCMModel`` (of its checkpoint), or another controller
    built by ``sim_core.controllers.make_controller`` for the arm's model, once per process."""
    arm = c.arms[arm_index]
    if arm.certified:
        return _model(str(c.checkpoint_of(arm, models_dir)))
    from sim_core.controllers import make_controller

    p = arm_params(c, arm_index)
    key = (arm.controller, p.model_dump_json())
    if key not in _CONTROLLERS:
        _CONTROLLERS[key] = make_controller(arm.controller, params=p, models_dir=models_dir)
    return _CONTROLLERS[key]


class RowPlant:
    """The flown plant with one payload mass, drone mass and cable length per scenario ((B,)
    tensors, ``dynamics.per_row``); gravity and inertia are the model's."""

    def __init__(self, P, m_p, m_q, l) -> None:
        self.nominal = P
        self.g, self.J, self.theta_z_deg = P.g, P.J, P.theta_z_deg
        self.m_p, self.m_q, self.l = (torch.as_tensor(v, dtype=torch.float64) for v in (m_p, m_q, l))

    def row(self, b: int):
        """Scenario b's plant as ``PhysicalParams``."""
        return self.nominal.model_copy(update={"m_p": float(self.m_p[b]), "m_q": float(self.m_q[b]), "l": float(self.l[b])})


def _loop_class():
    from sim_core.closed_loop import ClosedLoop, domain_reason
    from sim_core.step import row_body

    class CampaignLoop(ClosedLoop):
        """A ``ClosedLoop`` that can fly a ``RowPlant``: the reasons name each row's own cable."""

        row_plant: RowPlant | None = None

        def _commit(self, s, out):
            newly = [] if bool(out.ok.all()) else torch.nonzero(s.alive & ~out.ok).flatten().tolist()
            t = s.t + self.params.dt
            super()._commit(s, out)
            if self.row_plant is not None:
                for b in newly:
                    s.reason[b] = domain_reason(out.x_try[b], self.row_plant.row(b), t)

        def fly_plant(self, rp: RowPlant) -> None:
            """Integrate the rigid bodies with rp instead of the model."""
            self.body = row_body(rp.nominal, rp.m_p, rp.m_q, rp.l)
            self.row_plant = rp

    return CampaignLoop


_LOOPS: dict[tuple, object] = {}


def _loop(c: Campaign, arm_index: int, p, model, x0: torch.Tensor, *, compile: bool):
    """A closed loop at x0 (n, 18) for the arm: one per (arm settings, checkpoint, mode, plant
    spread) and process, reset for every shard, so that a compiled step is built once, and only
    ever serves the loop it was built for (the contract of ``ClosedLoop(compile=True)``)."""
    key = (p.model_dump_json(), id(model), compile, c.plant.active, c.trajectory)
    cl = _LOOPS.get(key)
    if cl is None:
        if len(_LOOPS) >= 8:
            _LOOPS.clear()
        cl = _LOOPS[key] = _loop_class()(p, model, trajectory=c.trajectory, batch=x0.shape[0], x0=x0, compile=compile)
    else:
        cl.reset(trajectory=c.trajectory, seed=0, x0=x0)
    return cl


def run_shard(
    c: Campaign,
    arm_index: int,
    indices: np.ndarray,
    bound: Bound | None,
    *,
    models_dir: str | None = None,
    device: str = "cpu",
    tick: Callable[[int], None] | None = None,
    compile: bool = False,
) -> dict:
    """Fly scenarios ``indices`` (n,) of arm ``arm_index``; returns {"rows": {column: (n,)},
    "bands": BandAccumulator.state()}.

    tick(k): called every few hundred steps with the steps done since the last call.
    compile: fly ``torch.compile``'s step (about twice the eager rate at batch 1024 on CPU, after
    a build of a minute or more per shard size and process). Its rounding differs from the
    eager step's, so rows agree across engines and shardings only among runs of one mode.
    """
    from sim_core import dynamics
    from sim_core.reference import initial_reference

    if device != "cpu":
        raise ValueError(f"device {device!r}: only cpu is supported by the local campaign engine")
    p = arm_params(c, arm_index)
    model = arm_controller(c, arm_index, models_dir)
    indices = np.asarray(indices, dtype=np.int64)
    n_real = len(indices)
    flown = np.concatenate([indices, np.repeat(indices[-1:], max(0, MIN_ROWS - n_real))])
    d = draws(c, flown)
    n = len(flown)
    x_ref0 = initial_reference(c.trajectory, p.physical)
    x0 = x_ref0.unsqueeze(0) + torch.as_tensor(d["e0"])
    cl = _loop(c, arm_index, p, model, x0, compile=compile)
    plant = cl.plant
    if c.plant.active:
        P = p.physical
        plant = RowPlant(P, P.m_p * d["m_p_factor"], P.m_q * d["m_q_factor"], P.l * d["l_factor"])
        ok = dynamics.in_domain(x0, plant)
        if not bool(ok.all()):
            b = int((~ok).nonzero()[0])
            raise ValueError(
                f"scenario {int(flown[b])}: its initial cable projection is not below the drone of its "
                f"shorter plant cable (l = {float(plant.l[b]):.3f} m); narrow plant.l or initial_error.cable_proj"
            )
        cl.fly_plant(plant)
    cl.disturbances = ScenarioDisturbances(c, flown, d, plant, p.plant_drag(), p.dt)
    dt = p.dt
    steps = int(round(c.duration / dt))
    every = max(1, int(round(c.grid_dt / dt)))
    f_b = p.controller.f_b
    tol = c.settle_tol_m
    e0_norm = torch.as_tensor(np.linalg.norm(d["e0"], axis=1))
    bands = results.BandAccumulator(results.grid(c, dt))

    err_max = torch.zeros(n, dtype=torch.float64)
    err_sq = torch.zeros(n, dtype=torch.float64)
    n_live = torch.zeros(n, dtype=torch.float64)
    n_sat = torch.zeros(n, dtype=torch.float64)
    last_out = torch.full((n,), -1.0, dtype=torch.float64)  # last time the error was above tol
    outside = torch.zeros(n, dtype=torch.bool)  # the bound was exceeded at some step
    excess = torch.full((n,), -math.inf, dtype=torch.float64)  # max of error - bound
    t_dead = torch.full((n,), math.nan, dtype=torch.float64)
    err = torch.zeros(n, dtype=torch.float64)
    done = 0
    with torch.no_grad():
        for i in range(steps):
            t = i * dt
            k_star = cl.reference.stage_feedforward(i)[0]
            live = cl.state.alive
            rec = cl.step()
            err = (rec.x[:, :3] - rec.x_ref[:, :3]).norm(dim=-1)
            e_live = torch.where(live, err, 0.0)
            err_max = torch.maximum(err_max, e_live)
            err_sq += e_live * e_live
            n_live += live
            sat = ((rec.zeta_nn - k_star).abs() >= SATURATION_LEVEL * f_b).any(-1)
            n_sat += live & sat
            last_out = torch.where(live & (err > tol), t, last_out)
            gap = err - bound.at(t, e0_norm) if bound is not None else err - math.inf
            excess = torch.where(live, torch.maximum(excess, gap), excess)
            outside |= live & (gap > 0)
            died = live & ~cl.state.alive
            if bool(died.any()):
                t_dead = torch.where(died, t + dt, t_dead)
            if i % every == 0:
                bands.add(i // every, err[:n_real].numpy(), live[:n_real].numpy())
            done += 1
            if tick is not None and done >= 200:
                tick(done * n_real)
                done = 0
    if tick is not None and done:
        tick(done * n_real)
    alive = cl.state.alive
    final = torch.where(alive, err, math.nan)
    settle = torch.where(alive & (err <= tol), last_out + dt, math.nan)
    settle = torch.where(alive & (last_out < 0), 0.0, settle)
    rows = {
        "scenario": flown,
        "seed": np.full(n, c.seed, dtype=np.int64),
        "arm": np.array([c.arms[arm_index].name] * n, dtype=object),
        **results.draw_columns(d),
        "e0_norm": e0_norm.numpy(),
        "final_error_m": final.numpy(),
        "max_error_m": err_max.numpy(),
        "rms_error_m": torch.sqrt(err_sq / n_live.clamp_min(1)).numpy(),
        "settle_time_s": settle.numpy(),
        "saturated_fraction": (n_sat / n_live.clamp_min(1)).numpy(),
        "left_domain": (~alive).numpy(),
        "left_at_s": t_dead.numpy(),
        "reason": np.array([r or "" for r in cl.state.reason], dtype=object),
        # no bound applies to an arm that is not contraction-certified
        "inside_bound": (~outside & alive).numpy() if bound is not None else np.zeros(n, dtype=bool),
        "bound_margin_m": (-excess).numpy() if bound is not None else np.full(n, math.nan),
    }
    rows = {k: v[:n_real] for k, v in rows.items()}
    return {"arm": arm_index, "rows": rows, "bands": bands.state()}


def set_threads(n: int | None = None) -> None:
    """torch intra-op threads for a worker: its CPU share (default 1)."""
    torch.set_num_threads(max(1, int(n or 1)))


def run_local(
    c: Campaign,
    bound: dict,
    *,
    shard: int = 256,
    models_dir: str | None = None,
    device: str = "cpu",
    progress: Callable[[int], None] | None = None,
    compile: bool = False,
) -> Iterator[dict]:
    """Every (arm, shard) of the campaign in this process, yielded as each finishes."""
    if device != "cpu":
        if device == "cuda" and not torch.cuda.is_available():
            raise ValueError("--device cuda: no CUDA device is available to torch here")
        raise ValueError(f"device {device!r}: the campaign engine runs on cpu only")
    for a in range(len(c.arms)):
        for idx in shards(c.scenarios, shard):
            yield run_shard(c, a, idx, bound[a], models_dir=models_dir, tick=progress, compile=compile)


def default_threads() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))
