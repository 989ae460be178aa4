"""The viser scene and GUI panel: draws the latest published snapshot at 40 Hz (30 Hz is the
floor asked for; the margin absorbs slow frames) and turns GUI controls into runner commands.
Shared by every connected browser."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np
import torch
import viser
from viser import uplot

from sim_core.ccm.checkpoint import CheckpointError
from sim_core.disturbance import Disturbance, DrydenTurbulence, WindDisturbance
from sim_core.reference import OMEGA, TRAJECTORIES, payload_path
from sim_core.snapshot import StepForces

from server import checkpoints as ckpt
from server import scenarios
from server.scene.camera import CameraControl
from server.campaigns.jobs import Campaigns
from server.scene.campaign_panel import CampaignPanel
from server.scene.monitor_panel import MonitorPanel, status_line
from server.contract import Building, Conflict, LoopNotRunning, Published, Sim
from server.scene.bodies import MAIN, PAYLOAD_COLOR, TWIN, TWIN_COLOR, Rig

FORCE_SCALE = 0.5  # m of arrow per N: the preset's 0.3-0.6 N read at a glance
TRAIL_POINTS = 300
TRAIL_EVERY_S = 0.1  # sim time between trail points
CHART_WINDOW_S = 30.0
CHART_POINTS = 300
GUI_EVERY_S = 0.25  # status line, charts and control sync
GUST_MS = 8.0
GUST_S = (2.0, 0.5)  # duration, ramp
TURBULENCE_W20_MAX = 23.0  # the handbook's severe W_20 [m/s] (light 7.7, moderate 15)
TWIN_HEX = "#1ab"  # the twin's curves in the charts (TWIN_COLOR in the scene)
_UNSET = object()


def reference_segments(trajectory: str, n: int = 400) -> np.ndarray:
    """One period of the payload's reference path as line segments (n, 2, 3)."""
    t = torch.linspace(0.0, 2 * math.pi / OMEGA, n + 1, dtype=torch.float64)
    p = payload_path(trajectory, t)[0].numpy()
    return np.stack([p[:-1], p[1:]], 1)


TWIN_CONTROLLERS = ("lqr", "geometric")  # the baselines a twin can fly beside the N-CCM

