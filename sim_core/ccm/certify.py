"""Certification: the contraction and dual conditions of a checkpoint on fresh samples.

Samples come from the ``certify`` stream (never the training or validation data), on the
authors' training distribution and, separately, on the operating envelope of the three
references. Reported per sample set:
- p1: fraction where the contraction condition holds (its largest eigenvalue < 0), at lam and at 0;
- k, k_lam0: the number of samples where it fails, and cp_upper, cp_upper_lam0: the one-sided
  Clopper-Pearson bound on the probability of a failure under the set's distribution, at the
  report's confidence (a statement about the sampling distribution, not a worst case);
- p2: fraction where dual condition 1 holds at lam;
- c2: C2 residual, sum_i mean ||G_ann^T C2_i G_ann||_F^2 (the authors' figure), and its max |entry|;
- quantiles of the largest eigenvalue of the P-form contraction matrix (paper's equation) at lam
  and at 0, and of the largest local contraction rate mu (the condition at lam is mu < -2 lam).

``evaluate`` is the float64 definition of every figure. ``evaluate_screened`` gives the same
verdicts and counts (p1, p2, k) at a fraction of the cost: it screens every sample in float32
and recomputes in float64, by ``evaluate``'s code, each sample whose float32 value is within
its error bound (``margins``) of 0. Its quantiles come from the screened values (float64 where
recomputed), within about 1e-4 of the float64 ones relative to the matrices' spectral radius.
For an architecture with C2 built in (``c2_by_construction``) the screen does not evaluate C2:
the metric's position block depends on the cable projections only, which G's columns never
move, so C2 is zero in any precision; the report then says ``c2_evaluated: false``. Skipping
it takes about a fifth off the screen. ``evaluate`` (``exact``) always evaluates it.
"""

from __future__ import annotations

import copy
import math
import sys
import warnings
from typing import Any

import torch
from tqdm import tqdm

from sim_core.ccm.data import Samples, generator, sample_envelope, sample_training
from sim_core.ccm.jacobians import dynamics_terms_fast
from sim_core.ccm.losses import Conditions, _solve_sym, conditions, paper_matrix, rates
from sim_core.ccm.model import CCMModel
from sim_core.ccm.stats import clopper_pearson_upper
from sim_core.params import PhysicalParams

QUANTILES = (0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99)
CONFIDENCE = 0.999
# Names of the per-sample values: the contraction matrix's largest eigenvalue at lam and at 0,
# dual condition 1's at lam, the largest local contraction rate.
VALUES = ("max_eig", "max_eig_lam0", "max_c1", "max_rate")
SIGNS = ("max_eig", "max_eig_lam0", "max_c1")  # verdicts are their signs
# Float32 error bound of a screened value: |v32 - v64| <= REL * s + ABS, with s the spectral
# radius of the screened matrix. Measured on both shipped checkpoints and both sample sets
# (4096 samples each): max |v32 - v64| / (eps32 s) = 7.6 (the authors' rates; 1.8 on ours);
# tests/test_ccm_certify.py re-measures it. REL = 256 eps32 leaves a factor above 30, and every
# sample recomputed in float64 is checked against its bound (a miss falls back to float64 for all).
EPS32 = torch.finfo(torch.float32).eps
SCREEN_REL = 256 * EPS32
SCREEN_ABS = 1e-6
SCREEN_CHUNK = 1024  # small chunks keep the screen's intermediates in cache
EXACT_CHUNK = 4096


def contraction_max_eig(c: Conditions, lam: float) -> torch.Tensor:
    """Largest eigenvalue of the P-form contraction matrix M Q(lam) M: (B,); the condition holds where < 0."""
    return torch.linalg.eigvalsh(paper_matrix(c.Q(lam), c.W))[:, -1]


def condition_values(c: Conditions, lam: float) -> dict[str, torch.Tensor]:
    """The per-sample values of ``VALUES`` from the conditions: each (B,)."""
    return {
        "max_eig": contraction_max_eig(c, lam),
        "max_eig_lam0": contraction_max_eig(c, 0.0),
        "max_c1": torch.linalg.eigvalsh(c.C1(lam))[:, -1],
        "max_rate": rates(c)[0][:, -1],
    }


