"""A recording is the document that makes a run repeatable: the scenario as flown, the seed and
preset, the sha256 of every checkpoint it flew, the code version, and every command with the
index of the step it took effect before. ``replay`` flies it again, bit for bit.

Commands are scenario events (``sim_core.scenario.Event``); a headless run and the live service
note what they applied through ``apply_event`` with the same ``Recorder``. A recording is a JSON
file, or an npz holding it beside the run's traces (``to_npz``), which ``slungsim replay``
compares with.
"""

from __future__ import annotations

import functools
import io
import json
import os
import subprocess
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, ValidationError, model_validator

from sim_core import assets
from sim_core.params import error_line
from sim_core.scenario import (
    MAX_DURATION_S,
    MAX_EVENTS,
    Event,
    RecordedCheckpoint,
    ScenarioError,
    Scenario,
    _Doc,
    build_loop,
    checkpoint_names,
    fly,
)

FORMAT = "slungsim-recording"
NPZ_KEY = "recording"  # the recording's JSON inside an npz of traces


class Command(_Doc):
    step: int = Field(ge=0, le=10**9, description="the step it took effect before")
    event: Event


class Recording(_Doc):
    format: Literal["slungsim-recording"] = FORMAT
    version: Literal[1] = 1
    code_version: str = Field(max_length=200)
    seed: int = Field(ge=0, le=2**31 - 1)
    preset: str = Field(max_length=64)
    steps: int = Field(ge=0, le=10**9, description="steps flown")
    scenario: Scenario
    checkpoints: dict[str, RecordedCheckpoint] = Field(
        description="checkpoint names the run used ('' the default) -> the file and its sha256"
    )
    commands: list[Command] = Field(default_factory=list, max_length=10**6)
    compiled: bool = Field(
        False, description="flown by the torch.compile'd step; a replay flies the same kind, as the two differ in the last bits"
    )

    @model_validator(mode="after")
    def _consistent(self):
        if self.seed != self.scenario.seed or self.preset != self.scenario.preset:
            raise ValueError("seed and preset must be the scenario's")
        missing = sorted(_flown(self.scenario, self.commands) - set(self.checkpoints))
        if missing:
            raise ValueError(f"checkpoints: no sha256 for {missing[0]!r}")
        steps = [c.step for c in self.commands]
        if steps != sorted(steps):
            raise ValueError("commands: steps must not decrease")
        return self


def _flown(start: Scenario, commands) -> set[str]:
    """The checkpoint names a run from ``start`` with ``commands`` flies."""
    return checkpoint_names(start.model_construct(**{**dict(start), "events": [c.event for c in commands]}))


@functools.cache  # a git call; the code does not change under a running process
def code_version() -> str:
    """The package version, plus the git commit (and '+dirty') in a checkout."""
    try:
        from importlib.metadata import version

        v = version("slungsim")
    except Exception:  # noqa: BLE001 (not installed: a source checkout)
        v = "0.1.0"
    root = Path(__file__).resolve().parents[1]
    if (root / ".git").exists():
        try:
            out = subprocess.run(
                ["git", "-C", str(root), "describe", "--always", "--dirty", "--abbrev=12"],
                capture_output=True, text=True, timeout=5,
            )
            if out.returncode == 0 and out.stdout.strip():
                v += f"+g{out.stdout.strip()}"
        except (OSError, subprocess.SubprocessError):
            pass
    return v


class Recorder:
    """The record of a run as it flies: its start, the checkpoints it loaded (``files``, the run's
    ``EventContext.files``, which grows with a live swap), and every command with the index of
    the step it took effect before; ``note`` after each. ``record(steps)`` is a copy for a reader
    in another thread. A record stops, and says why, past MAX_EVENTS commands or MAX_DURATION_S.

    start: the run as it began; ``Record.recording`` fills in its duration and events.
    """

    def __init__(self, start: Scenario, files: dict[str, RecordedCheckpoint], *, dt: float, compiled: bool) -> None:
        self.start, self.files, self.dt, self.compiled = start, files, dt, compiled
        self.commands: list[Command] = []
        self.stopped: str | None = None
        self._max_steps = int(MAX_DURATION_S / dt)

    def note(self, step: int, event: Event) -> None:
        if self.stopped is None and len(self.commands) >= MAX_EVENTS:
            self.stopped = f"the run applied more than {MAX_EVENTS} commands"
        if self.stopped is None:
            self.commands.append(Command.model_construct(step=step, event=event))

    def check_length(self, step: int) -> None:
        if self.stopped is None and step > self._max_steps:
            self.stopped = f"the run is longer than {MAX_DURATION_S:g} s"

    def record(self, steps: int) -> Record:
        return Record(self.start, dict(self.files), tuple(self.commands), steps, self.dt, self.compiled, self.stopped)


@dataclass(frozen=True)
class Record:
    """A ``Recorder``'s record at one step boundary."""

    start: Scenario
    files: dict[str, RecordedCheckpoint]
    commands: tuple[Command, ...]
    steps: int
    dt: float
    compiled: bool  # the step kind that flew it
    stopped: str | None  # why the record stopped (too long, too many commands); None: complete

    def recording(self) -> Recording:
        """The run as a ``Recording``: its scenario holds the timeline as flown (each event at
        its step's time), its commands the same events at their step indices, its checkpoints
        the files it flew."""
        sc = Scenario.model_validate(
            {
                **self.start.model_dump(exclude={"duration", "events"}),
                "duration": max(self.steps, 1) * self.dt,
                "events": [c.event.model_copy(update={"at": c.step * self.dt}) for c in self.commands],
            }
        )
        used = checkpoint_names(sc)  # its events are the commands
        return Recording(
            code_version=code_version(),
            seed=sc.seed,
            preset=sc.preset,
            steps=self.steps,
            scenario=sc,
            checkpoints={k: f for k, f in self.files.items() if k in used},
            commands=list(self.commands),
            compiled=self.compiled,
        )


