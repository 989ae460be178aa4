"""``serve`` as a real process: prints both URLs, flies at once, stops cleanly on Ctrl-C."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from server.testing import wait_until

ROOT = Path(__file__).resolve().parents[1]


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "server.app", "--api-port", "0", "--viser-port", "0", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _urls(proc: subprocess.Popen, timeout: float = 60.0) -> tuple[str, str, list[str]]:
    """Read the banner until both URLs are printed."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout
    scene = api = None
    while time.monotonic() < deadline and not (scene and api):
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if m := re.search(r"scene\s+(http://\S+)", line):
            scene = m.group(1)
        if m := re.search(r"API\s+(http://\S+)", line):
            api = m.group(1)
    assert scene and api, "".join(lines)
    return scene, api, lines


def _port(url: str) -> int:
    return int(url.rsplit(":", 1)[1])


def test_sigint_stops_everything_and_frees_both_ports():
    proc = _start()
    try:
        scene, api, lines = _urls(proc)
        assert scene.startswith("http://127.0.0.1:") and api.startswith("http://127.0.0.1:")  # local by default
        t0 = httpx.get(f"{api}/health", timeout=10).json()["t"]
        s = wait_until(lambda: (s := httpx.get(f"{api}/state", timeout=10).json())["t"] > t0 and s, timeout=20, what="flight")
        assert s["state"] == "running" and s["trajectory"] == "figure8"  # flying at once, unpaused
        assert httpx.get(scene, timeout=10).status_code == 200
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, "".join(lines) + out
    assert "Traceback" not in out, out
    for url in (api, scene):
        with socket.socket() as sock:  # both ports can be served again (as a restart would bind them)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT leftovers are no listener
            sock.bind(("127.0.0.1", _port(url)))
            sock.listen()


def test_bad_arguments_are_refused_with_a_reason():
    proc = _start("--checkpoint", "../secret")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "outside models/" in out, out
    proc = _start("--trajectory", "spiral")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "invalid choice" in out, out


def test_a_busy_port_is_an_error_not_a_silent_move():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = subprocess.run(
            [sys.executable, "-m", "server.app", "--api-port", "0", "--viser-port", str(port)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 2 and f"{port}" in proc.stderr, proc.stdout + proc.stderr


@pytest.mark.parametrize("flag", ["--api-port", "--viser-port"])
def test_port_range(flag):
    proc = subprocess.run([sys.executable, "-m", "server.app", flag, "70000"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "outside 0..65535" in proc.stderr
