"""Trainer: learns the dual metric W(x) and the controller jointly with the C3M losses.

One dataset of (x, x*, k*) is drawn from the ``train`` stream and its model terms (f, G and
their Jacobians) are computed once; every step then needs only the networks and their analytic
input-Jacobians. After every epoch the full training state goes to ``<out>.resume.pt``; the
model and its card are written to ``out`` only when the run completes, so a failed or
interrupted run never leaves a model behind. The returned model is the epoch with the best
validation p1 (``validate`` stream); the card's certification uses the ``certify`` stream.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any, Callable, Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator
from tqdm import tqdm

from sim_core.ccm import certify as cert
from sim_core.ccm.checkpoint import CheckpointError, load_plain, save_checkpoint
from sim_core.ccm.data import UREF_HALF, Samples, generator, sample_envelope, sample_training
from sim_core.ccm.device import DeviceError, select_device
from sim_core.ccm.hard import HardPool
from sim_core.ccm.losses import batch_loss, conditions, model_loss, screen
from sim_core.ccm.model import ARCHS, HIDDEN, MAX_METRIC_HIDDEN, CCMModel, build_model
from sim_core.params import PhysicalParams

STATE_FORMAT = "slungsim-ccm-train-state"
MAX_STATE_BYTES = 256 * 1024 * 1024
DATA_CHUNK = 32768


class TrainError(RuntimeError):
    """Training stopped; the message says at which epoch and why."""


class TrainConfig(BaseModel):
    """Everything a training run depends on (a JSON file, overridden by CLI flags)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    arch: Literal[ARCHS] = Field("c3m-structured", description="metric architecture")
    metric_hidden: int = Field(HIDDEN, ge=1, le=MAX_METRIC_HIDDEN, description="hidden units of the metric networks (the controller's stay 128)")
    n_train: int = Field(1179648, ge=1, le=4_194_304, description="training samples")
    n_val: int = Field(8192, ge=1, le=1_048_576, description="validation samples (model selection)")
    batch: int = Field(1024, ge=1, le=65536)
    epochs: int = Field(4, ge=1, le=10000)
    lr: float = Field(2e-3, gt=0, le=1.0, description="initial learning rate (Adam)")
    lr_final: float = Field(5e-5, ge=0, le=1.0, description="learning rate at the last step (cosine decay)")
    warmup_steps: int = Field(100, ge=0, le=1_000_000, description="linear warm-up steps")
    grad_clip: float = Field(10.0, gt=0, le=1e6, description="max gradient norm")
    small_error_fraction: float = Field(
        0.25, ge=0, le=1, description="share of the training-distribution samples with the error box scaled by U(0, 1) (0: the authors' distribution)"
    )
    envelope_fraction: float = Field(
        0.3, ge=0, le=1, description="share of the training and validation samples drawn around the three references over certify_horizon_s (the envelope certify checks)"
    )
    uref_half: float = Field(
        3.0, gt=0, le=10, description="half-width [N] of the training set's k* box about hover (validation and certify draw 3.0)"
    )
    lam: float = Field(0.5, ge=0, le=10, description="contraction rate lambda")
    margin: float = Field(0.2, ge=0, le=10, description="hinge margin on the normalised eigenvalues [1/s]")
    w_lb: float = Field(0.1, gt=0, le=10)
    w_ub: float = Field(10.0, gt=0, le=1e3)
    c2_weight: float = Field(1.0, ge=0, le=1e6, description="weight of the C2 residual (unstructured arch)")
    f_b: float = Field(3.0, gt=0, le=50, description="control bound [N]")
    a: float = Field(0.3, gt=0, le=10, description="saturation factor")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    device: str = Field("cpu", pattern=r"^(cpu|cuda(:\d+)?)$")
    dtype: Literal["float32", "float64"] = Field("float32", description="training precision (certification is float64)")
    # Two threads run a batch-1024 step at half the cost per sample of one thread at batch 256
    # (docs/benchmarks.md); on a 2-core machine under other load, one may be the better choice.
    threads: int | None = Field(2, ge=1, le=256, description="torch intra-op threads (null: torch's default)")
    compile: bool = Field(True, description="torch.compile the loss (a ~50 s build cold, seconds from the cache; eager if the build fails)")
    hard_steps: int = Field(
        1, ge=0, le=64, description="extra steps after each step, each on hard_batch samples of the pool of hinge-active ones the steps' screens found (0: off)"
    )
    hard_batch: int = Field(256, ge=1, le=65536, description="samples per hard step")
    hard_pool: int = Field(65536, ge=1, le=4_194_304, description="the pool keeps this many most recently found active samples")
    certify_samples: int = Field(32768, ge=0, le=1_048_576, description="held-out samples in the card (0: skip)")
    certify_horizon_s: float = Field(63.0, gt=0, le=1000, description="span of the references certified")
    certify_lam: float | None = Field(
        None, ge=0, le=10, description="contraction rate of the card's certification and of the validation p1_certify (null: lam)"
    )

    @model_validator(mode="after")
    def _check(self) -> "TrainConfig":
        if self.w_lb >= self.w_ub:
            raise ValueError(f"w_lb ({self.w_lb}) must be below w_ub ({self.w_ub})")
        if self.lr_final > self.lr:
            raise ValueError(f"lr_final ({self.lr_final}) must not exceed lr ({self.lr})")
        return self


