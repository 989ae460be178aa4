"""How the bodies look and are drawn, for the live scene (the main run and its twin) and the
flight page alike: the drone mesh, the colours, and ``Rig``, the payload, cables and drones of
one run in a viser scene."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser

from sim_core.assets import web_assets_dir

ASSETS = web_assets_dir()
PAYLOAD_COLOR = (240, 150, 30)
DRONE_COLORS = ((230, 80, 60), (60, 170, 90), (70, 110, 230))
TWIN_COLOR = (40, 190, 220)  # cyan: payload, trail, rotors and cables of the twin
TWIN_OPACITY = 0.4

Color = tuple[int, int, int]


@dataclass(frozen=True)
class Look:
    """The colours (and opacities, None: opaque) of one run's bodies."""

    payload: Color
    payload_opacity: float | None
    cables: Color
    frame: Color
    frame_opacity: float | None
    rotors: tuple[Color, Color, Color]
    rotors_opacity: float


MAIN = Look(PAYLOAD_COLOR, None, (40, 40, 40), (60, 60, 60), None, DRONE_COLORS, 0.8)
TWIN = Look(TWIN_COLOR, 0.55, (120, 200, 220), (90, 130, 140), TWIN_OPACITY, (TWIN_COLOR,) * 3, TWIN_OPACITY)


class Rig:
    """The payload, its three cables and the three drones of one run, built once under ``root``
    ("" for the scene's top) of a viser scene; ``update`` moves them."""

    def __init__(self, scene: viser.SceneApi, root: str, look: Look) -> None:
        self.payload = scene.add_icosphere(f"{root}/payload", radius=0.07, color=look.payload, opacity=look.payload_opacity)
        self.cables = scene.add_line_segments(f"{root}/cables", np.zeros((3, 2, 3), np.float32), look.cables, thickness=0.008)
        parts = _drone_mesh()
        self.drones = []
        for j, color in enumerate(look.rotors):
            name = f"{root}/drones/d{j + 1}"
            self.drones.append(scene.add_frame(name, show_axes=False))
            v, f = parts["frame"]
            scene.add_mesh_simple(f"{name}/frame", v, f, color=look.frame, opacity=look.frame_opacity, side="double")
            v, f = parts["rotors"]
            scene.add_mesh_simple(f"{name}/rotors", v, f, color=color, opacity=look.rotors_opacity, side="double")

    def update(self, payload: np.ndarray, drones: np.ndarray | None, wxyz) -> None:
        """payload: (3,); drones: (3, 3), or None once the run left its domain (they stay where
        they were); wxyz: (3, 4) the drones' attitudes."""
        self.payload.position = payload
        if drones is None:
            return
        for frame, pos, q in zip(self.drones, drones, wxyz):
            frame.position, frame.wxyz = pos, np.asarray(q)
        self.cables.points = np.stack([np.repeat(np.asarray(payload)[None], 3, 0), drones], 1)


@functools.cache
def _drone_mesh() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return load_obj(ASSETS / "quadrotor.obj")


def load_obj(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Triangles of each object ('o') of a Wavefront OBJ: name -> (vertices (V, 3), faces (F, 3))."""
    verts: list[list[float]] = []
    faces: dict[str, list[list[int]]] = {}
    current = "default"
    for line in path.read_text().splitlines():
        head, _, rest = line.partition(" ")
        if head == "v":
            verts.append([float(v) for v in rest.split()[:3]])
        elif head == "o":
            current = rest.strip()
        elif head == "f":
            faces.setdefault(current, []).append([int(i.split("/")[0]) - 1 for i in rest.split()[:3]])
    v = np.asarray(verts, dtype=np.float32)
    out = {}
    for name, f in faces.items():
        f = np.asarray(f, dtype=np.int64)
        used = np.unique(f)  # keep each object's own vertices only
        out[name] = (v[used], np.searchsorted(used, f).astype(np.uint32))
    return out
