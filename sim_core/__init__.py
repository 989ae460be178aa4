"""slungsim's simulation core: three quadrotors carrying a slung payload under a neural CCM
controller, a UDE and per-drone attitude loops, as batched torch.

The public surface, for scripts and notebooks:

- parameters: ``preset(name)`` gives a ``SimParams`` (``paper`` or ``acc2026-code``); its parts
  (``PhysicalParams``, ``ControllerParams``, ``UDEParams``, ...) are frozen pydantic models,
  changed with ``model_copy(update=...)``;
- ``ccm.load(path_or_name)``: a checkpoint's networks (``metric``, ``control``);
- ``ClosedLoop(params, model, trajectory=..., batch=...)``: the stepping object (``step``,
  ``run``, ``reset``, ``set_ude``, ``set_model``, ``snapshot``);
- ``simulate(trajectory, duration=..., ...)``: run headless and get the ``Traces``, whose
  ``to_npz_dict()`` gives numpy arrays and ``plot(path)`` the paper-style figure.

Examples are in ``examples/`` of the repository.
"""

from sim_core import ccm
from sim_core.closed_loop import ClosedLoop
from sim_core.params import (
    PRESET_NAMES,
    AttitudeParams,
    ControllerParams,
    DisturbanceParams,
    NoiseParams,
    PhysicalParams,
    SimParams,
    UDEParams,
    preset,
)
from sim_core.reference import TRAJECTORIES
from sim_core.run import simulate, with_switches
from sim_core.traces import Traces

__all__ = [
    "PRESET_NAMES",
    "TRAJECTORIES",
    "AttitudeParams",
    "ClosedLoop",
    "ControllerParams",
    "DisturbanceParams",
    "NoiseParams",
    "PhysicalParams",
    "SimParams",
    "Traces",
    "UDEParams",
    "ccm",
    "preset",
    "simulate",
    "with_switches",
]
