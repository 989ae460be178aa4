"""Monte-Carlo campaigns of the live service: the document it accepts, and the jobs that fly them.

A job runs ``sim_core.campaign.run_campaign`` in a spawned worker process
(``server.campaigns.worker``), one at a time, so the sim thread of the service shares neither its
GIL nor its torch threads. Progress comes back as counts over a pipe; the results are files in
a temporary folder per job, removed when the job is deleted, evicted or the service stops.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import secrets
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from sim_core.campaign import spec
from sim_core.campaign.bound import Bound
from sim_core.params import preset

from server.campaigns import worker as campaign_worker
from server import checkpoints as ckpt
from server.checkpoints import NAME_PATTERN as CHECKPOINT_NAME_PATTERN

JobState = Literal["queued", "running", "done", "failed", "cancelled"]
ACTIVE = ("queued", "running")


class CampaignLimits(BaseModel):
    """What one campaign may ask of the service, and how the service runs it."""

    model_config = ConfigDict(frozen=True)

    scenarios: int = Field(20_000, description="N at most")
    duration_s: float = Field(60.0, description="seconds flown per scenario at most")
    arms: int = Field(4, description="arms at most")
    # about 20 minutes of an idle core at the local engine's eager rate (docs/benchmarks.md)
    scenario_steps: int = Field(50_000_000, description="N x arms x steps at most")
    kept: int = Field(8, description="campaigns kept; the oldest finished one is forgotten first")
    shard: int = Field(256, description="scenarios per batched loop in the worker")
    worker_nice: int = Field(19, description="niceness added to the worker process")
    stop_timeout_s: float = Field(5.0, description="wait for a terminated worker before killing it")


LIMITS = CampaignLimits()


def _plain_name(name: str | None) -> str | None:
    if name is not None:
        ckpt.check_name(name)  # BadCheckpointName is a ValueError: refused at the field
    return name


class CampaignArm(spec.Arm):
    """An arm as the service takes it: a checkpoint is a file name in its models folder."""

    checkpoint: str | None = Field(
        None, max_length=128, pattern=CHECKPOINT_NAME_PATTERN, description="a checkpoint file name in the service's models folder"
    )

    _name = field_validator("checkpoint")(classmethod(lambda cls, v: _plain_name(v)))


class CampaignRequest(spec.Campaign):
    """``sim_core.campaign.Campaign`` within the service's bounds (``LIMITS``)."""

    scenarios: int = Field(ge=1, le=LIMITS.scenarios, description="N")
    duration: float = Field(10.0, gt=0, le=LIMITS.duration_s, description="seconds flown")
    checkpoint: str | None = Field(
        None, max_length=128, pattern=CHECKPOINT_NAME_PATTERN, description="default for the arms, in the models folder; None: its default"
    )
    arms: list[CampaignArm] = Field(default_factory=lambda: [CampaignArm(name="default")], min_length=1, max_length=LIMITS.arms)

    _name = field_validator("checkpoint")(classmethod(lambda cls, v: _plain_name(v)))

    @model_validator(mode="after")
    def _checkpoints(self):
        # Replaces Campaign._checkpoints (same name), which looks the checkpoints up in a folder
        # given as validation context: the service resolves them in its own (``Campaigns.submit``).
        steps = round(self.duration / preset(self.preset).dt)
        work = self.scenarios * len(self.arms) * steps
        if work > LIMITS.scenario_steps:
            raise ValueError(
                f"scenarios x arms x steps = {work:.3g} exceeds the service's {LIMITS.scenario_steps:.3g};"
                " lower scenarios or duration (or fly it with `slungsim campaign`)"
            )
        return self


class Refused(ValueError):
    """A document the service will not fly; ``loc`` is the field's path in the document."""

    def __init__(self, loc: tuple, msg: str) -> None:
        super().__init__(msg)
        self.loc = loc


class Busy(RuntimeError):
    """Another campaign is queued or running."""


def parse_request(body: bytes | str) -> CampaignRequest:
    """A ``CampaignRequest`` from JSON, strictly typed (a string is not a number); raises
    pydantic's ValidationError."""
    return CampaignRequest.model_validate_json(body, strict=True)


