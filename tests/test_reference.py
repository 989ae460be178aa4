"""Reference trajectories: the RK4 reference (k* at the stage times, or held over the step as
the authors' code does) and the exact flat one."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sim_core import dynamics
from sim_core.ccm.checkpoint import load_checkpoint
from sim_core.closed_loop import ClosedLoop
from sim_core.params import PhysicalParams, preset
from sim_core.reference import TRAJECTORIES, ReferenceStream, flat_reference, payload_path, reference_step, rollouts

from support import AUTHORS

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
    # this k* only approximates the flat one, so the open-loop reference drifts a little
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


def test_held_feedforward_changes_nothing_on_hover():
    staged, _ = ReferenceStream("hover", P, 0.01).rollout(500)
    held, _ = ReferenceStream("hover", P, 0.01, staging="zoh").rollout(500)
    assert torch.equal(staged, held)


@pytest.mark.slow  # two 30 s rollouts per trajectory, ~20 s
@pytest.mark.parametrize("name", ["circle", "figure8"])
def test_held_feedforward_lags_the_staged_reference_by_half_a_step(name):
    # Holding k*(t_i) over [t_i, t_i + dt] is, to first order, the staged forcing delayed by
    # dt/2: the held payload trails by v*(t) dt/2, and starts with velocity a*(0) dt/2 too much
    # because both references start from the same x*(0).
    dt, n = 0.01, 3000
    staged, _ = ReferenceStream(name, P, dt).rollout(n)
    held, _ = ReferenceStream(name, P, dt, staging="zoh").rollout(n)
    t = torch.arange(n, dtype=torch.float64) * dt
    _, vel, acc = payload_path(name, t)
    predicted = (vel[0] - vel + acc[0] * t.unsqueeze(-1)) * dt / 2
    gap = held[:, :3] - staged[:, :3]
    assert gap.norm(dim=-1).max() > 2e-3  # millimetres apart after 30 s
    assert (gap - predicted).norm(dim=-1).max() < 2e-5


def test_unknown_staging_is_refused():
    with pytest.raises(ValueError, match="staging"):
        reference_step(P, 0.01, "midpoint")


@pytest.mark.parametrize(
    "preset_name, staging", [("paper", "stage-times"), ("acc2026-code", "zoh")]
)
@pytest.mark.parametrize("compile", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["eager", "compiled"])
def test_loop_integrates_its_presets_reference(preset_name, staging, compile):
    # the loop integrates x* inside its (possibly compiled) step and pushes it to the stream
    p = preset(preset_name)
    assert p.reference.feedforward_staging == staging
    model, _ = load_checkpoint(AUTHORS, f_b=5.0)
    cl = ClosedLoop(p, model, trajectory="circle", compile=compile)
    tr = cl.run(300).to_npz_dict()
    expected, _ = ReferenceStream("circle", p.physical, p.dt, staging=staging).rollout(300)
    np.testing.assert_allclose(tr["x_ref"], expected.numpy(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("staging", ["stage-times", "zoh"])
def test_batched_rollouts_are_the_streams_rollouts(staging):
    p = PhysicalParams()
    xs, ks = rollouts(TRAJECTORIES, p, 0.01, 300, staging=staging)
    assert xs.shape == (3, 300, 18) and ks.shape == (3, 300, 9)
    for name, x, k in zip(TRAJECTORIES, xs, ks):
        x_s, k_s = ReferenceStream(name, p, 0.01, staging=staging).rollout(300)
        torch.testing.assert_close(x, x_s, rtol=0, atol=1e-13)
        torch.testing.assert_close(k, k_s, rtol=0, atol=0)
    with pytest.raises(ValueError, match="trajectory"):
        rollouts(("spiral",), p, 0.01, 10)
