"""Controllers the closed loop flies: the ``Controller`` Protocol, a registry by name and
``make_controller`` that builds one from a spec.

A controller is any callable of batched tensors

    zeta = controller(x, x_ref, k_ref, t, error=None)

- x: (B, 18) the state; x_ref: (B, 18) or (1, 18) the reference x*; k_ref: (B, 9) or (9,) the
  feed-forward k* (the reference object the N-CCM sees); t: () the step's start time [s];
- error: (B, 18) or None. None: x - x_ref. The authors' staging (``ControllerParams.error_hold``)
  passes the step-start error held over the RK4 stages; a controller may use it or ignore it;
- returns zeta: (B, 9), the drones' force command df_L (their weight is compensated apart). The
  UDE's compensation is added to it, and the attitude loop flies the sum, whatever the controller.

The step may be traced by ``torch.compile``: keep a controller pure tensor code, with no Python
branching on tensor values. An optional class attribute ``certified = True`` marks a
contraction-certified law (the N-CCM): only those get a campaign's error bound.

Built-in kinds (``make_controller``'s spec strings):

- ``ccm`` or ``ccm:NAME``: the N-CCM of a checkpoint (a name in the models folder or a path;
  ``ccm`` alone: the folder's default);
- ``lqr``: LQR on the model linearized at hover, k* as feed-forward (``sim_core.controllers.lqr``);
- ``geometric``: the cooperative geometric controller of Lee, Sreenath and Kumar (CDC 2013)
  for a point-mass payload (``sim_core.controllers.geometric``).

``register(name, factory)`` adds a kind by name (a user's own class, for a campaign arm or a
scenario); from Python any object that satisfies the Protocol can be passed directly.
"""

from __future__ import annotations

import copy
import os
from typing import TYPE_CHECKING, Callable, Protocol, runtime_checkable

import torch

if TYPE_CHECKING:
    from sim_core.params import SimParams

__all__ = [
    "BUILT_IN",
    "Controller",
    "ControllerFactory",
    "CCMController",
    "certified",
    "flown",
    "kind_of",
    "make_controller",
    "names",
    "parse_spec",
    "register",
]


@runtime_checkable
class Controller(Protocol):
    """A batched control law; see the module's docstring for the shapes."""

    def __call__(
        self, x: torch.Tensor, x_ref: torch.Tensor, k_ref: torch.Tensor, t: torch.Tensor, error: torch.Tensor | None = None
    ) -> torch.Tensor: ...


# factory(params, arg, models_dir) -> Controller; arg is what follows "name:" in a spec (or None)
ControllerFactory = Callable[["SimParams", "str | None", "str | os.PathLike | None"], Controller]
_REGISTRY: dict[str, ControllerFactory] = {}
BUILT_IN = ("ccm", "lqr", "geometric")  # the kinds every process has; others are registered by code
MAX_SPEC = 255


class CCMController:
    """The N-CCM law of ``model`` (a ``CCMModel``): tanh(a K2 tanh(K1 e)) f_b + k*."""

    certified = True
    kind = "ccm"

    def __init__(self, model) -> None:
        self.model = model

    def __call__(self, x, x_ref, k_ref, t, error=None):
        return self.model.feedback(x, x_ref, error) + k_ref


def flown(model, params: "SimParams"):
    """A copy of ``model`` (a ``CCMModel``) as a run flies it: the run's control bound f_b,
    saturation a and network precision (the preset decides them, not the checkpoint), as
    ``ClosedLoop.set_model`` flies a checkpoint."""
    c = params.controller
    m = copy.deepcopy(model).to(getattr(torch, c.network_dtype))
    m.f_b, m.a = float(c.f_b), float(c.a)
    return m.requires_grad_(False)


def register(name: str, factory: ControllerFactory) -> None:
    """Make ``name`` a controller kind: ``factory(params, arg, models_dir)`` builds it, where arg
    is the text after ``name:`` in a spec (None without one). Replaces a kind of that name,
    except the built-in ones."""
    if not name.isidentifier():
        raise ValueError(f"controller name {name!r}: use letters, digits and underscores")
    if name in BUILT_IN:
        raise ValueError(f"controller {name!r} is built in and cannot be replaced")
    _REGISTRY[name] = factory


def names() -> tuple[str, ...]:
    """The known controller kinds, built-in ones first."""
    return BUILT_IN + tuple(sorted(_REGISTRY))


def parse_spec(spec: str) -> tuple[str, str | None]:
    """'kind' or 'kind:ARG' -> (kind, ARG or None); ValueError (one line) for an unknown kind."""
    if not isinstance(spec, str) or not spec or len(spec) > MAX_SPEC:
        raise ValueError(f"controller spec must be a non-empty string of at most {MAX_SPEC} characters, got {spec!r}")
    kind, sep, arg = spec.partition(":")
    if kind not in names():
        raise ValueError(f"unknown controller {kind!r}; choose one of {', '.join(names())} (ccm:NAME for a checkpoint)")
    if sep and not arg:
        raise ValueError(f"controller {spec!r}: nothing after ':'")
    if arg and kind in ("lqr", "geometric"):
        raise ValueError(f"controller {kind!r} takes no argument (got {spec!r})")
    return kind, (arg or None)


def make_controller(spec, *, params: "SimParams", models_dir: str | os.PathLike | None = None) -> Controller:
    """The controller a spec means, designed for ``params`` (the model it controls, f_b).

    spec: a string (``ccm``, ``ccm:NAME``, ``lqr``, ``geometric`` or a registered name, with
    ``:ARG`` if it takes one), a ``CCMModel`` (flown as the N-CCM, ``flown``), or a
    ``Controller`` object (returned as it is). Raises ValueError or FileNotFoundError with one line.
    """
    from sim_core.ccm.model import CCMModel

    if isinstance(spec, CCMModel):
        return CCMController(flown(spec, params))
    if not isinstance(spec, str):
        if callable(spec):
            return spec
        raise ValueError(f"controller: expected a spec string or a callable, got {type(spec).__name__}")
    kind, arg = parse_spec(spec)
    if kind == "ccm":
        from sim_core import assets
        from sim_core.ccm.checkpoint import load_checkpoint

        model, _ = load_checkpoint(assets.checkpoint_path(arg, assets.models_dir(models_dir)))
        return CCMController(flown(model, params))
    if kind == "lqr":
        from sim_core.controllers.lqr import LQRController

        return LQRController(params)
    if kind == "geometric":
        from sim_core.controllers.geometric import GeometricController

        return GeometricController(params)
    return _REGISTRY[kind](params, arg, models_dir)


def certified(controller) -> bool:
    """Whether a controller is contraction-certified (its class says ``certified = True``)."""
    return bool(getattr(controller, "certified", False))


def kind_of(spec: str | None) -> str:
    """The kind of a spec string (None: the default, ``ccm``)."""
    return "ccm" if spec is None else parse_spec(spec)[0]


def saturate(feedback: torch.Tensor, f_b: float) -> torch.Tensor:
    """Each feedback component clipped to [-f_b, f_b]: the N-CCM's law is bounded by f_b per
    component (tanh(.) f_b), so the baselines get the same authority."""
    return feedback.clamp(-f_b, f_b)