@dataclass
class Job:
    """One campaign: its document, folder and worker, and what the worker reported."""

    id: str
    campaign: CampaignRequest
    folder: Path
    steps_per_flight: int
    created: float = field(default_factory=time.time)
    state: JobState = "queued"
    steps_done: int = 0
    error: str | None = None
    summary: dict | None = None
    finished: float | None = None
    process: multiprocessing.process.BaseProcess | None = None
    pid: int | None = None  # the worker's, kept after it is reaped
    conn: object = None
    watcher: threading.Thread | None = None

    @property
    def flights(self) -> int:
        """Flights in all: one per scenario and arm."""
        return self.campaign.scenarios * len(self.campaign.arms)

    @property
    def flights_done(self) -> int:
        return min(self.flights, self.steps_done // max(self.steps_per_flight, 1))

    @property
    def fraction(self) -> float:
        return min(1.0, self.steps_done / max(self.flights * self.steps_per_flight, 1))

    def table_path(self) -> Path:
        return self.folder / "table.parquet"

    def chart(self) -> dict:
        """A done job's error bands and bound on the bands' grid: {"t": (G,), arm: {"p5", "p50",
        "p95", "max", "bound"}, each (G,)}; the bound is the one of the arm's largest initial error."""
        import pyarrow.parquet as pq

        bands = pq.read_table(self.folder / "bands.parquet").to_pydict()
        e0 = pq.read_table(self.table_path(), columns=["arm", "e0_norm"]).to_pydict()
        arm_of, t_of = np.asarray(bands["arm"], dtype=object), np.asarray(bands["t"])
        arms_e0, e0_norm = np.asarray(e0["arm"], dtype=object), np.asarray(e0["e0_norm"])
        out: dict = {}
        for arm in self.campaign.arms:
            m = arm_of == arm.name
            out["t"] = t_of[m]
            info = self.summary["bound"][arm.name]
            b = Bound(**{k: info[k] for k in ("w_lb", "w_ub", "lam", "d_bar")})
            curves = {k: np.asarray(bands[k], dtype=float)[m] for k in ("p5", "p50", "p95", "max")}
            out[arm.name] = curves | {"bound": b.curve(out["t"], float(e0_norm[arms_e0 == arm.name].max()))}
        return out


def _lower_priority(pid: int, nice: int) -> None:
    """Add ``nice`` to the niceness of process pid. Done from here, as it starts: a spawned
    interpreter imports for seconds before it runs any code of ours, and the threads it makes
    later (torch's) inherit it."""
    try:
        os.setpriority(os.PRIO_PROCESS, pid, min(19, os.getpriority(os.PRIO_PROCESS, 0) + nice))
    except (OSError, AttributeError):  # gone already, or a platform without priorities
        pass


class Campaigns:
    """The service's campaigns: at most one flying, up to ``limits.kept`` remembered."""

    def __init__(self, models_dir: Path) -> None:
        self.models_dir, self.limits = Path(models_dir), LIMITS
        self._jobs: dict[str, Job] = {}  # in submission order
        self._lock = threading.Lock()
        self._ctx = multiprocessing.get_context("spawn")
        self._closed = False

    # ----- reading -----

    def get(self, job_id: str) -> Job:
        """The job; KeyError when there is none by that id (never was, or deleted)."""
        with self._lock:
            return self._jobs[job_id]

    def jobs(self) -> list[Job]:
        with self._lock:
            return list(self._jobs.values())

    def latest(self) -> Job | None:
        with self._lock:
            return next(reversed(self._jobs.values()), None)

    # ----- changes -----

    def submit(self, c: CampaignRequest) -> Job:
        """Start flying c; raises Refused (a checkpoint not in the models folder, a document
        sim_core refuses) or Busy (one is queued or running)."""
        doc = c.model_dump(mode="json")
        for loc, name in [(("checkpoint",), c.checkpoint)] + [(("arms", k, "checkpoint"), a.checkpoint) for k, a in enumerate(c.arms)]:
            if name is not None:
                try:
                    ckpt.resolve(self.models_dir, name)
                except (ckpt.BadCheckpointName, ckpt.CheckpointNotFound) as e:
                    raise Refused(loc, str(e)) from None
        try:
            spec.parse(doc, models_dir=self.models_dir)
        except spec.CampaignError as e:
            raise Refused((), str(e).removeprefix("campaign: ")) from None
        with self._lock:
            if self._closed:
                raise Busy("the service is stopping")
            busy = next((j for j in self._jobs.values() if j.state in ACTIVE), None)
            if busy is not None:
                raise Busy(f"campaign {busy.id} is {busy.state}; one campaign flies at a time (DELETE /campaigns/{busy.id} cancels it)")
            self._evict()
            job = Job(
                id=secrets.token_hex(6),
                campaign=c,
                folder=Path(tempfile.mkdtemp(prefix="slungsim-campaign-")),
                steps_per_flight=round(c.duration / preset(c.preset).dt),
            )
            try:
                self._start(job, doc)
            except BaseException:
                shutil.rmtree(job.folder, ignore_errors=True)
                raise
            self._jobs[job.id] = job
        return job

    def delete(self, job_id: str) -> Job:
        """Cancel the job if it flies, forget it and remove its folder; KeyError if unknown."""
        with self._lock:
            job = self._jobs.pop(job_id)
            if job.state in ACTIVE:
                job.state, job.finished = "cancelled", time.time()
        self._stop(job)
        shutil.rmtree(job.folder, ignore_errors=True)
        return job

    def close(self) -> None:
        """Stop every worker and remove every folder (the service is stopping)."""
        with self._lock:
            self._closed = True
            jobs = list(self._jobs.values())
            self._jobs.clear()
        for job in jobs:
            with self._lock:
                if job.state in ACTIVE:
                    job.state = "cancelled"
            self._stop(job)
            shutil.rmtree(job.folder, ignore_errors=True)

    # ----- the worker -----

    def _start(self, job: Job, doc: dict) -> None:
        recv, send = self._ctx.Pipe(duplex=False)
        job.process = self._ctx.Process(
            target=campaign_worker.work,
            args=(doc, str(job.folder), str(self.models_dir), send),
            kwargs={"shard": self.limits.shard},
            name=f"slungsim-campaign-{job.id}",
            daemon=True,  # never outlives the service, even one that does not stop cleanly
        )
        job.process.start()
        job.pid = job.process.pid
        _lower_priority(job.pid, self.limits.worker_nice)
        send.close()  # the worker's end only: reading then ends when the worker does
        job.conn = recv
        job.watcher = threading.Thread(target=self._watch, args=(job,), name=f"slungsim-campaign-{job.id}", daemon=True)
        job.watcher.start()

    def _watch(self, job: Job) -> None:
        """Read the worker's reports until its last one (or its end), settle the job, and reap
        the worker: this thread is the one that waits for it."""
        kind, value = "exited", None
        while True:
            try:
                kind, value = job.conn.recv()
            except (EOFError, OSError):
                kind, value = "exited", None
                break
            if kind == "steps":
                job.steps_done += value
            elif kind == "running":
                with self._lock:
                    if job.state == "queued":
                        job.state = "running"
            else:
                break
        if kind == "exited":
            job.process.join()  # it ended without a word: its exit code says how
        summary = self._summary(job) if kind == "done" else None
        with self._lock:
            if job.state in ACTIVE:  # not cancelled meanwhile
                job.finished = time.time()
                if summary is not None:
                    job.summary, job.state = summary, "done"  # in this order: done has a summary
                else:
                    job.state = "failed"
                    code = job.process.exitcode
                    job.error = value if kind == "failed" else f"the worker process ended (exit code {code}) before finishing"
        job.process.join()

    def _summary(self, job: Job) -> dict | None:
        try:
            # JSON has no NaN or infinity: null instead
            return json.loads((job.folder / "summary.json").read_text(), parse_constant=lambda _: None)
        except (OSError, ValueError):
            return None

    def _stop(self, job: Job) -> None:
        """End the worker (terminate, then kill) and wait until its watcher has reaped it, so
        that no zombie is left."""
        p = job.process
        if p is None:
            return
        p.terminate()  # a no-op once it has ended
        job.watcher.join(self.limits.stop_timeout_s)
        if job.watcher.is_alive():
            p.kill()
            job.watcher.join()
        job.conn.close()
        p.close()
        job.process = None

    def _evict(self) -> None:
        """Forget the oldest finished jobs so that the new one fits within ``limits.kept``."""
        done = [j for j in self._jobs.values() if j.state not in ACTIVE]
        for job in done[: max(0, len(self._jobs) + 1 - self.limits.kept)]:
            del self._jobs[job.id]
            self._stop(job)
            shutil.rmtree(job.folder, ignore_errors=True)
