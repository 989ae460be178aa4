"""``simulate``, ``replay``, ``paper`` and ``bench``: the headless subcommands of ``slungsim``.

``add_parsers(subparsers)`` registers them; ``slungsim.cli`` builds the whole command line.
Every failure the user can cause ends in one line on stderr and a non-zero exit.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from sim_core.assets import checkpoint_path, models_dir
from sim_core.cli_base import (
    EXIT_LEFT_DOMAIN, EXIT_MISMATCH, UsageError, add_compile_arg, add_json_arg, add_models_dir_arg, add_quiet_arg, deprecated_alias,
    print_result,
)
from sim_core.cli_base import bounded as _bounded
from sim_core.params import PRESET_NAMES
from sim_core.reference import TRAJECTORIES


def resolve_checkpoint(args) -> Path:
    """The checkpoint file that --checkpoint (a path, or a bare name in the models folder) means."""
    try:
        return checkpoint_path(getattr(args, "checkpoint", None), models_dir(getattr(args, "models_dir", None)))
    except (FileNotFoundError, NotADirectoryError) as e:
        raise UsageError(str(e)) from None


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n or not all(np.isfinite(vals)):
        raise argparse.ArgumentTypeError(f"{what} must be {n} finite comma-separated numbers, got {len(vals)}")
    return vals


def build_params(args):
    """SimParams from the preset plus the command-line overrides."""
    from sim_core.params import NoiseParams, preset

    p = preset(args.preset)
    upd: dict = {"dt": args.dt}
    ude = p.ude.model_copy(update={"enabled": args.ude})
    att = p.attitude.model_copy(update={"enabled": args.attitude})
    dist = p.disturbance
    if args.disturbance is not None:
        dist = dist.model_copy(update={"constant": args.disturbance})
    noise = dist.noise
    if args.no_noise:
        noise = NoiseParams(kind="none")
    elif args.noise_std is not None:
        noise = NoiseParams(kind="gaussian" if args.noise_std > 0 else "none", scale=args.noise_std, off_at=noise.off_at)
    elif args.noise_uniform is not None:
        noise = NoiseParams(kind="uniform" if args.noise_uniform > 0 else "none", scale=args.noise_uniform, off_at=noise.off_at)
    if args.noise_off_at is not None:
        noise = noise.model_copy(update={"off_at": args.noise_off_at})
    upd.update(ude=ude, attitude=att, disturbance=dist.model_copy(update={"noise": noise}))
    if args.network_dtype is not None:
        upd["controller"] = p.controller.model_copy(update={"network_dtype": args.network_dtype})
    if getattr(args, "plant", None):
        upd["plant"] = parse_plant(args.plant)
    return p.model_copy(update=upd)


def parse_plant(items: list[str]):
    """``PlantParams`` from ``--plant`` items ``physical.m_p=1.69``, ``physical.J=0.1,0.1,0.3``."""
    from sim_core.params import with_plant, preset

    tree: dict = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--plant {item!r}: expected KEY=VALUE, e.g. physical.m_p=1.69")
        parts = key.strip().split(".")
        node = tree
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise UsageError(f"--plant {key}: {part} is a value, not a group")
        node[parts[-1]] = _plant_value(text.strip())
    try:
        return with_plant(preset(), tree).plant
    except ValueError as e:
        raise UsageError(f"--plant {str(e).removeprefix('plant.')}") from None


def _plant_value(text: str):
    if "," in text:
        return [v.strip() for v in text.strip("[]()").split(",")]
    return text


def _load_controller(args, params):
    """(the N-CCM's CCMModel or None, the Controller to fly) for --controller and --checkpoint."""
    from sim_core.controllers import CCMController, make_controller, parse_spec

    try:
        kind, arg = parse_spec(args.controller)
    except ValueError as e:
        raise UsageError(f"--controller: {e}") from None
    if kind != "ccm" and args.checkpoint:
        raise UsageError(f"--checkpoint: the {kind} controller has no checkpoint (--controller ccm or ccm:NAME flies one)")
    if kind == "ccm":
        if arg and args.checkpoint:
            raise UsageError("--checkpoint: already named by --controller ccm:NAME; give it once")
        args.checkpoint = arg or args.checkpoint
        model, _ = _load_model(args)
        return model, CCMController(model)
    try:
        return None, make_controller(args.controller, params=params, models_dir=args.models_dir)
    except (ValueError, RuntimeError) as e:
        raise UsageError(f"--controller: {e}") from None


def _load_model(args):
    from sim_core.ccm.checkpoint import load_checkpoint

    return load_checkpoint(resolve_checkpoint(args))


def _load_x0(path: str | None):
    if path is None:
        return None
    import torch

    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise UsageError(f"--x0 {path}: cannot read a .npy array ({str(e).splitlines()[0][:120]})") from None
    if a.shape not in ((18,),) and not (a.ndim == 2 and a.shape[1] == 18):
        raise UsageError(f"--x0 {path}: shape {a.shape}, expected (18,) or (B, 18)")
    return torch.as_tensor(a.astype(np.float64))


def summarize(tr: dict, steps_per_s: float, alive, reasons) -> dict:
    """final, max and RMS payload position error (max over the batch), and speed."""
    e = np.linalg.norm(tr["payload_error"], axis=-1)  # (N,) or (B, N)
    e = e if e.ndim == 2 else e[None]
    return {
        "final_error_m": float(np.nanmax(e[:, -1])),
        "max_error_m": float(np.nanmax(e)),
        "rms_error_m": float(np.nanmax(np.sqrt(np.nanmean(e**2, axis=1)))),
        "steps_per_s": round(steps_per_s, 1),
        "diverged": int((~alive).sum()),
        "reasons": sorted({r for r in reasons if r})[:3],
    }


# what a scenario file decides; with --scenario these options are refused, not ignored
_SCENARIO_OWNS = (
    "trajectory", "dt", "preset", "checkpoint", "seed", "ude", "attitude", "disturbance", "noise_std",
    "noise_uniform", "no_noise", "noise_off_at", "x0", "batch", "reference", "network_dtype", "plant", "controller",
)


def _run_scenario(args):
    from sim_core.assets import scenario_path
    from sim_core.scenario import ScenarioError, load_scenario, run_scenario

    given = [k for k in _SCENARIO_OWNS if getattr(args, k) != args._defaults[k]]
    if given:
        raise UsageError(f"--{given[0].replace('_', '-')}: set by the scenario file; edit {args.scenario} instead")
    try:
        sc = load_scenario(scenario_path(args.scenario))
        if args.record:
            from sim_core.recording import record_scenario

            traces, log, rec = record_scenario(
                sc, duration=args.duration, models_dir=args.models_dir, compile=args.compile, progress=not args.quiet
            )
            Path(args.record).parent.mkdir(parents=True, exist_ok=True)
            Path(args.record).write_text(rec.model_dump_json(indent=1, exclude_defaults=False) + "\n")
        else:
            traces, log = run_scenario(sc, duration=args.duration, models_dir=args.models_dir, compile=args.compile, progress=not args.quiet)
    except (ScenarioError, FileNotFoundError, NotADirectoryError) as e:
        raise UsageError(str(e)) from None
    meta = {**sc.params().model_dump(), "scenario": sc.model_dump(mode="json")}
    meta["events_applied"] = [{"step": e.step, "t": e.t, "what": e.what} for e in log]
    for e in log:
        if not args.quiet and e.what.startswith("pause"):
            print(f"t = {e.t:.2f} s: {e.what}", file=sys.stderr)
    return traces, sc.params(), meta, f"scenario {sc.name or args.scenario}", sc


def _scenario_certificate(tr: dict, sc, folder: str | None) -> dict:
    """The certificate along a scenario's run, each stretch with the checkpoint flown in it; none
    where another controller flies (no contraction certificate applies to it)."""
    from sim_core.ccm.checkpoint import load_checkpoint
    from sim_core.controllers import kind_of
    from sim_core.run import certificate_signals
    from sim_core.scenario import SetController, SwapCheckpoint

    if kind_of(sc.controller) != "ccm" or any(isinstance(e, SetController) for e in sc.events):
        return {}
    params = sc.params()
    swaps = [(round(e.at / params.dt), e.name) for e in sc.events if isinstance(e, SwapCheckpoint)]
    bounds = [(0, sc.checkpoint)] + swaps + [(len(tr["t"]), None)]
    parts = []
    for (start, name), (end, _) in zip(bounds, bounds[1:]):
        if end <= start:
            continue
        model, _ = load_checkpoint(checkpoint_path(name, models_dir(folder)))
        piece = {k: tr[k][start:end] for k in ("t", "x", "x_ref")}
        parts.append(certificate_signals(piece, model, params, trajectory=sc.trajectory, reference=sc.reference))
    return {k: np.concatenate([c[k] for c in parts]) for k in ("ccm_max_eig", "ccm_energy")}


def cmd_simulate(args) -> int:
    from sim_core.run import simulate
    from sim_core.traces import SIGNALS

    t0 = time.perf_counter()
    if args.record and not args.scenario:
        raise UsageError("--record needs --scenario (a recording is a scenario and its commands)")
    if args.scenario:
        traces, params, meta, title, sc = _run_scenario(args)
    else:
        params = build_params(args)
        model, controller = _load_controller(args, params)
        x0 = _load_x0(args.x0)
        t0 = time.perf_counter()
        traces = simulate(
            args.trajectory, duration=63.0 if args.duration is None else args.duration, params=params, controller=controller,
            batch=args.batch, x0=x0, seed=args.seed, reference=args.reference, compile=args.compile, progress=not args.quiet,
        )
        meta, title = {**params.model_dump(), "flown_controller": args.controller}, f"{args.trajectory}, preset {args.preset}, {args.controller}"
    rate = traces.count / (time.perf_counter() - t0)
    tr = traces.to_npz_dict()
    cert = {}
    if args.certificate:
        from sim_core.run import certificate_signals

        if args.scenario:
            cert = _scenario_certificate(tr, sc, args.models_dir)
        elif model is not None:
            cert = certificate_signals(tr, model, params, trajectory=args.trajectory, reference=args.reference)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **tr, **cert, alive=traces.alive.numpy(), meta=json.dumps(meta))
    if args.csv:
        _write_csv(args.csv, tr, SIGNALS)
    if args.plot:
        from sim_core.plots import plot_runs

        label = f"UDE {'on' if params.ude.enabled else 'off'}"
        plot_runs({label: tr}, args.plot, title=title)
    for write in getattr(args, "outputs", ()):  # outputs the layers above add (slungsim: --html)
        write(args, tr, params, title)
    summary = summarize(tr, rate, traces.alive.numpy(), traces.reason)
    print_result(summary)
    return _domain_exit(summary)


