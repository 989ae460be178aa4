"""A flight as one self-contained HTML page: the 3D scene of its traces, recorded with viser's
scene serializer and played back by viser's own built client, both inlined in the page (the
recording as base64), so it opens from file:// with no server and no network.

``flight_page(sample_flight(traces, physical))`` builds the page, ``write_flight_html`` writes it
(``slungsim simulate --html``); ``server.http.routes.export`` serves the live run's last seconds
as ``GET /recording.html``. It needs neither the live scene nor a runner.
"""

from __future__ import annotations

import contextlib
import html
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import viser

from sim_core.dynamics import drone_positions
from sim_core.params import PhysicalParams

from server.scene.camera import framing
from server.scene.bodies import MAIN, PAYLOAD_COLOR, Rig

FPS = 25  # frames a second of the page: smooth to the eye at a quarter of the 100 Hz traces
# A page records every frame through viser's scene API, ~1 ms of Python each: past this many the
# frame rate drops, so a page builds in a few seconds whatever its length (a 460 s page at 25 fps
# took 11 s on a 2-core EPYC: GET /recording.html answers within a client's 10 s)
MAX_FRAMES = 2000  # 80 s at 25 fps
TRAIL_S = 10.0  # payload trail behind the payload
TRAIL_POINT_S = 0.1
TRAIL_UPDATE_S = 0.5  # the trail is the page's largest message: redrawn twice a second
LABEL_UPDATE_S = 0.2
PAGE_FILL = 0.85  # no panel covers the page's canvas: the whole flight fills most of the view


@dataclass(frozen=True)
class Flight:
    """A flight sampled at the page's frame rate: t (F,) sim time, payload (F, 3), reference
    (F, 3) the payload's reference point, error (F,) |payload - reference|, drones (F, 3, 3),
    wxyz (F, 3, 4) the drones' attitudes (identity where the traces have none)."""

    t: np.ndarray
    payload: np.ndarray
    reference: np.ndarray
    error: np.ndarray
    drones: np.ndarray
    wxyz: np.ndarray


def sample_flight(traces: dict[str, np.ndarray], physical: PhysicalParams) -> Flight:
    """The frames of ``traces`` (t (N,), x (N, 18), x_ref (N, 18), optional attitude (N, 21);
    scenario 0 of a batch (B, N, ...)) every 1/FPS s of sim time, or at most ``MAX_FRAMES``
    evenly spaced over a longer flight. physical: the flown plant's bodies (its cable length
    places the drones)."""
    t = np.asarray(traces["t"], dtype=np.float64)
    x, x_ref = _scenario0(traces["x"], 2), _scenario0(traces["x_ref"], 2)
    if len(t) == 0 or x.shape != (len(t), 18) or x_ref.shape != x.shape:
        raise ValueError(f"traces need t (N,) with N >= 1 and x, x_ref (N, 18); got t {t.shape}, x {x.shape}")
    step = max(1.0 / FPS, float(t[-1] - t[0]) / (MAX_FRAMES - 1))
    frames = np.arange(t[0], t[-1] + 0.5 * step, step)
    idx = np.minimum(np.searchsorted(t, frames - 1e-9), len(t) - 1)
    xs = x[idx]
    drones = drone_positions(torch.as_tensor(xs), physical).numpy()
    if "attitude" in traces:
        wxyz = _scenario0(traces["attitude"], 2)[idx, :12].reshape(-1, 3, 4)
    else:
        wxyz = np.tile([1.0, 0.0, 0.0, 0.0], (len(idx), 3, 1))
    err = np.linalg.norm(xs[:, :3] - x_ref[idx, :3], axis=1)
    return Flight(t=t[idx], payload=xs[:, :3], reference=x_ref[idx, :3], error=err, drones=drones, wxyz=wxyz)


def _scenario0(a: np.ndarray, ndim: int) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return a[0] if a.ndim == ndim + 1 else a


