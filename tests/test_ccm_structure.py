"""The structured metric makes C2 hold by construction; the checkpoint format carries the arch."""

from __future__ import annotations

import io

import pytest
import torch

from sim_core.ccm.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from sim_core.ccm.data import Samples, generator, sample_training
from sim_core.ccm.losses import conditions
from sim_core.ccm.model import StructuredCCMModel, build_model
from sim_core.params import PhysicalParams

from support import AUTHORS as _AUTHORS

P = PhysicalParams()
AUTHORS = str(_AUTHORS)


def _random_structured(seed: int) -> StructuredCCMModel:
    torch.manual_seed(seed)
    m = build_model("c3m-structured").to(torch.float64)
    with torch.no_grad():
        for prm in m.parameters():
            prm.mul_(2.0)
    return m


@pytest.mark.parametrize("seed", [0, 1])
def test_c2_vanishes_by_construction(seed):
    m = _random_structured(seed)
    x, x_ref, u_ref = sample_training(16, generator("validate", seed), P)
    c = conditions(m, Samples.build(x, x_ref, u_ref, P), with_c2=True)
    assert c.C2.abs().max().item() < 1e-12
    # while the unstructured metric of the same size does violate it
    torch.manual_seed(seed)
    other = build_model("acc2026").to(torch.float64)
    assert conditions(other, Samples.build(x, x_ref, u_ref, P), with_c2=True).C2.abs().max().item() > 1e-4


def test_position_block_ignores_velocities_and_metric_is_bounded_below():
    m = _random_structured(2)
    x, _, _ = sample_training(32, generator("validate", 7), P)
    y = x.clone()
    y[:, 9:] = torch.randn(32, 9, dtype=torch.float64)
    y[:, :3] += 5.0
    W, Wy = m.metric(x), m.metric(y)
    torch.testing.assert_close(W[:, :9, :9], Wy[:, :9, :9], rtol=0, atol=1e-13)
    assert (W[:, :9, 9:] - Wy[:, :9, 9:]).abs().max() > 1e-3  # the rest does depend on them
    assert torch.linalg.eigvalsh(W).min() >= m.w_lb - 1e-12


def test_sample_streams_never_share_samples():
    a = sample_training(64, generator("train", 0), P)[0]
    b = sample_training(64, generator("certify", 0), P)[0]
    c = sample_training(64, generator("train", 0), P)[0]
    assert torch.equal(a, c)
    assert torch.cdist(a, b).min() > 1e-6


def test_structured_checkpoint_round_trip(tmp_path):
    m = _random_structured(3).float()
    path = tmp_path / "m.pt"
    save_checkpoint(path, m, card={"note": "test"})
    loaded, info = load_checkpoint(path)
    assert isinstance(loaded, StructuredCCMModel) and info["arch"] == "c3m-structured"
    assert info["card"] == {"note": "test"}
    x, x_ref, u_ref = sample_training(8, generator("validate", 3), P)
    ref = m.to(torch.float64)
    torch.testing.assert_close(loaded.metric(x), ref.metric(x))
    torch.testing.assert_close(loaded.control(x, x_ref, u_ref), ref.control(x, x_ref, u_ref))


def test_authors_checkpoint_still_loads_as_their_architecture():
    m, info = load_checkpoint(AUTHORS, f_b=5.0)
    assert info["format"] == "acc2026" and info["arch"] == "acc2026" and m.f_b == 5.0
    assert not m.c2_by_construction


def test_unknown_arch_and_mismatched_weights_are_refused(tmp_path):
    m = build_model("c3m-structured")
    path = tmp_path / "m.pt"
    save_checkpoint(path, m)
    obj = torch.load(path, weights_only=True)
    obj["controller"]["arch"] = "transformer"
    buf = io.BytesIO()
    torch.save(obj, buf)
    with pytest.raises(CheckpointError, match="unknown metric architecture"):
        load_checkpoint(buf.getvalue())
    obj["controller"]["arch"] = "acc2026"  # structured weights under the authors' arch name
    buf = io.BytesIO()
    torch.save(obj, buf)
    with pytest.raises(CheckpointError, match="keys differ|shape"):
        load_checkpoint(buf.getvalue())


def test_small_error_share_reaches_the_reference():
    from sim_core.ccm.data import ERROR_HALF

    def share_small(frac: float) -> float:
        x, x_ref, _ = sample_training(4000, generator("validate", 8), P, small_error_fraction=frac)
        return (((x - x_ref) / ERROR_HALF).abs().amax(-1) < 0.5).double().mean().item()

    assert share_small(0.0) < 1e-3  # the authors' box: all 18 errors small together almost never
    assert 0.15 < share_small(0.5) < 0.4
