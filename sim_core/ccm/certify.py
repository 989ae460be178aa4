"""Certification: the contraction and dual conditions of a checkpoint on fresh samples.

Samples come from the ``certify`` stream (never the training or validation data), on the
authors' training distribution and, separately, on the operating envelope of the three
references. Reported per sample set:
- p1: fraction where the contraction condition holds (its largest eigenvalue < 0), at lam and at 0;
- p2: fraction where dual condition 1 holds at lam;
- c2: C2 residual, sum_i mean ||G_ann^T C2_i G_ann||_F^2 (the authors' figure), and its max |entry|;
- quantiles of the largest eigenvalue of the P-form contraction matrix (paper's equation) at lam
  and at 0, and of the largest local contraction rate mu (the condition at lam is mu < -2 lam).
"""

from __future__ import annotations

import copy
import math
from typing import Any

import torch

from sim_core.ccm.data import Samples, generator, sample_envelope, sample_training
from sim_core.ccm.losses import conditions, paper_matrix, rates
from sim_core.ccm.model import CCMModel
from sim_core.params import PhysicalParams

QUANTILES = (0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99)


def evaluate(model: CCMModel, s: Samples, *, lam: float, chunk: int = 4096) -> dict[str, Any]:
    """Condition figures of ``model`` on ``s`` (float64); also the raw largest eigenvalues.

    Returns a dict of floats plus ``"max_eig"`` (N,) and ``"max_rate"`` (N,) tensors.
    """
    if next(model.parameters()).dtype != torch.float64:
        model = copy.deepcopy(model).to(torch.float64)  # the caller's model stays as it is
    s = s.to(torch.float64)
    max_eig, max_eig0, max_rate, max_c1 = [], [], [], []
    c2_sq = torch.zeros((), dtype=torch.float64)
    c2_max = torch.zeros((), dtype=torch.float64)
    with torch.no_grad():
        for i in range(0, len(s), chunk):
            c = conditions(model, s.index(slice(i, i + chunk)), with_c2=True)
            max_eig.append(torch.linalg.eigvalsh(paper_matrix(c.Q(lam), c.W))[:, -1])
            max_eig0.append(torch.linalg.eigvalsh(paper_matrix(c.Q(0.0), c.W))[:, -1])
            max_c1.append(torch.linalg.eigvalsh(c.C1(lam))[:, -1])
            max_rate.append(rates(c)[0][:, -1])
            c2_sq = c2_sq + c.C2.square().sum((-1, -2)).sum(0).sum()
            c2_max = torch.maximum(c2_max, c.C2.abs().max())
    max_eig, max_eig0, max_rate, max_c1 = (torch.cat(v) for v in (max_eig, max_eig0, max_rate, max_c1))
    finite = bool(torch.isfinite(max_eig).all() and torch.isfinite(max_rate).all())

    def quantiles(v: torch.Tensor) -> dict[str, float] | None:
        q = torch.tensor(QUANTILES, dtype=torch.float64)
        return dict(zip(map(str, QUANTILES), torch.quantile(v, q).tolist())) if finite else None

    return {
        "n": len(s),
        "lam": lam,
        "p1": (max_eig < 0).double().mean().item(),
        "p1_lam0": (max_eig0 < 0).double().mean().item(),
        "p2": (max_c1 < 0).double().mean().item(),
        "c2_residual": (c2_sq / len(s)).item(),
        "c2_max_abs": c2_max.item(),
        "finite": finite,
        "max_eig_quantiles": quantiles(max_eig),
        "max_eig_quantiles_lam0": quantiles(max_eig0),
        "max_rate_quantiles": quantiles(max_rate),
        "max_eig": max_eig,
        "max_rate": max_rate,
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
) -> dict[str, Any]:
    """Certify ``model`` on fresh samples; returns a JSON-ready report plus ``"_raw"`` eigenvalues."""
    p = p or PhysicalParams()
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
        }
    }
    raw: dict[str, torch.Tensor] = {}
    sets = [("training_distribution", lambda: sample_training(samples, gen, p))]
    if envelope:
        n_env = envelope_samples or samples
        report["settings"].update(envelope_samples=n_env, horizon_s=horizon_s)
        sets.append(("envelope", lambda: sample_envelope(n_env, gen, p, horizon_s=horizon_s)))
    for name, draw in sets:
        res = evaluate(model, Samples.build(*draw(), p), lam=lam)
        raw[name] = res.pop("max_eig")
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
