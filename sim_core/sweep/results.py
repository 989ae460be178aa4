"""A sweep's outputs: one row per trial, ranked; the best trial's checkpoint and card; a summary.

Trials that finished are ranked first, by held-out p1 on the envelope at certify_lambda, then
p1 on the training distribution, then the trial index; trials stopped early or failed follow,
by their last validation p1 (at certify_lambda), those without one (failed before an epoch
ended, or never run in an interrupted sweep) last. None of these was certified: their
certification columns are empty.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.csv
import pyarrow.parquet as pq

from sim_core.sweep.trial import METRIC, MODEL_FILE, SETS

CERT_COLUMNS = tuple(
    f"{key}_{short}{suffix}" for short in SETS for key in ("p1", "k", "cp_upper") for suffix in ("", "_lam0")
)


def row(trial: int, settings: dict[str, Any], epochs: int, metrics: dict[str, Any] | None, error: str | None) -> dict[str, Any]:
    """One trial's row from its last reported metrics (None: it never reported)."""
    m = metrics or {}
    certified = bool(m.get("certified"))
    if certified or error:
        status = "certified" if certified else "error"
    else:  # no error and no certification: the scheduler stopped it, unless it never reported
        status = "stopped early" if m.get("epoch") else "not run"
    out: dict[str, Any] = {"trial": trial, **settings, "status": status, "stopped_early": status == "stopped early"}
    out["epochs_run"] = int(m.get("epoch", 0))
    out["epochs"] = epochs
    out[METRIC] = m.get(METRIC)
    for c in CERT_COLUMNS:
        out[c] = m.get(c) if certified else None
    out["selected_epoch"] = m.get("selected_epoch") if certified else None
    out["wall_s"] = m.get("time_total_s")
    out["sha256"] = m.get("sha256") if certified else None
    out["error"] = error
    return out


def _sort_key(r: dict[str, Any]):
    def desc(v):
        return -v if v is not None and math.isfinite(v) else math.inf

    if r["status"] == "certified":
        return (0, desc(r["p1_envelope"]), desc(r["p1_training"]), r["trial"])
    return (1, desc(r[METRIC]), r["trial"])


def rank(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows in rank order, each with its ``rank`` (1 = best)."""
    ordered = sorted(rows, key=_sort_key)
    return [{"rank": i + 1, **r} for i, r in enumerate(ordered)]


def write_table(rows: list[dict[str, Any]], out: Path) -> dict[str, Path]:
    """trials.parquet and trials.csv in ``out``, one row per trial in rank order."""
    table = pa.Table.from_pylist(rows)
    paths = {"parquet": out / "trials.parquet", "csv": out / "trials.csv"}
    pq.write_table(table, paths["parquet"])
    pyarrow.csv.write_csv(table, paths["csv"])
    return paths


def write_best(checkpoint_dir: str | Path, out: Path) -> dict[str, Any]:
    """Copy the best trial's model to ``out``/best.pt and its card to best.json (the card names
    the new file; its sha256 is the file's, which the copy keeps). Returns the card."""
    src = Path(checkpoint_dir)
    shutil.copyfile(src / MODEL_FILE, out / "best.pt")
    card = json.loads((src / MODEL_FILE).with_suffix(".json").read_text())
    card["checkpoint"] = "best.pt"
    (out / "best.json").write_text(json.dumps(card, indent=2) + "\n")
    return card
