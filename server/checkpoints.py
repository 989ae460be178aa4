"""The shipped checkpoints in models/: listing, name checks and loading (via sim_core only).

A request names a checkpoint by its file name; anything that could reach outside models/
(separators, '..', absolute paths, links pointing elsewhere) is refused before the disk is read.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from sim_core.assets import AUTHORS_CHECKPOINT as FALLBACK_NAME
from sim_core.assets import CHECKPOINT_SUFFIX as SUFFIX
from sim_core.assets import DEFAULT_CHECKPOINT as DEFAULT_NAME
from sim_core.assets import default_checkpoint, shipped_models_dir
from sim_core.ccm.checkpoint import MAX_CHECKPOINT_BYTES, CheckpointError, load_checkpoint
from sim_core.ccm.model import CCMModel

from server.contract import CheckpointFile, CheckpointInfo


MODELS_DIR = shipped_models_dir()  # the shipped checkpoints (a Service takes assets.models_dir())
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"  # a plain file name, as the requests' schemas say too
NAME_MAX = 128
_CARD_MAX_BYTES = 64 * 1024


class CheckpointNotFound(LookupError):
    """No such checkpoint in models/."""


class BadCheckpointName(ValueError):
    """A name that is not a plain file name in models/."""


def check_name(name: str) -> str:
    """The file name for ``name`` ('.pt' added when missing); raises BadCheckpointName."""
    # a separator is what leaves the folder: '..' inside a name ('a..b.pt') is a plain file name,
    # and resolve() still refuses whatever a link in the folder points elsewhere
    if "/" in name or "\\" in name or name in (".", ".."):
        raise BadCheckpointName(f"{name!r} points outside models/: give a plain file name such as {FALLBACK_NAME!r}")
    if not _plain(name):
        raise BadCheckpointName(
            f"{name!r} is not a checkpoint name: 1-128 letters, digits, '_', '-', '.', starting with a letter or digit"
        )
    return name if name.endswith(SUFFIX) else name + SUFFIX


def resolve(models_dir: Path, name: str) -> Path:
    """Path of checkpoint ``name`` inside models_dir; raises BadCheckpointName or CheckpointNotFound."""
    file_name = check_name(name)
    root = models_dir.resolve()
    path = (root / file_name).resolve()
    if path.parent != root:  # a link in models/ that leads elsewhere
        raise BadCheckpointName(f"{name!r} resolves outside models/")
    if not path.is_file():
        known = ", ".join(c["name"] for c in list_checkpoints(models_dir)) or "none"
        raise CheckpointNotFound(f"no checkpoint {file_name!r} in models/ (available: {known})")
    return path


def list_checkpoints(models_dir: Path) -> list[dict]:
    """name, size and the model card's description of every .pt file in models_dir."""
    out = []
    for p in sorted(models_dir.glob(f"*{SUFFIX}")):
        if not p.is_file() or not _plain(p.name):
            continue
        out.append({"name": p.name, "size_bytes": p.stat().st_size, "description": _card_description(p)})
    return out


def _plain(name: str) -> bool:
    return len(name) <= NAME_MAX and re.fullmatch(NAME_PATTERN, name) is not None


def _card_description(path: Path) -> str | None:
    card = path.with_suffix(".json")
    try:
        if card.stat().st_size > _CARD_MAX_BYTES:
            return None
        d = json.loads(card.read_text())
    except (OSError, ValueError):
        return None
    desc = d.get("description") if isinstance(d, dict) else None
    return desc if isinstance(desc, str) else None


def default_name(models_dir: Path) -> tuple[str, str | None]:
    """The checkpoint ``serve`` flies without --checkpoint, and a warning when it is the fallback."""
    name = default_checkpoint(models_dir)
    return name, None if name == DEFAULT_NAME else f"models/{DEFAULT_NAME} not found; flying the fallback {FALLBACK_NAME}"


def load_named(models_dir: Path, name: str) -> tuple[CCMModel, CheckpointInfo]:
    """Load models_dir/name; raises BadCheckpointName, CheckpointNotFound or CheckpointError."""
    path = resolve(models_dir, name)
    model, info = _load(path, path.name)
    return model, CheckpointInfo(name=path.name, sha256=info["sha256"], format=info["format"], source="models/")


def read_named(models_dir: Path, name: str) -> CheckpointFile:
    """models_dir/name as bytes, unopened (the sim process loads it); raises BadCheckpointName,
    CheckpointNotFound, or CheckpointError for a file over the size limit."""
    path = resolve(models_dir, name)
    if path.stat().st_size > MAX_CHECKPOINT_BYTES:
        raise CheckpointError(f"{path.name}: over the {MAX_CHECKPOINT_BYTES}-byte checkpoint limit")
    return CheckpointFile(data=path.read_bytes(), name=path.name, source="models/")


def uploaded(data: bytes, filename: str | None) -> CheckpointFile:
    """Uploaded bytes, unopened, under the name the user sent (its base name, printable)."""
    return CheckpointFile(data=data, name=Path(filename or "upload").name[:128] or "upload", source="upload")


def load_file(file: CheckpointFile) -> tuple[CCMModel, CheckpointInfo]:
    """Load a file read by ``read_named`` or ``uploaded``; raises CheckpointError with the reason."""
    model, info = _load(file.data, file.name)
    return model, CheckpointInfo(name=file.name, sha256=info["sha256"], format=info["format"], source=file.source)


def _load(source: Path | bytes, shown: str):
    """load_checkpoint, with every failure on untrusted bytes turned into a CheckpointError."""
    shown = shown if shown.isprintable() else repr(shown)  # a name with control characters stays one line
    try:
        return load_checkpoint(source, max_bytes=MAX_CHECKPOINT_BYTES)
    except CheckpointError as e:  # name the file the user sent, not sim_core's "<upload>"
        raise CheckpointError(str(e).replace("<upload>", shown, 1)) from None
    except Exception as e:  # noqa: BLE001 - whatever load_checkpoint lets through is still a refusal
        raise CheckpointError(f"{shown}: unreadable checkpoint ({type(e).__name__}: {str(e)[:200]})") from None
