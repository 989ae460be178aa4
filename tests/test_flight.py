"""The shipped default flies the paper's experiment: figure-8 tracking with the UDE, and every one
of 64 random initial errors from the paper's range converging."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch

from sim_core.ccm.checkpoint import load_checkpoint
from sim_core.closed_loop import ClosedLoop
from sim_core.params import preset

from support import REPO

DEFAULT = REPO / "models" / "ccm_default.pt"
CHECKPOINT = os.environ.get("SLUNGSIM_FLIGHT_CHECKPOINT", str(DEFAULT))
pytestmark = pytest.mark.slow
N = 6300  # 63 s


def test_figure8_with_ude_tracks_to_under_a_centimetre():
    model, _ = load_checkpoint(CHECKPOINT)
    cl = ClosedLoop(preset("paper"), model, trajectory="figure8", compile=True)  # ~1e-8 of the eager step
    tr = cl.run(N).to_npz_dict()
    assert bool(cl.state.alive.all()), cl.state.reason
    err = np.linalg.norm(tr["payload_error"], axis=-1)
    assert err[-1] < 0.01, f"final payload error {err[-1]:.4f} m"
    assert np.sqrt(np.mean(err[tr["t"] >= 31.5] ** 2)) < 0.05


def test_64_random_initial_errors_all_converge():
    model, _ = load_checkpoint(CHECKPOINT)
    p = preset("paper")
    probe = ClosedLoop(p, model, trajectory="figure8")
    x_ref0 = probe.reference.at(0)[0]
    g = torch.Generator().manual_seed(2026)
    half = torch.tensor([0.5] * 3 + [0.1] * 6 + [0.2] * 3 + [0.05] * 6, dtype=torch.float64)
    x0 = x_ref0 + half * (2 * torch.rand(64, 18, generator=g, dtype=torch.float64) - 1)
    cl = ClosedLoop(p, model, trajectory="figure8", x0=x0, compile=True)
    tr = cl.run(N).to_npz_dict()
    assert bool(cl.state.alive.all()), [r for r in cl.state.reason if r]
    err = np.linalg.norm(tr["payload_error"], axis=-1)  # (64, N)
    assert err[:, 0].min() > 0.01  # they do start off the reference
    assert err[:, -1].max() < 0.02, f"worst final error {err[:, -1].max():.4f} m"
    assert (err[:, -1] < 0.1 * err[:, 0]).all()
