"""``slungsim sweep FILE``: a Ray Tune search over training settings, ranked by held-out p1."""

from __future__ import annotations

DESCRIPTION = """\
Train one N-CCM checkpoint per trial with the settings the sweep document FILE (JSON or YAML)
draws from its search space, stop poor trials early (ASHA on the validation p1 at
certify_lambda), certify the others on held-out samples and rank them by p1 on the trajectory
envelope. Writes to --out: trials.parquet and trials.csv (one row per trial, in rank order),
best.pt with its model card best.json, summary.json, and Tune's own records under tune/.

engines:
  local  a Ray instance started by this command, with --workers CPUs (default: all)
  ray    a running Ray cluster at --address (default auto: the cluster of this node);
         start one with 'ray start --head', join workers with 'ray start --address=HEAD:6379'
"""

EPILOG = """\
examples:
  slungsim sweep sweeps/default.yaml --out out/sweep
  slungsim sweep sweeps/default.yaml --out out/sweep --workers 2
  slungsim sweep sweeps/default.yaml --out out/sweep --engine ray --address auto --storage SHARED_DIR
  slungsim certify out/sweep/best.pt --seed 1     # the winner on samples it was not ranked on
"""


def add_parser(sub) -> None:
    from sim_core.cli_base import RawDescriptionFormatter, add_json_arg, add_quiet_arg
    from sim_core.cli_base import bounded as _bounded

    sp = sub.add_parser(
        "sweep",
        help="Ray Tune search over training settings, ranked by held-out certified p1",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=RawDescriptionFormatter,
    )
    sp.add_argument("file", metavar="FILE", help="sweep document (.json, .yaml, .yml); see sweeps/default.yaml")
    sp.add_argument("--out", metavar="DIR", help="folder for the results (created; default out/<the document's name>)")
    sp.add_argument("--engine", choices=("local", "ray"), default="local", help="local: a Ray instance started here; ray: a running cluster")
    sp.add_argument("--address", metavar="ADDR", help="with --engine ray: 'auto' (default), 'HOST:PORT' or 'ray://HOST:PORT'")
    sp.add_argument("--workers", type=_bounded(1, 4096, int), metavar="N", help="with --engine local: CPUs of the Ray instance (default: all)")
    sp.add_argument(
        "--storage", metavar="PATH|URI",
        help="where Tune keeps results and checkpoints (default DIR/tune); a cluster of several nodes needs a folder all of them see, or a cloud URI",
    )
    add_json_arg(sp)
    add_quiet_arg(sp, "progress table")
    sp.set_defaults(func=cmd_sweep)


def cmd_sweep(args) -> int:
    from pathlib import Path

    from sim_core.cli_base import Failure, UsageError, print_result
    from sim_core.sweep import ClusterError, SweepError, load, run_sweep
    from sim_core.sweep.cluster import parse_address

    if args.engine == "local" and args.address:
        raise UsageError("--address applies to --engine ray (--engine local starts its own Ray instance)")
    if args.engine == "ray" and args.workers:
        raise UsageError("--workers applies to --engine local (a cluster has the CPUs its nodes gave it)")
    address = (args.address or "auto") if args.engine == "ray" else None
    try:
        if address is not None:
            parse_address(address)
        sweep = load(args.file)
    except (SweepError, ValueError) as e:
        raise UsageError(str(e)) from None
    out = Path(args.out) if args.out else Path("out") / sweep.name
    try:
        res = run_sweep(sweep, out, address=address, workers=args.workers, storage=args.storage, progress=not args.quiet)
    except ClusterError as e:
        raise UsageError(str(e)) from None
    line = {k: res[k] for k in ("trials", "certified", "stopped_early", "errors", "wall_s")}
    line["out"] = str(out)
    line["best"] = res.get("best")
    print_result(line)
    if "best" not in res:
        raise Failure(f"no trial finished, so none was certified; see {out / 'trials.csv'}")
    return 0
