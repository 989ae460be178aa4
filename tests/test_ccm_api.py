"""``sim_core.ccm.load``: plain torch, and correct under torch.func.vmap / jacrev."""

from __future__ import annotations

import pytest
import torch
from torch.func import jacrev, vmap

from sim_core.ccm import CheckpointError, load
from sim_core.ccm.data import generator, sample_training
from sim_core.ccm.jacobians import controller_jacobian, loop_jacobian
from sim_core.params import PhysicalParams

from support import AUTHORS as _AUTHORS, PICKLED as _PICKLED

AUTHORS = str(_AUTHORS)
PICKLED = str(_PICKLED)
SOURCES = [AUTHORS, None]  # None: the shipped default


@pytest.fixture(scope="module")
def batch():
    return sample_training(5, generator("validate", 99), PhysicalParams())


@pytest.mark.parametrize("source", SOURCES, ids=lambda s: "default" if s is None else "authors")
def test_load_gives_metric_and_control(source, batch):
    x, x_ref, u_ref = batch
    m = load(source)
    W = m.metric(x)
    assert W.shape == (5, 18, 18) and W.dtype == torch.float64
    torch.testing.assert_close(W, W.transpose(-1, -2))
    zeta = m.control(x, x_ref, u_ref)
    assert zeta.shape == (5, 9)
    torch.testing.assert_close(m.control(x_ref, x_ref, u_ref), u_ref)  # zero error -> k*


@pytest.mark.parametrize("source", SOURCES, ids=lambda s: "default" if s is None else "authors")
@pytest.mark.parametrize("no_grad", [False, True])
def test_vmap_and_jacrev(source, batch, no_grad):
    x, x_ref, u_ref = batch
    m = load(source)
    ctx = torch.no_grad() if no_grad else torch.enable_grad()
    with ctx:
        W = vmap(m.metric)(x)
        zeta = vmap(m.control)(x, x_ref, u_ref)
        K = vmap(jacrev(m.control))(x, x_ref, u_ref)
        dW = vmap(jacrev(m.metric))(x)
    torch.testing.assert_close(W, m.metric(x))
    torch.testing.assert_close(zeta, m.control(x, x_ref, u_ref))
    torch.testing.assert_close(K, controller_jacobian(m, x, x_ref)[1], rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(dW, loop_jacobian(m.metric, x), rtol=1e-10, atol=1e-12)


def test_load_refuses_what_is_not_a_checkpoint(tmp_path):
    bad = tmp_path / "x.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        load(bad)
    with pytest.raises(CheckpointError):
        load(PICKLED)
