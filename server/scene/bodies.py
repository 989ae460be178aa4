"""How the bodies look, for the live scene and the flight page alike: the drone mesh and the
drones' colours."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim_core.assets import web_assets_dir

ASSETS = web_assets_dir()
DRONE_COLORS = ((230, 80, 60), (60, 170, 90), (70, 110, 230))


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
