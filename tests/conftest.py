"""Session set-up and fixtures; the helpers the test modules share are in support.py."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

# Small tensors: threads only add contention on a 2-core machine shared with other work.
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def artifacts_dir(tmp_path_factory) -> Path:
    """Where screenshots go: $SLUNGSIM_TEST_ARTIFACTS when set (to keep them), else a temporary folder."""
    keep = os.environ.get("SLUNGSIM_TEST_ARTIFACTS")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        return Path(keep)
    return tmp_path_factory.mktemp("artifacts")