def load_config(path: str | os.PathLike | None, overrides: dict[str, Any]) -> TrainConfig:
    """Config from a YAML (.yaml, .yml) or JSON file (optional) with ``overrides`` on top;
    raises ValueError on bad input."""
    base: dict[str, Any] = {}
    if path is not None:
        yaml_syntax = Path(path).suffix.lower() in (".yaml", ".yml")
        try:
            text = Path(path).read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise ValueError(f"{path}: cannot read config ({getattr(e, 'strerror', None) or e})") from None
        if yaml_syntax:
            import yaml

            try:
                base = yaml.safe_load(text)
            except yaml.YAMLError as e:
                mark = getattr(e, "problem_mark", None)
                where = f" at line {mark.line + 1}" if mark is not None else ""
                raise ValueError(f"{path}: not valid YAML ({getattr(e, 'problem', None) or type(e).__name__}{where})") from None
        else:
            try:
                base = json.loads(text)
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
        if not isinstance(base, dict):
            raise ValueError(f"{path}: the config must be a {'YAML mapping' if yaml_syntax else 'JSON object'} of fields")
    try:
        return TrainConfig(**{**base, **overrides})
    except Exception as e:  # pydantic.ValidationError, flattened to one line
        errs = getattr(e, "errors", None)
        if callable(errs):
            msg = "; ".join(f"{'.'.join(map(str, x['loc'])) or 'config'}: {x['msg']}" for x in errs())
        else:
            msg = str(e)
        raise ValueError(f"bad training config: {msg}") from None


def code_version() -> str:
    """``git describe`` of the source tree, or 'unknown'."""
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--tags"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def make_optimizer(model: torch.nn.Module, lr: float) -> torch.optim.Optimizer:
    """Adam, with the fused kernel (one call for all parameters) where the device has one."""
    return torch.optim.Adam(model.parameters(), lr=lr, fused=True)


