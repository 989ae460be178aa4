"""The scene's campaign panel: start the shipped figure-8 campaign (UDE on vs off) with a small N,
follow its progress, and see its error bands against the bound once it is done.

It shows the latest campaign, whoever started it (this panel, another browser or the API).
"""

from __future__ import annotations

import threading

import numpy as np
import viser
import yaml
from pydantic import ValidationError
from viser import uplot

from sim_core.assets import campaigns_dir
from sim_core.campaign.results import HI, LO

from server.campaigns.jobs import LIMITS, Busy, CampaignRequest, Campaigns, Job

EXAMPLE = campaigns_dir() / "figure8_ude.yaml"
PANEL_SCENARIOS = (8, 4096, 256)  # min, max, initial
ARM_COLORS = ("#36c", "#d33", "#393", "#c80")
ARM_FILLS = ("rgba(51,102,204,0.15)", "rgba(221,51,51,0.15)", "rgba(51,153,51,0.15)", "rgba(204,136,0,0.15)")


class CampaignPanel:
    """The 'Monte-Carlo campaign' folder; ``update()`` (from the scene's GUI tick) follows the jobs."""

    def __init__(self, gui: viser.GuiApi, campaigns: Campaigns, *, example=EXAMPLE) -> None:
        self.gui, self.campaigns = gui, campaigns
        self.example = yaml.safe_load(example.read_text())
        lo, hi, initial = PANEL_SCENARIOS
        self.folder = gui.add_folder("Monte-Carlo campaign", expand_by_default=False)
        with self.folder:
            gui.add_markdown(
                f"`{example.name}`: the paper's figure-8, UDE on vs off, random initial errors,"
                " disturbances and noise; flown beside the live run in a worker process."
            )
            self.scenarios = gui.add_number("Scenarios", initial, min=lo, max=hi, step=8)
            self.duration = gui.add_number(
                "Duration [s]", float(self.example.get("duration", 10.0)), min=1.0, max=LIMITS.duration_s, step=1.0
            )
            self.start_btn = gui.add_button("Start campaign")
            self.cancel_btn = gui.add_button("Cancel campaign", visible=False)
            self.progress = gui.add_progress_bar(0.0, visible=False)
            self.status_md = gui.add_markdown("no campaign yet")
        self.chart: viser.GuiUplotHandle | None = None
        self._shown: tuple | None = None
        self._charted: str | None = None
        self._lock = threading.Lock()
        self._wire()

    def _wire(self) -> None:
        def on(handle, action):
            def cb(event: viser.GuiEvent) -> None:
                if event.client is None:
                    return
                try:
                    action()
                except (Busy, ValueError, KeyError) as e:  # Refused and ValidationError are ValueErrors
                    event.client.add_notification("Refused", _one_line(e), color="red", auto_close_seconds=6.0)

            handle.on_click(cb)

        on(self.start_btn, self._start)
        on(self.cancel_btn, self._cancel)

    def _start(self) -> None:
        doc = {**self.example, "scenarios": int(self.scenarios.value), "duration": float(self.duration.value)}
        self.campaigns.submit(CampaignRequest.model_validate(doc))
        self.update()

    def _cancel(self) -> None:
        job = self.campaigns.latest()
        if job is not None and job.state in ("queued", "running"):
            self.campaigns.delete(job.id)
        self.update()

    # ----- following the latest job -----

    def update(self) -> None:
        with self._lock:  # the scene's GUI tick and a button's callback may both call it
            self._update()

    def _update(self) -> None:
        job = self.campaigns.latest()
        shown = None if job is None else (job.id, job.state, job.flights_done, round(job.fraction, 3))
        if shown == self._shown:
            return
        self._shown = shown
        flying = job is not None and job.state in ("queued", "running")
        self.cancel_btn.visible = flying
        self.progress.visible = flying
        if job is None or self._charted != job.id:  # the bands shown are another campaign's
            self._clear_chart()
        if job is None:
            self.status_md.content = "no campaign yet"
            return
        self.progress.value = 100.0 * job.fraction
        self.status_md.content = status_markdown(job)
        if job.state == "done" and self._charted != job.id:
            self._draw(job)

    def _clear_chart(self) -> None:
        if self.chart is not None:
            self.chart.remove()
            self.chart, self._charted = None, None

    def _draw(self, job: Job) -> None:
        """The bands of every arm: p5-p95 shaded, p50, max dashed, the bound dotted (log scale)."""
        try:
            data = job.chart()
        except OSError:  # deleted meanwhile: its folder is gone, and the next update moves on
            return
        t = data["t"]
        series = [uplot.Series(label="t")]
        columns = [t]
        bands = []
        for k, arm in enumerate(a.name for a in job.campaign.arms):
            col, fill = ARM_COLORS[k % len(ARM_COLORS)], ARM_FILLS[k % len(ARM_FILLS)]
            d = data[arm]
            first = len(columns)
            for key, label, style in (
                ("p95", f"{arm} p95", {"width": 1.0}),
                ("p50", f"{arm} p50", {"width": 2.0}),
                ("p5", f"{arm} p5", {"width": 1.0}),
                ("max", f"{arm} max", {"width": 1.0, "dash": (6.0, 4.0)}),
                ("bound", f"{arm} bound", {"width": 2.0, "dash": (2.0, 3.0)}),
            ):
                columns.append(d[key] if key == "bound" else _plottable(d[key]))
                series.append(uplot.Series(label=label, stroke=col, **style))
            bands.append(uplot.Band(series=(first, first + 2), fill=fill))
        with self.folder:
            self.chart = self.gui.add_uplot(
                tuple(columns),
                tuple(series),
                bands=tuple(bands),
                title="payload error |x_p - x_p*| [m]: p5-p95, p50, max; the bound",
                scales={"x": {"time": False, "auto": True}, "y": {"distr": 3, "log": 10}},
                axes=({"label": "t [s]"}, {"label": "[m]"}),
                aspect=1.2,
            )
        self._charted = job.id


def _plottable(v: np.ndarray) -> np.ndarray:
    """Finite values on the log axis: a flight no longer flying reads as the top of the histogram
    range (``results.HI``), an empty grid point as its bottom."""
    v = np.where(np.isnan(v), LO, v)
    return np.clip(v, LO, HI).astype(np.float64)


def status_markdown(job: Job) -> str:
    c = job.campaign
    head = f"campaign `{job.id}`: **{job.state}**, {job.flights_done} / {job.flights} flights ({c.scenarios} scenarios x {len(c.arms)} arms, {c.duration:g} s)"
    if job.state == "failed":
        return f"{head}  \n{job.error}"
    if job.state != "done" or not job.summary:
        return head
    lines = [head]
    for name, a in job.summary["arms"].items():
        fin = a.get("final_error_m") or {}
        inside = a.get("inside_bound_fraction")
        # the bound is the contraction certificate's: an arm of another controller has none
        bound = "no bound applies (not contraction-certified)" if inside is None else f"{100 * inside:.1f} % inside the bound"
        lines.append(
            f"**{name}**: {bound}; final error p50 {_mm(fin.get('p50'))},"
            f" p95 {_mm(fin.get('p95'))}, max {_mm(fin.get('max'))}; {a['left_domain']} left the domain"
        )
    return "  \n".join(lines)


def _mm(v) -> str:
    return "n/a" if v is None else f"{1e3 * v:.3g} mm"


def _one_line(e: Exception) -> str:
    if isinstance(e, ValidationError):
        err = e.errors()[0]
        return f"{'.'.join(map(str, err['loc']))}: {err['msg']}"
    return (str(e).splitlines() or [type(e).__name__])[0]