class Scene:
    """Scene nodes + GUI over ``runner``; ``start()`` launches the drawing thread."""

    def __init__(
        self, server: viser.ViserServer, runner: Sim, *, models_dir: Path, campaigns: Campaigns | None = None, rate_hz: float = 40.0
    ) -> None:
        self.server, self.runner, self.models_dir, self.campaigns = server, runner, models_dir, campaigns
        self.period = 1.0 / rate_hz
        self.frames = 0  # scene updates sent
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._drawn_version = -1
        self._trail: list[np.ndarray] = []
        self._trail_run = -1
        self._trail_t = -math.inf
        self._trajectory = ""
        self._twin_trail: list[np.ndarray] = []
        self._twin_trail_key: tuple[int, int] = (-1, -1)
        self._twin_trail_t = -math.inf
        self._twin_shown = False
        self._charts_twin: bool | None = None
        self._wind_id: int | None = None
        self._synced: dict[str, object] = {}  # sim state last shown in the GUI
        self._build_scene()
        self._build_gui()

    # ----- lifecycle -----

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="slungsim-scene", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def _run(self) -> None:
        next_frame = next_gui = time.perf_counter()
        while not self._stop.is_set():
            p = self.runner.latest
            if p.version != self._drawn_version:
                self._draw(p)
            now = time.perf_counter()
            if now >= next_gui:
                self._update_gui(p)
                next_gui = now + GUI_EVERY_S
            next_frame += self.period
            self._stop.wait(max(0.0, next_frame - time.perf_counter()))
            next_frame = max(next_frame, time.perf_counter() - self.period)  # no burst after a stall

    # ----- 3D scene -----

    def _build_scene(self) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        sc.add_grid("/ground", width=10.0, height=8.0, cell_size=0.5, position=(0.0, 0.0, -0.6))
        self.ref_path = sc.add_line_segments("/reference/path", np.zeros((1, 2, 3)), (150, 150, 150), thickness=0.012)
        self.ref_point = sc.add_icosphere("/reference/point", radius=0.05, color=(40, 200, 80), opacity=0.6)
        self.rig = Rig(sc, "", MAIN)
        self.trail = sc.add_line_segments("/payload_trail", np.zeros((1, 2, 3)), PAYLOAD_COLOR, thickness=0.01)
        arrow = {"shaft_radius": 0.012, "head_radius": 0.03, "head_length": 0.06}
        self.dist_arrows = sc.add_arrows("/forces/disturbance", np.zeros((4, 2, 3)), (220, 30, 30), **arrow)
        self.ude_arrows = sc.add_arrows("/forces/ude_estimate", np.zeros((4, 2, 3)), (30, 90, 230), **arrow)
        self.domain_label = sc.add_label("/status_label", "", position=(0.0, 0.0, 1.4), visible=False)
        # the twin: the same bodies, translucent and cyan, under one node shown only while it flies
        self.twin_root = sc.add_frame("/twin", show_axes=False, visible=False)
        self.twin_rig = Rig(sc, "/twin", TWIN)
        self.twin_trail = sc.add_line_segments("/twin/payload_trail", np.zeros((1, 2, 3)), TWIN_COLOR, thickness=0.01)

    def _draw(self, p: Published) -> None:
        s = p.snapshot
        payload = np.asarray(s.payload_pos)
        if p.status.trajectory != self._trajectory:
            self._trajectory = p.status.trajectory
            self.ref_path.points = reference_segments(self._trajectory)
        trail_grew = self._extend_trail(p, payload)
        trail_colors = self.monitor_panel.trail_colors(p, len(self._trail)) if trail_grew else None
        with self.server.atomic():  # a browser never sees drones moved but cables not
            drones = None if s.drone_pos is None else np.asarray(s.drone_pos)
            self.rig.update(payload, drones, s.quaternions)
            self.ref_point.position = np.asarray(s.payload_ref)
            if drones is not None and s.last is not None:
                self._draw_forces(s.last, payload, drones)
            if trail_grew:
                pts = np.asarray(self._trail)
                # a new run's first point is one segment of no length: the last run's trail goes at once
                self.trail.points = np.stack([pts[:-1], pts[1:]], 1) if len(pts) > 1 else np.stack([pts, pts], 1)
                if trail_colors is not None:  # by the certificate's margin
                    self.trail.colors = trail_colors
            if self.domain_label.visible == s.alive:  # only on change: it rarely does
                self.domain_label.text = f"left the domain: {s.reason}" if not s.alive else ""
                self.domain_label.visible = not s.alive
            self._draw_twin(p)
        self.camera.update(s)
        self._drawn_version = p.version
        self.frames += 1

    def _draw_twin(self, p: Published) -> None:
        s = p.twin_snapshot
        if (s is not None) != self._twin_shown:
            self._twin_shown = s is not None
            self.twin_root.visible = self._twin_shown
        if s is None:
            return
        payload = np.asarray(s.payload_pos)
        self.twin_rig.update(payload, None if s.drone_pos is None else np.asarray(s.drone_pos), s.quaternions)
        key = (p.run_id, p.twin_id)
        if key != self._twin_trail_key:
            self._twin_trail, self._twin_trail_key, self._twin_trail_t = [], key, -math.inf
        if p.status.t - self._twin_trail_t >= TRAIL_EVERY_S:
            self._twin_trail.append(payload)
            self._twin_trail_t = p.status.t
            del self._twin_trail[:-TRAIL_POINTS]
            pts = np.asarray(self._twin_trail)
            self.twin_trail.points = np.stack([pts[:-1], pts[1:]], 1) if len(pts) > 1 else np.stack([pts, pts], 1)

    def _draw_forces(self, f: StepForces, payload: np.ndarray, drones: np.ndarray) -> None:
        bodies = np.concatenate([payload[None], drones], 0)  # (4, 3)
        delta = np.asarray(f.delta).reshape(4, 3)
        est = np.concatenate([np.asarray(f.ude_T_hat)[None], np.asarray(f.ude_perp_hat)], 0)
        self.dist_arrows.points = np.stack([bodies, bodies + FORCE_SCALE * delta], 1)
        self.ude_arrows.points = np.stack([bodies, bodies + FORCE_SCALE * est], 1)

    def _extend_trail(self, p: Published, payload: np.ndarray) -> bool:
        """Add a trail point every TRAIL_EVERY_S of sim time; True when one was added."""
        if p.run_id != self._trail_run:
            self._trail, self._trail_run, self._trail_t = [], p.run_id, -math.inf
        if p.status.t - self._trail_t < TRAIL_EVERY_S:
            return False
        self._trail.append(payload)
        self._trail_t = p.status.t
        del self._trail[:-TRAIL_POINTS]
        return True

    # ----- GUI panel -----

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="medium", show_share_button=False)
        self.status_md = gui.add_markdown("starting...")
        with gui.add_folder("Run"):
            st = self.runner.latest.status
            self.trajectory = gui.add_dropdown(
                "Trajectory", TRAJECTORIES, initial_value=st.trajectory, hint="changing it resets the run"
            )
            self.reset_btn = gui.add_button("Reset", hint="start over at t = 0; clears added disturbances")
            self.pause_btn = gui.add_button("Pause")
            self.speed = gui.add_slider("Speed", min=0.1, max=4.0, step=0.1, initial_value=st.speed)
        with gui.add_folder("Controller"):
            self.ude = gui.add_checkbox("UDE on", st.ude_enabled, hint="disturbance estimator compensation")
            names = self._checkpoint_names()
            active = st.checkpoint.name
            self.checkpoint = gui.add_dropdown("Checkpoint", names, initial_value=active if active in names else names[0])
        with gui.add_folder("Disturbances"):
            self.wind_dir = gui.add_slider(
                "Wind towards [deg]", min=0, max=359, step=1, initial_value=0, hint="0 = +x, 90 = +y"
            )
            self.wind_speed = gui.add_slider("Wind [m/s]", min=0.0, max=15.0, step=0.5, initial_value=0.0)
            self.gust_btn = gui.add_button("Gust", hint=f"{GUST_MS:g} m/s for {GUST_S[0]:g} s in the wind direction")
            self.clear_btn = gui.add_button("Clear disturbances")
        with gui.add_folder("A/B twin"):
            self.legend_md = gui.add_markdown(legend_markdown(None))
            self.fork_ude_btn = gui.add_button("fork twin: UDE off", hint="a twin of the run as it is now, flying without the UDE")
            self.twin_checkpoint = gui.add_dropdown(
                "Twin checkpoint", names, initial_value=next((n for n in names if n != active), names[0])
            )
            self.fork_ckpt_btn = gui.add_button("fork twin: other checkpoint", hint="a twin flying the checkpoint above")
            self.twin_controller = gui.add_dropdown("Twin controller", TWIN_CONTROLLERS, initial_value=TWIN_CONTROLLERS[0])
            self.fork_ctrl_btn = gui.add_button(
                "fork twin: other controller",
                hint="a twin flying the control law above (LQR at hover, or Lee et al.'s geometric controller), with the UDE as the run's",
            )
            self.end_twin_btn = gui.add_button("end twin")
        self._build_scenario_gui()
        with gui.add_folder("View"):
            self.camera = CameraControl(self.server)  # the initial camera too, framed at each update
        self.charts_folder = gui.add_folder("Charts")
        self.err_chart = self.ude_chart = None
        self._make_charts(twin=False)
        self.campaign_panel = CampaignPanel(gui, self.campaigns) if self.campaigns is not None else None
        self.monitor_panel = MonitorPanel(gui, self.runner)
        self._wire()

    def _make_charts(self, *, twin: bool) -> None:
        """The two charts; with a twin, its |e| and T error as one more curve each."""
        for chart in (self.err_chart, self.ude_chart):
            if chart is not None:
                chart.remove()
        extra = [("|e| twin", TWIN_HEX)] if twin else []
        with self.charts_folder:
            gui = self.server.gui
            self.err_chart = _chart(gui, "payload position error [m]", "[m]", [("e_x", "#d33"), ("e_y", "#393"), ("e_z", "#36c"), ("|e|", "#222"), *extra])
            extra = [("T twin", TWIN_HEX)] if twin else []
            self.ude_chart = _chart(gui, "UDE estimation error [N]", "[N]", [("T", "#222"), ("perp 1", "#d33"), ("perp 2", "#393"), ("perp 3", "#36c"), *extra])
        self._charts_twin = twin

    def _wire(self) -> None:
        """GUI events -> runner commands. Events with no client are our own syncs: ignored."""

        def on(handle, action, *, click: bool = False):
            def cb(event: viser.GuiEvent) -> None:
                if event.client is None:
                    return
                try:
                    done = action()
                except (Conflict, LoopNotRunning, ValueError, LookupError) as e:
                    event.client.add_notification("Refused", str(e), color="red", auto_close_seconds=6.0)
                    return
                if isinstance(done, Building):  # accepted; the run pauses until its step is built
                    event.client.add_notification(
                        "Building", f"{done.building}: the run pauses until its compiled step is ready", auto_close_seconds=8.0
                    )

            (handle.on_click if click else handle.on_update)(cb)

        r = self.runner
        on(self.trajectory, lambda: r.reset(trajectory=self.trajectory.value))
        on(self.reset_btn, lambda: r.reset(), click=True)
        on(self.pause_btn, lambda: r.resume() if r.latest.status.state != "running" else r.pause(), click=True)
        on(self.speed, lambda: r.set_speed(float(self.speed.value)))
        on(self.ude, lambda: r.set_ude(bool(self.ude.value)))
        on(self.checkpoint, self._load_checkpoint)
        on(self.wind_dir, self._set_wind)
        on(self.wind_speed, self._set_wind)
        on(self.gust_btn, self._gust, click=True)
        on(self.clear_btn, r.clear_disturbances, click=True)
        on(self.fork_ude_btn, lambda: r.fork_twin(ude_enabled=False), click=True)
        on(self.fork_ckpt_btn, self._fork_checkpoint, click=True)
        on(self.fork_ctrl_btn, lambda: r.fork_twin(controller=self.twin_controller.value), click=True)
        on(self.end_twin_btn, r.end_twin, click=True)
        self._wire_scenario(on)

    def _fork_checkpoint(self) -> None:
        try:
            self.runner.fork_twin(checkpoint=ckpt.read_named(self.models_dir, self.twin_checkpoint.value))
        except CheckpointError as e:
            raise ValueError(str(e)) from None

    def _wind_vector(self, speed: float) -> tuple[float, float, float]:
        a = math.radians(float(self.wind_dir.value))
        return (speed * math.cos(a), speed * math.sin(a), 0.0)

    def _replace(self, old: int | None, item: Disturbance | None) -> int | None:
        """Remove the panel's item ``old`` and add ``item`` (each if any); the new item's id."""
        if old is not None:
            self.runner.remove_disturbance(old)
        return None if item is None else self.runner.add_disturbance(item)

    def _set_wind(self) -> None:
        """Replace the steady wind of the panel (ramped, so dragging the slider stays smooth)."""
        speed = float(self.wind_speed.value)
        wind = WindDisturbance(wind_velocity=self._wind_vector(speed), ramp_s=1.0) if speed > 0 else None
        self._wind_id = self._replace(self._wind_id, wind)

    def _gust(self) -> None:
        wind = self._wind_vector(GUST_MS)
        dur, ramp = GUST_S
        self.runner.add_disturbance(WindDisturbance(wind_velocity=wind, duration_s=dur, ramp_s=ramp))

    def _load_checkpoint(self) -> None:
        try:
            self.runner.set_checkpoint(ckpt.read_named(self.models_dir, self.checkpoint.value))
        except CheckpointError as e:
            raise ValueError(str(e)) from None

    # ----- scenarios and turbulence: the "Scenario" folder, its controls and their sync -----

    def _build_scenario_gui(self) -> None:
        gui = self.server.gui
        names = list(scenarios.shipped()) or ["(none shipped)"]
        self._turbulence_id: int | None = None
        with gui.add_folder("Scenario"):
            self.scenario_pick = gui.add_dropdown("Scenario", names, initial_value=names[0], hint="the shipped scenarios (scenarios/)")
            self.fly_btn = gui.add_button("fly scenario", hint="start over and fly its timeline in real time; it pauses at its end")
            self.turbulence = gui.add_slider(
                "Turbulence W20 [m/s]", min=0.0, max=TURBULENCE_W20_MAX, step=0.5, initial_value=0.0,
                hint="Dryden turbulence from the wind speed at 20 ft: 7.7 light, 15 moderate, 23 severe",
            )

    def _wire_scenario(self, on) -> None:
        on(self.fly_btn, self._fly_scenario, click=True)
        on(self.turbulence, self._set_turbulence)

    def _fly_scenario(self) -> Building | None:
        # a PlanError is a ValueError: the client sees its reason
        return self.runner.fly(scenarios.ShippedName(name=self.scenario_pick.value), self.models_dir)

    def _set_turbulence(self) -> None:
        """Replace the panel's turbulence by one of the slider's intensity (none at 0)."""
        w20 = float(self.turbulence.value)
        # no mean wind of its own (the wind slider sets that); the air passes the vehicles at
        # about W_20, which sets the filters' time scales L / V
        item = DrydenTurbulence(wind_speed_20ft=w20, airspeed=max(w20, 1.0)) if w20 > 0 else None
        self._turbulence_id = self._replace(self._turbulence_id, item)

    def _sync_scenario(self, p: Published) -> None:
        if self._turbulence_id is not None and all(i != self._turbulence_id for i, _ in p.disturbances):
            self._turbulence_id = None  # cleared elsewhere (API, reset, a scenario)
            self.turbulence.value = 0.0

    # ----- end of the "Scenario" folder -----

    def _checkpoint_names(self) -> list[str]:
        return [c["name"] for c in ckpt.list_checkpoints(self.models_dir)] or [ckpt.FALLBACK_NAME]

    def _update_gui(self, p: Published) -> None:
        st = p.status
        self.status_md.content = status_markdown(p)
        # Show what the API or another browser changed. Only on a change of the sim's own state:
        # rewriting every tick could overwrite a click whose command has not been applied yet.
        self._sync("ude", st.ude_enabled, lambda v: setattr(self.ude, "value", v))
        self._sync("pause", st.state == "running", lambda v: setattr(self.pause_btn, "label", "Pause" if v else "Resume"))
        self._sync("speed", st.speed, lambda v: setattr(self.speed, "value", min(max(v, 0.1), 4.0)))
        self._sync("trajectory", st.trajectory, lambda v: setattr(self.trajectory, "value", v))
        names = self._checkpoint_names()
        if tuple(names) != tuple(self.checkpoint.options):
            self.checkpoint.options = names
            self.twin_checkpoint.options = names
        if st.checkpoint.source == "models/" and st.checkpoint.name in names:
            self._sync("checkpoint", st.checkpoint.name, lambda v: setattr(self.checkpoint, "value", v))
        if self._wind_id is not None and all(i != self._wind_id for i, _ in p.disturbances):
            self._wind_id = None  # cleared elsewhere (API, reset)
            self.wind_speed.value = 0.0
        self._sync_scenario(p)
        self._sync("legend", (p.twin, st.checkpoint.name, st.ude_enabled), lambda v: setattr(self.legend_md, "content", legend_markdown(p)))
        if (p.twin is not None) != self._charts_twin:
            self._make_charts(twin=p.twin is not None)
        self._update_charts(twin=p.twin is not None)
        if self.campaign_panel is not None:
            self.campaign_panel.update()
        self.monitor_panel.update(p)

    def _sync(self, key: str, value, apply) -> None:
        if self._synced.get(key, _UNSET) != value:
            apply(value)
            self._synced[key] = value

    def _update_charts(self, *, twin: bool) -> None:
        t_now = self.runner.latest.status.t
        signals = ["payload_error", "ude_T_err", "ude_perp_err"]
        d = self.runner.traces(since=t_now - CHART_WINDOW_S, signals=signals)
        n = len(d["t"])
        if n < 2:
            return
        k = slice(None, None, max(1, n // CHART_POINTS))
        t, e = d["t"][k], d["payload_error"][k]
        err = [t, e[:, 0], e[:, 1], e[:, 2], np.linalg.norm(e, axis=1)]
        perp = d["ude_perp_err"][k]
        ude = [t, d["ude_T_err"][k], perp[:, 0], perp[:, 1], perp[:, 2]]
        if twin:
            try:
                w = self.runner.traces(since=t_now - CHART_WINDOW_S, signals=signals, run="twin")
            except LookupError:  # ended since the check: drawn without it this once
                w = {"t": np.zeros(0)}
            # the twin's rows lie on the main run's times; before its fork it is the main run
            at = np.searchsorted(w["t"], t)
            has = (at < len(w["t"])) & (w["t"][np.minimum(at, len(w["t"]) - 1)] == t) if len(w["t"]) else np.zeros(len(t), bool)
            e_twin, T_twin = err[4].copy(), ude[1].copy()
            if has.any():
                e_twin[has] = np.linalg.norm(w["payload_error"][at[has]], axis=1)
                T_twin[has] = w["ude_T_err"][at[has]]
            err.append(e_twin)
            ude.append(T_twin)
        if len(err) - 1 == (5 if self._charts_twin else 4):
            self.err_chart.data = tuple(err)
            self.ude_chart.data = tuple(ude)


def status_markdown(p: Published) -> str:
    st = p.status
    lines = [
        f"**t = {st.t:.2f} s** · {st.state} · RTF {st.rtf:.2f}× (speed {st.speed:g}×)",
        f"missed deadlines {st.missed_deadlines} / {st.steps} steps · step {st.step_ms:.1f} ms",
        *status_line(st),
        (f"checkpoint `{st.checkpoint.name}`" if st.controller == "ccm" else f"controller **{st.controller}**")
        + f" · UDE **{'on' if st.ude_enabled else 'off'}** · {st.preset} · {st.trajectory}",
    ]
    if st.scenario is not None:
        sc = st.scenario
        lines.append(f"scenario `{sc.name}` · {sc.applied}/{sc.events} events · {'ended' if sc.finished else f'{sc.duration:g} s'}")
    lines += [f"⚠ {w}" for w in st.warnings]
    return "  \n".join(lines)


def legend_markdown(p: Published | None) -> str:
    """Which bodies are which: the main run solid, the twin translucent cyan."""
    if p is None or p.twin is None:
        return "**main run**: solid drones, orange payload · no twin flying"
    tw, st = p.twin, p.status
    change = ", ".join(f"{k} = {'on' if v is True else 'off' if v is False else v}" for k, v in tw.variant.items())
    return (
        f"**main run** (solid, orange payload): `{st.checkpoint.name}`, UDE {'on' if st.ude_enabled else 'off'}  \n"
        f"**twin** (translucent, cyan; <span style='color:{TWIN_HEX}'>cyan</span> curves): {change},"
        f" forked at t = {tw.forked_at_t:.2f} s"
    )


def _chart(gui, title: str, unit: str, series: list[tuple[str, str]]):
    """A live uPlot chart of len(series) signals against sim time; black is drawn thicker."""
    return gui.add_uplot(
        tuple(np.zeros(1) for _ in range(len(series) + 1)),
        (uplot.Series(label="t"),)
        + tuple(uplot.Series(label=n, stroke=c, width=2.0 if c == "#222" else 1.5) for n, c in series),
        title=title,
        scales={"x": {"time": False, "auto": True}, "y": {"auto": True}},
        axes=({"label": "t [s]"}, {"label": unit}),
        aspect=1.6,
    )
