"""``RemoteRunner``: the ``Runner`` interface of a runner that steps in the sim process
(``server.sim.host``). Reads (``latest``, ``traces``, ``with_traces``) are served from the copies
this process keeps of the run and its rings; commands go to the sim process and return once
the run published here shows their effect, as a ``Runner``'s do.

Why a process: a sim thread shares the GIL with request handling, the scene and JSON encoding,
and on two cores under 50 polling clients it missed 1.8 % of its 10 ms deadlines where the same
compiled loop stepping in a process of its own missed none (docs/benchmarks.md).
"""

from __future__ import annotations

import functools
import itertools
import os
import pickle
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import Future
from multiprocessing.connection import Connection
from typing import Any, Callable, TypeVar

import numpy as np

from sim_core.traces import Traces

from server.contract import COMMAND_TIMEOUT_S, COMMANDS, Command, HostSetup, LoopNotRunning, Published, Run
from server.rings import apply_part, copy_rows, scenario0

T = TypeVar("T")

START_TIMEOUT_S = 300.0  # a cold compiled build takes ~35 s; a loaded machine, more
STOP_TIMEOUT_S = 10.0


class RemoteRunner:
    """A ``Runner`` in the sim process, built there from ``setup``; ``start`` spawns it."""

    def __init__(self, setup: HostSetup) -> None:
        self.setup = setup
        self._latest: Published | None = None
        self._seen = threading.Condition()
        self._trace_lock = threading.Lock()
        self._rings: dict[str, tuple[int, Traces] | None] = {"main": None, "twin": None}
        self._pending: dict[int, Future] = {}
        self._ids = itertools.count(1)
        self._send_lock = threading.Lock()
        self._proc: subprocess.Popen | None = None
        self._cmd = self._pub = None
        self._threads: list[threading.Thread] = []
        self._gone: str | None = "the sim process is not started"
        self._error: str | None = None
        for c in COMMANDS.values():  # each command but a read is _rpc under its name, no frame between
            if not c.attribute:
                setattr(self, c.name, functools.partial(self._rpc, c.name, timeout=c.timeout_s))

    # ----- lifecycle -----

    def start(self) -> None:
        """Spawn the sim process and return once it flies; RuntimeError if it cannot."""
        cmd_ours, cmd_theirs = socket.socketpair()
        pub_ours, pub_theirs = socket.socketpair()
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}  # the modules we see
        fds = (cmd_theirs.fileno(), pub_theirs.fileno())
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "server.sim.host", *map(str, fds), self.setup.model_dump_json()],
            pass_fds=fds, stdin=subprocess.DEVNULL, env=env,
        )
        cmd_theirs.close()
        pub_theirs.close()
        self._cmd, self._pub = Connection(cmd_ours.detach()), Connection(pub_ours.detach())
        self._gone = None
        for target, name in ((self._follow, "slungsim-follow"), (self._replies, "slungsim-replies")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        with self._seen:
            if not self._seen.wait_for(lambda: self._latest is not None or self._gone, START_TIMEOUT_S):
                self._gone = f"the sim process did not start within {START_TIMEOUT_S:g} s"
        if self._latest is None:
            why = self._error or self._gone
            self.stop()
            raise RuntimeError(f"the sim process did not start: {why}")

    def stop(self, timeout: float = STOP_TIMEOUT_S) -> None:
        if self._proc is None:
            return
        if self._proc.poll() is None:
            try:
                with self._send_lock:
                    self._cmd.send_bytes(pickle.dumps("stop"))
                self._proc.wait(timeout)
            except (OSError, subprocess.TimeoutExpired):
                self._proc.kill()
                self._proc.wait(timeout)
        for t in self._threads:
            t.join(timeout)
        self._lost("the sim loop stopped")
        for c in (self._cmd, self._pub):
            c.close()
        self._proc = None

    @property
    def running(self) -> bool:
        return self._gone is None and self._latest is not None and self._latest.status.state != "stopped"

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    # ----- reading -----

    @property
    def latest(self) -> Published:
        return self._latest

    @property
    def trace_capacity(self) -> int:
        return self.setup.trace_capacity

    def traces(self, *, since: float | None, signals: list[str], run: Run = "main") -> dict[str, np.ndarray]:
        """As ``Runner.traces``."""
        return scenario0(self.with_traces(lambda st: st.arrays(since=since, signals=signals), run=run))

    def with_traces(self, fn: Callable[[Traces], T], *, run: Run = "main") -> T:
        """As ``Runner.with_traces``, on this process's copy of the ring."""
        with self._trace_lock:
            ring = self._rings[run]
            if ring is None:
                if run == "twin":
                    raise LookupError("no twin is flying: POST /twin forks one")
                raise LoopNotRunning("the sim process has published no traces")
            return fn(ring[1])

    def call(self, fn, **_):
        raise TypeError("the runner steps in the sim process: call() takes no function across it")

    # ----- commands: each of COMMANDS is a method of this class (below), sent by _rpc -----

    def recording(self):
        """As ``Runner.recording``: the record from the sim process, the rows from the copy."""
        rec, key = self.record()
        deadline = time.monotonic() + COMMAND_TIMEOUT_S
        while True:  # the rows up to the record's step follow it within a publish or two
            with self._trace_lock:
                ring = self._rings["main"]
                ready = ring is not None and ring[0] == key and ring[1].count >= rec.steps
            if ready:
                return rec, copy_rows(ring[1], self._trace_lock, rec.steps)
            if time.monotonic() > deadline or self._gone:
                raise LoopNotRunning("the sim process did not send the run's traces")
            time.sleep(0.005)

    # ----- the two channels -----

    def _rpc(self, name: str, *args, timeout: float = COMMAND_TIMEOUT_S, **kwargs) -> Any:
        if self._gone:
            raise LoopNotRunning(self._gone)
        rid, fut = next(self._ids), Future()
        self._pending[rid] = fut
        try:
            with self._send_lock:
                self._cmd.send_bytes(pickle.dumps((rid, name, args, kwargs)))
            ok, value, version = fut.result(timeout)
        except TimeoutError:
            raise LoopNotRunning(f"the sim loop did not answer within {timeout:g} s") from None
        except (OSError, EOFError):
            raise LoopNotRunning("the sim process is gone") from None
        finally:
            self._pending.pop(rid, None)
        with self._seen:  # the caller's next read sees the change
            self._seen.wait_for(lambda: self._gone or self._latest.version >= version, COMMAND_TIMEOUT_S)
        if not ok:
            raise value
        return value

    def _replies(self) -> None:
        while True:
            try:
                rid, ok, value, version = pickle.loads(self._cmd.recv_bytes())
            except (EOFError, OSError):
                return
            fut = self._pending.get(rid)
            if fut is not None and not fut.done():
                fut.set_result((ok, value, version))

    def _follow(self) -> None:
        while True:
            try:
                msg = pickle.loads(self._pub.recv_bytes())
            except (EOFError, OSError):
                break
            except Exception as e:  # noqa: BLE001 - a message this side cannot read: the run is lost to it
                self._error = f"an unreadable message ({type(e).__name__}: {str(e)[:200]})"
                break
            if msg[0] == "error":
                self._error = msg[1]
                break
            if msg[0] == "stopped":
                break
            _, p, main, twin = msg
            if main is not None:  # None: the last word of a stopped run, its rings as they are
                with self._trace_lock:
                    self._rings["main"] = apply_part(self._rings["main"], main)
                    self._rings["twin"] = None if twin is None else apply_part(self._rings["twin"], twin)
            with self._seen:
                self._latest = p
                self._seen.notify_all()
        self._lost("the sim process is gone" if self._error is None else f"the sim process failed: {self._error}")

    def _lost(self, why: str) -> None:
        with self._seen:
            self._gone = self._gone or why
            if self._latest is not None and self._latest.status.state != "stopped":
                self._latest = _stopped(self._latest)
            self._seen.notify_all()
        for fut in list(self._pending.values()):
            if not fut.done():
                fut.set_exception(LoopNotRunning(why))


def _read(c: Command) -> property:
    """RemoteRunner's property for the attribute command ``c``."""
    return property(lambda self: self._rpc(c.name, timeout=c.timeout_s), doc=f"As ``Runner.{c.name}``, read in the sim process.")


for _c in COMMANDS.values():
    if _c.attribute:  # the others: _rpc bound to their name (RemoteRunner.__init__)
        setattr(RemoteRunner, _c.name, _read(_c))


def _stopped(p: Published) -> Published:
    return Published(**{**p.__dict__, "status": p.status.model_copy(update={"state": "stopped"})})


__all__ = ["RemoteRunner"]
