"""``slungsim campaign FILE --out DIR``: fly a Monte-Carlo campaign and write its results."""

from __future__ import annotations

import sys


def add_parser(sub) -> None:
    from sim_core.cli_base import add_models_dir_arg
    from sim_core.cli_base import EXIT_LEFT_DOMAIN, add_compile_arg, add_json_arg, add_quiet_arg
    from sim_core.cli_base import bounded as _bounded

    cp = sub.add_parser(
        "campaign",
        help="Monte-Carlo campaign: N seeded scenarios per arm against the error bound",
        description=(
            "Fly the campaign document FILE (JSON or YAML): every scenario once per arm on the same"
            " draws, and write table.parquet, bands.parquet, summary.json and figure.png to --out."
            f" Exits {EXIT_LEFT_DOMAIN} if any flight left the model's domain."
        ),
    )
    cp.add_argument("file", metavar="FILE", help="campaign document (.json, .yaml, .yml)")
    cp.add_argument("--out", required=True, metavar="DIR", help="folder for the results (created)")
    cp.add_argument("--engine", choices=("local", "ray"), default="local", help="local: batched in this process; ray: shards as Ray tasks")
    cp.add_argument("--address", metavar="ADDR", help="Ray cluster: 'auto', 'ray://host:port' or 'host:port' (default: a local Ray instance)")
    cp.add_argument("--workers", type=_bounded(1, 4096, int), metavar="N", help="CPUs of the local Ray instance (default: all)")
    cp.add_argument("--shard", type=_bounded(1, 65536, int), default=256, metavar="N", help="scenarios per batched loop")
    cp.add_argument("--threads", type=_bounded(1, 256, int), default=1, metavar="N", help="torch threads of the local engine")
    add_compile_arg(
        cp, default=False,
        help="torch.compile the batched step: about twice the eager speed after a build of a minute or more per shard size and worker; rows then match other --compile runs of the same shard sizes",
    )
    add_models_dir_arg(cp)
    add_json_arg(cp)
    add_quiet_arg(cp)
    cp.set_defaults(func=cmd_campaign, batch=1)


def cmd_campaign(args) -> int:
    import torch

    from sim_core.campaign import run_campaign
    from sim_core.campaign.spec import CampaignError, load
    from sim_core.cli_base import EXIT_LEFT_DOMAIN, UsageError, print_result

    if args.address and args.engine != "ray":
        raise UsageError("--address applies to --engine ray")
    try:
        c = load(args.file, models_dir=args.models_dir)
    except CampaignError as e:
        raise UsageError(str(e)) from None
    torch.set_num_threads(args.threads)
    res = run_campaign(
        c, args.out, engine_name=args.engine, shard=args.shard, address=args.address, workers=args.workers,
        models_dir=args.models_dir, progress=not args.quiet, compile=args.compile,
    )
    s = res["summary"]
    line = {name: {k: a[k] for k in ("scenarios", "left_domain", "inside_bound_fraction", "settled_fraction")} for name, a in s["arms"].items()}
    print_result({"out": str(args.out), "wall_s": s["wall_s"], "arms": line})
    left = sum(a["left_domain"] for a in s["arms"].values())
    if left:
        print(f"warning: {left} flight(s) left the model's domain; see the table's reason column", file=sys.stderr)
        return EXIT_LEFT_DOMAIN
    return 0
