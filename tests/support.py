"""Helpers the test modules share: where the recorded data lies, a checkpoint no loader may
read, the CLI run in-process, a viser websocket client, made-up states and flights.

Test modules import these from here, never from one another, so each runs alone."""

from __future__ import annotations

import asyncio
import atexit
import contextlib
import io
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import msgspec
import numpy as np
import torch
import viser
import websockets
import zstandard

from sim_core.params import preset
from sim_core.reference import nominal_state

from server.testing import with_buffers

REPO = Path(__file__).resolve().parents[1]
# The authors' checkpoint and their recorded traces (tests/data/README.md says what each holds)
DATA = REPO / "tests" / "data"
AUTHORS = DATA / "acc2026_model_best.pth.tar"
# The shipped default controller, the one `slungsim serve` flies
DEFAULT = REPO / "models" / "ccm_default.pt"
PHYSICAL = preset("paper").physical

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


class PickledController(torch.nn.Module):
    """A whole module saved with torch.save: loading it would run this file's code."""

    def __init__(self) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(30, 8), torch.nn.Tanh(), torch.nn.Linear(8, 9))


def _pickled_module() -> Path:
    root = Path(tempfile.mkdtemp(prefix="slungsim-tests-"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    path = root / "pickled_module.pth.tar"
    torch.save(PickledController(), path)
    return path


# A checkpoint that only unpickling arbitrary code could read: every loader must refuse it.
PICKLED = _pickled_module()


def slungsim(*args) -> subprocess.CompletedProcess:
    """``slungsim ARGS`` in this process (a fresh interpreter costs seconds of torch import per
    call): its exit code and what it wrote. ``test_the_console_entry_point`` runs the real one."""
    from slungsim.cli import main

    out, err, threads = io.StringIO(), io.StringIO(), torch.get_num_threads()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main([str(a) for a in args])
    finally:
        torch.set_num_threads(threads)  # main sets the threads for its batch
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def random_states(n: int, seed: int = 0) -> torch.Tensor:
    """(n, 18) float64 states spread over the model's domain."""
    g = torch.Generator().manual_seed(seed)
    u = lambda *s: 2 * torch.rand(*s, generator=g, dtype=torch.float64) - 1  # noqa: E731
    return torch.cat([3 * u(n, 3), 0.6 * u(n, 6), 2.5 * u(n, 3), 0.5 * u(n, 6)], -1)


def contraction_by_autograd(model, x: torch.Tensor, x_ref: torch.Tensor, u_ref: torch.Tensor, *, lam: float, p=PHYSICAL) -> dict:
    """The contraction condition at B states built from scratch, by autograd on the closed loop
    F(x) = f(x) + G(x) u(x, x_ref, u_ref) of ``dynamics.control_affine`` (checked against an
    Euler-Lagrange derivation in test_dynamics.py) and on the model's dual metric W(x); none of
    the certifier's code. x, x_ref (B, 18), u_ref (B, 9), float64 model -> (B,) each of:
    rate, the largest generalised eigenvalue of (Q, W) with Q = -dW/dt + A W + W A^T (the
    condition at lam: rate < -2 lam); max_eig, the largest eigenvalue of the paper's P-form
    W^-1 (Q + 2 lam W) W^-1; energy, e^T W^-1 e with e = x - x_ref."""
    from sim_core.dynamics import control_affine

    out: dict[str, list] = {"rate": [], "max_eig": [], "energy": []}
    for xi, xr, ur in zip(x, x_ref, u_ref):
        def F(z, xr=xr, ur=ur):
            f, G, _ = control_affine(z[None], p)
            return (f + (G @ model.control(z[None], xr[None], ur[None]).unsqueeze(-1)).squeeze(-1))[0]

        A = torch.autograd.functional.jacobian(F, xi)
        W, dW = torch.autograd.functional.jvp(lambda z: model.metric(z[None])[0], xi, F(xi))
        Q = -dW + A @ W + W @ A.T
        Rinv = torch.linalg.inv(torch.linalg.cholesky(W))
        out["rate"].append(torch.linalg.eigvalsh(Rinv @ Q @ Rinv.T)[-1])
        M = torch.linalg.inv(W)
        P_form = M @ (Q + 2 * lam * W) @ M
        out["max_eig"].append(torch.linalg.eigvalsh(0.5 * (P_form + P_form.T))[-1])
        e = xi - xr
        out["energy"].append(e @ torch.linalg.solve(W, e))
    return {k: torch.stack(v).detach() for k, v in out.items()}


def made_up_traces(seconds: float = 2.0, dt: float = 0.01) -> dict[str, np.ndarray]:
    """A made-up flight: the nominal hover state sliding along x at 0.5 m/s, cables swinging."""
    t = np.arange(0.0, seconds + dt / 2, dt)
    x = np.tile(nominal_state(PHYSICAL).numpy(), (len(t), 1))
    x[:, 0] = 0.5 * t
    x[:, 3] += 0.05 * np.sin(t)  # cable 1's projection: the drones move unevenly
    x_ref = x.copy()
    x_ref[:, 1] += 0.02  # 2 cm off the reference
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 3))
    q[:, 0], q[:, 3] = np.cos(0.1 * t), np.sin(0.1 * t)  # drone 1 yaws
    return {"t": t, "x": x, "x_ref": x_ref, "attitude": np.concatenate([q, np.zeros((len(t), 9))], 1)}


