"""Neural CCM controller: networks, checkpoints, trainer and certifier.

``load(path=None)`` gives a float64 model with ``metric(x) -> W (B, 18, 18)`` and
``control(x, x_ref, u_ref) -> zeta (B, 9)``; both are plain torch and work under
``torch.func.vmap`` and ``torch.func.jacrev`` (per-sample x (18,) -> W (18, 18), zeta (9,)).
"""

from __future__ import annotations

import os
from pathlib import Path

from sim_core.ccm.checkpoint import CheckpointError, load_checkpoint
from sim_core.ccm.model import CCMModel

DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[2] / "models" / "ccm_default.pt"


def load(path: str | os.PathLike | None = None, *, f_b: float | None = None, a: float | None = None) -> CCMModel:
    """The checkpoint at ``path`` (either format), or the shipped default ``models/ccm_default.pt``.

    f_b, a override the stored control bound and saturation factor. Raises CheckpointError.
    """
    model, _ = load_checkpoint(DEFAULT_CHECKPOINT if path is None else path, f_b=f_b, a=a)
    return model


__all__ = ["DEFAULT_CHECKPOINT", "CCMModel", "CheckpointError", "load"]
