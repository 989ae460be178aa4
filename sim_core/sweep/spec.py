"""The sweep document: which training settings are searched over, how many trials, the seed and
the held-out certification.

A sweep draws ``trials`` settings from ``space`` (each searched setting: a ``choice`` of values,
or a ``uniform``, ``loguniform`` or ``int`` range) on top of the fixed ``train`` settings. Trial
i's value of a setting comes from a generator seeded by (seed, i, the setting's name) alone, so
adding a trial or a searched setting leaves the other draws as they were. Every trial trains
with the document's seed and is certified on the same held-out samples (the ``certify`` stream
at that seed, never used for training or model selection) at ``certify_lambda``.

Documents are JSON or YAML; ``load(path)`` raises ``SweepError`` with one line naming the field
for anything it refuses, including a draw that no training run would accept.
"""

from __future__ import annotations

import json
import math
import os
import zlib
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from sim_core.ccm.train import TrainConfig
from sim_core.params import error_line

MAX_TRIALS = 1024
MAX_CHOICES = 64
# Set by the sweep itself: the seed and the certification are the document's, every trial trains
# on cpu with one torch thread per CPU it holds.
RESERVED = {
    "seed": "seed",
    "threads": "cpus_per_trial",
    "device": None,
    "certify_samples": "certify_samples",
    "certify_lam": "certify_lambda",
    "certify_horizon_s": "certify_horizon_s",
}
SEARCHABLE = tuple(k for k in TrainConfig.model_fields if k not in RESERVED)


class SweepError(ValueError):
    """A sweep document that cannot be run; the message is one line."""


