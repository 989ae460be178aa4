"""``run_campaign``: fly every arm of a campaign on an engine and write its results.

Outputs in ``out``: table.parquet (one row per (arm, scenario)), bands.parquet (p5/p50/p95/max
per arm on the time grid), summary.json and figure.png.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable, Literal


from sim_core.campaign import bound as bound_mod
from sim_core.campaign import engine, results
from sim_core.campaign.spec import Campaign


def bounds(c: Campaign, *, models_dir=None) -> tuple[list[bound_mod.Bound | None], list[dict]]:
    """The bound of each arm (its checkpoint's metric, its preset's lam); None for an arm whose
    controller is not contraction-certified (no bound applies to it)."""
    out, infos, cache = [], [], {}
    for a, arm in enumerate(c.arms):
        if not arm.certified:
            out.append(None)
            infos.append({"controller": arm.controller, "applies": False, "note": f"no bound applies: {arm.kind} is not contraction-certified"})
            continue
        path = str(c.checkpoint_of(arm, models_dir))
        if path not in cache:
            cache[path] = bound_mod.evaluate(c, engine._model(path), engine.arm_params(c, a))
        b, info = cache[path]
        out.append(b)
        infos.append({"controller": arm.controller or "ccm", "applies": True, "checkpoint": Path(path).name, **info})
    return out, infos


def run_campaign(
    c: Campaign,
    out: str | os.PathLike | None = None,
    *,
    engine_name: Literal["local", "ray"] = "local",
    shard: int = 256,
    address: str | None = None,
    workers: int | None = None,
    models_dir: str | None = None,
    device: str = "cpu",
    progress: bool | Callable[[int], None] = False,
    figure: bool = True,
    max_retries: int = 3,
    ray_options: dict | None = None,
    compile: bool = False,
) -> dict:
    """Fly campaign c; returns {"rows", "bands", "summary"} and writes them under ``out`` (if given).

    shard: scenarios per batched closed loop (memory grows with it, the results do not).
    engine_name 'ray': shards as Ray tasks at ``address`` (None: a local instance with
    ``workers`` CPUs); every scenario's result is the same as on the local engine.
    ray_options: further keywords of ``ray_engine.run_ray`` (cpus_per_task, fault_marker).
    compile: ``torch.compile`` the batched step (``engine.run_shard``).
    progress: True for a progress bar; a callable is called instead with the scenario-steps
    flown since its last call.
    """
    if not 1 <= shard <= 65536:
        raise ValueError(f"shard: {shard} is outside [1, 65536]")
    t0 = time.perf_counter()
    bl, binfo = bounds(c, models_dir=models_dir)
    total = c.scenarios * len(c.arms) * int(round(c.duration / engine.arm_params(c, 0).dt))
    bar = None
    if progress is True:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="campaign", unit="step", unit_scale=True, mininterval=0.5)
    tick = bar.update if bar is not None else progress or None
    if engine_name == "local":
        parts = engine.run_local(c, bl, shard=shard, models_dir=models_dir, device=device, progress=tick, compile=compile)
    elif engine_name == "ray":
        if device != "cpu":
            raise ValueError("--device: the Ray engine runs on cpu only")
        from sim_core.campaign import ray_engine

        parts = ray_engine.run_ray(c, bl, shard=shard, address=address, workers=workers, models_dir=models_dir, progress=tick, max_retries=max_retries, compile=compile, **(ray_options or {}))
    else:
        raise ValueError(f"unknown engine {engine_name!r}; choose local or ray")
    grid = results.grid(c, engine.arm_params(c, 0).dt)
    bands = {arm.name: results.BandAccumulator(grid) for arm in c.arms}
    rows = []
    try:
        for part in parts:
            bands[c.arms[part["arm"]].name].merge(part["bands"])
            rows.append({**part["rows"], "arm_index": part["arm"]})
    finally:
        if bar is not None:
            bar.close()
    table = results.concat_rows(rows)
    wall = time.perf_counter() - t0
    summary = results.summarize(c, table, {arm.name: info for arm, info in zip(c.arms, binfo)}, wall)
    summary["engine"] = engine_name
    summary["shard"] = shard
    curves = {}
    for arm, b in zip(c.arms, bl):
        if b is None:
            continue
        m = table["arm"] == arm.name
        curves[arm.name] = {
            "t": grid,
            "worst": b.curve(grid, float(table["e0_norm"][m].max())),
            "inside_fraction": summary["arms"][arm.name]["inside_bound_fraction"],
        }
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        results.write_table(table, out / "table.parquet")
        results.write_bands(bands, out / "bands.parquet")
        results.write_summary(summary, out / "summary.json")
        if figure:
            title = f"{c.trajectory}, preset {c.preset}, {c.scenarios} scenarios x {c.duration:g} s, seed {c.seed}"
            results.plot(bands, curves, out / "figure.png", title=title)
    return {"rows": table, "bands": bands, "summary": summary}
