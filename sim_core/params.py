"""Parameters of the closed loop: one pydantic source of defaults, with named presets.

The ``paper`` preset is what the paper states; ``acc2026-code`` is what the authors' published
code runs, down to the orderings that their recorded runs (``tests/data``) depend on.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

PRESET_NAMES = ("paper", "acc2026-code")
FeedforwardStaging = Literal["stage-times", "zoh"]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PhysicalParams(_Model):
    """Masses, cable and inertia (paper's simulation section)."""

    m_p: float = Field(1.3, gt=0, le=100, description="payload mass [kg]")
    m_q: float = Field(1.5, gt=0, le=100, description="mass of each drone [kg]")
    l: float = Field(0.98, gt=0, le=20, description="cable length [m]")
    g: float = Field(9.81, gt=0, le=100, description="gravity [m/s^2]")
    theta_z_deg: float = Field(15.0, gt=0, lt=80, description="nominal cable angle from vertical [deg]")
    J: tuple[float, float, float] = Field((0.1, 0.1, 0.3), description="drone inertia diagonal [kg m^2]")

    @property
    def m_t(self) -> float:
        return self.m_p + 3 * self.m_q

    @property
    def r_nominal(self) -> float:
        """Length of a nominal cable projection, l sin(theta_z)."""
        return self.l * math.sin(math.radians(self.theta_z_deg))


class ControllerParams(_Model):
    """Saturated N-CCM law: zeta = tanh(a K2 tanh(K1 e)) f_b + k*."""

    f_b: float = Field(3.0, gt=0, le=50, description="control bound [N]")
    a: float = Field(0.3, gt=0, le=10, description="saturation factor")
    error_hold: bool = Field(
        False,
        description="authors' RK4 staging: keep the step-start error x_i - x*_i in every stage",
    )
    network_dtype: Literal["float32", "float64"] = Field(
        "float32",
        description=(
            "precision of the flown networks (the rest of the loop is float64). float32 is what"
            " the authors' code flies, and it halves the ~1.5 MB of weights read every step"
        ),
    )


class UDEParams(_Model):
    enabled: bool = True
    kappa: float = Field(1.0, gt=0, le=100, description="drone estimator rate kappa_j")
    lambda_T: float = Field(1.0, gt=0, le=100, description="payload-effective estimator rate")
    allocation: Literal["n", "l"] = Field(
        "n", description="'n': unit cable vectors n_j (paper); 'l': raw l_j (authors' code)"
    )
    start_step: int = Field(0, ge=0, le=1000, description="first step whose update changes the estimates")
    zero_initial_momentum: bool = Field(
        True,
        description=(
            "start the integral at the momentum of the first update, so delta_hat_T starts at 0;"
            " the authors' code starts it at 0, so delta_hat_T starts at lambda_T times the momentum"
        ),
    )


class AttitudeParams(_Model):
    enabled: bool = True
    b_r: float = Field(0.5, gt=0, le=100)
    b_omega: float = Field(2.0, gt=0, le=100)
    quat_norm_gain: float = Field(100.0, ge=0, le=1e4, description="gain of the |q| = 1 restoring term")
    omega_d_formula: Literal["difference", "skew"] = Field(
        "difference",
        description=(
            "omega_d from consecutive desired rotations: 'difference': (R_d^T (R_d - R_prev) / dt)^v"
            " (paper); 'skew': the skew part of (R_prev^T R_d - I) / dt, as the authors' code does"
        ),
    )
    staging: Literal["zoh", "per-stage"] = Field(
        "zoh",
        description=(
            "'zoh': command held over the step, rotation integrated with the payload (paper);"
            " 'per-stage': the authors' per-RK-stage attitude sub-step"
        ),
    )


class ReferenceParams(_Model):
    """How the RK4 reference x*(t) is integrated from the feed-forward k*(t)."""

    feedforward_staging: FeedforwardStaging = Field(
        "stage-times",
        description=(
            "'stage-times': k* at t_i, t_i + dt/2, t_i + dt in the RK4 stages (paper);"
            " 'zoh': k*(t_i) held over the whole step, as the authors' code integrates x*"
        ),
    )


class CCMParams(_Model):
    """Contraction-metric constants used by training and certification."""

    lam: float = Field(0.5, ge=0, le=10, description="contraction rate lambda")
    w_lb: float = Field(0.1, gt=0, le=10)
    w_ub: float = Field(10.0, gt=0, le=1e3)


class NoiseParams(_Model):
    kind: Literal["none", "uniform", "gaussian"] = "none"
    scale: float = Field(0.3, ge=0, le=50, description="'uniform': scale*U(0,1); 'gaussian': scale*N(0,1) [N]")
    off_at: float | None = Field(None, ge=0, le=1e6, description="time after which the noise is zero [s]")


PAPER_DELTA_C = (0.3, -0.2, 0.5) + (0.3,) * 9


class DisturbanceParams(_Model):
    constant: tuple[float, ...] = Field(PAPER_DELTA_C, min_length=12, max_length=12, description="delta_c [N]")
    noise: NoiseParams = NoiseParams()


class DragParams(_Model):
    """Quadratic drag F = 0.5 rho CdA |v_air - v| (v_air - v) on each body."""

    rho: float = Field(1.225, gt=0, le=10, description="air density [kg/m^3]")
    cda_payload: float = Field(0.02, ge=0, le=10, description="payload drag area Cd*A [m^2]")
    cda_drone: float = Field(0.04, ge=0, le=10, description="drone drag area Cd*A [m^2]")


class PhysicalOverrides(_Model):
    """The flown plant's masses, cable length and inertia where they differ from the model's."""

    m_p: float | None = Field(None, gt=0, le=100, description="payload mass [kg]")
    m_q: float | None = Field(None, gt=0, le=100, description="mass of each drone [kg]")
    l: float | None = Field(None, gt=0, le=20, description="cable length [m]")
    J: tuple[Annotated[float, Field(gt=0, le=100)], Annotated[float, Field(gt=0, le=100)], Annotated[float, Field(gt=0, le=100)]] | None = Field(
        None, description="drone inertia diagonal [kg m^2]"
    )


class DragOverrides(_Model):
    """The flown plant's drag coefficients where they differ from the model's."""

    rho: float | None = Field(None, gt=0, le=10, description="air density [kg/m^3]")
    cda_payload: float | None = Field(None, ge=0, le=10, description="payload drag area Cd*A [m^2]")
    cda_drone: float | None = Field(None, ge=0, le=10, description="drone drag area Cd*A [m^2]")


class PlantParams(_Model):
    """What the simulated plant flies with, apart from the nominal model.

    The controller, the reference and the UDE keep ``SimParams.physical`` (the model they were
    designed on); only the integrated rigid bodies, their drag and the domain check read these.
    An unset field keeps the nominal value.
    """

    physical: PhysicalOverrides = PhysicalOverrides()
    drag: DragOverrides = DragOverrides()


class SimParams(_Model):
    """Everything one closed-loop run needs, except the checkpoint and trajectory.

    ``plant``: the flown plant's overrides (None: the plant is the model).
    """

    preset: str = "paper"
    dt: float = Field(0.01, gt=0, le=0.1)
    physical: PhysicalParams = PhysicalParams()
    controller: ControllerParams = ControllerParams()
    ude: UDEParams = UDEParams()
    attitude: AttitudeParams = AttitudeParams()
    reference: ReferenceParams = ReferenceParams()
    ccm: CCMParams = CCMParams()
    disturbance: DisturbanceParams = DisturbanceParams()
    drag: DragParams = DragParams()
    plant: PlantParams | None = None

    def plant_physical(self) -> PhysicalParams:
        """The flown plant's ``PhysicalParams``: the nominal ones with the overrides applied."""
        return _resolve(self.physical, None if self.plant is None else self.plant.physical)

    def plant_drag(self) -> DragParams:
        """The flown plant's ``DragParams``."""
        return _resolve(self.drag, None if self.plant is None else self.plant.drag)


def _resolve(nominal: _Model, overrides: _Model | None):
    upd = {} if overrides is None else overrides.model_dump(exclude_none=True)
    if not upd:
        return nominal  # the same object: a run without overrides reads exactly the model
    return type(nominal).model_validate({**nominal.model_dump(), **upd})


def error_line(e, prefix: str = "") -> str:
    """One line for a pydantic ValidationError: the first problem, named by its field path."""
    errs = e.errors()
    first = errs[0]
    loc = ".".join(str(p) for p in first["loc"] if not (isinstance(p, str) and p.startswith("function-")))
    where = ".".join(x for x in (prefix, loc) if x)
    more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
    msg = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        msg = "unknown field"
    elif first["type"] == "missing" and first["loc"] and isinstance(first["loc"][-1], int):
        where, msg = where.rsplit(".", 1)[0], "too few values"
    elif first["type"] == "too_long":
        msg = "too many values"
    return f"{where}: {msg}{more}" if where else f"{msg}{more}"


def with_plant(params: SimParams, plant: PlantParams | dict | None) -> SimParams:
    """params flying the plant ``plant`` (overrides, or a dict of them; None keeps params.plant).

    Raises ValueError naming the field for a bad key or an out-of-range value.
    """
    if plant is None:
        return params
    if not isinstance(plant, PlantParams):
        from pydantic import ValidationError

        try:
            plant = PlantParams.model_validate(plant)
        except ValidationError as e:
            raise ValueError("plant." + error_line(e)) from None
    return params.model_copy(update={"plant": plant})


def preset(name: str = "paper") -> SimParams:
    """The named preset: ``paper`` (f_b 3, uniform noise, n_j) or ``acc2026-code``."""
    if name == "paper":
        return SimParams(
            preset="paper",
            disturbance=DisturbanceParams(noise=NoiseParams(kind="uniform", scale=0.3, off_at=31.5)),
        )
    if name == "acc2026-code":
        return SimParams(
            preset="acc2026-code",
            controller=ControllerParams(f_b=5.0, a=0.3, error_hold=True),
            ude=UDEParams(allocation="l", start_step=2, zero_initial_momentum=False),
            attitude=AttitudeParams(staging="per-stage", omega_d_formula="skew"),
            reference=ReferenceParams(feedforward_staging="zoh"),
            disturbance=DisturbanceParams(noise=NoiseParams(kind="gaussian", scale=0.3)),
        )
    raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESET_NAMES)}")
