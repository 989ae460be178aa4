"""Neural CCM controller: networks, checkpoints, trainer and certifier.

``load(path=None)`` gives a float64 model with ``metric(x) -> W (B, 18, 18)`` and
``control(x, x_ref, u_ref) -> zeta (B, 9)``; both are plain torch and work under
``torch.func.vmap`` and ``torch.func.jacrev`` (per-sample x (18,) -> W (18, 18), zeta (9,)).
"""

from __future__ import annotations

import os
from sim_core import assets
from sim_core.assets import shipped_models_dir
from sim_core.ccm.checkpoint import CheckpointError, load_checkpoint
from sim_core.ccm.model import CCMModel

DEFAULT_CHECKPOINT = shipped_models_dir() / assets.DEFAULT_CHECKPOINT


def load(
    path: str | os.PathLike | None = None,
    *,
    models_dir: str | os.PathLike | None = None,
    f_b: float | None = None,
    a: float | None = None,
) -> CCMModel:
    """The checkpoint ``path`` (a file in either format, or a name in the models folder), or the
    models folder's default, ``ccm_default.pt``.

    models_dir: folder for bare names (default: $SLUNGSIM_MODELS_DIR, else the shipped models).
    f_b, a override the stored control bound and saturation factor.
    Raises CheckpointError, or FileNotFoundError when nothing matches the name.
    """
    model, _ = load_checkpoint(assets.checkpoint_path(path, assets.models_dir(models_dir)), f_b=f_b, a=a)
    return model


__all__ = ["DEFAULT_CHECKPOINT", "CCMModel", "CheckpointError", "load"]
