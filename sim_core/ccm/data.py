"""Samples (x, x*, k*) for training and certification, and the dataset the trainer iterates.

Training distribution (the authors' and C3M's sampling): x* uniform in the state box,
x = clip(x* + e, box) with e uniform in the error box, k* uniform within +-3 N of hover.
Operating envelope: x* and k* at uniformly drawn steps of the hover, circle and figure-8
references, x = x* + e with e in the initial-error box (+-0.5 m, 0.1 m, 0.2 m/s, 0.05 m/s).

Every draw takes its generator from ``generator(stream, seed)``: the training, validation and
certification streams never share a sample, whatever seeds they are given.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache

import torch

from sim_core.ccm.jacobians import DynamicsTerms, dynamics_terms, dynamics_terms_fast
from sim_core.params import PhysicalParams
from sim_core.reference import TRAJECTORIES, feedforward, rollouts
from sim_core.state import CABLE_PROJ, CABLE_VEL, N_STATE, PAYLOAD_POS, PAYLOAD_VEL

STREAMS = ("train", "validate", "certify")


def _box(pos: float, cable: float, vel: float, cable_vel: float) -> torch.Tensor:
    h = torch.empty(N_STATE, dtype=torch.float64)
    h[PAYLOAD_POS], h[CABLE_PROJ], h[PAYLOAD_VEL], h[CABLE_VEL] = pos, cable, vel, cable_vel
    return h


STATE_HALF = _box(10.0, 0.5, 2.5, 0.5)
ERROR_HALF = _box(1.0, 1 / 3, 1.0, 1 / 6)
ENVELOPE_ERROR_HALF = _box(0.5, 0.1, 0.2, 0.05)
UREF_HALF = 3.0
DT = 0.01


def generator(stream: str, seed: int) -> torch.Generator:
    """A generator private to (stream, seed)."""
    if stream not in STREAMS:
        raise ValueError(f"unknown sample stream {stream!r}")
    digest = hashlib.sha256(f"slungsim-ccm/{stream}/{int(seed)}".encode()).digest()
    return torch.Generator().manual_seed(int.from_bytes(digest[:8], "little") >> 1)


def _uniform(n: int, half: torch.Tensor | float, gen: torch.Generator, width: int) -> torch.Tensor:
    return (2 * torch.rand(n, width, generator=gen, dtype=torch.float64) - 1) * half


def hover_feedforward(p: PhysicalParams) -> torch.Tensor:
    """k* of the hover reference: (9,)."""
    return feedforward("hover", torch.zeros(1, dtype=torch.float64), p)[0]


def sample_training(
    n: int, gen: torch.Generator, p: PhysicalParams, *, small_error_fraction: float = 0.0, uref_half: float = UREF_HALF
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """x, x* (n, 18), k* (n, 9) from the authors' training distribution.

    small_error_fraction: share of the samples whose error is scaled by s ~ U(0, 1). In the
    authors' distribution (0, the default) all 18 error components are small together almost
    never, so nothing there asks for contraction on and near the reference itself.
    """
    x_ref = _uniform(n, STATE_HALF, gen, N_STATE)
    e = _uniform(n, ERROR_HALF, gen, N_STATE)
    u_ref = hover_feedforward(p) + _uniform(n, uref_half, gen, 9)
    if small_error_fraction > 0:
        scaled = torch.rand(n, generator=gen, dtype=torch.float64) < small_error_fraction
        s = torch.rand(n, generator=gen, dtype=torch.float64)
        e = e * torch.where(scaled, s, torch.ones_like(s)).unsqueeze(-1)
    x = torch.maximum(torch.minimum(x_ref + e, STATE_HALF), -STATE_HALF)
    return x, x_ref, u_ref


@lru_cache(maxsize=8)
def _references(p: PhysicalParams, n_steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """x* (3, n_steps, 18), k* (3, n_steps, 9) of ``TRAJECTORIES``."""
    return rollouts(TRAJECTORIES, p, DT, n_steps)


def sample_envelope(
    n: int, gen: torch.Generator, p: PhysicalParams, *, horizon_s: float = 63.0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """x, x* (n, 18), k* (n, 9) around the three references (an equal share each) over [0, horizon_s)."""
    n_steps = max(1, int(round(horizon_s / DT)))
    shares = [n // len(TRAJECTORIES) + (i < n % len(TRAJECTORIES)) for i in range(len(TRAJECTORIES))]
    xs, xrs, urs = [], [], []
    refs_x, refs_k = _references(p, n_steps)
    for ref_x, ref_k, m in zip(refs_x, refs_k, shares):
        idx = torch.randint(0, n_steps, (m,), generator=gen)
        xrs.append(ref_x[idx])
        urs.append(ref_k[idx])
        xs.append(ref_x[idx] + _uniform(m, ENVELOPE_ERROR_HALF, gen, N_STATE))
    return torch.cat(xs), torch.cat(xrs), torch.cat(urs)


@dataclass
class Samples:
    """(x, x*, k*) with the model terms at x; all with leading dimension B."""

    x: torch.Tensor
    x_ref: torch.Tensor
    u_ref: torch.Tensor
    terms: DynamicsTerms

    @classmethod
    def build(cls, x: torch.Tensor, x_ref: torch.Tensor, u_ref: torch.Tensor, p: PhysicalParams, *, fast: bool = False) -> "Samples":
        """fast: the model terms by ``dynamics_terms_fast`` (the same to rounding, several times cheaper)."""
        return cls(x, x_ref, u_ref, (dynamics_terms_fast if fast else dynamics_terms)(x, p))

    def __len__(self) -> int:
        return self.x.shape[0]

    def to(self, dtype: torch.dtype) -> "Samples":
        return Samples(self.x.to(dtype), self.x_ref.to(dtype), self.u_ref.to(dtype), self.terms.to(dtype=dtype))

    def index(self, idx: torch.Tensor | slice) -> "Samples":
        return Samples(self.x[idx], self.x_ref[idx], self.u_ref[idx], self.terms.index(idx))

    @staticmethod
    def cat(parts: list["Samples"]) -> "Samples":
        cols = (torch.cat([getattr(q, k) for q in parts]) for k in ("x", "x_ref", "u_ref"))
        return Samples(*cols, DynamicsTerms.cat([q.terms for q in parts]))
