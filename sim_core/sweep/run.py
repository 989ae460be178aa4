"""The sweep driver: the trials as a Ray Tune search, then the ranked table and the best model.

Trial i's settings are drawn here (``spec.trial_configs``) and handed to Tune as a grid over the
trial index, so the trials are the same on a local instance and on any cluster. Each trial
holds ``cpus_per_trial`` CPUs and trains with as many torch threads. Tune keeps its results and
the trials' checkpoints under ``storage`` (default: the output folder's ``tune/``), which on a
cluster of several nodes must be a folder every node sees or a cloud URI.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from sim_core.sweep import cluster, results, spec
from sim_core.sweep.trial import METRIC, run as run_trial


def _first_line(e: BaseException | None) -> str | None:
    if e is None:
        return None
    cause = e
    while getattr(cause, "cause", None) is not None:  # Ray wraps the trial's own exception
        cause = cause.cause
    text = str(cause).strip()
    # a trial's error text is the worker's traceback: its last line names the exception
    return (text.splitlines()[-1] if text else type(cause).__name__)[:300]


def _storage_path(storage: str | None, out: Path) -> str:
    """Tune's storage: a URI as given, a folder made absolute (Tune needs it so)."""
    if storage and "://" in storage:
        return storage
    return str(Path(storage).resolve() if storage else (out / "tune").resolve())


def _scheduler(sweep: spec.Sweep, max_epochs: int):
    from ray.tune.schedulers import ASHAScheduler, FIFOScheduler

    es = sweep.early_stopping
    if es.kind == "none" or es.grace_epochs >= max_epochs:
        return FIFOScheduler()
    return ASHAScheduler(time_attr="epoch", max_t=max_epochs, grace_period=es.grace_epochs, reduction_factor=es.reduction_factor)


def run_sweep(
    sweep: spec.Sweep,
    out: str | Path,
    *,
    address: str | None = None,
    workers: int | None = None,
    storage: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run every trial, write trials.parquet/.csv, best.pt, best.json and summary.json to ``out``.

    address: a Ray cluster ('auto', 'host:port', 'ray://host:port'); None starts a Ray instance
    here with ``workers`` CPUs (default: all). Returns the summary with the ranked rows.
    Raises ClusterError when there is no Ray to run on.
    """
    out = Path(out)
    configs = spec.trial_configs(sweep)
    names = list(sweep.space)
    settings = [{k: getattr(c, k) for k in names} for c in configs]
    fixed = sweep.fixed()
    max_epochs = max(c.epochs for c in configs)
    t0 = time.perf_counter()
    ray, started = cluster.connect(address, workers=workers)
    try:
        out.mkdir(parents=True, exist_ok=True)  # only once there is a Ray to run on
        from ray import tune

        trainable = tune.with_resources(tune.with_parameters(run_trial, fixed=fixed), {"cpu": sweep.cpus_per_trial})
        space: dict[str, Any] = {"trial": tune.grid_search(list(range(sweep.trials)))}
        for k in names:  # resolved from the trial index: shown by Tune, read by the trial
            space[k] = tune.sample_from(lambda config, k=k: settings[config["trial"]][k])
        tuner = tune.Tuner(
            trainable,
            param_space=space,
            tune_config=tune.TuneConfig(
                metric=METRIC, mode="max", scheduler=_scheduler(sweep, max_epochs),
                max_concurrent_trials=sweep.max_concurrent,
            ),
            run_config=tune.RunConfig(
                name=sweep.name,
                storage_path=_storage_path(storage, out),
                verbose=1 if progress else 0,
            ),
        )
        grid = tuner.fit()
        rows, best_dir = [], {}
        for r in grid:
            i = int(r.config["trial"])
            rows.append(results.row(i, settings[i], configs[i].epochs, r.metrics, _first_line(r.error)))
            if r.checkpoint is not None and (r.metrics or {}).get("certified"):
                best_dir[i] = r.checkpoint
        ranked = results.rank(rows)
        paths = results.write_table(ranked, out)
        summary: dict[str, Any] = {
            "sweep": sweep.model_dump(mode="json", by_alias=True, exclude_none=True),
            "fixed": fixed,
            "trials": len(ranked),
            "certified": sum(r["status"] == "certified" for r in ranked),
            "stopped_early": sum(r["stopped_early"] for r in ranked),
            "errors": sum(r["status"] == "error" for r in ranked),
            "table": {k: p.name for k, p in paths.items()},
            "tune_path": grid.experiment_path,
        }
        top = ranked[0]
        if top["status"] == "certified":
            with best_dir[top["trial"]].as_directory() as d:
                card = results.write_best(d, out)
            summary["best"] = {"trial": top["trial"], "checkpoint": "best.pt", "card": "best.json", "sha256": card["sha256"]}
            summary["best"].update({k: top[k] for k in names + list(results.CERT_COLUMNS)})
        summary["wall_s"] = time.perf_counter() - t0
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        return {**summary, "rows": ranked}
    finally:
        if started:
            ray.shutdown()
