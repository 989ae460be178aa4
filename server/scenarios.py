"""Scenarios for the live service: the shipped ones, the body of POST /scenario, and PlanError,
the refusal of a scenario the service cannot fly (``server.sim.plan`` turns a body into a run in
the sim process).

The body of POST /scenario is one of the three, told apart by its fields (a recording says
``"format": "slungsim-recording"``, a shipped name is ``{"name": ...}`` alone) and validated
as strict JSON: a string or a bool is not a number, arrays stand for sim_core's tuples.
"""

from __future__ import annotations

import functools
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, TypeAdapter

from sim_core import assets
from sim_core.recording import FORMAT, Recording
from sim_core.scenario import Scenario, ScenarioError, load_scenario


class PlanError(ValueError):
    """A scenario the service cannot fly: ``status`` 404 (a checkpoint or shipped name it does
    not have) or 422 (the document is wrong at ``loc``)."""

    def __init__(self, msg: str, *, status: int = 422, loc: tuple = ()) -> None:
        super().__init__(msg)
        self.status, self.loc = status, loc

    def __reduce__(self):  # it crosses from the sim process with its status and loc
        return _plan_error, (str(self), self.status, self.loc)


def _plan_error(msg: str, status: int, loc: tuple) -> PlanError:
    return PlanError(msg, status=status, loc=loc)


class ShippedName(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    name: str = Field(max_length=64, pattern=r"^[A-Za-z0-9_-]+$", description="a shipped scenario (GET /scenarios)")


def _form(body: Any) -> str | None:
    if isinstance(body, BaseModel):
        return {ShippedName: "shipped", Recording: "recording", Scenario: "scenario"}.get(type(body))
    if not isinstance(body, dict):
        return None
    if body.get("format") == FORMAT:
        return "recording"
    return "shipped" if set(body) == {"name"} else "scenario"


ScenarioBody = Annotated[
    Annotated[ShippedName, Tag("shipped")] | Annotated[Scenario, Tag("scenario")] | Annotated[Recording, Tag("recording")],
    Discriminator(_form, custom_error_type="scenario_body", custom_error_message="a scenario document, {\"name\": ...} or a recording"),
]
BODY = TypeAdapter(ScenarioBody)
TAGS = ("shipped", "scenario", "recording")


@functools.cache
def shipped() -> dict[str, Scenario]:
    """The shipped scenarios by file stem (what ``{"name": ...}`` takes)."""
    out = {}
    for path in sorted(assets.scenarios_dir().glob("*")):
        if path.suffix in assets.SCENARIO_SUFFIXES:
            try:
                out[path.stem] = load_scenario(path)
            except ScenarioError:
                continue  # a broken file is not offered; test_scenario flies every shipped one
    return out


def parse(body: bytes) -> Scenario | ShippedName | Recording:
    """The body as strict JSON; pydantic's ValidationError when it is none of the three."""
    return BODY.validate_json(body, strict=True)
