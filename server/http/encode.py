"""Trace bodies (JSON, CSV) encoded in pieces of ``CHUNK_ROWS`` rows.

A sim thread in the service's process (``serve --no-sim-process``) shares the GIL with request
handling. One encode of a whole ring (60,000 rows) is a single C call that holds the GIL for
tens of milliseconds (hundreds with ``json.dumps``), so the loop misses every deadline in it.
In pieces, the GIL changes hands between two of them (``sys.getswitchinterval`` apart at most),
and the body streams out as it is made.
The bytes are the same as encoding the whole at once. ``TraceBodies`` keeps the text of
finished blocks of a live ring, so that repeated full downloads do not encode it again.
"""

from __future__ import annotations

import json
import threading
import weakref
from typing import Iterator

import numpy as np
import orjson

CHUNK_ROWS = 500  # ~4,000 numbers of the default signals: well under a millisecond per piece
STREAM_BYTES = 256 * 1024  # cached text goes out in pieces this large: each piece is a thread hop


def _json_items(a: np.ndarray) -> bytes:
    """The items of the JSON array of ``a``, without the brackets; NaN and inf as null (JSON has
    no NaN). orjson writes the shortest text that reads back as the same float64, as
    ``json.dumps`` does, ~20x faster; floats go as float64, so a float32 column reads back as
    the value it holds."""
    if a.dtype.kind == "f":
        a = np.ascontiguousarray(a, dtype=np.float64)
    else:
        a = np.ascontiguousarray(a)
    return orjson.dumps(a, option=orjson.OPT_SERIALIZE_NUMPY)[1:-1]


def json_chunks(data: dict[str, np.ndarray], *, rows: int = CHUNK_ROWS) -> Iterator[bytes]:
    """{"t": [...], name: [...], ...} with compact separators, piece by piece."""
    n = len(data["t"])
    yield b"{"
    for j, (name, v) in enumerate(data.items()):
        yield (("," if j else "") + json.dumps(name) + ":[").encode()
        for a in range(0, n, rows):
            yield (b"," if a else b"") + _json_items(v[a : a + rows])
        yield b"]"
    yield b"}"


def csv_header(data: dict[str, np.ndarray], names: list[str]) -> tuple[list[str], np.ndarray]:
    """The column names and the (N, columns) matrix: t, then each signal flattened."""
    n = len(data["t"])
    cols, header = [data["t"][:, None]], ["t"]
    for name in names:
        # the width from the signal's shape, not -1: a window with no rows yet must still reshape
        v = data[name].reshape(n, int(np.prod(data[name].shape[1:], dtype=int)))
        cols.append(v)
        header += [name] if data[name].ndim == 1 else [f"{name}_{i}" for i in range(v.shape[1])]
    return header, np.concatenate(cols, 1)


def csv_chunks(data: dict[str, np.ndarray], names: list[str], *, rows: int = CHUNK_ROWS) -> Iterator[bytes]:
    """A header line, then one line per row of %.10g numbers (``nan`` where a value is NaN)."""
    header, m = csv_header(data, names)
    yield (",".join(header) + "\n").encode()
    line = ",".join(["%.10g"] * m.shape[1])
    for a in range(0, len(m), rows):
        block = m[a : a + rows].tolist()
        yield ("\n".join([line % tuple(r) for r in block]) + "\n").encode()