def lr_at(cfg: TrainConfig, step: int, total: int) -> float:
    """Linear warm-up, then cosine from lr to lr_final over the remaining steps."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    frac = (step - cfg.warmup_steps) / max(1, total - cfg.warmup_steps)
    return cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * min(1.0, frac)))


def state_path(out: str | os.PathLike) -> Path:
    out = Path(out)
    return out.with_name(out.stem + ".resume.pt")


def card_path(out: str | os.PathLike) -> Path:
    return Path(out).with_suffix(".json")


def certify_lam(cfg: TrainConfig) -> float:
    """The contraction rate the card certifies (and the validation's p1_certify is at)."""
    return cfg.lam if cfg.certify_lam is None else cfg.certify_lam


def _validate(model: CCMModel, val: Samples, cfg: TrainConfig) -> dict[str, float]:
    sums: dict[str, float] = {}
    lam_c = certify_lam(cfg)
    with torch.no_grad():
        for i in range(0, len(val), 4096):
            chunk = val.index(slice(i, i + 4096))
            loss, parts = model_loss(model, chunk, lam=cfg.lam, w_ub=cfg.w_ub, margin=cfg.margin, c2_weight=cfg.c2_weight)
            if lam_c == cfg.lam:
                parts["p1_certify"] = parts["p1"]
            else:  # runs that train at one rate and are judged at another compare on this figure
                sc = screen(conditions(model, chunk), lam=lam_c, w_ub=cfg.w_ub, margin=cfg.margin)
                parts["p1_certify"] = sc.p1.double().mean().item()
            for k, v in {"loss": loss.item(), **parts}.items():
                sums[k] = sums.get(k, 0.0) + v * len(chunk)
    return {k: v / len(val) for k, v in sums.items()}


def _build(n: int, stream: str, cfg: TrainConfig, p: PhysicalParams, dtype: torch.dtype, *, progress: bool) -> Samples:
    # Model terms are computed in the training precision, chunk by chunk (bounding the peak
    # memory): in float32 their relative error is about 5e-7 of each term's largest entry, and
    # the build takes a third of the float64 time.
    gen = generator(stream, cfg.seed)
    n_env = int(round(n * cfg.envelope_fraction))
    # Neither network sees k*, so the condition must hold across its box at every (x, x*); a
    # wider training box asks for that margin. Validation stays on the certified box, so model
    # selection and a sweep's early stopping compare runs on one distribution.
    half = cfg.uref_half if stream == "train" else UREF_HALF
    x, x_ref, u_ref = sample_training(n - n_env, gen, p, small_error_fraction=cfg.small_error_fraction, uref_half=half)
    if n_env:
        env = sample_envelope(n_env, gen, p, horizon_s=cfg.certify_horizon_s)
        x, x_ref, u_ref = (torch.cat([a, b]) for a, b in zip((x, x_ref, u_ref), env))
    chunks = tqdm(range(0, n, DATA_CHUNK), desc=f"{stream} set: model Jacobians", unit="chunk", disable=not progress, leave=False)
    parts = [Samples.build(*(v[i : i + DATA_CHUNK].to(dtype) for v in (x, x_ref, u_ref)), p, fast=True) for i in chunks]
    return Samples.cat(parts)


def _build_data(cfg: TrainConfig, p: PhysicalParams, dtype: torch.dtype, *, progress: bool) -> tuple[Samples, Samples]:
    return (
        _build(cfg.n_train, "train", cfg, p, dtype, progress=progress),
        _build(cfg.n_val, "validate", cfg, p, dtype, progress=progress),
    )


def train(
    cfg: TrainConfig,
    out: str | os.PathLike,
    *,
    resume: bool = False,
    progress: bool = True,
    p: PhysicalParams | None = None,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run (or resume) training; writes ``out`` and its JSON card; returns the card.

    on_epoch: called with each epoch's history record once its state is saved (a search
    scheduler reads the validation figures there; an exception it raises ends the run).
    Raises TrainError (NaN, bad resume state) with the epoch and the reason. The caller's torch
    thread count is restored afterwards, however the run ends.
    """
    threads = torch.get_num_threads()
    try:
        return _train(cfg, out, resume=resume, progress=progress, p=p, on_epoch=on_epoch)
    finally:
        torch.set_num_threads(threads)


def _train(
    cfg: TrainConfig,
    out: str | os.PathLike,
    *,
    resume: bool,
    progress: bool,
    p: PhysicalParams | None,
    on_epoch: Callable[[dict[str, Any]], None] | None,
) -> dict[str, Any]:
    p = p or PhysicalParams()
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise TrainError(f"{out.parent}: cannot create the output directory ({e.strerror or e})") from None
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    dtype = torch.float32 if cfg.dtype == "float32" else torch.float64
    try:
        device = select_device(cfg.device)
    except DeviceError as e:
        raise TrainError(str(e)) from None
    cfg_json = cfg.model_dump_json()
    version = code_version()  # of the code as loaded now, not as it may be when the run ends

    torch.manual_seed(cfg.seed)
    model = build_model(cfg.arch, f_b=cfg.f_b, a=cfg.a, w_lb=cfg.w_lb, metric_hidden=cfg.metric_hidden).to(dtype)
    opt = make_optimizer(model, cfg.lr)
    start_epoch, wall_prev, history = 0, 0.0, []
    pool = HardPool(cfg.hard_pool)
    best: dict[str, Any] = {"epoch": -1, "p1": -1.0, "loss": math.inf, "state": None}
    sp = state_path(out)
    if resume:
        if not sp.is_file():
            raise TrainError(f"{sp}: no training state to resume from")
        st = _load_state(sp)
        if st["config"] != cfg_json:
            raise TrainError(f"{sp}: saved for a different training config; resume needs the same config")
        try:
            model.load_state_dict(st["model"])
            opt.load_state_dict(st["optimizer"])
        except (RuntimeError, ValueError, KeyError) as e:
            raise TrainError(f"{sp}: training state does not fit the model ({str(e).splitlines()[0][:200]})") from None
        start_epoch, wall_prev, history = st["epoch"], st["wall_s"], json.loads(st["history"])
        best = {**json.loads(st["best"]), "state": st["best_state"]}
        try:
            pool = HardPool(cfg.hard_pool, st["pool"], n=cfg.n_train)
        except ValueError as e:
            raise TrainError(f"{sp}: {e}") from None
    model.to(device)
    pool.to(device)

    t0 = time.perf_counter()
    train_set, val_set = _build_data(cfg, p, dtype, progress=progress)
    train_set, val_set = _to_device(train_set, device), _to_device(val_set, device)
    data_s = time.perf_counter() - t0
    steps_per_epoch = math.ceil(cfg.n_train / cfg.batch)
    total = steps_per_epoch * cfg.epochs

    kw = dict(lam=cfg.lam, w_ub=cfg.w_ub, margin=cfg.margin, c2_weight=cfg.c2_weight)
    use_compile = cfg.compile

    def step_on(batch: Samples, where: str) -> tuple[float, dict[str, float], torch.Tensor]:
        """One optimiser step on ``batch``; its samples' hinge-active mask."""
        nonlocal use_compile
        try:
            loss, parts, active = batch_loss(model, batch, **kw, compile=use_compile)
        except Exception as e:  # noqa: BLE001 - a build failure (no C++ compiler, no triton...)
            if not use_compile:
                raise
            use_compile = False
            first = (str(e).strip().splitlines() or [type(e).__name__])[0][:200]
            tqdm.write(f"slungsim train: torch.compile failed ({type(e).__name__}: {first}); training eagerly")
            loss, parts, active = batch_loss(model, batch, **kw)
        value = loss.item()
        if not math.isfinite(value):
            bad = ", ".join(k2 for k2, v in parts.items() if not math.isfinite(v)) or "loss"
            raise TrainError(f"{where}: non-finite loss ({bad}); no model written")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        return value, parts, active

    for epoch in range(start_epoch, cfg.epochs):
        perm = torch.randperm(cfg.n_train, generator=torch.Generator().manual_seed(cfg.seed * 100003 + epoch))
        draws = torch.Generator().manual_seed(cfg.seed * 100003 + epoch + 50021)
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress, leave=False)
        run: dict[str, float] = {}
        model.train()
        for k in bar:
            step = epoch * steps_per_epoch + k
            for g in opt.param_groups:
                g["lr"] = lr_at(cfg, step, total)
            idx = perm[k * cfg.batch : (k + 1) * cfg.batch].to(device)
            value, parts, active = step_on(train_set.index(idx), f"epoch {epoch + 1}, step {k + 1}")
            if cfg.hard_steps:
                pool.add(idx, active)
                for _ in range(cfg.hard_steps):
                    if not len(pool):
                        break
                    pick = pool.draw(cfg.hard_batch, draws)
                    hard = train_set.index(pool.indices[pick])
                    *_, still = step_on(hard, f"epoch {epoch + 1}, step {k + 1} (hard samples)")
                    pool.settle(pick, still)
                parts = {**parts, "pool": float(len(pool))}
            for key, v in {"loss": value, **parts}.items():
                run[key] = run.get(key, 0.0) + v
            bar.set_postfix(
                loss=f"{run['loss'] / (k + 1):.4f}",
                p1=f"{run['p1'] / (k + 1):.3f}",
                p2=f"{run['p2'] / (k + 1):.3f}",
                active=f"{run.get('active', k + 1) / (k + 1):.2f}",
            )
        bar.close()
        model.eval()
        val = _validate(model, val_set, cfg)
        if not math.isfinite(val["loss"]):
            raise TrainError(f"epoch {epoch + 1}: non-finite validation loss; no model written")
        wall = wall_prev + time.perf_counter() - t0
        record = {
            "epoch": epoch + 1,
            "lr": opt.param_groups[0]["lr"],
            "train": {k: v / steps_per_epoch for k, v in run.items()},
            "val": val,
            "wall_s": wall,
        }
        history.append(record)
        if (val["p1"], -val["loss"]) > (best["p1"], -best["loss"]):
            best = {"epoch": epoch + 1, "p1": val["p1"], "loss": val["loss"], "state": _cpu_state(model)}
        if progress:
            tqdm.write(
                f"epoch {epoch + 1}/{cfg.epochs}: train loss {record['train']['loss']:.4f} p1 {record['train']['p1']:.4f}"
                f" | val loss {val['loss']:.4f} p1 {val['p1']:.4f} p2 {val['p2']:.4f} | {wall:.0f} s"
            )
        _save_state(sp, cfg_json, model, opt, epoch + 1, wall, history, best, pool)
        if on_epoch is not None:
            on_epoch(record)

    final = build_model(cfg.arch, f_b=cfg.f_b, a=cfg.a, w_lb=cfg.w_lb, metric_hidden=cfg.metric_hidden).to(dtype)
    final.load_state_dict(best["state"])
    train_wall = wall_prev + time.perf_counter() - t0
    card: dict[str, Any] = {
        "kind": "slungsim N-CCM checkpoint",
        "arch": cfg.arch,
        "config": json.loads(cfg_json),
        "seed": cfg.seed,
        "data": {
            "n_train": cfg.n_train,
            "n_val": cfg.n_val,
            "distribution": (
                "authors' training distribution, a share small_error_fraction of it with the"
                " error scaled by U(0, 1), and a share envelope_fraction of all samples from the"
                " trajectory envelope; streams train/validate"
            ),
            "data_build_s": data_s,
        },
        "selected_epoch": best["epoch"],
        "history": history,
        "train_wall_s": train_wall,
        "code_version": version,
        "torch": str(torch.__version__),
        "platform": f"{platform.machine()} {platform.system()}, {torch.get_num_threads()} threads",
    }
    if cfg.certify_samples:
        card["certification"] = certification(final, cfg, p=p, device=device, progress=progress)
    card["wall_s"] = wall_prev + time.perf_counter() - t0
    sha = save_checkpoint(out, final, card=card)
    card_path(out).write_text(json.dumps({**card, "checkpoint": out.name, "sha256": sha}, indent=2) + "\n")
    sp.unlink(missing_ok=True)
    return {**card, "checkpoint": str(out), "sha256": sha}


