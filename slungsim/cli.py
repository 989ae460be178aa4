"""``slungsim``: headless simulation, benchmarks, training, certification and the live service.

Every failure the user can cause ends in one line on stderr and a non-zero exit; set
SLUNGSIM_DEBUG=1 to see a traceback instead.
"""

from __future__ import annotations

import logging
import os
import sys

from sim_core import cli as sim_cli
from sim_core.ccm import cli as ccm_cli


def build_parser() -> sim_cli._Parser:
    """The whole command line: simulate, paper, bench (sim_core), train, certify (sim_core.ccm),
    campaign (sim_core.campaign), sweep (sim_core.sweep), serve (server)."""
    from server import cli as server_cli
    from sim_core.campaign import cli as campaign_cli
    from sim_core.sweep import cli as sweep_cli

    ap = sim_cli._Parser(prog="slungsim", description=__doc__.splitlines()[0].replace("``", ""))
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=sim_cli._Parser)
    sim_cli.add_parsers(sub)
    _add_html_option(sub.choices["simulate"])
    ccm_cli.add_parsers(sub)
    campaign_cli.add_parser(sub)
    sweep_cli.add_parser(sub)
    server_cli.add_parsers(sub)
    return ap


def _add_html_option(sp) -> None:
    """``simulate --html``: the page is drawn by the server layer, which sim_core may not import;
    sim_core's simulate calls each of ``args.outputs`` with the run's traces."""

    def write_html(args, tr, params, title) -> None:
        if args.html:
            from server.export import write_flight_html

            write_flight_html(args.html, tr, params.plant_physical(), title=f"slungsim: {title}")

    sp.add_argument(
        "--html",
        metavar="out.html",
        help="also write a self-contained 3D page of the flight with a timeline (opens from a file, offline; scenario 0 of a batch)",
    )
    sp.set_defaults(outputs=(write_html,))


def main(argv: list[str] | None = None) -> int:
    debug = bool(os.environ.get("SLUNGSIM_DEBUG"))
    try:
        args = build_parser().parse_args(argv)
        import torch

        # inductor logs a warning per graph for every op it runs through its generic fallback
        # (linalg_solve_triangular under the C++ wrapper): a build note, not something to act on
        logging.getLogger("torch._inductor.ir").setLevel(logging.ERROR)
        # one scenario is a few hundred tiny ops: extra threads only add contention
        torch.set_num_threads(1 if getattr(args, "batch", 1) < 64 else max(os.cpu_count() or 1, 1))
        return int(args.func(args) or 0)
    except sim_cli.UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - the CLI's promise is one line, never a traceback
        if debug:
            raise
        from sim_core.ccm.checkpoint import CheckpointError

        kind = "" if isinstance(e, (CheckpointError, ValueError, OSError)) else f"{type(e).__name__}: "
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"error: {kind}{msg}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