class _Doc(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


KINDS = ("choice", "uniform", "loguniform", "int")


class Dimension(_Doc):
    """One searched setting: exactly one of a list of values or a range (both ends included);
    ``int`` draws integers uniformly, ``loguniform`` reals uniformly in log."""

    choice: list[Any] | None = Field(None, min_length=1, max_length=MAX_CHOICES)
    uniform: tuple[float, float] | None = None
    loguniform: tuple[float, float] | None = None
    integer: tuple[int, int] | None = Field(None, alias="int")

    @model_validator(mode="after")
    def _one(self) -> "Dimension":
        given = [k for k in KINDS if self.get(k) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of {', '.join(KINDS)}")
        if given[0] != "choice":
            lo, hi = self.get(given[0])
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise ValueError(f"{given[0]}: need finite low <= high (got {lo}, {hi})")
            if given[0] == "loguniform" and lo <= 0:
                raise ValueError(f"loguniform: the low end must be positive (got {lo})")
        return self

    def get(self, kind: str) -> Any:
        return getattr(self, "integer" if kind == "int" else kind)

    @property
    def kind(self) -> str:
        return next(k for k in KINDS if self.get(k) is not None)

    def values_to_check(self) -> list[Any]:
        """The values whose validity stands for every draw: each choice, or both range ends."""
        return list(self.get(self.kind))

    def draw(self, g: np.random.Generator) -> Any:
        if self.kind == "choice":
            return self.choice[int(g.integers(len(self.choice)))]
        if self.kind == "int":
            return int(g.integers(self.integer[0], self.integer[1], endpoint=True))
        lo, hi = self.get(self.kind)
        if self.kind == "uniform":
            return float(g.uniform(lo, hi))
        return float(math.exp(g.uniform(math.log(lo), math.log(hi))))


class EarlyStopping(_Doc):
    """ASHA: at epochs grace_epochs, grace_epochs x reduction_factor, ..., a trial whose validation
    p1 (at certify_lambda) is outside the top 1 / reduction_factor of the trials that reached that
    epoch stops. ``none``: every trial runs all its epochs."""

    kind: Literal["asha", "none"] = "asha"
    grace_epochs: int = Field(1, ge=1, le=10000, description="epochs every trial gets")
    reduction_factor: float = Field(2.0, gt=1, le=100)


class Sweep(_Doc):
    """A search over training settings, ranked by held-out p1 on the trajectory envelope."""

    name: str = Field("sweep", pattern=r"^[A-Za-z0-9_.-]{1,64}$", description="the run's name in Tune's folder")
    trials: int = Field(8, ge=1, le=MAX_TRIALS)
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seed of the draws, the training data and the certification")
    certify_samples: int = Field(8192, ge=1, le=1_048_576, description="held-out samples per set (training distribution, envelope)")
    certify_lambda: float = Field(0.5, ge=0, le=10, description="contraction rate the trials are certified and ranked at")
    certify_horizon_s: float = Field(63.0, gt=0, le=1000, description="span of the references certified [s]")
    cpus_per_trial: int = Field(1, ge=1, le=256, description="CPUs each trial holds (its torch threads)")
    max_concurrent: int | None = Field(None, ge=1, le=MAX_TRIALS, description="trials at once (default: as many as the CPUs allow)")
    early_stopping: EarlyStopping = EarlyStopping()
    train: dict[str, Any] = Field(default_factory=dict, description="fixed training settings (slungsim train's fields)")
    space: dict[str, Dimension] = Field(min_length=1, description="the searched settings")

    @model_validator(mode="after")
    def _values(self) -> "Sweep":
        for where, names in (("train", self.train), ("space", self.space)):
            for k in names:
                if k in RESERVED:
                    by = f"the document's {RESERVED[k]}" if RESERVED[k] else "trials train on cpu"
                    raise ValueError(f"{where}.{k}: set by the sweep ({by})")
                if k not in SEARCHABLE:
                    raise ValueError(f"{where}.{k}: not a training setting (known: {', '.join(SEARCHABLE)})")
        _check(self, {}, "train")
        both = sorted(set(self.train) & set(self.space))
        if both:
            raise ValueError(f"space.{both[0]}: also fixed in train; give it in one place")
        for k, dim in self.space.items():
            kind = TrainConfig.model_fields[k].annotation
            if dim.kind in ("uniform", "loguniform") and kind is not float:
                raise ValueError(f"space.{k}: {dim.kind} draws real numbers; {k} takes {_type_name(kind)} (use choice{', or int' if kind is int else ''})")
            if dim.kind == "int" and kind is not int:
                raise ValueError(f"space.{k}: int draws integers; {k} takes {_type_name(kind)} (use {'uniform or ' if kind is float else ''}choice)")
            for value in dim.values_to_check():
                _check(self, {k: value}, f"space.{k}: {value!r}")
        return self

    def fixed(self) -> dict[str, Any]:
        """The settings every trial shares, the sweep's own included."""
        return {
            **self.train,
            "seed": self.seed,
            "threads": self.cpus_per_trial,
            "device": "cpu",
            "certify_samples": self.certify_samples,
            "certify_lam": self.certify_lambda,
            "certify_horizon_s": self.certify_horizon_s,
        }


def _type_name(t) -> str:
    return getattr(t, "__name__", None) or str(t)


def _check(sweep: Sweep, values: dict[str, Any], where: str) -> TrainConfig:
    try:
        return TrainConfig(**{**sweep.fixed(), **values})
    except ValidationError as e:
        if not values:  # the fixed settings alone: name the field under train
            raise ValueError(error_line(e, where)) from None
        line = error_line(e)
        if len(values) == 1:  # the setting is named in ``where`` already
            line = line.removeprefix(f"{next(iter(values))}: ")
        raise ValueError(f"{where}: {line}") from None


def rng(seed: int, trial: int, name: str) -> np.random.Generator:
    """The generator of trial ``trial``'s value of setting ``name``; depends on nothing else."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), int(trial), zlib.crc32(name.encode())])))


def draw(sweep: Sweep, trial: int) -> dict[str, Any]:
    """Trial ``trial``'s searched settings: {name: value} in the document's order."""
    return {k: dim.draw(rng(sweep.seed, trial, k)) for k, dim in sweep.space.items()}


def trial_configs(sweep: Sweep) -> list[TrainConfig]:
    """Every trial's full training config; SweepError names the first trial no run would accept
    (a combination of draws, such as lr below lr_final, that each range end alone allows)."""
    out = []
    for i in range(sweep.trials):
        d = draw(sweep, i)
        try:
            out.append(_check(sweep, d, f"trial {i} ({', '.join(f'{k}={v}' for k, v in d.items())})"))
        except ValueError as e:
            raise SweepError(str(e)) from None
    return out


def parse(data: Any, *, source: str = "sweep") -> Sweep:
    """A validated ``Sweep`` from a plain dict; ``SweepError`` names the first bad field."""
    if not isinstance(data, dict):
        raise SweepError(f"{source}: expected a mapping of fields, got {type(data).__name__}")
    try:
        sweep = Sweep.model_validate(data)
    except ValidationError as e:
        raise SweepError(f"{source}: {error_line(e)}") from None
    try:
        trial_configs(sweep)
    except SweepError as e:
        raise SweepError(f"{source}: {e}") from None
    return sweep


def load(path: str | os.PathLike) -> Sweep:
    """Read a JSON (.json) or YAML (.yaml/.yml) sweep document."""
    p = Path(path)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise SweepError(f"{p}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    yaml_doc = p.suffix.lower() in (".yaml", ".yml")
    try:
        if yaml_doc:
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as e:  # noqa: BLE001 - a parse error of either format is one line
        raise SweepError(f"{p}: not valid {'YAML' if yaml_doc else 'JSON'} ({str(e).splitlines()[0][:160]})") from None
    return parse(data, source=str(p))
