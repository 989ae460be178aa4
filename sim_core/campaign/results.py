"""A campaign's outputs: the per-scenario table, the error bands over time, the summary and the
figure.

Bands are merged across shards by a fixed histogram per grid point: 800 log-spaced bins of the
payload error from 1e-6 m to 100 m (each bin 2.3 % wide), one bin below and one above, and one
for scenarios no longer flying. Counts add exactly, so the merged percentiles are the same
whatever the shards, and each is the upper edge of the bin holding it (never below the exact
value, at most 2.3 % above it; below 1e-6 m it reads 1e-6). The maximum per grid point is merged
exactly (a max of maxes). Memory: grid points x 803 int64 per arm, independent of N.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

LO, HI, N_BINS = 1e-6, 100.0, 800
EDGES = np.logspace(math.log10(LO), math.log10(HI), N_BINS + 1)  # (801,)
PERCENTILES = (5, 50, 95)


def grid(c, dt: float) -> np.ndarray:
    """The bands' times (G,): every round(grid_dt / dt) steps from 0 to the last step."""
    steps = int(round(c.duration / dt))
    every = max(1, int(round(c.grid_dt / dt)))
    return np.arange(0, steps, every) * dt


class BandAccumulator:
    """Histogram (G, N_BINS + 3) and max (G,) of the payload error on the grid.

    Columns: 0 below LO, 1..N_BINS the log bins, N_BINS + 1 above HI, N_BINS + 2 not flying.
    """

    def __init__(self, t: np.ndarray) -> None:
        self.t = t
        self.hist = np.zeros((len(t), N_BINS + 3), dtype=np.int64)
        self.max = np.full(len(t), -np.inf)

    def add(self, g: int, err: np.ndarray, live: np.ndarray) -> None:
        """err (n,) [m] at grid point g; live (n,) bool (the others count as not flying)."""
        col = np.where(live, np.searchsorted(EDGES, err, side="right"), N_BINS + 2)
        self.hist[g] += np.bincount(col, minlength=N_BINS + 3)
        if live.any():
            self.max[g] = max(self.max[g], float(err[live].max()))

    def state(self) -> dict:
        return {"t": self.t, "hist": self.hist, "max": self.max}

    def merge(self, s: dict) -> None:
        self.hist += s["hist"]
        self.max = np.maximum(self.max, s["max"])

    def percentile(self, q: float) -> np.ndarray:
        """(G,) q-th percentile over every scenario, not flying counted as +inf; the bin's upper
        edge."""
        upper = np.concatenate([[LO], EDGES[1:], [np.inf, np.inf]])  # (N_BINS + 3,)
        cum = np.cumsum(self.hist, axis=1)
        total = cum[:, -1:]
        k = np.argmax(cum >= np.ceil(q / 100.0 * total).clip(min=1), axis=1)
        return upper[k]

    def table(self) -> dict[str, np.ndarray]:
        """{'t', 'p5', 'p50', 'p95', 'max', 'flying_fraction'}, each (G,)."""
        out = {"t": self.t}
        for q in PERCENTILES:
            out[f"p{q}"] = self.percentile(q)
        out["max"] = self.max
        total = self.hist.sum(1)
        out["flying_fraction"] = 1.0 - self.hist[:, -1] / np.maximum(total, 1)
        return out


def draw_columns(d: dict) -> dict[str, np.ndarray]:
    """The drawn parameters as flat table columns."""
    cols = {}
    for k in range(18):
        cols[f"e0_{k}"] = d["e0"][:, k]
    for k in range(12):
        cols[f"delta_c_{k}"] = d["delta_c"][:, k]
    cols["noise_scale"] = d["noise_scale"]
    for k, ax in enumerate("xyz"):
        cols[f"wind_mean_{ax}"] = d["wind_mean"][:, k]
    cols["wind_speed_20ft"] = d["w20"]
    for k in ("m_p", "m_q", "l"):
        cols[f"plant_{k}_factor"] = d[f"{k}_factor"]
    return cols


def concat_rows(parts: list[dict]) -> dict[str, np.ndarray]:
    """Rows of many shards in (arm, scenario) order."""
    parts = sorted(parts, key=lambda r: (r["arm_index"], int(r["scenario"][0])))
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "arm_index"}


def write_table(rows: dict[str, np.ndarray], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = {k: pa.array(list(v) if v.dtype == object else v) for k, v in rows.items()}
    pq.write_table(pa.table(cols), path)


def write_bands(bands: dict[str, BandAccumulator], path: Path) -> None:
    """bands.parquet: one row per (arm, grid time)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    parts = []
    for name, acc in bands.items():
        tab = acc.table()
        parts.append({"arm": np.array([name] * len(tab["t"]), dtype=object), **tab})
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    pq.write_table(pa.table({k: pa.array(list(v) if v.dtype == object else v) for k, v in cols.items()}), path)


def summarize(c, rows: dict[str, np.ndarray], bound_info: dict, wall_s: float) -> dict:
    """Per arm: counts, the fraction inside the bound at all times, error quantiles."""
    out = {"campaign": c.model_dump(mode="json"), "wall_s": round(wall_s, 2), "bound": bound_info, "arms": {}}
    for arm in c.arms:
        m = rows["arm"] == arm.name
        left = rows["left_domain"][m]
        fin = rows["final_error_m"][m]
        settle = rows["settle_time_s"][m]

        def q(v):
            v = v[np.isfinite(v)]
            return {f"p{k}": float(np.percentile(v, k)) for k in (5, 50, 95)} | {"max": float(v.max())} if len(v) else None

        out["arms"][arm.name] = {
            "scenarios": int(m.sum()),
            "left_domain": int(left.sum()),
            # None where no bound applies (the arm's controller is not contraction-certified)
            "inside_bound_fraction": float(rows["inside_bound"][m].mean()) if bound_info[arm.name].get("applies", True) else None,
            "final_error_m": q(fin),
            "max_error_m": q(rows["max_error_m"][m]),
            "rms_error_m": q(rows["rms_error_m"][m]),
            "settled_fraction": float(np.isfinite(settle).mean()),
            "settle_time_s": q(settle),
            "saturated_fraction_mean": float(np.mean(rows["saturated_fraction"][m])),
            "reasons": sorted({r for r in rows["reason"][m] if r})[:3],
        }
    return out


def plot(bands: dict[str, BandAccumulator], bound_curves: dict[str, dict], path: Path, *, title: str) -> None:
    """Per arm: p5-p95 shaded, p50 and max lines, log scale, with the bound over them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (name, acc) in enumerate(bands.items()):
        col = colors[k % len(colors)]
        tab = acc.table()
        top = HI * 2
        clip = lambda v: np.minimum(v, top)  # noqa: E731 - scenarios no longer flying read +inf
        ax.fill_between(tab["t"], clip(tab["p5"]), clip(tab["p95"]), color=col, alpha=0.25, label=f"{name}: p5-p95")
        ax.plot(tab["t"], clip(tab["p50"]), color=col, lw=1.5, label=f"{name}: median")
        ax.plot(tab["t"], np.where(np.isfinite(tab["max"]), tab["max"], np.nan), color=col, lw=0.8, ls="--", label=f"{name}: max")
        b = bound_curves.get(name)
        if b is not None:
            frac = b["inside_fraction"]
            ax.plot(b["t"], b["worst"], color=col, lw=2.0, ls=":", label=f"{name}: bound (largest e0); {100 * frac:.1f} % inside")
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("payload position error |x_p - x_p*| [m]")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_summary(summary: dict, path: Path) -> None:
    path.write_text(json.dumps(summary, indent=2, default=float))
