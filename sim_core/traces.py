"""Trace recording: a fixed-size store of per-step records, used for headless runs and, as a
ring, by the live service.

Signals (per scenario, per step) and their trailing shapes are listed once in ``SIGNALS``.
A ring may carry late signals too (``CERTIFICATE_SIGNALS`` in the live service): NaN when a row
is appended, filled in afterwards for the rows that get them (``hold`` / ``fill``).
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
# the live contraction certificate: filled in by the service's monitor, a few steps late
CERTIFICATE_SIGNALS: dict[str, tuple[int, ...]] = {"ccm_max_eig": (), "ccm_energy": ()}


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
    """Time series of a run of B scenarios, up to ``capacity`` steps (oldest dropped past it).

    late: signals name -> trailing shape that ``append`` leaves NaN and ``fill`` writes later.
    """

    def __init__(self, capacity: int, batch: int, *, late: dict[str, tuple[int, ...]] | None = None) -> None:
        self.capacity, self.batch = capacity, batch
        # empty, not NaN-filled: no row past ``count`` is ever read, so the pages are touched as the
        # rows come (a live service's 600 s ring is ~70 MB; filling it at once held the GIL for
        # tens of ms at every reset and twin fork, and kept every new ring's pages resident)
        self.t = np.empty(capacity)
        self.late = dict(late or {})
        self.data = {k: np.empty((capacity, batch, *s)) for k, s in {**SIGNALS, **self.late}.items()}
        self.count = 0  # total appended
        self._held: set[int] = set()  # rows whose late signals are still to come
        self.alive: torch.Tensor | None = None
        self.reason: list[str | None] = []

    def append(self, rec) -> None:
        j = self.count % self.capacity
        self.t[j] = rec.t
        for k, v in record_row(rec).items():
            self.data[k][j] = v.detach().cpu().numpy()
        for k in self.late:  # a reused slot must not show an old row's values
            self.data[k][j] = np.nan
        self.count += 1

    def hold(self) -> int:
        """Mark the newest row as awaiting its late signals; returns its index (for ``fill``)."""
        row = self.count - 1
        self._held.add(row)
        return row

    def fill(self, row: int, values: dict[str, np.ndarray]) -> None:
        """Write late signals (each (B, *shape)) into a held row, unless the ring overwrote it
        meanwhile, and release it; an empty dict releases it with its NaNs."""
        if row >= self.count - self.capacity:
            for k, v in values.items():
                self.data[k][row % self.capacity] = v
        self._held.discard(row)

    def write(self, first: int, rows: dict[str, np.ndarray]) -> None:
        """Make this ring a copy of another one's: write ``rows`` (t (N,), signals (N, B, *shape),
        as ``rows`` gives them) at indices first..first+N-1. Rows already written may be written
        again (a late fill); ``held`` is set apart."""
        n = len(rows["t"])
        if first > self.count:  # rows never sent read as NaN, as an appended ring's unfilled late signals do
            gap = (np.arange(self.count, first) % self.capacity).astype(np.int64)
            self.t[gap] = np.nan
            for v in self.data.values():
                v[gap] = np.nan
        idx = (np.arange(first, first + n) % self.capacity).astype(np.int64)
        self.t[idx] = rows["t"]
        for k, v in rows.items():
            if k != "t":
                self.data[k][idx] = v
        self.count = max(self.count, first + n)

    @property
    def held(self) -> tuple[int, ...]:
        """The rows whose late signals are still to come (a copy of a ring sets its source's)."""
        return tuple(sorted(self._held))

    @held.setter
    def held(self, rows) -> None:
        self._held = set(rows)

    @property
    def settled(self) -> int:
        """Rows before this index never change again (until overwritten): none is held."""
        return min(self._held, default=self.count)

    def _order(self) -> np.ndarray:
        n = min(self.count, self.capacity)
        start = self.count - n
        return (np.arange(start, self.count) % self.capacity).astype(np.int64)

    def arrays(self, *, since: float | None = None, signals: list[str] | None = None) -> dict[str, np.ndarray]:
        """Time-ordered arrays: t (N,) and each signal (N, B, *shape); t > since when given.
        signals: default every one, late ones included."""
        idx = self._order()
        if since is not None:
            idx = idx[self.t[idx] > since]
        out = {"t": self.t[idx]}
        for k in signals or list(self.data):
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