def record_scenario(
    sc: Scenario, *, duration: float | None = None, models_dir=None, compile: bool = False, progress: bool = False
):
    """Fly the scenario headless and record it: (Traces, [LoggedEvent], Recording); ``compile``:
    the torch.compile'd step, which the recording notes so that a replay flies the same kind."""
    loop, ctx = build_loop(sc, models_dir=models_dir, compile=compile)
    dt = loop.params.dt
    n = int(round((sc.duration if duration is None else min(duration, sc.duration)) / dt))
    tr, log = fly(loop, ctx, n, sc.timeline(dt), progress=progress, label=sc.name or sc.trajectory)
    rec = Recorder(sc, ctx.files, dt=dt, compiled=loop.compiled)
    for e in log:
        rec.note(e.step, e.event)
    return tr, log, rec.record(n).recording()


def to_npz(rec: Recording, traces: dict[str, np.ndarray]) -> bytes:
    """One file of a run: the traces.npz arrays (t (N,), x (N, 18), ...) and the recording's
    JSON under ``recording``. ``load_recording`` and ``slungsim replay`` read it."""
    buf = io.BytesIO()
    np.savez(buf, **traces, **{NPZ_KEY: np.array(rec.model_dump_json())})
    return buf.getvalue()


def _npz_text(path: Path) -> str:
    try:
        z = np.load(path, allow_pickle=False)
    except OSError as e:
        raise ScenarioError(f"recording {str(path)!r}: {e.strerror or e}") from None
    except (ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ScenarioError(f"{path}: not a readable npz ({str(e).splitlines()[0][:120]})") from None
    if not isinstance(z, np.lib.npyio.NpzFile) or NPZ_KEY not in z.files:
        raise ScenarioError(f"{path}: an npz without a recording (no {NPZ_KEY!r} array)")
    with z:
        return str(z[NPZ_KEY])


def load_recording(path: str | os.PathLike) -> Recording:
    """Read a recording: JSON, or the npz of ``to_npz``; ScenarioError (one line) if it is
    unreadable or invalid."""
    path = Path(path)
    try:
        doc = json.loads(_npz_text(path) if path.suffix.lower() == ".npz" else path.read_text())
    except OSError as e:
        raise ScenarioError(f"recording {str(path)!r}: {e.strerror or e}") from None
    except json.JSONDecodeError as e:
        raise ScenarioError(f"{path}: line {e.lineno} not valid JSON ({e.msg})") from None
    try:
        return Recording.model_validate(doc)
    except ValidationError as e:
        raise ScenarioError(f"{path}: {error_line(e)}") from None


def refusal(key: str, need: RecordedCheckpoint, have: str | None, *, folder: str, path: str) -> str | None:
    """Why a models folder cannot fly checkpoint ``key`` as a recording flew it (None: it can):
    ``have`` is the sha256 of the file it holds under that name (None: no such file); ``folder``
    and ``path`` name the folder and that file in the message."""
    label = key or "the default checkpoint"
    if have is None:
        return f"the recording needs {label!r} ({need.file}, sha256 {need.sha256}); {folder} has no {need.file}"
    if have != need.sha256:
        return f"the recording needs {label!r} ({need.file}) with sha256 {need.sha256}; {path} has sha256 {have}"
    return None


def check_checkpoints(rec: Recording, models_dir=None) -> None:
    """Refuse (ScenarioError) unless the models folder holds every checkpoint the recording flew,
    byte for byte; the message names the sha256 it needs."""
    import hashlib

    folder = assets.models_dir(models_dir)
    for name, cp in rec.checkpoints.items():
        path = folder / cp.file
        have = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None
        if why := refusal(name, cp, have, folder=f"the models folder {str(folder)!r}", path=str(path)):
            raise ScenarioError(why)


def replay(rec: Recording, *, models_dir=None, progress: bool = False, compile: bool | None = None):
    """Fly a recording again headless: (Traces, [LoggedEvent]). The recording's commands apply
    at their steps (its scenario's own events are among them, and are not applied twice).
    ``compile``: the step kind (None: the one that flew the recording)."""
    check_checkpoints(rec, models_dir)
    sc = rec.scenario
    # names resolve to the recorded files, so that a default that changed since cannot slip in
    files = {k: v.file for k, v in rec.checkpoints.items()}
    flown = sc.model_copy(update={"checkpoint": files[""] if sc.checkpoint is None else files[sc.checkpoint], "events": []})
    loop, ctx = build_loop(flown, models_dir=models_dir, compile=rec.compiled if compile is None else compile)
    for k, f in files.items():  # swaps by their recorded names, to the recorded files
        if k and k not in ctx.models:
            ctx.models[k] = ctx.model(f)
    return fly(loop, ctx, rec.steps, [(c.step, c.event) for c in rec.commands], progress=progress, label=sc.name or "replay")
