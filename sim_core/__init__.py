"""slungsim's simulation core: three quadrotors carrying a slung payload under a neural CCM
controller, a UDE and per-drone attitude loops, as batched torch.

The public surface, for scripts and notebooks:

- parameters: ``preset(name)`` gives a ``SimParams`` (``paper`` or ``acc2026-code``); its parts
  (``PhysicalParams``, ``ControllerParams``, ``UDEParams``, ...) are frozen pydantic models,
  changed with ``model_copy(update=...)``;
- ``ccm.load(path_or_name)``: a checkpoint's networks (``metric``, ``control``);
- ``ClosedLoop(params, model, trajectory=..., batch=...)``: the stepping object (``step``,
  ``run``, ``reset``, ``set_ude``, ``set_model``, ``set_controller``, ``snapshot``);
- ``sim_core.controllers``: the ``Controller`` Protocol any control law satisfies, the N-CCM's
  adapter, the ``lqr`` and ``geometric`` baselines, ``make_controller(spec, params=...)`` and
  ``register(name, factory)``; ``simulate(..., controller=...)`` flies one;
- ``simulate(trajectory, duration=..., plant=..., ...)``: run headless and get the ``Traces``,
  whose ``to_npz_dict()`` gives numpy arrays and ``plot(path)`` the paper-style figure;
  ``plant`` (``PlantParams``) flies a plant apart from the model;
- ``load_scenario(path)`` / ``Scenario`` and ``run_scenario(scenario)``: a run and its timeline
  of events as a YAML or JSON document (``sim_core.recording`` replays recorded runs);
- ``sim_core.campaign``: Monte-Carlo campaigns (``load(path)``, ``run_campaign(campaign, out)``),
  imported on its own;
- ``sim_core.envs``: the Gymnasium environment ``slungsim/SlungPayload-v0`` (residual control),
  imported on its own.

Examples are in ``examples/`` of the repository.
"""

from sim_core import ccm, controllers
from sim_core.closed_loop import ClosedLoop
from sim_core.params import (
    PRESET_NAMES,
    AttitudeParams,
    ControllerParams,
    DisturbanceParams,
    NoiseParams,
    PhysicalParams,
    PlantParams,
    SimParams,
    UDEParams,
    preset,
)
from sim_core.reference import TRAJECTORIES
from sim_core.run import simulate, with_switches
from sim_core.scenario import Scenario, load_scenario, run_scenario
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
    "PlantParams",
    "Scenario",
    "SimParams",
    "Traces",
    "UDEParams",
    "ccm",
    "controllers",
    "load_scenario",
    "preset",
    "run_scenario",
    "simulate",
    "with_switches",
]
