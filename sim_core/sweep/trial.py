"""One trial of a sweep, as a Ray Tune function: train, reporting every epoch, then certify.

Each epoch but the last reports the validation figures, so the scheduler can stop a poor trial
there; the last epoch's report also carries the certification of the selected model and, as
the trial's checkpoint, the model file with its card (``train``'s, unchanged). A stopped trial
is simply not resumed, so it writes no model. ray is imported only when a trial runs.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from sim_core.ccm.train import TrainConfig, train

METRIC = "val_p1_certify"  # what the scheduler compares: validation p1 at certify_lambda
MODEL_FILE = "model.pt"
SETS = {"envelope": "envelope", "training": "training_distribution"}


def epoch_metrics(record: dict[str, Any]) -> dict[str, float]:
    """The figures of one history record that a trial reports each epoch."""
    val, tr = record["val"], record["train"]
    return {
        "epoch": record["epoch"],
        METRIC: val["p1_certify"],
        "val_p1": val["p1"],
        "val_loss": val["loss"],
        "train_loss": tr["loss"],
        "train_p1": tr["p1"],
    }


def certified_metrics(card: dict[str, Any]) -> dict[str, float]:
    """p1, k and the Clopper-Pearson bound, at lambda and at 0, on both held-out sets."""
    out: dict[str, Any] = {"certified": True, "sha256": card["sha256"]}
    cert = card["certification"]
    for short, name in SETS.items():
        r = cert[name]
        for key in ("p1", "k", "cp_upper"):
            out[f"{key}_{short}"] = r[key]
            out[f"{key}_{short}_lam0"] = r[f"{key}_lam0"]
    out["selected_epoch"] = card["selected_epoch"]
    return out


def run(config: dict[str, Any], *, fixed: dict[str, Any]) -> None:
    """The trainable: ``config`` holds the trial's index and searched settings, ``fixed`` the rest."""
    from ray import tune

    cfg = TrainConfig(**{**fixed, **{k: v for k, v in config.items() if k != "trial"}})
    with tempfile.TemporaryDirectory(prefix="slungsim-trial-") as d:

        def on_epoch(record: dict[str, Any]) -> None:
            if record["epoch"] < cfg.epochs:
                tune.report(epoch_metrics(record))

        card = train(cfg, Path(d) / MODEL_FILE, progress=False, on_epoch=on_epoch)
        final = {**epoch_metrics(card["history"][-1]), **certified_metrics(card)}
        tune.report(final, checkpoint=tune.Checkpoint.from_directory(d))