def _domain_exit(summary: dict) -> int:
    """EXIT_LEFT_DOMAIN (with the reason on stderr) where a flight of the summary left the domain."""
    if not summary["diverged"]:
        return 0
    print(f"warning: {summary['diverged']} flight(s) left the model's domain: {summary['reasons'][0]}", file=sys.stderr)
    return EXIT_LEFT_DOMAIN


def cmd_replay(args) -> int:
    """Fly a recording again headless and write its traces."""
    from sim_core.recording import load_recording, replay
    from sim_core.scenario import ScenarioError

    try:
        rec = load_recording(args.recording)
        t0 = time.perf_counter()
        traces, log = replay(rec, models_dir=args.models_dir, progress=not args.quiet, compile=args.compile)
    except (ScenarioError, FileNotFoundError, NotADirectoryError) as e:
        raise UsageError(str(e)) from None
    rate = traces.count / (time.perf_counter() - t0)
    tr = traces.to_npz_dict()
    meta = {**rec.scenario.params().model_dump(), "scenario": rec.scenario.model_dump(mode="json"), "replayed": True}
    meta["events_applied"] = [{"step": e.step, "t": e.t, "what": e.what} for e in log]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out, **tr, alive=traces.alive.numpy(), meta=json.dumps(meta))
    summary = summarize(tr, rate, traces.alive.numpy(), traces.reason)
    code = 0
    compare = args.compare or (args.recording if _holds_traces(args.recording) else None)
    if compare:
        try:
            with np.load(compare, allow_pickle=False) as z:
                x0, t0 = z["x"], z["t"] if "t" in z.files else None
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise UsageError(f"--compare {compare}: cannot read its x ({str(e).splitlines()[0][:120]})") from None
        x = _rows_at(tr, x0, t0)
        if x is None:
            raise UsageError(f"--compare {compare}: x has shape {x0.shape}, the replay {tr['x'].shape}, at other times")
        summary["compared_rows"] = len(x0)
        summary["max_abs_dx"] = float(np.nanmax(np.abs(x0 - x))) if x0.size else 0.0
        same = summary["max_abs_dx"] == 0 and np.array_equal(np.isnan(x0), np.isnan(x))
        code = 0 if same else EXIT_MISMATCH
    if rec.code_version != (now := _code_version()):
        print(f"note: recorded with {rec.code_version}, replayed with {now}", file=sys.stderr)
    print_result(summary)
    return code or _domain_exit(summary)


