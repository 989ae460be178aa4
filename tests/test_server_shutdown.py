"""``serve``: as a real process it prints both URLs, flies at once and stops cleanly on Ctrl-C; what it
refuses before it starts (bad arguments, a busy port) is run in this process."""

from __future__ import annotations

import signal
import socket

import httpx
import pytest

from server.testing import spawn_serve, wait_until


def _port(url: str) -> int:
    return int(url.rsplit(":", 1)[1])


@pytest.mark.slow
def test_sigint_stops_everything_and_frees_both_ports():
    proc, scene, api, lines = spawn_serve(timeout=240)  # the default: the compiled step, built first
    try:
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


def _serve_here(monkeypatch, capsys, *args: str) -> tuple[int, str]:
    """``slungsim serve ARGS`` run in this process, for what it refuses before it starts
    anything: (exit code, stderr). Its signal handlers stay out of the test process."""
    from slungsim.cli import main

    monkeypatch.setattr(signal, "signal", lambda *a: None)
    try:
        code = main(["serve", *args])
    except SystemExit as e:  # argparse's refusals
        code = e.code
    return code, capsys.readouterr().err


def test_bad_arguments_are_refused_with_a_reason(monkeypatch, capsys):
    code, err = _serve_here(monkeypatch, capsys, "--api-port", "0", "--viser-port", "0", "--checkpoint", "../secret")
    assert code == 2 and "outside models/" in err, err
    code, err = _serve_here(monkeypatch, capsys, "--trajectory", "spiral")
    assert code == 2 and "invalid choice" in err, err


def test_a_busy_port_is_an_error_not_a_silent_move(monkeypatch, capsys):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code, err = _serve_here(monkeypatch, capsys, "--api-port", "0", "--viser-port", str(port))
    assert code == 2 and f"{port}" in err, err


@pytest.mark.parametrize("flag", ["--api-port", "--viser-port"])
def test_port_range(flag, monkeypatch, capsys):
    code, err = _serve_here(monkeypatch, capsys, flag, "70000")
    assert code == 2 and "outside 0..65535" in err, err


def test_a_failed_compile_falls_back_to_the_eager_step(monkeypatch):
    import server.app as app
    import server.sim.host as simhost

    class NoCompiler(simhost.ClosedLoop):
        def __init__(self, *a, compile: bool = False, **kw):
            if compile:
                raise RuntimeError("InductorError: no working C++ compiler found")
            super().__init__(*a, **kw)

    monkeypatch.setattr(simhost, "ClosedLoop", NoCompiler)
    svc = app.Service(api_port=0, viser_port=0, compile=True, sim_process=False)
    try:
        assert not svc.runner._loop.compiled
        assert any("compiled step unavailable" in w and "C++ compiler" in w for w in svc.runner.latest.status.warnings)
    finally:
        svc.stop()