def _float64(model: CCMModel, device: torch.device) -> CCMModel:
    w = next(model.parameters())
    if w.dtype != torch.float64 or w.device != device:
        model = copy.deepcopy(model).to(device=device, dtype=torch.float64)  # the caller's model stays as it is
    return model


def _exact_values(model: CCMModel, s: Samples, *, lam: float, chunk: int = EXACT_CHUNK, c2: bool = True):
    """``condition_values`` over s in float64 chunks, plus the C2 sums (squared, max |entry|)."""
    dev = s.x.device
    model = _float64(model, dev)
    s = s.to(torch.float64)
    vals: dict[str, list[torch.Tensor]] = {k: [] for k in VALUES}
    c2_sq = torch.zeros((), dtype=torch.float64, device=dev)
    c2_max = torch.zeros((), dtype=torch.float64, device=dev)
    with torch.no_grad():
        for i in range(0, len(s), chunk):
            c = conditions(model, s.index(slice(i, i + chunk)), with_c2=c2)
            for k, v in condition_values(c, lam).items():
                vals[k].append(v)
            if c2:
                c2_sq = c2_sq + c.C2.square().sum((-1, -2)).sum(0).sum()
                c2_max = torch.maximum(c2_max, c.C2.abs().max())
    out = {k: torch.cat(v) if v else s.x.new_zeros(0) for k, v in vals.items()}
    return out, c2_sq, c2_max


def _summary(n: int, lam: float, vals: dict[str, torch.Tensor], c2_sq, c2_max, confidence: float) -> dict[str, Any]:
    finite = bool(torch.isfinite(vals["max_eig"]).all() and torch.isfinite(vals["max_rate"]).all())

    def quantiles(v: torch.Tensor) -> dict[str, float] | None:
        q = torch.tensor(QUANTILES, dtype=torch.float64, device=v.device)
        return dict(zip(map(str, QUANTILES), torch.quantile(v, q).tolist())) if finite else None

    # NaN counts as a violation: (NaN < 0) is False
    k = int((~(vals["max_eig"] < 0)).sum())
    k0 = int((~(vals["max_eig_lam0"] < 0)).sum())
    return {
        "n": n,
        "lam": lam,
        "p1": (vals["max_eig"] < 0).double().mean().item(),
        "p1_lam0": (vals["max_eig_lam0"] < 0).double().mean().item(),
        "p2": (vals["max_c1"] < 0).double().mean().item(),
        "k": k,
        "k_lam0": k0,
        "cp_upper": clopper_pearson_upper(k, n, confidence),
        "cp_upper_lam0": clopper_pearson_upper(k0, n, confidence),
        "c2_residual": (c2_sq / n).item(),
        "c2_max_abs": c2_max.item(),
        "finite": finite,
        "max_eig_quantiles": quantiles(vals["max_eig"]),
        "max_eig_quantiles_lam0": quantiles(vals["max_eig_lam0"]),
        "max_rate_quantiles": quantiles(vals["max_rate"]),
    }


def evaluate(
    model: CCMModel, s: Samples, *, lam: float, chunk: int = EXACT_CHUNK, confidence: float = CONFIDENCE
) -> dict[str, Any]:
    """Condition figures of ``model`` on ``s``, all in float64; also the raw values.

    Returns a dict of floats plus ``"max_eig"`` (N,) and ``"max_rate"`` (N,) tensors.
    """
    vals, c2_sq, c2_max = _exact_values(model, s, lam=lam, chunk=chunk)
    return {**_summary(len(s), lam, vals, c2_sq, c2_max, confidence), "max_eig": vals["max_eig"], "max_rate": vals["max_rate"]}


