"""The contraction certificate along a flight: at the flown (x, x*, k*), the largest eigenvalue of
the contraction matrix (the condition holds where it is < 0) and the metric energy of the error.

Both come from the certifier's code (``conditions``, ``certify.contraction_max_eig``), so a
state the monitor flags is one ``slungsim certify`` would count as a violation. The model terms
(f, G and their Jacobians) come from ``dynamics_terms_fast`` unless exact_terms: the same terms
to about 1e-15 relative, and ten times cheaper for one state (about 9 ms against 85 ms of CPU).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch

from sim_core.ccm.certify import contraction_max_eig
from sim_core.ccm.data import Samples
from sim_core.ccm.losses import conditions
from sim_core.ccm.model import CCMModel
from sim_core.dynamics import in_domain
from sim_core.params import PhysicalParams


@dataclass
class Certificate:
    """Per scenario: ``max_eig`` (B,), the contraction matrix's largest eigenvalue at lam, and
    ``energy`` (B,), e^T M(x) e with M = W(x)^-1 and e = x - x*. NaN outside the model's domain."""

    max_eig: torch.Tensor
    energy: torch.Tensor

    @property
    def violated(self) -> torch.Tensor:
        """(B,) bool: the contraction condition fails (or cannot be evaluated)."""
        return ~(self.max_eig < 0)


def certificate(
    model: CCMModel,
    x: torch.Tensor,
    x_ref: torch.Tensor,
    u_ref: torch.Tensor,
    *,
    lam: float = 0.5,
    p: PhysicalParams | None = None,
    exact_terms: bool = False,
) -> Certificate:
    """The certificate at B states: x, x_ref (B, 18), u_ref (B, 9) (the feed-forward k*).

    Runs in the inputs' dtype and device; the model must match them (``certify`` evaluates in
    float64). u_ref is the feed-forward only: the feedback comes from ``model``'s own law.
    exact_terms: the model terms by ``dynamics_terms``, as ``certify.evaluate`` has them.
    """
    p = p or PhysicalParams()
    if x.dim() != 2 or x.shape[-1] != 18 or x_ref.shape != x.shape or u_ref.shape != (x.shape[0], 9):
        raise ValueError(
            f"certificate needs x, x_ref (B, 18) and u_ref (B, 9); got {tuple(x.shape)}, {tuple(x_ref.shape)}, {tuple(u_ref.shape)}"
        )
    B = x.shape[0]
    max_eig = x.new_full((B,), float("nan"))
    energy = x.new_full((B,), float("nan"))
    ok = in_domain(x, p) & torch.isfinite(x_ref).all(-1) & torch.isfinite(u_ref).all(-1)
    if not bool(ok.any()):
        return Certificate(max_eig, energy)
    if not bool(ok.all()):
        idx = ok.nonzero().squeeze(-1)
        sub = certificate(model, x[idx], x_ref[idx], u_ref[idx], lam=lam, p=p, exact_terms=exact_terms)
        return Certificate(max_eig.index_put((idx,), sub.max_eig), energy.index_put((idx,), sub.energy))
    with torch.no_grad():
        s = Samples.build(x, x_ref, u_ref, p, fast=not exact_terms)
        c = conditions(model, s)
        max_eig = contraction_max_eig(c, lam)
        # e^T W^-1 e = |R^-1 e|^2 with W = R R^T
        R = torch.linalg.cholesky(c.W)
        y = torch.linalg.solve_triangular(R, (x - x_ref).unsqueeze(-1), upper=False)
        energy = y.squeeze(-1).square().sum(-1)
    return Certificate(max_eig, energy)


def flown_model(model: CCMModel, *, f_b: float, a: float) -> CCMModel:
    """A float64 copy of ``model`` with the control bound and saturation a run flies with."""
    m = copy.deepcopy(model).to(torch.float64)
    m.f_b, m.a = float(f_b), float(a)
    return m


def trace_certificate(
    model: CCMModel,
    x: np.ndarray,
    x_ref: np.ndarray,
    u_ref: np.ndarray,
    *,
    lam: float = 0.5,
    p: PhysicalParams | None = None,
    chunk: int = 4096,
) -> tuple[np.ndarray, np.ndarray]:
    """``certificate`` over recorded traces, in float64: x, x_ref (..., 18), u_ref (..., 9) with
    any leading shape (N,) or (B, N) -> max_eig, energy with that leading shape."""
    lead = x.shape[:-1]
    flat = [torch.as_tensor(np.asarray(v, dtype=np.float64)).reshape(-1, v.shape[-1]) for v in (x, x_ref, u_ref)]
    m = model if next(model.parameters()).dtype == torch.float64 else copy.deepcopy(model).to(torch.float64)
    eig, en = [], []
    for i in range(0, flat[0].shape[0], chunk):
        cert = certificate(m, *(v[i : i + chunk] for v in flat), lam=lam, p=p)
        eig.append(cert.max_eig)
        en.append(cert.energy)
    cat = (lambda v: torch.cat(v).numpy().reshape(lead)) if eig else (lambda v: np.zeros(lead))
    return cat(eig), cat(en)
