"""Shared test helpers: where artifacts (screenshots, logs) go."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

# Small tensors: threads only add contention on a 2-core machine shared with other work.
torch.set_num_threads(1)

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    """artifacts/ at the repository root (gitignored), created on demand."""
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS

REPO = Path(__file__).resolve().parents[1]
# ../shared beside the checkout, as laid out for sessions and for CI
SHARED = REPO.parent / "shared"
