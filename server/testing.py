"""Helpers shared by the server tests and the load benchmark."""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Callable, TypeVar

from server.checkpoints import FALLBACK_NAME, MODELS_DIR

T = TypeVar("T")


def models_copy(dst: Path) -> Path:
    """A private models/ holding the shipped fallback checkpoint and its card, so tests neither
    depend on what else appears in models/ nor write there."""
    dst.mkdir(parents=True, exist_ok=True)
    for name in (FALLBACK_NAME, Path(FALLBACK_NAME).with_suffix(".json").name):
        src = MODELS_DIR / name
        if src.exists():
            shutil.copy(src, dst / name)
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
