"""Where the camera looks: a view that frames a set of points, and the live scene's camera
control (open each browser framed on the payload and drones; optionally follow the payload).

Shared by the live scene and the exported page, so both open on the same kind of view.
"""

from __future__ import annotations

import math
import time

import numpy as np
import viser

from sim_core.snapshot import Snapshot

FOV_RAD = 75.0 * math.pi / 180.0  # viser's default vertical field of view
# From the -y side, behind and above: the figure-8 is wider in x, so looking along +y shows all
# of it, and from above the drones over the payload stay apart on the screen.
VIEW_DIRECTION = np.array([-2.6, -5.4, 2.9]) / np.linalg.norm([-2.6, -5.4, 2.9])
FILL = 0.6  # share of the view's width and height the framed points may span
MIN_EXTENT_M = 1.0  # a single point (hover, one frame) still gets a view of its surroundings
ASPECT = 1.6  # width / height of the view framed for (a 1280 x 800 window)


def framing(
    points: np.ndarray, *, fill: float = FILL, aspect: float = ASPECT, right_shift: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Camera position and look-at point (each (3,)) from which all of ``points`` (K, 3) lie in
    the middle ``fill`` of a view of width/height ``aspect``, seen along ``VIEW_DIRECTION``.

    right_shift: move the look-at point this share of the view's half-width to the right, so the
    points sit left of centre (the live panel covers the right of the canvas). Non-finite rows
    are ignored; with none finite the view frames the origin.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(1)]
    if len(p) == 0:
        p = np.zeros((1, 3))
    center = 0.5 * (p.min(0) + p.max(0))
    forward = -VIEW_DIRECTION
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    tan_v = math.tan(FOV_RAD / 2) * fill
    tan_h = tan_v * aspect
    o = p - center
    # a point at offset o is o.forward deeper than the centre: it fits when its sideways and
    # vertical offsets are within the view's half-extents at that depth
    depth = o @ forward
    need = np.maximum(np.abs(o @ right) / tan_h, np.abs(o @ up) / tan_v) - depth
    distance = max(float(need.max()), MIN_EXTENT_M / tan_v)
    look_at = center + right * right_shift * distance * math.tan(FOV_RAD / 2) * aspect
    return look_at + VIEW_DIRECTION * distance, look_at


def bodies(snapshot: Snapshot) -> np.ndarray:
    """The payload and, while the run is in its domain, the drones of a snapshot: (K, 3)."""
    pts = [np.asarray(snapshot.payload_pos, dtype=np.float64)[None]]
    if snapshot.drone_pos is not None:
        pts.append(np.asarray(snapshot.drone_pos, dtype=np.float64))
    return np.concatenate(pts, 0)


class CameraControl:
    """The live scene's cameras. The initial camera (where a browser opens, and what its "Reset
    View" returns to) is kept framed on the payload and drones as they fly; while the panel's
    "Follow payload" is on, every browser's camera moves with the payload at each scene update
    (its offset from its look-at point stays the browser's own, so orbiting and zooming work)."""

    # The panel covers about the right quarter of a 1280 x 800 window: frame for the rest of it
    # (about 960 x 800) and centre the view there.
    ASPECT = 1.2
    RIGHT_SHIFT = 0.25
    REFRAME_S = 0.5  # wall time between re-framings of the initial camera (two small messages)

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self.follow = server.gui.add_checkbox(
            "Follow payload", False, hint="keep the payload at the centre of the view; orbit and zoom still work"
        )
        self._framed_at = -math.inf
        self._look_at: np.ndarray | None = None  # what the initial camera was last set to

    def update(self, snapshot: Snapshot) -> None:
        """After a scene update drawn from ``snapshot`` (the runner's published one)."""
        now = time.monotonic()
        if now - self._framed_at >= self.REFRAME_S:
            self._framed_at = now
            position, look_at = framing(bodies(snapshot), aspect=self.ASPECT, right_shift=self.RIGHT_SHIFT)
            # a connected browser keeps its view: viser moves only those that connect later
            if self._look_at is None or not np.allclose(look_at, self._look_at, atol=0.01):  # hover: once
                self.server.initial_camera.position = position
                self.server.initial_camera.look_at = self._look_at = look_at
        payload = np.asarray(snapshot.payload_pos, dtype=np.float64)
        if self.follow.value and np.isfinite(payload).all():
            self._follow(payload)

    def _follow(self, payload: np.ndarray) -> None:
        for client in self.server.get_clients().values():
            cam = client.camera
            try:
                # position's setter shifts look_at by the same offset: the view moves, its angle stays
                cam.position = cam.position + (payload - cam.look_at)
            except ValueError:  # viser refuses a degenerate view; this client keeps its own
                continue