def _holds_traces(path: str) -> bool:
    """A recording npz that carries its run's traces (the live service's download does)."""
    if not path.lower().endswith(".npz"):
        return False
    try:
        with np.load(path, allow_pickle=False) as z:
            return "x" in z.files
    except (OSError, ValueError, TypeError):  # TypeError: an .npy, not an archive
        return False


def _rows_at(tr: dict, x0: np.ndarray, t0: np.ndarray | None) -> np.ndarray | None:
    """The replay's x at the compared run's rows: all of them, or (a live ring keeps only the
    last minutes) the rows at the times t0; None where they do not line up."""
    if x0.shape == tr["x"].shape:
        return tr["x"]
    if t0 is None or t0.shape != x0.shape[:1] or x0.shape[1:] != tr["x"].shape[1:]:
        return None
    at = np.minimum(np.searchsorted(tr["t"], t0), len(tr["t"]) - 1)
    if not len(tr["t"]) or not np.array_equal(tr["t"][at], t0):
        return None
    return tr["x"][at]


def _code_version() -> str:
    from sim_core.recording import code_version

    return code_version()


def _write_csv(path: str, tr: dict, signals: dict) -> None:
    if tr["x"].ndim == 3:
        raise UsageError("--csv writes one scenario; use --batch 1 or read the .npz")
    cols, names = [tr["t"][:, None]], ["t"]
    for k, shape in signals.items():
        v = tr[k].reshape(len(tr["t"]), -1)
        cols.append(v)
        names += [k] if not shape else [f"{k}_{i}" for i in range(v.shape[1])]
    np.savetxt(path, np.concatenate(cols, 1), delimiter=",", header=",".join(names), comments="", fmt="%.9g")


