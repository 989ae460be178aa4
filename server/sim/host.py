"""The sim process: the ``Runner`` stepping in an interpreter of its own, so that no request,
scene update or trace download of the service holds its GIL.

``server.http.client.RemoteRunner`` starts it (``python -m server.sim.host CMD_FD PUB_FD SETUP``) and
speaks to it over two socket pairs:

- cmd: the service's commands, each run by a worker thread here (a slow one, a loop build, does
  not hold up a toggle), answered with the version of the published run that shows its effect;
- pub: after each publish, the run as published and the trace rows appended since, with the
  rows whose late certificate values came in since. The service keeps copies of the rings.

Both ends are this package's own processes: the messages are plain pickles (not multiprocessing's,
which would pass torch tensors as shared-memory handles).
"""

from __future__ import annotations

import pickle
import signal
import sys
import threading
import time
import traceback
from concurrent.futures import ThreadPoolExecutor
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Callable

import torch

from sim_core.closed_loop import ClosedLoop
from sim_core.params import preset as make_preset
from sim_core.traces import Traces
from sim_core.twin import prepare

from server import checkpoints as ckpt
from server.sim.plan import plan
from server.sim.monitor import LiveMonitor
from server.priority import ask_realtime, freeze_startup_objects
from server.contract import COMMANDS, EVALUATOR_NICE, HostSetup
from server.rings import Cursor, ring_update
from server.sim.runner import Runner

PUBLISH_WAIT_S = 0.1  # the sender's longest sleep without a publish (it notices a stop in this time)
# At most one message per SEND_GAP_S, with every step's rows since the last: the pickling here
# and the unpickling in the service cost per message, and the scene draws at 40 Hz. A command's
# answer does not wait for the gap (``_sender``'s now).
SEND_GAP_S = 0.02
RPC_THREADS = 4


def build_runner(
    *, models_dir: Path, checkpoint: str, trajectory: str, preset: str, compile: bool, trace_capacity: int,
    speed: float, warnings: tuple[str, ...] = (), monitor: bool = True, monitor_nice: int = EVALUATOR_NICE,
    priority: int = 0,
) -> Runner:
    """The service's runner, its loop built (a compiled step now, not in a real-time period)."""
    warnings = list(warnings)
    params = make_preset(preset)
    model, info = ckpt.load_named(models_dir, checkpoint)
    loop = _compiled_loop(params, model, trajectory, warnings) if compile else None
    loop = loop or ClosedLoop(params, model, trajectory=trajectory)
    watch = LiveMonitor(model, params, nice=monitor_nice) if monitor else None
    return Runner(
        loop, checkpoint=info, speed=speed, trace_capacity=trace_capacity, warnings=tuple(warnings), monitor=watch,
        priority=priority, planner=plan,
    )


def _compiled_loop(params, model, trajectory: str, warnings: list[str]) -> ClosedLoop | None:
    """A loop whose compiled step is built now, with the step of its attitude variant (the twin's
    one structural choice: a twin with the attitude loop switched then forks without a build, and
    every other variant, a plant or a controller's weights, is the same step's input); None (and
    a warning) if the build fails."""
    try:
        loop = ClosedLoop(params, model, trajectory=trajectory, compile=True)
        loop.build_step()
        prepare(loop, attitude=not params.attitude.enabled).build_step()
        return loop
    except Exception as e:  # noqa: BLE001 - any build failure: fly the eager step instead
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:200]
        warnings.append(f"compiled step unavailable ({type(e).__name__}: {first}); flying the eager step (~5 ms a step)")
        return None