def _top_and_radius(X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    e = torch.linalg.eigvalsh(X)
    return e[:, -1], torch.maximum(e[:, -1].abs(), e[:, 0].abs())


def screen_values(c: Conditions, lam: float) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """``condition_values`` in the conditions' precision by cheaper algebra (one Cholesky of W,
    M = W^-1 from it, products instead of solves), with each matrix's spectral radius: two dicts
    of (B,). Rows where W is not numerically positive definite come back NaN."""
    R, info = torch.linalg.cholesky_ex(c.W)
    bad = info != 0
    M = torch.cholesky_inverse(R)
    vals, radius = {}, {}
    for name, Q in (("max_eig", c.Q(lam)), ("max_eig_lam0", c.Q0)):
        P = M @ Q @ M
        vals[name], radius[name] = _top_and_radius(0.5 * (P + P.transpose(-1, -2)))
    vals["max_c1"], radius["max_c1"] = _top_and_radius(c.C1(lam))
    vals["max_rate"], radius["max_rate"] = _top_and_radius(_solve_sym(R, c.Q0))
    for k in VALUES:
        vals[k] = vals[k].masked_fill(bad, math.nan)
    return vals, radius


def margins(radius: torch.Tensor) -> torch.Tensor:
    """Bound on |v32 - v64| of a screened value whose matrix has spectral radius ``radius``: (B,)."""
    return SCREEN_REL * radius + SCREEN_ABS


def evaluate_screened(
    model: CCMModel,
    x: torch.Tensor,
    x_ref: torch.Tensor,
    u_ref: torch.Tensor,
    *,
    lam: float,
    p: PhysicalParams,
    confidence: float = CONFIDENCE,
    device: torch.device | str = "cpu",
    progress: bool = False,
    desc: str = "certify",
) -> dict[str, Any]:
    """``evaluate``'s figures on (x, x*, k*) (each (N, 18), (N, 18), (N, 9), float64): the same
    verdicts and counts; quantiles and the C2 figures from the float32 pass.

    Returns ``evaluate``'s dict (the raw ``max_eig`` and ``max_rate`` are float32-accurate
    except where recomputed) plus ``"recomputed"``, the number of samples decided in float64,
    and ``"c2_evaluated"`` (False: C2 is built into the architecture and was not evaluated).
    """
    device = torch.device(device)
    n = x.shape[0]
    m32 = copy.deepcopy(model).to(device=device, dtype=torch.float32)
    vals: dict[str, list[torch.Tensor]] = {k: [] for k in VALUES}
    rads: dict[str, list[torch.Tensor]] = {k: [] for k in VALUES}
    c2_sq = torch.zeros((), dtype=torch.float64, device=device)
    c2_max = torch.zeros((), dtype=torch.float64, device=device)
    chunks = range(0, n, SCREEN_CHUNK)
    with torch.no_grad():
        for i in tqdm(chunks, desc=f"{desc}: float32 screen", unit="chunk", disable=not progress, file=sys.stderr, leave=False):
            xc, xrc, urc = (t[i : i + SCREEN_CHUNK].to(device=device, dtype=torch.float32) for t in (x, x_ref, u_ref))
            s = Samples(xc, xrc, urc, dynamics_terms_fast(xc, p, chunk=SCREEN_CHUNK))
            c = conditions(m32, s, with_c2=not model.c2_by_construction)
            v, r = screen_values(c, lam)
            for k in VALUES:
                vals[k].append(v[k].double())
                rads[k].append(r[k].double())
            if c.C2 is not None:
                c2 = c.C2.double()
                c2_sq = c2_sq + c2.square().sum()
                c2_max = torch.maximum(c2_max, c2.abs().max())
    v32 = {k: torch.cat(vals[k]) for k in VALUES}
    delta = {k: margins(torch.cat(rads[k])) for k in VALUES}
    need = torch.zeros(n, dtype=torch.bool, device=device)
    for k in VALUES:
        bad = ~torch.isfinite(v32[k]) | ~torch.isfinite(delta[k])
        v32[k] = v32[k].masked_fill(bad, 0.0)
        delta[k] = delta[k].masked_fill(bad, math.inf)
        need |= bad
        if k in SIGNS:
            need |= v32[k].abs() <= delta[k]
    idx = need.nonzero().squeeze(-1)
    if progress:
        tqdm.write(f"{desc}: {idx.numel()} of {n} samples within the float32 bound of a verdict, decided in float64", file=sys.stderr)
    exact = {k: v32[k][:0] for k in VALUES}
    if idx.numel():
        sub = Samples.build(*(t[idx.cpu()].to(device) for t in (x, x_ref, u_ref)), p)
        exact, _, _ = _exact_values(model, sub, lam=lam, c2=False)
    merged = {}
    for k in VALUES:
        off = (v32[k][idx] - exact[k]).abs() > delta[k][idx]
        if bool(off.any()):
            j = int(off.nonzero()[0])
            warnings.warn(
                f"{desc}: the float32 screen of {k} was off by {float((v32[k][idx] - exact[k]).abs()[j]):.3g},"
                f" over its bound {float(delta[k][idx][j]):.3g}; evaluating every sample in float64",
                RuntimeWarning,
                stacklevel=2,
            )
            full = evaluate(model, Samples.build(x.to(device), x_ref.to(device), u_ref.to(device), p), lam=lam, confidence=confidence)
            return {**full, "recomputed": n, "c2_evaluated": True}
        merged[k] = v32[k].index_put((idx,), exact[k])
    out = _summary(n, lam, merged, c2_sq, c2_max, confidence)
    return {
        **out,
        "recomputed": idx.numel(),
        "c2_evaluated": not model.c2_by_construction,
        "max_eig": merged["max_eig"],
        "max_rate": merged["max_rate"],
    }


def certify(
    model: CCMModel,
    *,
    samples: int = 32768,
    lam: float = 0.5,
    seed: int = 0,
    envelope: bool = True,
    envelope_samples: int | None = None,
    horizon_s: float = 63.0,
    p: PhysicalParams | None = None,
    confidence: float = CONFIDENCE,
    exact: bool = False,
    device: torch.device | str = "cpu",
    progress: bool = False,
) -> dict[str, Any]:
    """Certify ``model`` on fresh samples; returns a JSON-ready report plus ``"_raw"`` eigenvalues.

    exact: evaluate every sample in float64 (``evaluate``) instead of screening in float32.
    device: where the conditions are evaluated; the samples are drawn on the CPU either way,
    so a seed gives the same samples on every device.
    """
    p = p or PhysicalParams()
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1) (got {confidence})")
    gen = generator("certify", seed)
    report: dict[str, Any] = {
        "settings": {
            "samples": samples,
            "lam": lam,
            "seed": seed,
            "stream": "certify",
            "f_b": model.f_b,
            "a": model.a,
            "arch": model.arch,
            "confidence": confidence,
        }
    }
    raw: dict[str, torch.Tensor] = {}
    sets = [("training_distribution", lambda: sample_training(samples, gen, p))]
    if envelope:
        n_env = envelope_samples or samples
        report["settings"].update(envelope_samples=n_env, horizon_s=horizon_s)
        sets.append(("envelope", lambda: sample_envelope(n_env, gen, p, horizon_s=horizon_s)))
    report["settings"]["c2_evaluated"] = exact or not model.c2_by_construction
    for name, draw in sets:
        x, x_ref, u_ref = draw()
        if exact:
            s = Samples.build(*(t.to(device) for t in (x, x_ref, u_ref)), p)
            res = evaluate(model, s, lam=lam, confidence=confidence)
        else:
            res = evaluate_screened(
                model, x, x_ref, u_ref, lam=lam, p=p, confidence=confidence, device=device, progress=progress, desc=name
            )
            res.pop("recomputed")
            res.pop("c2_evaluated")
        raw[name] = res.pop("max_eig").cpu()
        res.pop("max_rate")
        report[name] = res
    report["_raw"] = raw
    return report


def plot_histogram(report: dict[str, Any], path: str) -> None:
    """Histogram of the largest contraction-matrix eigenvalue per sample set (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, eig in report["_raw"].items():
        v = eig[torch.isfinite(eig)].numpy()
        lo, hi = float(min(v.min(), -1e-3)), float(max(v.max(), 1e-3))
        bins = max(10, int(math.sqrt(len(v))))
        ax.hist(v, bins=bins, range=(lo, hi), alpha=0.5, label=f"{name} (p1 {(v < 0).mean():.4f})")
    ax.axvline(0.0, color="k", lw=1)
    ax.set_yscale("log")  # a few violations far out in the tail would vanish on a linear axis
    s = report["settings"]
    ax.set_xlabel(f"largest eigenvalue of the contraction matrix (lambda = {s['lam']})")
    ax.set_ylabel("samples")
    ax.set_title(f"{s['arch']}, f_b = {s['f_b']}, a = {s['a']}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def public(report: dict[str, Any]) -> dict[str, Any]:
    """The report without the raw eigenvalue tensors (JSON-serialisable)."""
    return {k: v for k, v in report.items() if not k.startswith("_")}
