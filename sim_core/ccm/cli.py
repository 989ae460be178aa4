"""``train`` and ``certify`` subcommands, for ``slungsim`` (``add_parsers``) or standalone
(``python -m sim_core.ccm.cli``). Handlers return an exit code and raise ``UsageError`` or
``Failure`` (sim_core.cli_base) for bad input: one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
import types
import typing
from pathlib import Path
from typing import Any

from sim_core.ccm.device import DEVICES
from sim_core.cli_base import (
    Failure, Parser, UsageError, add_json_arg, add_quiet_arg, bounded, deprecated_alias, json_line, print_result, run,
)

# TrainConfig fields whose flag is spelled as certify's option of the same meaning
# (certify --lambda / --samples / --horizon); the old spellings stay as hidden aliases
_TRAIN_FLAGS = {"lam": "--lambda", "certify_lam": "--certify-lambda", "certify_horizon_s": "--certify-horizon"}


def _flag(name: str) -> str:
    return _TRAIN_FLAGS.get(name, "--" + name.replace("_", "-"))


def _field_arg(field) -> dict[str, Any]:
    """argparse keywords for a TrainConfig field: a metavar by type, choices for a Literal and
    --x/--no-x for a bool. Values stay strings; pydantic converts and validates them."""
    ann = field.annotation
    args = [a for a in typing.get_args(ann) if a is not type(None)]
    if typing.get_origin(ann) in (typing.Union, types.UnionType) and len(args) == 1:
        ann = args[0]
    if ann is bool:
        return {"action": argparse.BooleanOptionalAction}
    if typing.get_origin(ann) is typing.Literal:
        return {"choices": typing.get_args(ann)}
    return {"metavar": {int: "N", float: "X"}.get(ann, "TEXT")}


def _shown(value) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    return "not set" if value is None else str(value)


def add_parsers(subparsers: Any) -> None:
    """Register ``train`` and ``certify`` on an argparse subparsers object."""
    from sim_core.ccm.train import TrainConfig
    from sim_core.cli_base import add_models_dir_arg

    tp = subparsers.add_parser(
        "train",
        help="train an N-CCM checkpoint",
        description="Train the metric and controller; flags override the config document (YAML or JSON).",
    )
    tp.add_argument("--config", metavar="FILE", help="training config: a YAML or JSON mapping of the fields below (default: the defaults shown)")
    tp.add_argument("--out", required=True, metavar="DIR/NAME.pt", help="checkpoint to write, card beside it (DIR is created)")
    tp.add_argument("--resume", action="store_true", help="continue from <out stem>.resume.pt")
    add_json_arg(tp)
    add_quiet_arg(tp)
    group = tp.add_argument_group("config fields (override the file)")
    for name, field in TrainConfig.model_fields.items():
        # argparse %-formats help strings, so a literal "%" in a description must be doubled.
        text = f"{field.description or name.replace('_', ' ')} (default: {_shown(field.default)})".replace("%", "%%")
        if name == "device":
            group.add_argument("--device", dest="cfg_device", choices=DEVICES, default=None, help=f"{text}; the config file may name cuda:N")
            continue
        group.add_argument(_flag(name), dest=f"cfg_{name}", default=None, help=text, **_field_arg(field))
        if name in _TRAIN_FLAGS:
            deprecated_alias(group, "--" + name.replace("_", "-"), _flag(name), dest=f"cfg_{name}", default=None)
    tp.set_defaults(func=cmd_train)

    cp = subparsers.add_parser(
        "certify",
        help="check the contraction conditions of a checkpoint on held-out samples",
        description="Certify a checkpoint (ours or the authors') on fresh samples.",
    )
    cp.add_argument("checkpoint", metavar="CHECKPOINT", help="a checkpoint file, or a name in the models folder")
    add_models_dir_arg(cp)
    cp.add_argument("--samples", type=bounded(1, 4_194_304, int), default=32768, metavar="N", help="samples per set")
    cp.add_argument("--lambda", dest="lam", type=bounded(0.0, 10.0), default=0.5, metavar="X", help="contraction rate")
    cp.add_argument("--f-b", type=bounded(1e-6, 50.0), default=None, metavar="X", help="control bound [N] (default: the checkpoint's)")
    cp.add_argument("--a", type=bounded(1e-6, 10.0), default=None, metavar="X", help="saturation factor (default: the checkpoint's)")
    cp.add_argument("--seed", type=bounded(0, 2**31 - 1, int), default=0, metavar="N", help="seed of the certification stream")
    cp.add_argument("--envelope", action=argparse.BooleanOptionalAction, default=True, help="also certify the reference-trajectory envelope")
    cp.add_argument("--horizon", type=bounded(1e-3, 1000.0), default=63.0, metavar="S", help="span of the references [s]")
    cp.add_argument(
        "--confidence", type=bounded(1e-9, 1 - 1e-12), default=0.999, metavar="X",
        help="confidence of the Clopper-Pearson bound on the violation probability",
    )
    cp.add_argument("--device", choices=DEVICES, default="cpu", help="where the conditions are evaluated")
    cp.add_argument(
        "--exact", action="store_true", help="evaluate every sample in float64 (slow) instead of screening in float32"
    )
    cp.add_argument("--plot", metavar="F.png", help="also draw a histogram of the largest eigenvalues")
    cp.add_argument("--out", metavar="report.json", help="also write the report to this file (default: stdout only)")
    add_json_arg(cp)
    add_quiet_arg(cp)
    cp.set_defaults(func=cmd_certify)


def cmd_train(args: argparse.Namespace) -> int:
    from sim_core.ccm.device import DeviceError, select_device
    from sim_core.ccm.train import TrainError, load_config, train

    overrides = {k[4:]: v for k, v in vars(args).items() if k.startswith("cfg_") and v is not None}
    try:
        cfg = load_config(args.config, overrides)
        select_device(cfg.device)  # before any work: a missing GPU is a usage error, up front
    except (ValueError, DeviceError) as e:
        raise UsageError(str(e)) from None
    try:
        card = train(cfg, args.out, resume=args.resume, progress=not args.quiet)
    except KeyboardInterrupt:
        raise KeyboardInterrupt("interrupted; resume with --resume") from None
    except (TrainError, ValueError, OSError) as e:
        raise Failure(str(e)) from None
    c = card.get("certification", {}).get("training_distribution")
    result = {"checkpoint": card["checkpoint"], "selected_epoch": card["selected_epoch"], "train_wall_s": round(card["train_wall_s"], 1)}
    if c:
        result.update(p1=c["p1"], p1_lam0=c["p1_lam0"], p2=c["p2"], lam=c["lam"])
    if args.json:
        print_result(result)
        return 0
    line = f"wrote {card['checkpoint']} (epoch {card['selected_epoch']}, {card['train_wall_s']:.0f} s)"
    if c:
        line += f"; held-out p1 {c['p1']:.4f} (lam {c['lam']}), p1 at 0 {c['p1_lam0']:.4f}, p2 {c['p2']:.4f}"
    print(line)
    return 0


def _format(report: dict[str, Any]) -> str:
    s = report["settings"]
    lines = [f"{s['arch']} checkpoint, f_b = {s['f_b']}, a = {s['a']}, lambda = {s['lam']}, seed {s['seed']}"]
    for name in ("training_distribution", "envelope"):
        r = report.get(name)
        if r is None:
            continue
        q = r["max_eig_quantiles"] or {}
        lines.append(
            f"{name:>22}: n {r['n']}  p1 {r['p1']:.4f}  p1(lam=0) {r['p1_lam0']:.4f}  p2 {r['p2']:.4f}"
            f"  C2 {r['c2_residual']:.3g} (max {r['c2_max_abs']:.3g})"
        )
        if "k" in r:
            conf = s.get("confidence", 0.999)
            lines.append(
                f"{'':>22}  violations k {r['k']} of {r['n']} (lam=0: {r['k_lam0']});"
                f" P(violation) <= {r['cp_upper']:.3g} (lam=0: {r['cp_upper_lam0']:.3g}) at {conf:.4g} confidence"
            )
        if q:
            q0 = r["max_eig_quantiles_lam0"]
            lines.append(
                f"{'':>22}  largest eigenvalue: 5% {q['0.05']:+.3g}  median {q['0.5']:+.3g}"
                f"  95% {q['0.95']:+.3g}  99% {q['0.99']:+.3g}  (median at lam=0 {q0['0.5']:+.3g})"
            )
        else:
            lines.append(f"{'':>22}  non-finite eigenvalues")
    return "\n".join(lines)


def cmd_certify(args: argparse.Namespace) -> int:
    from sim_core.assets import checkpoint_path, models_dir
    from sim_core.ccm import certify as cert
    from sim_core.ccm.checkpoint import load_checkpoint
    from sim_core.ccm.device import DeviceError, select_device

    try:
        device = select_device(args.device)
        path = checkpoint_path(args.checkpoint, models_dir(args.models_dir))
    except (DeviceError, FileNotFoundError, NotADirectoryError) as e:
        raise UsageError(str(e)) from None
    model, info = load_checkpoint(path, f_b=args.f_b, a=args.a)
    report = cert.certify(
        model,
        samples=args.samples,
        lam=args.lam,
        seed=args.seed,
        envelope=args.envelope,
        horizon_s=args.horizon,
        confidence=args.confidence,
        exact=args.exact,
        device=device,
        progress=not args.quiet,
    )
    if args.plot:
        cert.plot_histogram(report, args.plot)
    out = cert.public(report)
    out["checkpoint"] = {k: v for k, v in info.items() if k != "card"}
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json_line(out) + "\n")
    if args.json:
        print_result(out)
    else:
        print(_format(out))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = Parser(prog="slungsim", description="N-CCM training and certification")
    add_parsers(parser.add_subparsers(dest="command", required=True, parser_class=Parser))
    return run(parser, argv)


if __name__ == "__main__":
    sys.exit(main())
