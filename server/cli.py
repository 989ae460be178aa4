"""``serve`` subcommand: ``add_parsers(subparsers)`` registers it (``slungsim.cli`` wires it in)."""

from __future__ import annotations

import argparse

from sim_core.params import PRESET_NAMES
from sim_core.reference import TRAJECTORIES

from server.priority import ENV as PRIORITY_ENV
from server.priority import SIM_PRIORITY, check_priority


def _port(text: str) -> int:
    port = int(text)
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} outside 0..65535")
    return port


def _niceness(text: str) -> int:
    nice = int(text)
    if not 0 <= nice <= 19:
        raise argparse.ArgumentTypeError(f"niceness {nice} outside 0..19")
    return nice


def _sim_priority(text: str) -> int:
    try:
        return check_priority(int(text))
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_parsers(subparsers) -> None:
    p = subparsers.add_parser(
        "serve",
        help="fly the closed loop in real time: viser scene + REST API",
        description=(
            "Fly the closed loop against the wall clock: the sim steps in a process of its own (--no-sim-process:"
            " a thread of the service), the viser scene and the REST API print their URLs, and the figure-8 flies at once."
        ),
    )
    p.add_argument("--host", default="127.0.0.1", metavar="HOST", help="interface to bind (default 127.0.0.1: loopback only, not reachable from other hosts)")
    p.add_argument("--api-port", type=_port, default=8000, metavar="PORT", help="REST API port (0: any free one)")
    p.add_argument("--viser-port", type=_port, default=8080, metavar="PORT", help="viser scene port (0: any free one)")
    p.add_argument(
        "--checkpoint", default=None, metavar="NAME",
        help="file name in the models folder (default ccm_default.pt, else acc2026_authors.pt)",
    )
    p.add_argument(
        "--models-dir",
        metavar="DIR",
        default=None,
        help="folder of checkpoints the service lists and loads (default: $SLUNGSIM_MODELS_DIR, else the shipped models)",
    )
    p.add_argument("--trajectory", default="figure8", choices=TRAJECTORIES, help="reference trajectory flown at start")
    p.add_argument("--preset", default="paper", choices=PRESET_NAMES, help="parameter preset")
    p.add_argument(
        "--compile",
        action=argparse.BooleanOptionalAction,
        default=True,
        help=(
            "torch.compile the step (default): ~0.9 ms a step instead of ~5 ms, so the real-time loop keeps"
            " its deadlines under load; builds 5-40 s at start, and falls back to the eager step with a"
            " warning where it cannot build"
        ),
    )
    p.add_argument(
        "--trace-seconds",
        type=float,
        metavar="S",
        default=600.0,
        help="sim seconds the trace ring keeps (1-3600, default 600: 10 min at 100 Hz); a twin keeps as many",
    )
    p.add_argument(
        "--monitor",
        action=argparse.BooleanOptionalAction,
        default=True,
        help=(
            "evaluate the contraction certificate of the flown steps about 10 times a second (default;"
            " GET /state's monitor, the ccm_max_eig and ccm_energy traces, the scene's certificate chart)"
        ),
    )
    p.add_argument(
        "--monitor-nice",
        type=_niceness,
        default=None,
        metavar="N",
        help=(
            "niceness of the monitor's process above the service's (0-19, default 19: it takes what CPU the"
            " steps and requests leave, and counts the evaluations it skips; 0 on a machine with cores to spare)"
        ),
    )
    p.add_argument(
        "--sim-process",
        action=argparse.BooleanOptionalAction,
        default=True,
        help=(
            "step the loop in a process of its own (default), so that requests and the scene never hold"
            " it up; --no-sim-process steps it in a thread of the service's process"
        ),
    )
    p.add_argument(
        "--sim-priority",
        type=_sim_priority,
        default=None,
        metavar="N",
        help=(
            f"SCHED_FIFO priority of the sim thread (1-99, default {SIM_PRIORITY} or ${PRIORITY_ENV}; 0: normal"
            " scheduling): a preempted step misses its deadline on a loaded machine. Linux grants it to root"
            " or CAP_SYS_NICE; otherwise the loop runs at normal priority and GET /state's scheduling says why"
        ),
    )
    p.set_defaults(func=_serve)


def _serve(args: argparse.Namespace) -> int:
    from server.app import serve  # torch, viser and uvicorn load only for this command

    from sim_core.assets import models_dir

    return serve(
        host=args.host,
        models_dir=models_dir(args.models_dir),
        api_port=args.api_port,
        viser_port=args.viser_port,
        checkpoint=args.checkpoint,
        trajectory=args.trajectory,
        preset=args.preset,
        compile=args.compile,
        trace_seconds=args.trace_seconds,
        monitor=args.monitor,
        sim_process=args.sim_process,
        sim_priority=args.sim_priority,
        **({} if args.monitor_nice is None else {"monitor_nice": args.monitor_nice}),
    )
