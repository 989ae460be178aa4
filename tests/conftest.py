"""Shared test helpers: where the recorded data lies and where artifacts (screenshots, logs) go."""

from __future__ import annotations

import atexit
import shutil
import tempfile
from pathlib import Path

import pytest
import torch

# Small tensors: threads only add contention on a 2-core machine shared with other work.
torch.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "artifacts"
# The authors' checkpoint and their recorded traces (tests/data/README.md says what each holds)
DATA = REPO / "tests" / "data"
AUTHORS = DATA / "acc2026_model_best.pth.tar"


class PickledController(torch.nn.Module):
    """A whole module saved with torch.save: loading it would run this file's code."""

    def __init__(self) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(30, 8), torch.nn.Tanh(), torch.nn.Linear(8, 9))


def _pickled_module() -> Path:
    root = Path(tempfile.mkdtemp(prefix="slungsim-tests-"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    path = root / "pickled_module.pth.tar"
    torch.save(PickledController(), path)
    return path


# A checkpoint that only unpickling arbitrary code could read: every loader must refuse it.
PICKLED = _pickled_module()


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    """artifacts/ at the repository root (gitignored), created on demand."""
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS
