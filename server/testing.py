"""Helpers shared by the server tests and the load benchmark."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, TypeVar

import numpy as np

from server.checkpoints import DEFAULT_NAME, FALLBACK_NAME, MODELS_DIR

T = TypeVar("T")
ROOT = Path(__file__).resolve().parents[1]


def models_copy(dst: Path, *, default: bool = False) -> Path:
    """A private models/ holding the shipped fallback checkpoint (the authors' networks) and its
    card, so tests neither depend on what else appears in models/ nor write there. default: the
    shipped default checkpoint and its card too, which a service then flies, as ``slungsim
    serve`` does."""
    dst.mkdir(parents=True, exist_ok=True)
    for ckpt in (FALLBACK_NAME, DEFAULT_NAME) if default else (FALLBACK_NAME,):
        for name in (ckpt, Path(ckpt).with_suffix(".json").name):
            shutil.copy(MODELS_DIR / name, dst / name)
    return dst


def wait_until(probe: Callable[[], T | None], *, timeout: float, what: str, every: float = 0.05) -> T:
    """Poll probe() until it returns something truthy; AssertionError naming ``what`` on timeout."""
    deadline = time.monotonic() + timeout
    while True:
        out = probe()
        if out:
            return out
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(every)


def is_our_child(pid: int) -> bool:
    """pid is a process of this one's, running or a zombie (Linux: read from /proc)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return int(stat.rsplit(")", 1)[1].split()[1]) == os.getpid()


def spawn_serve(
    *args: str, timeout: float = 60.0, command: tuple[str, ...] = (sys.executable, "-m", "slungsim", "serve"), cwd: Path = ROOT
) -> tuple[subprocess.Popen, str, str, list[str]]:
    """Start ``command`` (``slungsim serve``, by default this interpreter's) on free ports; returns
    (process, scene URL, API URL, banner)."""
    proc = subprocess.Popen(
        [*command, "--api-port", "0", "--viser-port", "0", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    lines: list[str] = []
    scene = api = None
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not (scene and api):
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if m := re.search(r"scene\s+(http://\S+)", line):
            scene = m.group(1)
        if m := re.search(r"API\s+(http://\S+)", line):
            api = m.group(1)
    if not (scene and api):
        proc.kill()
        proc.wait()
        raise RuntimeError("serve did not print its URLs:\n" + "".join(lines))
    return proc, scene, api, lines



def with_buffers(v, buffers: list[bytes]):
    """A decoded viser message with its ``{"__binary_index": i, "dtype": ...}`` leaves replaced
    by numpy views of ``buffers[i]`` (viser sends arrays beside the msgpack body)."""
    if isinstance(v, dict) and "__binary_index" in v:
        return np.frombuffer(buffers[v["__binary_index"]], dtype=v["dtype"])
    if isinstance(v, dict):
        return {k: with_buffers(x, buffers) for k, x in v.items()}
    if isinstance(v, list):
        return [with_buffers(x, buffers) for x in v]
    return v
