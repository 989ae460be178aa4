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


def run_bench(*, steps: int = 2000, batch: int = 1024, compile: bool = True, train: bool = True, campaign: bool = True) -> dict:
    """Steps per second of one scenario and of a batch (scenario-steps per second); with
    ``campaign``, the campaign engine's (``bench_campaign``, compiled when ``compile``)."""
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
    if campaign:
        res.update(bench_campaign(batch=batch, compile=compile))
    res.update(bench_vector_env(num_envs=batch, compile=compile))
    if train:
        from sim_core.ccm.bench import bench_train

        res.update(bench_train(batch=256))
    return res


def bench_vector_env(*, num_envs: int = 1024, steps: int = 20, base: str = "ccm", compile: bool = False) -> dict:
    """``sim_core.envs``' vectorized environment: environment-steps per second of ``num_envs``
    rows (one batched loop, the N-CCM base with the UDE, a random residual, the default
    campaign's disturbances), observations and rewards included; eager, and with ``compile``
    also the compiled step's (``vector_env_steps_per_s``; else the eager figure)."""
    import numpy as np

    from sim_core.envs import SlungPayloadVectorEnv

    torch.set_num_threads(1)
    actions = np.random.default_rng(0).uniform(-1, 1, (steps + 3, num_envs, 9)).astype(np.float32)

    def rate(compiled: bool) -> float:
        env = SlungPayloadVectorEnv(num_envs, base=base, duration=60.0, compile=compiled)
        env.reset(seed=0)
        for a in actions[:3]:  # the compiled step's build happens here
            env.step(a)
        t0 = time.perf_counter()
        for a in actions[3:]:
            env.step(a)
        return round(num_envs * steps / (time.perf_counter() - t0), 1)

    res = {"vector_env_num_envs": num_envs, "vector_env_steps_per_s_eager": rate(False)}
    res["vector_env_steps_per_s"] = rate(True) if compile else res["vector_env_steps_per_s_eager"]
    return res


def bench_campaign(*, batch: int = 1024, duration: float = 2.0, ray_engine: bool = True, workers: int = 2, compile: bool = False) -> dict:
    """The campaign engine's speed: scenario-steps per second of one shard of ``batch`` scenarios
    (figure-8, paper preset, the paper's noise, UDE on), the bound and the reductions included.

    ``campaign_traj_steps_per_s_eager`` always; with ``compile`` also the compiled step's
    (``campaign_traj_steps_per_s``, its build timed apart; else the eager figure); with
    ``ray_engine``, a local Ray instance's start-up and its eager throughput on the same campaign
    (two shards per worker) as a ratio to the local eager engine's.
    """
    from sim_core.campaign import run_campaign, spec

    torch.set_num_threads(1)
    c = spec.parse({"scenarios": batch, "duration": duration, "seed": 0, "checkpoint": str(AUTHORS), "arms": [{"name": "ude", "ude": True}]})
    steps = batch * int(round(duration / 0.01))
    res: dict = {"campaign_batch": batch}
    t0 = time.perf_counter()
    run_campaign(c, shard=batch)
    local_s = time.perf_counter() - t0
    res["campaign_traj_steps_per_s_eager"] = round(steps / local_s, 1)
    if compile:  # the build, once per process and shard size, is timed apart from the flying
        t0 = time.perf_counter()
        run_campaign(c.model_copy(update={"duration": 0.02}), shard=batch, compile=True)
        res["campaign_compile_s"] = round(time.perf_counter() - t0, 1)
        t0 = time.perf_counter()
        run_campaign(c, shard=batch, compile=True)
        res["campaign_traj_steps_per_s"] = round(steps / (time.perf_counter() - t0), 1)
    else:
        res["campaign_traj_steps_per_s"] = res["campaign_traj_steps_per_s_eager"]
    if ray_engine:
        try:
            import ray
        except ImportError:
            return res
        t0 = time.perf_counter()
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        try:
            ray.get(ray.remote(lambda: 0).remote())
            res["ray_startup_s"] = round(time.perf_counter() - t0, 2)
            t0 = time.perf_counter()
            run_campaign(c, engine_name="ray", shard=max(8, batch // (2 * workers)))
            ray_s = time.perf_counter() - t0
        finally:
            ray.shutdown()
        res["ray_workers"] = workers
        res["ray_traj_steps_per_s"] = round(steps / ray_s, 1)
        res["ray_over_local_eager"] = round(local_s / ray_s, 3)
    return res
