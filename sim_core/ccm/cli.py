"""``train`` and ``certify`` subcommands, for ``slungsim`` (``add_parsers``) or standalone
(``python -m sim_core.ccm.cli``). Handlers return an exit code; bad input gives one line on
stderr and a non-zero code, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

EXIT_ERROR = 2


def _fail(cmd: str, msg: str) -> int:
    print(f"slungsim {cmd}: error: {' '.join(msg.split())}", file=sys.stderr)
    return EXIT_ERROR


def _unexpected(e: Exception) -> str:
    first = (str(e).strip().splitlines() or [""])[0][:300]
    return f"unexpected {type(e).__name__}: {first}"


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def add_parsers(subparsers: Any) -> None:
    """Register ``train`` and ``certify`` on an argparse subparsers object."""
    from sim_core.ccm.train import TrainConfig

    tp = subparsers.add_parser(
        "train",
        help="train an N-CCM checkpoint",
        description="Train the metric and controller; flags override the JSON config.",
    )
    tp.add_argument("--config", metavar="F.json", help="training config (JSON object of the fields below)")
    tp.add_argument("--out", required=True, metavar="DIR/NAME.pt", help="checkpoint to write, card beside it (DIR is created)")
    tp.add_argument("--resume", action="store_true", help="continue from <out stem>.resume.pt")
    tp.add_argument("--quiet", action="store_true", help="no progress bar")
    group = tp.add_argument_group("config fields (override the file)")
    for name, field in TrainConfig.model_fields.items():
        # Values stay strings here; pydantic converts and validates them with the file's.
        # argparse %-formats help strings, so a literal "%" in a description must be doubled.
        text = f"{field.description or name} (default {field.default})".replace("%", "%%")
        group.add_argument(_flag(name), dest=f"cfg_{name}", metavar="V", default=None, help=text)
    tp.set_defaults(func=cmd_train)

    cp = subparsers.add_parser(
        "certify",
        help="check the contraction conditions of a checkpoint on held-out samples",
        description="Certify a checkpoint (ours or the authors') on fresh samples.",
    )
    cp.add_argument("checkpoint", metavar="CHECKPOINT", help="a checkpoint file, or a name in the models folder")
    cp.add_argument(
        "--models-dir", metavar="DIR", help="folder of checkpoints for bare names (default: $SLUNGSIM_MODELS_DIR, else the shipped models)"
    )
    cp.add_argument("--samples", type=int, default=32768, help="samples per set (default 32768)")
    cp.add_argument("--lambda", dest="lam", type=float, default=0.5, help="contraction rate (default 0.5)")
    cp.add_argument("--f-b", type=float, default=None, help="override the checkpoint's control bound")
    cp.add_argument("--a", type=float, default=None, help="override the saturation factor")
    cp.add_argument("--seed", type=int, default=0, help="seed of the certification stream")
    cp.add_argument("--no-envelope", action="store_true", help="skip the reference-trajectory envelope")
    cp.add_argument("--horizon", type=float, default=63.0, help="span of the references [s] (default 63)")
    cp.add_argument("--json", action="store_true", help="print the report as JSON")
    cp.add_argument("--plot", metavar="F.png", help="histogram of the largest eigenvalues")
    cp.set_defaults(func=cmd_certify)


def cmd_train(args: argparse.Namespace) -> int:
    from sim_core.ccm.train import TrainError, load_config, train

    overrides = {k[4:]: v for k, v in vars(args).items() if k.startswith("cfg_") and v is not None}
    try:
        cfg = load_config(args.config, overrides)
        card = train(cfg, args.out, resume=args.resume, progress=not args.quiet)
    except (ValueError, TrainError, OSError) as e:
        return _fail("train", str(e))
    except KeyboardInterrupt:
        return _fail("train", "interrupted; resume with --resume")
    except Exception as e:  # a bug must still not dump a traceback on the user
        return _fail("train", _unexpected(e))
    c = card.get("certification", {}).get("training_distribution")
    summary = f"wrote {card['checkpoint']} (epoch {card['selected_epoch']}, {card['train_wall_s']:.0f} s)"
    if c:
        summary += f"; held-out p1 {c['p1']:.4f} (lam {c['lam']}), p1 at 0 {c['p1_lam0']:.4f}, p2 {c['p2']:.4f}"
    print(summary)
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
    from sim_core.ccm.checkpoint import CheckpointError, load_checkpoint

    if args.samples < 1:
        return _fail("certify", f"--samples must be positive (got {args.samples})")
    if args.lam < 0:
        return _fail("certify", f"--lambda must be >= 0 (got {args.lam})")
    if args.horizon <= 0:
        return _fail("certify", f"--horizon must be positive (got {args.horizon})")
    try:
        path = checkpoint_path(args.checkpoint, models_dir(args.models_dir))
        model, info = load_checkpoint(path, f_b=args.f_b, a=args.a)
        report = cert.certify(
            model,
            samples=args.samples,
            lam=args.lam,
            seed=args.seed,
            envelope=not args.no_envelope,
            horizon_s=args.horizon,
        )
        if args.plot:
            cert.plot_histogram(report, args.plot)
    except (CheckpointError, ValueError, OSError) as e:
        return _fail("certify", str(e))
    except Exception as e:
        return _fail("certify", _unexpected(e))
    out = cert.public(report)
    out["checkpoint"] = {k: v for k, v in info.items() if k != "card"}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(_format(out))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="slungsim", description="N-CCM training and certification")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parsers(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
