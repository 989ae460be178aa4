"""The pool of hard samples the trainer revisits between its passes over the data.

Once the model satisfies the conditions on most samples, a step's screen finds a few per cent
of its batch hinge-active, and the rest of the step's cost buys no gradient. Only active
samples contribute to the loss, so a step on active samples alone follows the same gradient at a
fraction of the cost. The pool keeps the training indices that were active when last screened:
every ordinary step adds its active ones, every hard step draws from the pool, and a sample the
hard step finds satisfied leaves it (the next pass over the data screens it again).
"""

from __future__ import annotations

import torch


class HardPool:
    """Training-set indices whose hinge was active when last screened (most recent last).

    capacity: the most recent this many are kept. indices (a saved pool, e.g. from a resume
    state) must be a 1-D long tensor of values in [0, n) when n, the training set's size, is given.
    """

    def __init__(self, capacity: int, indices: torch.Tensor | None = None, *, n: int | None = None) -> None:
        if capacity < 1:
            raise ValueError(f"pool capacity must be at least 1 (got {capacity})")
        if indices is None:
            indices = torch.zeros(0, dtype=torch.long)
        elif not (isinstance(indices, torch.Tensor) and indices.dim() == 1 and indices.dtype == torch.long) or (
            n is not None and indices.numel() and not (int(indices.min()) >= 0 and int(indices.max()) < n)
        ):
            raise ValueError("the hard-sample pool is not a list of training indices")
        self.capacity = int(capacity)
        self.indices = indices[-self.capacity :]

    def __len__(self) -> int:
        return self.indices.numel()

    def to(self, device: torch.device | str) -> "HardPool":
        self.indices = self.indices.to(device)
        return self

    def add(self, idx: torch.Tensor, active: torch.Tensor) -> None:
        """Add the active ones of a screened batch: idx (B,) long, active (B,) bool."""
        self.indices = torch.cat([self.indices, idx[active].to(self.indices.device)])[-self.capacity :]

    def draw(self, n: int, gen: torch.Generator) -> torch.Tensor:
        """Positions in the pool (not training indices) of up to n distinct members: (<= n,) long."""
        return torch.randperm(len(self), generator=gen)[:n].to(self.indices.device)

    def settle(self, pick: torch.Tensor, still_active: torch.Tensor) -> None:
        """Drop the drawn members (positions ``pick``) that the hard step found satisfied."""
        keep = torch.ones(len(self), dtype=torch.bool, device=self.indices.device)
        keep[pick[~still_active]] = False
        self.indices = self.indices[keep]
