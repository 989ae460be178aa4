"""Trace recording: a fixed-size store of per-step records, used for headless runs and, as a
ring, by the live service.

Signals (per scenario, per step) and their trailing shapes are listed once in ``SIGNALS``.
"""

from __future__ import annotations

import numpy as np
import torch

# name -> (attribute of StepRecord or derived, trailing shape)
SIGNALS: dict[str, tuple[int, ...]] = {
    "x": (18,),
    "x_ref": (18,),
    "payload_error": (3,),
    "zeta_nn": (9,),
    "zeta_cmd": (9,),
    "zeta_applied": (9,),
    "delta": (12,),
    "attitude": (21,),
    "ude_T_hat": (3,),
    "ude_T_err": (),
    "ude_perp_err": (3,),
}


def record_row(rec) -> dict[str, torch.Tensor]:
    """Flatten a ``StepRecord`` into the SIGNALS rows: each (B, *shape)."""
    B = rec.x.shape[0]
    return {
        "x": rec.x,
        "x_ref": rec.x_ref,
        "payload_error": rec.x[:, :3] - rec.x_ref[:, :3],
        "zeta_nn": rec.zeta_nn,
        "zeta_cmd": rec.zeta_cmd,
        "zeta_applied": rec.zeta_applied,
        "delta": rec.delta,
        "attitude": torch.cat([rec.q.reshape(B, 12), rec.w.reshape(B, 9)], -1),
        "ude_T_hat": rec.ude_T_hat,
        "ude_T_err": rec.ude_T_err,
        "ude_perp_err": rec.ude_perp_err,
    }


class Traces:
    """Time series of a run of B scenarios, up to ``capacity`` steps (oldest dropped past it)."""

    def __init__(self, capacity: int, batch: int) -> None:
        self.capacity, self.batch = capacity, batch
        self.t = np.full(capacity, np.nan)
        self.data = {k: np.full((capacity, batch, *s), np.nan) for k, s in SIGNALS.items()}
        self.count = 0  # total appended
        self.alive: torch.Tensor | None = None
        self.reason: list[str | None] = []

    def append(self, rec) -> None:
        j = self.count % self.capacity
        self.t[j] = rec.t
        for k, v in record_row(rec).items():
            self.data[k][j] = v.detach().cpu().numpy()
        self.count += 1

    def _order(self) -> np.ndarray:
        n = min(self.count, self.capacity)
        start = self.count - n
        return (np.arange(start, self.count) % self.capacity).astype(np.int64)

    def arrays(self, *, since: float | None = None, signals: list[str] | None = None) -> dict[str, np.ndarray]:
        """Time-ordered arrays: t (N,) and each signal (N, B, *shape); t > since when given."""
        idx = self._order()
        if since is not None:
            idx = idx[self.t[idx] > since]
        out = {"t": self.t[idx]}
        for k in signals or list(SIGNALS):
            out[k] = self.data[k][idx]
        return out

    def rows(self, start: int, stop: int, signals: list[str] | None = None) -> tuple[int, dict[str, np.ndarray]]:
        """Rows by their index since the first append, start <= k < stop, of those still held (a
        ring keeps the last ``capacity``): (index of the first row returned, arrays as ``arrays``
        gives them). Small ranges let a reader copy a live ring in pieces between two appends."""
        first = max(start, self.count - self.capacity, 0)
        idx = (np.arange(first, max(first, min(stop, self.count))) % self.capacity).astype(np.int64)
        out = {"t": self.t[idx]}
        for k in signals or list(SIGNALS):
            out[k] = self.data[k][idx]
        return first, out

    def plot(self, path=None, *, label: str = "run", title: str = ""):
        """The paper-style figure (path, error, UDE errors) of the first scenario; written to
        ``path`` when given, else returned as a matplotlib Figure (for a notebook)."""
        from sim_core.plots import plot_runs

        return plot_runs({label: self.to_npz_dict()}, path, title=title)

    def to_npz_dict(self) -> dict[str, np.ndarray]:
        """The traces.npz layout: t (N,), x (N, 18) ... or (B, N, ...) with a batch > 1."""
        a = self.arrays()
        out = {"t": a.pop("t")}
        for k, v in a.items():
            v = np.moveaxis(v, 1, 0)  # (B, N, ...)
            out[k] = v[0] if self.batch == 1 else v
        return out
