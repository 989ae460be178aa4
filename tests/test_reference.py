"""Reference trajectories: the SPEC's RK4 reference and the exact flat one."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sim_core import dynamics
from sim_core.params import PhysicalParams
from sim_core.reference import ReferenceStream, flat_reference, payload_path

P = PhysicalParams()


@pytest.mark.parametrize("name", ["hover", "circle", "figure8"])
def test_flat_reference_solves_the_model_exactly(name):
    t = torch.linspace(0, 63, 200, dtype=torch.float64)
    x, k = flat_reference(name, t, P)
    xd = dynamics.xdot(x, k, torch.zeros(200, 12, dtype=torch.float64), P)
    _, vel, acc = payload_path(name, t)
    expected = torch.cat([vel, torch.zeros(200, 6), acc, torch.zeros(200, 6)], -1)
    assert (xd - expected).abs().max() < 1e-10


@pytest.mark.parametrize("name, start", [("hover", [0, 0, 0]), ("circle", [2, 0, 0]), ("figure8", [0, 0, 0])])
def test_rk4_reference_starts_and_follows_the_path(name, start):
    ref = ReferenceStream(name, P, 0.01)
    x0, _ = ref.at(0)
    assert np.allclose(x0[:3].numpy(), start)
    x, _ = ref.rollout(2000)  # 20 s
    pos, _, _ = payload_path(name, torch.arange(2000, dtype=torch.float64) * 0.01)
    # the SPEC's k* only approximates the flat one, so the open-loop reference drifts a little
    assert (x[:, :3] - pos).norm(dim=-1).max() < 0.1
    assert bool(dynamics.in_domain(x, P).all())


def test_stream_window_is_bounded():
    ref = ReferenceStream("figure8", P, 0.01)
    for i in range(300):
        ref.at(i)
        ref.forget_before(i)
    assert len(ref._xs) <= 2
    with pytest.raises(IndexError):
        ref.at(10)