def certification(
    model: CCMModel, cfg: TrainConfig, *, p: PhysicalParams, device: torch.device | str = "cpu", progress: bool = False
) -> dict[str, Any]:
    """The card's certification section: ``certify`` at the config's samples, rate
    (``certify_lam``), seed and horizon (the ``certify`` stream), with its wall time."""
    t1 = time.perf_counter()
    rep = cert.certify(
        model, samples=cfg.certify_samples, lam=certify_lam(cfg), seed=cfg.seed,
        horizon_s=cfg.certify_horizon_s, p=p, device=device, progress=progress,
    )
    return {**cert.public(rep), "wall_s": time.perf_counter() - t1}


def _to_device(s: Samples, device: torch.device) -> Samples:
    if device.type == "cpu":
        return s
    return Samples(s.x.to(device), s.x_ref.to(device), s.u_ref.to(device), s.terms.to(device=device))


def _cpu_state(model: CCMModel) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}


def _save_state(path: Path, cfg_json: str, model, opt, epoch: int, wall: float, history, best, pool) -> None:
    obj = {
        "format": STATE_FORMAT,
        "config": cfg_json,
        "epoch": epoch,
        "wall_s": wall,
        "model": _cpu_state(model),
        "optimizer": opt.state_dict(),
        "history": json.dumps(history),
        "best": json.dumps({k: v for k, v in best.items() if k != "state"}),
        "best_state": best["state"],
        "pool": pool.indices.cpu(),
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _load_state(path: Path) -> dict[str, Any]:
    try:
        st = load_plain(path, max_bytes=MAX_STATE_BYTES)
    except CheckpointError as e:
        raise TrainError(f"cannot resume: {e}") from None
    keys = ("config", "epoch", "wall_s", "model", "optimizer", "history", "best", "best_state", "pool")
    if not isinstance(st, dict) or st.get("format") != STATE_FORMAT or any(k not in st for k in keys):
        raise TrainError(f"{path}: not a slungsim training state")
    return st