class TraceBodies:
    """Trace bodies of a live ring, with each whole block of ``rows`` rows encoded once.

    A row of the ring never changes once settled (``Traces.settled``: written, with any late
    signals filled in), until the ring overwrites it, so the text of
    a block of finished rows can be kept and reused by every later download: a full download
    then costs joining cached pieces plus encoding the newest, unfinished block. JSON pieces
    are kept per signal (any request's signal list reuses them), CSV pieces per list of
    signals for the last ``csv_sets`` lists asked for. Pieces of overwritten rows and of a
    replaced ring (a reset) are dropped, so the cache stays the size of the ring's text.
    """

    def __init__(self, *, rows: int = CHUNK_ROWS, csv_sets: int = 4) -> None:
        self.rows, self.csv_sets = rows, csv_sets
        self._cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # Traces -> {key: bytes}
        self._lock = threading.Lock()  # request threads share the cache
        self.hits = self.misses = 0

    def plan(self, store, *, since: float | None, names: list[str], format: str) -> list[tuple]:
        """Run under the ring's lock: which rows the body holds, each block's cached text or a
        copy of its rows (so the body is one consistent view even as the ring moves on)."""
        K, count, cap, settled = self.rows, store.count, store.capacity, store.settled
        first = max(0, count - cap)
        a = first
        if since is not None and count > first:
            t = store.t[np.arange(first, count) % cap]
            a = first + int(np.searchsorted(t, since, side="right"))
        with self._lock:
            cache = self._cache.setdefault(store, {})
            for key in [k for k in cache if k[1] * K < first]:  # overwritten rows
                del cache[key]
            sets = list(dict.fromkeys(k[0] for k in cache if isinstance(k[0], tuple)))
            for old in sets[: max(0, len(sets) - self.csv_sets)]:
                for key in [k for k in cache if k[0] == old]:
                    del cache[key]
            segments = []
            lo = a
            while lo < count:
                hi = min(count, (lo // K + 1) * K)
                # a block with a row still awaiting its late signals is encoded, not kept
                block, whole = lo // K, hi - lo == K and hi <= settled
                pieces = ["t", *names] if format == "json" else [tuple(names)]
                cached = {p: cache.get((p, block)) for p in pieces} if whole else {}
                missing = [p for p in pieces if cached.get(p) is None]
                rows = None
                if missing:
                    idx = np.arange(lo, hi) % cap
                    rows = {"t": store.t[idx]} | {n: store.data[n][idx, 0] for n in names}
                segments.append((store, block, whole, cached, rows, hi - lo))
                lo = hi
        return segments

    def _piece(self, seg: tuple, piece, encode) -> bytes:
        store, block, whole, cached, rows, _ = seg
        text = cached.get(piece)
        if text is None:
            text = encode(rows)
            if whole:
                with self._lock:
                    self._cache.setdefault(store, {})[(piece, block)] = text
                self.misses += 1
        else:
            self.hits += 1
        return text

    def json(self, segments: list[tuple], names: list[str]) -> Iterator[bytes]:
        return _coalesce(self._json(segments, names))

    def csv(self, segments: list[tuple], names: list[str], widths: dict[str, tuple[int, ...]]) -> Iterator[bytes]:
        return _coalesce(self._csv(segments, names, widths))

    def _json(self, segments: list[tuple], names: list[str]) -> Iterator[bytes]:
        yield b"{"
        for j, name in enumerate(["t", *names]):
            yield (("," if j else "") + json.dumps(name) + ":[").encode()
            for i, seg in enumerate(segments):
                text = self._piece(seg, name, lambda r: _json_items(r[name]))
                yield (b"," if i else b"") + text
            yield b"]"
        yield b"}"

    def _csv(self, segments: list[tuple], names: list[str], widths: dict[str, tuple[int, ...]]) -> Iterator[bytes]:
        empty = {"t": np.zeros(0)} | {n: np.zeros((0, *widths[n])) for n in names}
        header, _ = csv_header(empty, names)
        yield (",".join(header) + "\n").encode()
        for seg in segments:
            yield self._piece(seg, tuple(names), lambda r: b"".join(csv_chunks(r, names, rows=len(r["t"]) or 1)).split(b"\n", 1)[1])


def _coalesce(pieces: Iterator[bytes], size: int = STREAM_BYTES) -> Iterator[bytes]:
    """pieces joined into runs of about size bytes (the last one shorter)."""
    buf: list[bytes] = []
    n = 0
    for p in pieces:
        buf.append(p)
        n += len(p)
        if n >= size:
            yield b"".join(buf)
            buf, n = [], 0
    if buf:
        yield b"".join(buf)
