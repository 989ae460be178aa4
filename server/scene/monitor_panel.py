"""The certificate monitor in the scene: a chart of the contraction matrix's largest eigenvalue and
the metric energy, the payload trail coloured by the margin, and a status line.

``Scene`` makes one ``MonitorPanel`` and calls it from three places: ``update`` with the GUI,
``trail_colors`` when the trail grows, ``status_line`` in the status text.
"""

from __future__ import annotations

import numpy as np
import viser
from viser import uplot

from server.contract import Published, RunStatus, Sim

CHART_WINDOW_S = 30.0
HOLDS = (60, 170, 90)  # green: max eigenvalue < 0, the contraction condition holds
FAILS = (220, 40, 40)  # red: it fails there
UNKNOWN = (240, 150, 30)  # the payload's own orange: no evaluation yet
_SIGNALS = ["ccm_max_eig", "ccm_energy"]


class MonitorPanel:
    """The "Certificate" folder of the panel and the trail's colours."""

    def __init__(self, gui: viser.GuiApi, runner: Sim) -> None:
        self.runner = runner
        self.chart = None
        self._colors: list[tuple[int, int, int]] = []
        self._run = -1
        if runner.latest.status.monitor is None:  # serve --no-monitor: nothing to show
            return
        with gui.add_folder("Certificate"):
            self.chart = gui.add_uplot(
                (np.zeros(1),) * 4,
                (
                    uplot.Series(label="t"),
                    uplot.Series(label="max eig", stroke="#d33", width=2.0, scale="eig"),
                    uplot.Series(label="0", stroke="#888", width=1.0, dash=[4, 4], scale="eig"),
                    uplot.Series(label="energy", stroke="#36c", width=1.5, scale="energy"),
                ),
                title="contraction certificate (lambda = 0.5): holds below 0",
                scales={"x": {"time": False, "auto": True}, "eig": {"auto": True}, "energy": {"auto": True}},
                axes=({"label": "t [s]"}, {"label": "max eig", "scale": "eig"}, {"label": "e^T M e", "scale": "energy", "side": 1, "grid": {"show": False}}),
                aspect=1.6,
            )

    def update(self, p: Published) -> None:
        """Redraw the chart from the ring: the evaluated steps of the last CHART_WINDOW_S."""
        if self.chart is None:
            return
        d = self.runner.traces(since=p.status.t - CHART_WINDOW_S, signals=_SIGNALS)
        done = np.isfinite(d["ccm_max_eig"])
        if done.sum() < 2:
            return
        t, eig = d["t"][done], d["ccm_max_eig"][done]
        self.chart.data = (t, eig, np.zeros_like(t), d["ccm_energy"][done])

    def trail_colors(self, p: Published, n_points: int) -> np.ndarray | None:
        """Colours (n_points - 1, 2, 3) of the trail's segments after a point was added, each by
        the latest evaluation when its end point was laid ((1, 2, 3) for a first point, drawn as
        one segment of no length); None with the monitor off."""
        m = p.status.monitor
        if m is None:
            return None
        if p.run_id != self._run:
            self._colors, self._run = [], p.run_id
        self._colors.append(UNKNOWN if m.ccm_max_eig is None else HOLDS if m.ccm_max_eig < 0 else FAILS)
        self._colors = ([UNKNOWN] * n_points + self._colors)[-n_points:]
        return np.repeat(np.asarray(self._colors[1:] if n_points > 1 else self._colors, dtype=np.uint8)[:, None], 2, 1)


def status_line(st: RunStatus) -> list[str]:
    """The status text's certificate line (none with the monitor off)."""
    m = st.monitor
    if m is None:
        return []
    eig = "–" if m.ccm_max_eig is None else f"{m.ccm_max_eig:+.3f}"
    return [f"certificate: max eig {eig} · violations **{m.violations}** / {m.evaluations} · {m.rate_hz:.1f} Hz"]
