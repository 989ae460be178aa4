"""``slungsim``: headless simulation, benchmarks, training, certification and the live service.

Every failure the user can cause ends in one line on stderr, ``slungsim COMMAND: error: ...``,
and an exit code of the table in docs/cli.md; set SLUNGSIM_DEBUG=1 to see a traceback instead.
"""

from __future__ import annotations

import logging
import os
import sys

from sim_core import cli as sim_cli
from sim_core import cli_base
from sim_core.ccm import cli as ccm_cli


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("slungsim")
    except PackageNotFoundError:  # a source tree on sys.path, not installed
        return "unknown (not installed)"


def build_parser() -> cli_base.Parser:
    """The whole command line: simulate, replay, paper, bench (sim_core), train, certify
    (sim_core.ccm), campaign (sim_core.campaign), sweep (sim_core.sweep), serve (server)."""
    from server import cli as server_cli
    from sim_core.campaign import cli as campaign_cli
    from sim_core.sweep import cli as sweep_cli

    ap = cli_base.Parser(
        prog="slungsim",
        description=__doc__.splitlines()[0].replace("``", ""),
        epilog="exit codes: " + "; ".join(f"{k} {v}" for k, v in cli_base.EXIT_CODES.items()),
    )
    ap.add_argument("--version", action="version", version=f"slungsim {_version()}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=cli_base.Parser)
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
            from server.scene.page import write_flight_html

            write_flight_html(args.html, tr, params.plant_physical(), title=f"slungsim: {title}")

    sp.add_argument(
        "--html",
        metavar="out.html",
        help="also write a self-contained 3D page of the flight with a timeline (opens from a file, offline; scenario 0 of a batch)",
    )
    sp.set_defaults(outputs=(write_html,))


def _prepare(args) -> None:
    import torch

    # inductor logs a warning per graph for every op it runs through its generic fallback
    # (linalg_solve_triangular under the C++ wrapper): a build note, not something to act on
    logging.getLogger("torch._inductor.ir").setLevel(logging.ERROR)
    # one scenario is a few hundred tiny ops: extra threads only add contention
    torch.set_num_threads(1 if getattr(args, "batch", 1) < 64 else max(os.cpu_count() or 1, 1))


def main(argv: list[str] | None = None) -> int:
    return cli_base.run(build_parser(), argv, prepare=_prepare)


if __name__ == "__main__":
    sys.exit(main())