def flight_page(flight: Flight, *, title: str = "slungsim flight") -> str:
    """The HTML page that plays ``flight`` back: viser's client with the recording inlined."""
    # viser records a scene only through a server; this one serves nothing and is closed after.
    # Its banner and stop note would read as a second scene to open: kept off stdout.
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        try:
            nodes = _build(server, flight)
            serializer = server.get_scene_serializer()
            with server.atomic():  # no browser to wake per message: half the cost of a page
                _play(serializer, flight, nodes)
            page = serializer.as_html()
        finally:
            server.stop()
    return page.replace("<title>Viser</title>", f"<title>{html.escape(title)}</title>", 1)


def write_flight_html(path: str | Path, traces: dict[str, np.ndarray], physical: PhysicalParams, *, title: str) -> None:
    """Write the page of ``traces`` to path (its folder is created)."""
    page = flight_page(sample_flight(traces, physical), title=title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page, encoding="utf-8")


def _build(server: viser.ViserServer, f: Flight) -> dict:
    """The static scene and the nodes that move: the live scene's bodies and colours."""
    sc = server.scene
    sc.set_up_direction("+z")
    bodies = np.concatenate([f.payload[:, None], f.drones], 1)  # (F, 4, 3)
    position, look_at = framing(bodies, fill=PAGE_FILL)
    server.initial_camera.position, server.initial_camera.look_at = position, look_at
    lo, hi = np.nanmin(bodies.reshape(-1, 3), 0), np.nanmax(bodies.reshape(-1, 3), 0)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        lo, hi = np.zeros(3), np.zeros(3)
    size = np.maximum(np.ceil(hi[:2] - lo[:2]) + 2.0, 4.0)
    center = 0.5 * (lo + hi)
    sc.add_grid("/ground", width=float(size[0]), height=float(size[1]), cell_size=0.5,
                position=(float(center[0]), float(center[1]), float(lo[2]) - 0.6))
    ref = f.reference.astype(np.float32)
    if len(ref) > 1:
        sc.add_line_segments("/reference/path", np.stack([ref[:-1], ref[1:]], 1), (150, 150, 150), thickness=0.012)
    return {
        "ref_point": sc.add_icosphere("/reference/point", radius=0.05, color=(40, 200, 80), opacity=0.6),
        "rig": Rig(sc, "", MAIN),
        "label": sc.add_label("/payload/label", "", position=(0.0, 0.0, -0.25)),
        "trail": sc.add_line_segments("/payload_trail", np.zeros((1, 2, 3), np.float32), PAYLOAD_COLOR, thickness=0.01),
    }


def _play(serializer, f: Flight, nodes: dict) -> None:
    """One recorded frame per sample, as far apart on the page's timeline as in sim time."""
    n = len(f.t)
    dt = float(f.t[-1] - f.t[0]) / (n - 1) if n > 1 else 1.0
    trail_every, label_every = max(1, round(TRAIL_UPDATE_S / dt)), max(1, round(LABEL_UPDATE_S / dt))
    point_every = max(1, round(TRAIL_POINT_S / dt))
    trail_len = max(2, math.ceil(TRAIL_S / TRAIL_POINT_S))
    # float32: the page draws in float32 anyway, and the zeroed low bits compress well
    payload, ref = f.payload.astype(np.float32), f.reference.astype(np.float32)
    drones, wxyz = f.drones.astype(np.float32), f.wxyz.astype(np.float32)
    for k in range(n):
        if k:
            serializer.insert_sleep(dt)
        nodes["rig"].update(payload[k], drones[k], wxyz[k])
        nodes["ref_point"].position = ref[k]
        if k % label_every == 0:
            nodes["label"].text = f"t = {f.t[k]:.1f} s · |e| = {100 * f.error[k]:.1f} cm"
        if k % trail_every == 0 and k > 0:
            pts = payload[max(0, k - point_every * trail_len) : k + 1 : point_every]
            if len(pts) > 1:
                nodes["trail"].points = np.stack([pts[:-1], pts[1:]], 1)
