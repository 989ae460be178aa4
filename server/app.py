"""Wiring of the live service: the viser scene and FastAPI in this process, the runner in the
sim process (``server.http.client``; or in a thread here), and ``serve``.

``Service`` is what ``serve`` runs and what the tests start on free ports (port 0).
"""

from __future__ import annotations

import inspect
import signal
import socket
import sys
import threading
import time
from pathlib import Path

import uvicorn
import viser

from sim_core import assets
from sim_core.cli_base import EXIT_USAGE, error_line
from sim_core.params import preset as make_preset

from server import checkpoints as ckpt
from server import priority
from server.http.app import create_app
from server.campaigns.jobs import Campaigns
from server.contract import EVALUATOR_NICE, TRACE_CAPACITY, HostSetup, Sim
from server.http.client import RemoteRunner
from server.scene.live import Scene

START_TIMEOUT_S = 15.0
GIL_SWITCH_S = 0.0005  # see Service.start


def _bind(host: str, port: int) -> socket.socket:
    """A listening socket; binding it here makes a busy port an error, not a silent move."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # proto given explicitly: asyncio sets TCP_NODELAY on accepted sockets only when proto is TCP
    # (without it, Nagle + delayed ACK add ~40 ms to every response).
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        raise OSError(f"cannot listen on {host}:{port}: {e.strerror}") from None
    sock.listen(128)
    return sock


def _check_free(host: str, port: int) -> None:
    # viser silently moves to the next port when one is taken; refuse instead.
    if port:
        _bind(host, port).close()


class Service:
    """One simulation served over REST (api_port) and viser (viser_port); 0 picks free ports.
    monitor: evaluate the contraction certificate along the run (``server.sim.monitor``), in a
    process at monitor_nice above the service's (19, the lowest priority: the steps come first).
    sim_process: step the loop in a process of its own (``server.http.client``); False: in a thread
    of this one, where ``runner.call`` and the loop itself are at hand (tests). sim_priority: the
    sim thread's SCHED_FIFO priority, 0 for normal scheduling (``server.priority``; None: its
    default, 10 or $SLUNGSIM_SIM_PRIORITY).

    Its campaigns (and the monitor) run in spawned processes, which import the main module
    again: a script that starts a Service does so under ``if __name__ == "__main__":``."""

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        api_port: int = 8000,
        viser_port: int = 8080,
        checkpoint: str | None = None,
        trajectory: str = "figure8",
        preset: str = "paper",
        models_dir: Path | None = None,
        speed: float = 1.0,
        compile: bool = False,
        trace_seconds: float = TRACE_CAPACITY / 100,
        monitor: bool = True,
        monitor_nice: int = EVALUATOR_NICE,
        sim_process: bool = True,
        sim_priority: int | None = None,
    ) -> None:
        models_dir = assets.models_dir() if models_dir is None else models_dir
        self.host, self.models_dir = host, models_dir
        warnings = []
        if checkpoint is None:
            checkpoint, fallback = ckpt.default_name(models_dir)
            if fallback:
                warnings.append(fallback)
        if not 1 <= trace_seconds <= 3600:
            raise ValueError(f"trace_seconds {trace_seconds} outside [1, 3600]")
        setup = HostSetup(
            models_dir=str(models_dir), checkpoint=checkpoint, trajectory=trajectory, preset=preset, compile=compile,
            trace_capacity=int(round(trace_seconds / make_preset(preset).dt)), speed=speed, warnings=tuple(warnings),
            monitor=monitor, monitor_nice=monitor_nice,
            priority=priority.default_priority() if sim_priority is None else priority.check_priority(sim_priority),
        )
        if sim_process:
            ckpt.load_named(models_dir, checkpoint)  # a bad name or file is refused here, before a process starts
            self.runner: Sim = RemoteRunner(setup)
        else:
            from server.sim.host import build_runner  # the sim process's modules, in this one

            self.runner = build_runner(**{**setup.model_dump(), "models_dir": models_dir})
        self.campaigns = Campaigns(models_dir)
        self._api_port, self._viser_port = api_port, viser_port
        self.viser: viser.ViserServer | None = None
        self.scene: Scene | None = None
        self._http: uvicorn.Server | None = None
        self._http_thread: threading.Thread | None = None
        self._sock: socket.socket | None = None

    @property
    def api_url(self) -> str:
        return f"http://{self.host}:{self._sock.getsockname()[1]}"

    @property
    def viser_url(self) -> str:
        return f"http://{self.host}:{self.viser.get_port()}"

    def start(self) -> Service:
        """Fly at once, then open the scene and the API; returns when both accept connections."""
        # The sim thread waits for the GIL each time it takes it back (after a torch kernel, a
        # sleep) while a request thread runs Python; the default 5 ms switch interval is half a
        # 10 ms period. Process-wide, hence here, where the process is the service.
        sys.setswitchinterval(GIL_SWITCH_S)
        self._sock = _bind(self.host, self._api_port)
        try:
            _check_free(self.host, self._viser_port)
            self.runner.start()
            self.viser = viser.ViserServer(host=self.host, port=self._viser_port, label="slungsim", verbose=False)
            self.scene = Scene(self.viser, self.runner, models_dir=self.models_dir, campaigns=self.campaigns)
            self.scene.start()
            app = create_app(self.runner, models_dir=self.models_dir, campaigns=self.campaigns)
            # Access logs would cost the sim thread GIL time under load.
            config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off")
            self._http = uvicorn.Server(config)
            self._http_thread = threading.Thread(
                target=self._http.run, kwargs={"sockets": [self._sock]}, name="slungsim-http", daemon=True
            )
            self._http_thread.start()
            deadline = time.monotonic() + START_TIMEOUT_S
            while not self._http.started:
                if not self._http_thread.is_alive() or time.monotonic() > deadline:
                    raise RuntimeError("the HTTP server did not start")
                time.sleep(0.02)
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> None:
        """Stop the API, the scene, the campaigns and the sim; both ports are free afterwards, and
        no campaign worker or folder is left."""
        if self._http is not None:
            self._http.should_exit = True
            if self._http_thread is not None:
                self._http_thread.join(10.0)
        self.campaigns.close()
        if self.scene is not None:
            self.scene.stop()
        if self.viser is not None:
            self.viser.stop()
        self.runner.stop()
        if self._sock is not None:
            self._sock.close()

    def __enter__(self) -> Service:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def serve(*, compile: bool = True, **options) -> int:
    """Run the service until SIGINT/SIGTERM; exit code 0 on a clean stop, 2 when it cannot start.

    options: ``Service``'s (host, ports, checkpoint, trajectory, preset), its defaults otherwise.
    """
    defaults = {k: v.default for k, v in inspect.signature(Service).parameters.items() if v.default is not v.empty}
    options = {**defaults, **options, "compile": compile}
    host = options["host"]
    stop = threading.Event()

    def on_signal(signum: int, _frame) -> None:
        stop.set()
        signal.signal(signum, signal.SIG_DFL)  # a second Ctrl-C ends it the hard way

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:  # fail fast on a busy port, before a long build (start() binds them for real)
        for key in ("api_port", "viser_port"):
            _check_free(host, options[key])
    except OSError as e:
        print(error_line("slungsim serve", str(e)), file=sys.stderr)
        return EXIT_USAGE
    if compile:
        print(
            "slungsim: building the compiled steps, with the attitude loop on and off (a minute or two the first"
            " time, seconds from the cache; --no-compile flies at once)",
            flush=True,
        )
    try:
        svc = Service(**options)
        svc.start()
    except (OSError, ValueError, LookupError, RuntimeError) as e:  # CheckpointError is a ValueError
        print(error_line("slungsim serve", str(e)), file=sys.stderr)
        return EXIT_USAGE
    priority.freeze_startup_objects()
    deadline = time.monotonic() + 2.0  # the sim thread says how it is scheduled at its first publish
    while svc.runner.latest.status.scheduling.endswith("(not started)") and time.monotonic() < deadline:
        time.sleep(0.02)
    st = svc.runner.latest.status
    print(f"slungsim: flying {st.trajectory} ({st.preset} preset) with {st.checkpoint.name}", flush=True)
    print(f"slungsim: the sim thread is scheduled {st.scheduling}", flush=True)
    for w in st.warnings:
        print(f"slungsim: warning: {w}", flush=True)
    print(f"  scene  {svc.viser_url}", flush=True)
    print(f"  API    {svc.api_url}   (docs {svc.api_url}/docs)", flush=True)
    print("  Ctrl-C stops", flush=True)
    while not stop.wait(0.5):
        pass
    print("slungsim: stopping", flush=True)
    svc.stop()
    return 0
