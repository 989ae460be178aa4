"""The trace rings as both processes hold them: the sim process's rings, the rows it ships after
each publish (``ring_update``), and the HTTP process's copies that follow them (``apply_part``)."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from sim_core.traces import CERTIFICATE_SIGNALS, Traces

COPY_ROWS = 2_000  # trace rows copied per hold of the ring's lock (about a millisecond)


def copy_rows(store: Traces, lock: threading.Lock, steps: int) -> dict[str, np.ndarray]:
    """Rows 0..steps-1 of a live ring (those it still holds; scenario 0: t (N,), each signal
    (N, *shape)), copied a few at a time under ``lock`` so that its writer never waits long."""
    parts, k = [], 0
    while k < steps:
        with lock:
            first, rows = store.rows(k, min(k + COPY_ROWS, steps))
        parts.append(rows)
        k = first + len(rows["t"]) if len(rows["t"]) else steps
    empty = store.rows(0, 0)[1]
    out = {name: np.concatenate([p[name] for p in parts]) for name in empty} if parts else empty
    return scenario0(out)


def scenario0(a: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Ring arrays (t (N,), each signal (N, B, *shape)) of scenario 0: each (N, *shape)."""
    return {k: v if k == "t" else v[:, 0] for k, v in a.items()}


@dataclass
class Cursor:
    """How far one ring was shipped: rows before ``sent``, and the held rows among them."""

    ring: Traces
    sent: int
    pending: set[int] = field(default_factory=set)


def ring_update(ring: Traces | None, cur: Cursor | None) -> tuple[tuple | None, Cursor | None]:
    """(the message part for ``ring``, its new cursor); under the rings' lock. The part is
    (ring key, capacity, batch, [(first, rows), ...], held rows); the cursor holds the ring, so
    its key (its id) is not reused while the copy follows it."""
    if ring is None:
        return None, None
    if cur is None or cur.ring is not ring:
        cur = Cursor(ring, sent=max(0, ring.count - ring.capacity))
    held = set(ring.held)
    parts = []
    for r in sorted(cur.pending - held):  # their late values came in
        if r >= ring.count - ring.capacity:
            parts.append(ring.rows(r, r + 1, signals=list(ring.late)))
    hi = min(ring.count, cur.sent + COPY_ROWS)
    if hi > cur.sent:
        parts.append(ring.rows(cur.sent, hi, signals=list(ring.data)))
    cur.pending = {r for r in held if r < hi}
    cur.sent = hi
    return (id(ring), ring.capacity, ring.batch, parts, sorted(held)), cur


def apply_part(have: tuple[int, Traces] | None, part: tuple) -> tuple[int, Traces]:
    key, capacity, batch, rows, held = part
    if have is None or have[0] != key:  # another ring there (a reset): a fresh copy
        have = (key, Traces(capacity, batch, late=CERTIFICATE_SIGNALS))
    for first, r in rows:
        have[1].write(first, r)
    have[1].held = held
    return have
