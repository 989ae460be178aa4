"""The trainer's pool of hard samples."""

from __future__ import annotations

import pytest
import torch

from sim_core.ccm.hard import HardPool


def test_add_keeps_the_active_ones_and_the_most_recent():
    pool = HardPool(4)
    pool.add(torch.tensor([10, 11, 12, 13]), torch.tensor([True, False, True, False]))
    assert pool.indices.tolist() == [10, 12]
    pool.add(torch.tensor([20, 21, 22]), torch.tensor([True, True, True]))
    assert pool.indices.tolist() == [12, 20, 21, 22]  # capacity 4: the oldest went


def test_draw_is_distinct_members_and_settle_drops_the_satisfied():
    pool = HardPool(100, torch.arange(50, 60))
    gen = torch.Generator().manual_seed(0)
    pick = pool.draw(6, gen)
    assert pick.numel() == 6 and pick.unique().numel() == 6 and int(pick.max()) < 10
    drawn = pool.indices[pick]
    still = torch.tensor([True, False, True, False, False, True])
    pool.settle(pick, still)
    assert len(pool) == 7
    left = set(pool.indices.tolist())
    assert set(drawn[still].tolist()) <= left and not set(drawn[~still].tolist()) & left
    assert pool.draw(50, gen).numel() == 7  # never more than the pool holds


def test_capacity_must_be_positive_and_a_saved_pool_must_be_indices():
    with pytest.raises(ValueError, match="capacity"):
        HardPool(0)
    for bad in (torch.tensor([0.5]), torch.tensor([[1, 2]]), torch.tensor([3, 10]), torch.tensor([-1])):
        with pytest.raises(ValueError, match="training indices"):
            HardPool(8, bad, n=10)
    assert HardPool(8, torch.tensor([3, 9]), n=10).indices.tolist() == [3, 9]