def cmd_paper(args) -> int:
    """The paper's figure-8 experiment, UDE on and off, with a comparison figure."""
    from sim_core.plots import plot_runs
    from sim_core.run import simulate

    model, info = _load_model(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs, summary = {}, {"checkpoint": info["name"], "preset": "paper", "trajectory": "figure8"}
    for on in (True, False):
        t0 = time.perf_counter()
        traces = simulate(
            "figure8", duration=63.0, params="paper", checkpoint=model, ude=on, seed=args.seed, compile=args.compile,
            progress=not args.quiet,
        )
        tr = traces.to_npz_dict()
        label = f"UDE {'on' if on else 'off'}"
        runs[label] = tr
        s = summarize(tr, len(tr["t"]) / (time.perf_counter() - t0), traces.alive.numpy(), traces.reason)
        e = np.linalg.norm(tr["payload_error"], axis=-1)
        late = tr["t"] >= 31.5
        s["rms_error_after_31.5s_m"] = float(np.sqrt(np.mean(e[late] ** 2)))
        s["ude_T_err_final_N"] = float(tr["ude_T_err"][-1])
        summary[label] = s
        np.savez_compressed(out / f"figure8_ude_{'on' if on else 'off'}.npz", **tr)
    plot_runs(runs, out / "figure8_paper.png", title=f"paper preset, figure-8, 63 s, checkpoint {info['name']}")
    (out / "figure8_paper.json").write_text(json.dumps(summary, indent=2))
    print_result(summary)
    left = [s for s in summary.values() if isinstance(s, dict) and s["diverged"]]
    return _domain_exit(left[0]) if left else 0


def cmd_bench(args) -> int:
    from sim_core.bench import run_bench

    res = run_bench(steps=args.steps, batch=args.batch, compile=args.compile, train=args.train)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    if args.json:
        print_result(res)
    else:
        for k, v in res.items():
            print(f"{k:32s} {v}")
    return 0


def _add_sim_args(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--preset", choices=PRESET_NAMES, default="paper", help="parameter preset")
    add_checkpoint_arg(sp)
    add_models_dir_arg(sp)
    sp.add_argument("--seed", type=_bounded(0, 2**31 - 1, int), default=0, metavar="N", help="noise seed")


def add_checkpoint_arg(sp: argparse.ArgumentParser) -> None:
    sp.add_argument(
        "--checkpoint", metavar="PATH|NAME",
        help="checkpoint file (either format) or a name in the models folder (default: ccm_default.pt)",
    )


_COMPILE_FLIGHT = "fly the torch.compile'd step (a build of about half a minute, seconds from inductor's cache) or the eager one"


def add_parsers(sub) -> None:
    """Register ``simulate``, ``replay``, ``paper`` and ``bench`` on an argparse subparsers object."""
    sp = sub.add_parser(
        "simulate",
        help="run the closed loop headless and write traces",
        description="Run the closed loop headless; write traces.npz (and CSV, plot) and print a JSON summary.",
    )
    sp.add_argument("--trajectory", choices=TRAJECTORIES, default="figure8", help="reference trajectory")
    sp.add_argument(
        "--scenario",
        metavar="FILE",
        help="fly a scenario file (.yaml, .yml or .json), or a shipped one by name (e.g. wind_ramp): it sets the run and its events (default: none, the options below set the run)",
    )
    sp.add_argument(
        "--duration", type=_bounded(0.01, 3600.0), default=None, metavar="S",
        help="seconds (default: 63; with --scenario: the scenario's, or shorter)",
    )
    sp.add_argument("--dt", type=_bounded(1e-4, 0.05), default=0.01, metavar="S", help="step [s]")
    _add_sim_args(sp)
    sp.add_argument(
        "--controller", default="ccm", metavar="KIND",
        help=(
            "what flies the drones: ccm (the N-CCM of --checkpoint), ccm:NAME, lqr (hover LQR) or geometric"
            " (Lee et al. 2013); the UDE and the attitude loop work with each"
        ),
    )
    sp.add_argument("--ude", action=argparse.BooleanOptionalAction, default=True, help="UDE compensation")
    sp.add_argument("--attitude", action=argparse.BooleanOptionalAction, default=True, help="attitude loop")
    sp.add_argument(
        "--disturbance", type=lambda s: _floats(s, 12, "--disturbance"), metavar="N,N,...(12)",
        help="constant delta [N] (default: the paper's delta_c)",
    )
    g = sp.add_mutually_exclusive_group()
    g.add_argument("--noise-std", type=_bounded(0.0, 50.0), metavar="S", help="Gaussian noise S*N(0,1) [N] (default: the preset's noise)")
    g.add_argument("--noise-uniform", type=_bounded(0.0, 50.0), metavar="S", help="uniform noise S*U(0,1) [N] (default: the preset's noise)")
    g.add_argument("--no-noise", action="store_true", help="no stochastic disturbance")
    sp.add_argument("--noise-off-at", type=_bounded(0.0, 1e6), metavar="T", help="switch the noise off at T [s] (default: the preset's, 31.5 s for paper)")
    sp.add_argument(
        "--plant",
        action="append",
        metavar="KEY=VALUE",
        help=(
            "the flown plant apart from the model the controller, reference and UDE use, e.g."
            " physical.m_p=1.69, physical.m_q, physical.l, physical.J=0.1,0.1,0.3, drag.rho,"
            " drag.cda_payload, drag.cda_drone (repeatable; default: the model itself)"
        ),
    )
    sp.add_argument("--x0", metavar="FILE.npy", help="initial state (18,) or (B, 18) (default: the reference's start)")
    sp.add_argument("--batch", type=_bounded(1, 65536, int), default=1, metavar="B", help="scenarios run at once")
    sp.add_argument(
        "--reference", choices=("rk4", "flat"), default="rk4",
        help="x* by RK4 of the model under k* (as the authors build it) or the exact flat reference",
    )
    sp.add_argument(
        "--network-dtype",
        choices=("float32", "float64"),
        help="precision of the flown networks (default: the preset's, float32; the rest of the loop is float64)",
    )
    sp.add_argument(
        "--certificate",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="add the contraction certificate along the run to the npz: ccm_max_eig (> 0 where the condition fails) and ccm_energy (a fraction of a millisecond of CPU per recorded state)",
    )
    add_compile_arg(sp, default=False, help=_COMPILE_FLIGHT)
    sp.add_argument("--out", required=True, metavar="traces.npz", help="the traces (folder created)")
    sp.add_argument("--record", metavar="recording.json", help="with --scenario: also write the run's recording (slungsim replay re-runs it)")
    sp.add_argument("--csv", metavar="traces.csv", help="also write the traces as CSV (one scenario)")
    sp.add_argument("--plot", metavar="fig.png", help="also draw the payload error and the UDE errors")
    add_json_arg(sp)
    add_quiet_arg(sp)
    sp.set_defaults(func=cmd_simulate, _defaults={k: sp.get_default(k) for k in _SCENARIO_OWNS})

    rp = sub.add_parser(
        "replay",
        help="fly a recording again, bit for bit",
        description="Fly a recording (slungsim simulate --scenario FILE --record REC, or the npz a live service gives at GET /recording) again headless; write traces.npz and print a JSON summary. Refused unless the models folder holds every checkpoint it flew, by sha256.",
    )
    rp.add_argument("recording", metavar="RECORDING.json|.npz", help="a recording, or the npz of a live run (GET /recording) holding one and its traces")
    add_models_dir_arg(rp)
    rp.add_argument("--out", required=True, metavar="traces.npz", help="the replayed traces (folder created)")
    rp.add_argument(
        "--compare",
        metavar="ORIGINAL.npz",
        help=f"report max |dx| against the original run's traces (exit {EXIT_MISMATCH} unless 0); default: the recording's own traces when it is an npz holding them",
    )
    add_compile_arg(
        rp, default=None,
        help=f"{_COMPILE_FLIGHT}; default: the kind that flew the recording, as bit for bit needs",
    )
    add_json_arg(rp)
    add_quiet_arg(rp)
    rp.set_defaults(func=cmd_replay)

    pp = sub.add_parser(
        "paper",
        help="the paper's figure-8 experiment, UDE on vs off",
        description=(
            "Run the paper's figure-8 experiment (63 s, delta_c + 0.3 U(0,1) noise until 31.5 s) with the UDE on and off;"
            " write both runs' traces, figure8_paper.png and figure8_paper.json to --out."
        ),
    )
    add_checkpoint_arg(pp)
    add_models_dir_arg(pp)
    pp.add_argument("--seed", type=_bounded(0, 2**31 - 1, int), default=0, metavar="N", help="noise seed")
    pp.add_argument("--out", default="out/paper", metavar="DIR", help="folder for the traces, the figure and the summary (created)")
    deprecated_alias(pp, "--out-dir", "--out")
    add_compile_arg(pp, default=False, help=_COMPILE_FLIGHT)
    add_json_arg(pp)
    add_quiet_arg(pp)
    pp.set_defaults(func=cmd_paper)

    bp = sub.add_parser(
        "bench",
        help="closed-loop (and trainer) speed",
        description=(
            "Measure closed-loop speed with the authors' checkpoint: one scenario as the server steps it, a batch of"
            " 1024, the campaign engine and the vectorized Gymnasium environment (sim_core.envs, 1024 environments)."
        ),
    )
    bp.add_argument("--steps", type=_bounded(10, 100000, int), default=2000, metavar="N", help="single-scenario steps timed")
    bp.add_argument("--batch", type=_bounded(1, 65536, int), default=1024, metavar="B", help="scenarios of the batched figure")
    add_compile_arg(bp, default=True, help="torch.compile the step")
    bp.add_argument("--train", action=argparse.BooleanOptionalAction, default=True, help="also time the trainer's step")
    bp.add_argument("--out", metavar="bench.json", help="also write the figures to this file (default: stdout only)")
    add_json_arg(bp)
    bp.set_defaults(func=cmd_bench)
