"""``slungsim bench``: closed-loop speed (and the trainer's, from ``sim_core.ccm.bench``).

The closed loop is the full one: N-CCM + UDE + attitude loop, RK4, dt 0.01, paper preset,
figure-8, the authors' networks. One thread, as the server runs it.
"""

from __future__ import annotations

import os
import time

import torch

from sim_core.assets import AUTHORS_CHECKPOINT, shipped_models_dir
from sim_core.ccm.checkpoint import load_checkpoint
from sim_core.closed_loop import ClosedLoop
from sim_core.params import preset

AUTHORS = shipped_models_dir() / AUTHORS_CHECKPOINT


def _rate(cl: ClosedLoop, steps: int, warmup: int) -> float:
    for _ in range(warmup):
        cl.step()
    t0 = time.perf_counter()
    for _ in range(steps):
        cl.step()
    return steps / (time.perf_counter() - t0)


def run_bench(*, steps: int = 2000, batch: int = 1024, compile: bool = True, train: bool = True) -> dict:
    """Steps per second of one scenario and of a batch (scenario-steps per second)."""
    torch.set_num_threads(1)
    model, _ = load_checkpoint(AUTHORS)
    p = preset("paper")
    res: dict = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpus": os.cpu_count(),
        "network_dtype": p.controller.network_dtype,
    }
    single_eager = _rate(ClosedLoop(p, model, trajectory="figure8"), max(steps // 4, 10), 20)
    res["single_steps_per_s_eager"] = round(single_eager, 1)
    if compile:
        t0 = time.perf_counter()
        cl = ClosedLoop(p, model, trajectory="figure8", compile=True)
        cl.step()
        res["compile_s"] = round(time.perf_counter() - t0, 1)
        res["single_steps_per_s"] = round(_rate(cl, steps, 20), 1)
    else:
        res["single_steps_per_s"] = res["single_steps_per_s_eager"]
    # one thread as well: on this shared 2-core machine a second intra-op thread loses more to
    # contention than it gains (measured: 330 ms vs 24 ms per batch-1024 step under load)
    clb = ClosedLoop(p, model, trajectory="figure8", batch=batch)
    res["traj_batch"] = batch
    res["batched_traj_steps_per_s"] = round(batch * _rate(clb, 20, 3), 1)
    if train:
        from sim_core.ccm.bench import bench_train

        res.update(bench_train(batch=256))
    return res
