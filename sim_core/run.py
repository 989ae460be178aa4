"""Run-and-get-traces: one call from a preset (or parameters) to the recorded traces.

    >>> import sim_core
    >>> tr = sim_core.simulate("figure8", duration=10.0)
    >>> tr.to_npz_dict()["payload_error"].shape
    (1000, 3)
"""

from __future__ import annotations

import os

import numpy as np
import torch

from sim_core import assets
from sim_core.ccm.checkpoint import load_checkpoint
from sim_core.ccm.model import CCMModel
from sim_core.closed_loop import ClosedLoop
from sim_core.controllers import Controller, make_controller
from sim_core.params import PlantParams, SimParams, preset, with_plant
from sim_core.reference import ReferenceMode
from sim_core.traces import Traces


def with_switches(params: SimParams, *, ude: bool | None = None, attitude: bool | None = None) -> SimParams:
    """params with the UDE and/or the attitude loop switched on or off (None keeps the setting)."""
    upd = {}
    if ude is not None:
        upd["ude"] = params.ude.model_copy(update={"enabled": ude})
    if attitude is not None:
        upd["attitude"] = params.attitude.model_copy(update={"enabled": attitude})
    return params.model_copy(update=upd)


def simulate(
    trajectory: str = "figure8",
    *,
    duration: float = 63.0,
    params: SimParams | str = "paper",
    checkpoint: CCMModel | str | os.PathLike | None = None,
    controller: str | Controller | None = None,
    models_dir: str | os.PathLike | None = None,
    ude: bool | None = None,
    attitude: bool | None = None,
    plant: PlantParams | dict | None = None,
    batch: int = 1,
    x0: torch.Tensor | None = None,
    seed: int = 0,
    reference: ReferenceMode = "rk4",
    compile: bool = False,
    progress: bool = False,
) -> Traces:
    """Fly ``duration`` seconds of the closed loop headless and return its traces.

    params: a ``SimParams`` or a preset name (``paper``, ``acc2026-code``).
    checkpoint: a loaded model, a checkpoint file, a name in the models folder, or None for
        the folder's default (``ccm_default.pt``).
    controller: what flies instead of the checkpoint's N-CCM: a spec (``lqr``, ``geometric``,
        ``ccm:NAME``, a registered name) or any ``sim_core.controllers.Controller`` object.
    ude, attitude: switch the UDE / the attitude loop (None keeps the preset's setting).
    plant: the flown plant's overrides, e.g. ``{"physical": {"m_p": 1.69}}`` (``PlantParams``);
        the controller, reference and UDE keep the preset's model.
    batch, x0: B scenarios; x0 (18,) or (B, 18), default the reference's initial state.
    Scenarios that leave the model's domain are frozen and marked in ``Traces.alive`` /
    ``Traces.reason``; the run goes on for the others.
    """
    p = preset(params) if isinstance(params, str) else params
    p = with_plant(with_switches(p, ude=ude, attitude=attitude), plant)
    if controller is not None:
        if checkpoint is not None:
            raise ValueError("give checkpoint or controller, not both (controller 'ccm:NAME' names a checkpoint)")
        model = make_controller(controller, params=p, models_dir=models_dir)
    elif isinstance(checkpoint, CCMModel):
        model = checkpoint
    else:
        model, _ = load_checkpoint(assets.checkpoint_path(checkpoint, assets.models_dir(models_dir)))
    if x0 is not None:
        x0 = torch.as_tensor(x0, dtype=torch.float64)
        batch = x0.shape[0] if x0.dim() == 2 else batch
    cl = ClosedLoop(p, model, trajectory=trajectory, batch=batch, x0=x0, seed=seed, reference_mode=reference, compile=compile)
    return cl.run(int(round(duration / p.dt)), progress=progress, stop_when_all_dead=False)


def certificate_signals(
    traces: dict[str, np.ndarray],
    model: CCMModel,
    params: SimParams,
    *,
    trajectory: str,
    reference: ReferenceMode = "rk4",
    lam: float = 0.5,
) -> dict[str, np.ndarray]:
    """The contraction certificate along a recorded run (``Traces.to_npz_dict()``'s layout):
    ``ccm_max_eig`` and ``ccm_energy``, (N,) or (B, N), from ``sim_core.ccm.monitor``.

    Evaluated in float64 with the checkpoint's metric and the law the run flew (the preset's
    f_b and a), at the recorded x, x* and the feed-forward k*(t_i) the loop used.
    """
    from sim_core.ccm.monitor import flown_model, trace_certificate
    from sim_core.reference import reference_feedforward

    c = params.controller
    t = torch.as_tensor(traces["t"], dtype=torch.float64)
    k = reference_feedforward(trajectory, t, params.physical, reference).numpy()  # (N, 9)
    x = traces["x"]
    k = np.broadcast_to(k, (*x.shape[:-1], 9)).copy()  # torch refuses read-only views
    eig, energy = trace_certificate(flown_model(model, f_b=c.f_b, a=c.a), x, traces["x_ref"], k, lam=lam, p=params.physical)
    return {"ccm_max_eig": eig, "ccm_energy": energy}
