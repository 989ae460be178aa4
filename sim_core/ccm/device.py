"""Which torch device the trainer and the certifier run on."""

from __future__ import annotations

import torch

DEVICES = ("cpu", "cuda")


class DeviceError(ValueError):
    """The requested device is unknown or not present; the message says which."""


def select_device(name: str) -> torch.device:
    """``torch.device(name)`` for name in ``DEVICES`` ("cuda" optionally with an index, e.g.
    "cuda:1"), checked to exist here. Raises DeviceError with a one-line reason."""
    kind, _, index = str(name).partition(":")
    if kind not in DEVICES or (index and (kind != "cuda" or not index.isdigit())):
        raise DeviceError(f"unknown device {name!r}; choose one of {', '.join(DEVICES)}")
    if kind == "cuda":
        if not torch.cuda.is_available():
            built = torch.version.cuda or "none"
            raise DeviceError(f"device {name} requested but no CUDA GPU is available (torch {torch.__version__}, CUDA build {built})")
        if index and int(index) >= torch.cuda.device_count():
            raise DeviceError(f"device {name} requested but only {torch.cuda.device_count()} CUDA GPU(s) are present")
    return torch.device(name)
