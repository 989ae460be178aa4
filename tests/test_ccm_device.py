"""--device for train and certify: the choice is checked up front, and a missing GPU is one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sim_core.ccm import DEFAULT_CHECKPOINT, cli
from sim_core.ccm.device import DeviceError, select_device

ROOT = Path(__file__).resolve().parents[1]
no_gpu = pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA GPU is present")


def test_select_device(monkeypatch):
    assert select_device("cpu") == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(DeviceError, match="no CUDA GPU"):
        select_device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert select_device("cuda") == torch.device("cuda")
    assert select_device("cuda:0") == torch.device("cuda", 0)
    with pytest.raises(DeviceError, match="only 1"):
        select_device("cuda:1")
    for bad in ("tpu", "cuda:x", "cpu:0", "", "gpu"):
        with pytest.raises(DeviceError, match="unknown device"):
            select_device(bad)


def _one_line(err: str) -> str:
    err = err.strip()
    assert err and "\n" not in err and "Traceback" not in err, err
    return err


@no_gpu
def test_certify_on_cuda_without_a_gpu_is_a_one_line_error(capsys):
    assert cli.main(["certify", str(DEFAULT_CHECKPOINT), "--samples", "8", "--device", "cuda"]) != 0
    assert "no CUDA GPU" in _one_line(capsys.readouterr().err)


@pytest.mark.slow  # importing the trainer and a fresh interpreter: ~30 s on a loaded 2-core machine
@no_gpu
def test_train_and_the_command_line_on_cuda_without_a_gpu(tmp_path, capsys):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"n_train": 64, "n_val": 8, "epochs": 1, "certify_samples": 0}))
    out = tmp_path / "m.pt"
    assert cli.main(["train", "--config", str(cfg), "--out", str(out), "--quiet", "--device", "cuda"]) != 0
    assert "no CUDA GPU" in _one_line(capsys.readouterr().err)
    assert not out.exists() and not out.with_suffix(".json").exists()
    # the installed command line, as a user runs it
    proc = subprocess.run(
        [sys.executable, "-m", "slungsim", "certify", "ccm_default.pt", "--samples", "8", "--device", "cuda"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode != 0 and proc.stdout == ""
    assert "no CUDA GPU" in _one_line(proc.stderr)


def test_certify_on_the_cpu_device_by_name(capsys):
    assert cli.main(["certify", str(DEFAULT_CHECKPOINT), "--samples", "16", "--horizon", "0.2", "--device", "cpu", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["training_distribution"]["n"] == 16 and "cp_upper" in rep["envelope"]
