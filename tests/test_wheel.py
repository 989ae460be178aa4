"""The package installs: the wheel, put into a fresh venv in a temporary folder, runs the CLI
from there with the checkpoints and the mesh it carries, and nothing of the checkout."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import httpx
import pytest

from server.testing import spawn_serve, wait_until

from support import REPO

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("wheel")]  # one worker builds the wheel once


def _run(cmd: list, *, cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "SLUNGSIM_MODELS_DIR")}
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{cmd}: exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    return r


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """A fresh venv with the built wheel installed; its bin/ folder."""
    root = tmp_path_factory.mktemp("wheel")
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", root / "dist", REPO], cwd=root)
    (wheel,) = (root / "dist").glob("slungsim-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert {"slungsim/models/ccm_default.pt", "slungsim/models/ccm_default.json", "slungsim/web_assets/quadrotor.obj"} <= set(names)
    assert {f"slungsim/scenarios/{p.name}" for p in (REPO / "scenarios").glob("*.yaml")} <= set(names)
    assert {f"slungsim/campaigns/{p.name}" for p in (REPO / "campaigns").glob("*.yaml")} <= set(names)
    assert not [n for n in names if n.startswith("tests/")]
    # the license and the NOTICE that names the authors' checkpoint it carries travel with it
    assert {n.rsplit("/", 1)[1] for n in names if ".dist-info/licenses/" in n} == {"LICENSE", "NOTICE"}
    assert "slungsim/models/acc2026_authors.pt" in names
    venv = root / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=root)
    _run([sys.executable, "-m", "pip", "--python", venv / "bin" / "python", "install", "-q", "--no-deps", wheel], cwd=root)
    # The dependencies (torch, viser, ...) come from the test's own environment, as a plain path
    # entry: .pth files in that folder (the checkout's editable hook among them) are not run.
    purelib = sysconfig.get_paths()["purelib"]
    (site,) = (venv / "lib").glob("python*/site-packages")
    (site / "_test_dependencies.pth").write_text(purelib + "\n")
    return venv / "bin"


def test_the_installed_package_is_not_the_checkout(installed, tmp_path):
    r = _run([installed / "python", "-c", "import sim_core, server, slungsim; print(sim_core.__file__, server.__file__)"], cwd=tmp_path)
    assert str(REPO) not in r.stdout and str(installed.parent) in r.stdout
    r = _run([installed / "python", "-c", "from sim_core import assets; print(assets.models_dir(), assets.web_assets_dir())"], cwd=tmp_path)
    models, meshes = r.stdout.split()
    assert Path(models).parent.name == "slungsim" and (Path(meshes) / "quadrotor.obj").is_file()


def test_simulate_and_certify_from_the_wheel(installed, tmp_path):
    r = _run([installed / "slungsim", "simulate", "--duration", "1", "--out", "o.npz", "--quiet"], cwd=tmp_path)
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["diverged"] == 0 and (tmp_path / "o.npz").is_file()
    r = _run([installed / "slungsim", "simulate", "--scenario", "wind_ramp", "--duration", "1", "--out", "s.npz", "--quiet"], cwd=tmp_path)
    assert json.loads(r.stdout.strip().splitlines()[-1])["diverged"] == 0
    r = _run([installed / "slungsim", "certify", "ccm_default.pt", "--samples", "256", "--json"], cwd=tmp_path)
    report = json.loads(r.stdout)
    assert report["training_distribution"]["n"] == 256 and report["checkpoint"]["name"] == "ccm_default.pt"


def test_serve_from_the_wheel(installed, tmp_path):
    proc, _, api, _ = spawn_serve("--no-compile", command=(str(installed / "slungsim"), "serve"), cwd=tmp_path)
    try:
        health = wait_until(lambda: _get(api + "/health"), timeout=30, what="/health")
        assert health["sim"] == "running"
        listed = {c["name"] for c in _get(api + "/checkpoints")["checkpoints"]}
        assert {"ccm_default.pt", "acc2026_authors.pt"} <= listed
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0


def test_paper_help_from_the_wheel(installed, tmp_path):
    assert "usage: slungsim paper" in _run([installed / "slungsim", "paper", "--help"], cwd=tmp_path).stdout


def _get(url: str) -> dict | None:
    try:
        return httpx.get(url, timeout=5).json()
    except httpx.HTTPError:
        return None