# ----- a viser client speaking the wire protocol -----

CAMERA = {
    "type": "ViewerCameraMessage",
    "wxyz": [1.0, 0.0, 0.0, 0.0],
    "position": [3.0, 3.0, 3.0],
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 480,
    "image_width": 640,
    "look_at": [0.0, 0.0, 0.0],
    "up_direction": [0.0, 0.0, 1.0],
}


def decode(frame: bytes) -> list[dict]:
    """One server frame: [inner size][zstd size][zstd msgpack][8-aligned raw buffers]."""
    n_inner = int.from_bytes(frame[0:8], "little")
    n_zstd = int.from_bytes(frame[8:16], "little")
    inner = msgspec.msgpack.decode(zstandard.ZstdDecompressor().decompress(frame[16 : 16 + n_zstd], max_output_size=n_inner))
    buffers, off = [], 16 + n_zstd
    for n in inner["binaryBufferLengths"]:
        off += (8 - off % 8) % 8
        buffers.append(frame[off : off + n])
        off += n

    return [with_buffers(m, buffers) for m in inner["messages"]]


async def _listen(url: str, seconds: float, send: list[dict] | None = None) -> list[tuple[float, dict]]:
    """(arrival time, message) for everything a client receives in ``seconds``."""
    out: list[tuple[float, dict]] = []
    async with websockets.connect(url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as ws:
        await ws.send(msgspec.msgpack.encode(CAMERA))  # viser registers a client on its first camera
        for m in send or []:
            await ws.send(msgspec.msgpack.encode(m))
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                frame = await asyncio.wait_for(ws.recv(), left)
            except asyncio.TimeoutError:
                break
            out += [(time.monotonic(), m) for m in decode(frame)]
    return out


def listen(svc, seconds: float, *, clients: int = 1, send: list[dict] | None = None):
    """What each of ``clients`` websocket clients of svc's scene receives in ``seconds``; the first sends ``send``."""
    url = svc.viser_url.replace("http://", "ws://")

    async def all_of_them():
        return await asyncio.gather(*(_listen(url, seconds, send if i == 0 else None) for i in range(clients)))

    return asyncio.run(all_of_them())


def gui(msgs, kind: str, label: str) -> dict:
    """The last GUI message of ``kind`` labelled ``label``."""
    found = [m for _, m in msgs if m["type"] == kind and m.get("props", {}).get("label") == label]
    assert found, f"no {kind} {label!r}"
    return found[-1]


def serve_options(models: Path) -> dict:
    """The keyword options ``slungsim serve --api-port 0 --viser-port 0 --models-dir DIR`` hands to
    ``server.app.serve``, read from the command line itself (its defaults are the shipped ones)."""
    import server.app as app
    from slungsim.cli import main

    seen: dict = {}
    real = app.serve
    app.serve = lambda **kw: seen.update(kw) or 0
    try:
        assert main(["serve", "--api-port", "0", "--viser-port", "0", "--models-dir", str(models)]) == 0
    finally:
        app.serve = real
    return seen


@contextlib.contextmanager
def shipped_service(models: Path):
    """A started ``Service`` as ``slungsim serve`` starts it (compiled step, sim process, SCHED_FIFO
    where granted, the monitor) over ``models`` (``models_copy(..., default=True)``), at serve's
    default sim priority even inside ./dev's parallel phase, which asks for normal scheduling."""
    import os

    from server import priority
    from server.app import Service

    options = serve_options(models)
    assert options["compile"] is True and options["sim_process"] is True and options["checkpoint"] is None
    saved = os.environ.pop(priority.ENV, None)
    try:
        svc = Service(**options)
    finally:
        if saved is not None:
            os.environ[priority.ENV] = saved
    with svc:
        yield svc

