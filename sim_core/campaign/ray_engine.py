"""The Ray engine: a campaign's shards as Ray tasks, on a local instance or a cluster.

Each task is ``engine.run_shard`` on one shard of one arm, so a scenario's result is the one the
local engine gives. Tasks stream back as they finish (``ray.wait``), a task whose worker dies
is re-run (``max_retries``), and each worker sets torch's threads to its task's ``num_cpus``.
ray is imported here only; the local engine never needs it.
"""

from __future__ import annotations

import os
from typing import Callable, Iterator

import numpy as np

from sim_core.campaign import engine

_TASK = None


def _remote(ray):
    global _TASK
    if _TASK is None:

        def shard_task(doc: dict, arm: int, indices: np.ndarray, bound, models_dir, num_cpus: int, fault_marker=None, compile=False):
            from sim_core.campaign.spec import Campaign

            if fault_marker is not None and not os.path.exists(fault_marker):
                # fault injection for tests: the first attempt leaves a marker and kills its worker
                open(fault_marker, "w").close()
                os._exit(1)
            engine.set_threads(num_cpus)
            c = Campaign.model_validate(doc, context={"models_dir": models_dir})
            return engine.run_shard(c, arm, indices, bound, models_dir=models_dir, compile=compile)

        _TASK = ray.remote(shard_task)
    return _TASK


def connect(address: str | None, workers: int | None):
    """ray, initialised: at ``address`` ('auto', 'ray://host:port', 'host:port'), else a local
    instance with ``workers`` CPUs (default: all). Returns (ray, started_here)."""
    try:
        import ray
    except ImportError:
        raise ValueError("--engine ray needs the ray package: pip install 'slungsim[ray]'") from None
    if ray.is_initialized():
        return ray, False
    kw = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
    if address:
        ray.init(address=address, **kw)
    else:
        ray.init(num_cpus=workers, **kw)
    return ray, True


def run_ray(
    c,
    bounds: list,
    *,
    shard: int = 256,
    address: str | None = None,
    workers: int | None = None,
    models_dir: str | None = None,
    progress: Callable[[int], None] | None = None,
    max_retries: int = 3,
    cpus_per_task: int = 1,
    fault_marker: str | None = None,
    compile: bool = False,
) -> Iterator[dict]:
    """Every (arm, shard) as a Ray task, yielded in the order they finish.

    fault_marker: a file path; the first task to find it missing creates it and kills its
    worker (for testing the retry).
    """
    ray, started = connect(address, workers)
    try:
        task = _remote(ray).options(num_cpus=cpus_per_task, max_retries=max_retries, retry_exceptions=False)
        doc = c.model_dump(mode="json")
        doc_ref = ray.put(doc)
        steps = int(round(c.duration / engine.arm_params(c, 0).dt))
        pending = {}
        for a in range(len(c.arms)):
            for idx in engine.shards(c.scenarios, shard):
                ref = task.remote(doc_ref, a, idx, bounds[a], models_dir, cpus_per_task, fault_marker, compile)
                pending[ref] = len(idx)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                n = pending.pop(ref)
                out = ray.get(ref)
                if progress is not None:
                    progress(n * steps)
                yield out
    finally:
        if started:
            ray.shutdown()