def _sender(runner: Runner, pub: Connection, stop: threading.Event, priority: int, now: threading.Event) -> None:
    """Ships the run to the service after publishes, SEND_GAP_S apart unless ``now`` is set (a
    command was answered: its caller waits for the version that shows its effect)."""
    # as the sim thread: preempted while it pickles, it would hold the GIL the sim thread waits for
    ask_realtime(priority)
    cursors: list[Cursor | None] = [None, None]
    last = 0.0
    while not stop.is_set():
        # woken by a publish, or after a while for the late certificate values of a paused run
        published = runner.changed.wait(PUBLISH_WAIT_S)
        gap = last + SEND_GAP_S - time.perf_counter()
        if published and gap > 0:
            now.wait(gap)
        now.clear()
        runner.changed.clear()
        p = runner.latest  # first: the rings read after it are at least as new

        def grab(main: Traces, twin: Traces | None):
            parts = []
            for k, ring in enumerate((main, twin)):
                part, cursors[k] = ring_update(ring, cursors[k])
                parts.append(part)
            return parts

        main, twin = runner.with_rings(grab)
        if not published and not any(part[3] for part in (main, twin) if part is not None):  # no rows
            continue
        behind = cursors[0].sent < cursors[0].ring.count or (cursors[1] is not None and cursors[1].sent < cursors[1].ring.count)
        try:
            data = pickle.dumps(("pub", p, main, twin))
        except Exception:  # noqa: BLE001 - a sender that dies leaves the service's copy behind for good
            traceback.print_exc()
            print("slungsim sim process: a publish did not pickle; the rings go again whole", file=sys.stderr, flush=True)
            cursors[:] = [None, None]
            runner.changed.set()
            continue
        try:
            pub.send_bytes(data)
        except (OSError, EOFError):
            return  # the service is gone
        last = time.perf_counter()
        if behind:  # more rows than one message takes: the next one goes at once
            now.set()
            runner.changed.set()


# ----- the commands -----


# what a reply carries in place of the runner's own objects: the ring a record's rows are in, by its id
_REPLIES: dict[str, Callable[[Any], Any]] = {"record": lambda out: (out[0], id(out[1]))}


def _answer(
    cmd: Connection, lock: threading.Lock, runner: Runner, req: tuple, now: threading.Event
) -> None:
    """Run the command ``req`` names (a row of COMMANDS) on the runner and send its answer."""
    rid, name, args, kwargs = req
    try:
        c = COMMANDS.get(name)
        if c is None:
            raise AttributeError(f"the sim process has no command {name!r}")
        out = getattr(runner, name) if c.attribute else getattr(runner, name)(*args, **kwargs)
        reply = (rid, True, _REPLIES[name](out) if name in _REPLIES else out)
    except Exception as e:  # noqa: BLE001 - the caller gets it, as in its own thread
        reply = (rid, False, e)
    reply = (*reply, runner.latest.version)
    try:
        data = pickle.dumps(reply)
    except Exception:  # noqa: BLE001 - an error that does not pickle goes as its text
        data = pickle.dumps((rid, False, RuntimeError(f"{type(reply[2]).__name__}: {reply[2]}"), reply[3]))
    now.set()  # the version the caller waits for goes without the sender's gap
    with lock:
        try:
            cmd.send_bytes(data)
        except (OSError, EOFError):
            pass


SWITCH_S = 0.0005  # the GIL back to the sim thread within half a millisecond of its asking


def main(cmd_fd: int, pub_fd: int, setup: HostSetup) -> int:
    torch.set_num_threads(1)
    # A command's checkpoint load or a loop build holds the GIL for its Python: at the default
    # 5 ms interval the sim thread would wait half a period for it.
    sys.setswitchinterval(SWITCH_S)
    cmd, pub = Connection(cmd_fd), Connection(pub_fd)
    try:
        runner = build_runner(**{**setup.model_dump(), "models_dir": Path(setup.models_dir)})
    except Exception as e:  # noqa: BLE001 - the service reports it and does not start
        pub.send_bytes(pickle.dumps(("error", f"{type(e).__name__}: {e}")))
        return 1
    freeze_startup_objects()
    runner.start()
    stop, now = threading.Event(), threading.Event()
    sender = threading.Thread(
        target=_sender, args=(runner, pub, stop, setup.priority, now), name="slungsim-publish", daemon=True
    )
    sender.start()
    lock = threading.Lock()
    with ThreadPoolExecutor(RPC_THREADS, thread_name_prefix="slungsim-command") as pool:
        while True:
            try:
                req = pickle.loads(cmd.recv_bytes())
            except (EOFError, OSError):
                break  # the service is gone
            if req == "stop":
                break
            pool.submit(_answer, cmd, lock, runner, req, now)
    runner.stop()
    runner.changed.set()
    stop.set()
    sender.join(2.0)
    try:  # the last word: the run as it stopped
        pub.send_bytes(pickle.dumps(("pub", runner.latest, None, None)))
        pub.send_bytes(pickle.dumps(("stopped",)))
    except (OSError, EOFError):
        pass
    return 0


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C reaches the whole group: the service stops us
    sys.exit(main(int(sys.argv[1]), int(sys.argv[2]), HostSetup.model_validate_json(sys.argv[3])))
