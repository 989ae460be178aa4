"""Safe checkpoint I/O for the authors' format and ours.

Nothing here ever unpickles code: files are read with ``torch.load(weights_only=True)`` and the
only extra globals allowed are numpy's scalar and dtype types, which the authors' ``precs``
record needs. Shapes are checked against the architecture before any weight is copied.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import re
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sim_core.ccm.model import ARCHS, HIDDEN, MAX_METRIC_HIDDEN, CCMModel, build_model

FORMAT = "slungsim-ccm"
FORMAT_VERSION = 1
MAX_CHECKPOINT_BYTES = 32 * 1024 * 1024
AUTHORS_KEYS = ("model_u_w1", "model_u_w2", "model_W")

_NUMPY_SAFE = [np.dtype, np._core.multiarray.scalar] + [
    getattr(np.dtypes, n) for n in ("Float64DType", "Float32DType", "Int64DType") if hasattr(np.dtypes, n)
]


class CheckpointError(ValueError):
    """A checkpoint was refused; the message says why."""


def _read_bytes(source: str | os.PathLike | bytes, max_bytes: int) -> tuple[bytes, str]:
    if isinstance(source, (bytes, bytearray)):
        data, name = bytes(source), "<upload>"
    else:
        path = Path(source)
        name = path.name or str(path)
        if path.is_dir():
            raise CheckpointError(f"{path}: is a directory, not a checkpoint file")
        if not path.exists():
            raise CheckpointError(f"{path}: no such checkpoint file")
        if not path.is_file():
            raise CheckpointError(f"{path}: not a regular file (a device, a pipe or a socket), not a checkpoint")
        size = path.stat().st_size
        if size > max_bytes:
            raise CheckpointError(f"{name}: {size} bytes is over the {max_bytes}-byte checkpoint limit")
        try:
            data = path.read_bytes()
        except OSError as e:
            raise CheckpointError(f"{path}: cannot read it ({e.strerror or type(e).__name__})") from None
    if len(data) > max_bytes:
        raise CheckpointError(f"{name}: {len(data)} bytes is over the {max_bytes}-byte checkpoint limit")
    if not data:
        raise CheckpointError(f"{name}: not a checkpoint: an empty file")
    _sniff(data, name)
    return data, name


# Leading bytes of formats people mistake for checkpoints: (magic, what it is).
_MAGIC = (
    (b"\x93NUMPY", "a numpy .npy array"),
    (b"\x89HDF", "an HDF5 file (e.g. a Keras .h5 model)"),
    (b"\x89PNG", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"%PDF", "a PDF document"),
    (b"\x1f\x8b", "a gzip archive (decompress it first if it holds a checkpoint)"),
    (b"BZh", "a bzip2 archive"),
    (b"\xfd7zXZ", "an xz archive"),
    (b"7z\xbc\xaf", "a 7-zip archive"),
    (b"\x7fELF", "an executable (ELF)"),
    (b"\x08\x01\x12", "probably an ONNX model"),
)


def _sniff(data: bytes, name: str) -> None:
    """Refuse anything that is neither torch's zip format nor a legacy torch pickle, saying what it is.

    torch.save writes a zip whose entries include ``<root>/data.pkl``; older torch wrote a bare
    pickle, which starts with the PROTO opcode 0x80. Everything else is named, not unpickled.
    """
    if data[:4] in (b"PK\x03\x04", b"PK\x05\x06"):
        try:
            names = zipfile.ZipFile(io.BytesIO(data)).namelist()
        except (zipfile.BadZipFile, OSError, ValueError):
            raise CheckpointError(f"{name}: not a readable checkpoint: a truncated or damaged zip archive") from None
        if any(n == "data.pkl" or n.endswith("/data.pkl") for n in names):
            return
        shown = ", ".join(names[:5]) + (", ..." if len(names) > 5 else "") or "nothing"
        if names and all(n.endswith(".npy") for n in names):
            raise CheckpointError(f"{name}: not a checkpoint: a numpy .npz archive (arrays: {shown})")
        raise CheckpointError(f"{name}: not a checkpoint: a zip archive without data.pkl (it holds {shown})")
    if data[:1] == b"\x80":
        return
    for magic, what in _MAGIC:
        if data.startswith(magic):
            raise CheckpointError(f"{name}: not a checkpoint: {what}")
    if len(data) > 8 and data[8:9] == b"{" and int.from_bytes(data[:8], "little") < len(data):
        raise CheckpointError(f"{name}: not a checkpoint: a safetensors file (load_checkpoint reads torch.save files)")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = None
    if text is not None and all(c.isprintable() or c in "\t\n\r\f" for c in text):
        try:
            json.loads(text)
            what = "a JSON text file (a model card? the checkpoint is the .pt beside it)"
        except ValueError:
            what = "a text file"
        raise CheckpointError(f"{name}: not a checkpoint: {what}")
    raise CheckpointError(
        f"{name}: not a checkpoint: unrecognised binary data (starts with {data[:8].hex(' ')});"
        " expected a torch.save file"
    )


def _safe_load(data: bytes, name: str) -> Any:
    try:
        # Damaged bytes that pass the sniff (a stray 0x80 first byte) make the unpickler warn
        # before it fails; the CheckpointError below is the one message the user gets.
        with torch.serialization.safe_globals(_NUMPY_SAFE), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        m = re.search(r"Unsupported global: GLOBAL ([\w.]+)", str(e))
        if m is None:  # not a pickle at all, e.g. random bytes read by the legacy format
            first = str(e).strip().splitlines()[-1][:200]
            raise CheckpointError(f"{name}: unreadable or truncated checkpoint ({first})") from None
        raise CheckpointError(
            f"{name}: refused, loading it would execute pickled code (it references {m.group(1)});"
            " save a state_dict instead"
        ) from None
    except Exception as e:  # noqa: BLE001 - the unpickler fails in many ways on damaged bytes
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{name}: unreadable or truncated checkpoint ({type(e).__name__}: {first[:200]})") from None


def _check_state(sd: Any, expected: dict[str, torch.Tensor], what: str, name: str) -> dict[str, torch.Tensor]:
    if not isinstance(sd, dict):
        raise CheckpointError(f"{name}: {what} is not a state_dict")
    missing = sorted(set(expected) - set(sd))
    extra = sorted(set(sd) - set(expected))
    if missing or extra:
        raise CheckpointError(f"{name}: {what} keys differ (missing {missing}, unexpected {extra})")
    for k, ref in expected.items():
        v = sd[k]
        if not isinstance(v, torch.Tensor):
            raise CheckpointError(f"{name}: {what}.{k} is not a tensor")
        if tuple(v.shape) != tuple(ref.shape):
            raise CheckpointError(
                f"{name}: {what}.{k} has shape {tuple(v.shape)}, expected {tuple(ref.shape)}"
            )
        if not torch.isfinite(v).all():
            raise CheckpointError(f"{name}: {what}.{k} holds NaN or inf")
    return sd


def _num(v: Any, key: str, name: str, lo: float, hi: float) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise CheckpointError(f"{name}: {key} is not a number") from None
    if not (lo < f <= hi):
        raise CheckpointError(f"{name}: {key} = {f} outside ({lo}, {hi}]")
    return f


def load_plain(source: str | os.PathLike | bytes, *, max_bytes: int = MAX_CHECKPOINT_BYTES) -> Any:
    """Read a file of tensors and plain types (no code) with ``weights_only=True``."""
    return _safe_load(*_read_bytes(source, max_bytes))


def load_checkpoint(
    source: str | os.PathLike | bytes,
    *,
    f_b: float | None = None,
    a: float | None = None,
    max_bytes: int = MAX_CHECKPOINT_BYTES,
) -> tuple[CCMModel, dict[str, Any]]:
    """Load a checkpoint of either format into a float64 ``CCMModel``.

    f_b, a: override the control bound and saturation factor stored with the checkpoint
    (the authors' format stores none; it then defaults to the paper's 3.0 and 0.3).
    Returns (model, info) where info holds the format, hash and any stored record.
    Raises CheckpointError with the reason for anything it refuses.
    """
    data, name = _read_bytes(source, max_bytes)
    obj = _safe_load(data, name)
    if not isinstance(obj, dict):
        raise CheckpointError(f"{name}: not a checkpoint dict (got {type(obj).__name__})")
    info: dict[str, Any] = {"name": name, "sha256": hashlib.sha256(data).hexdigest()}
    if obj.get("format") == FORMAT:
        if obj.get("version") != FORMAT_VERSION:
            raise CheckpointError(f"{name}: format version {obj.get('version')!r} is not {FORMAT_VERSION}")
        cfg = obj.get("controller", {})
        if not isinstance(cfg, dict):
            raise CheckpointError(f"{name}: 'controller' is not a dict")
        stored_fb = _num(cfg.get("f_b", 3.0), "f_b", name, 0, 50)
        stored_a = _num(cfg.get("a", 0.3), "a", name, 0, 10)
        w_lb = _num(cfg.get("w_lb", 0.1), "w_lb", name, 0, 10)
        arch = cfg.get("arch", "acc2026")  # files written before the field existed
        if arch not in ARCHS:
            raise CheckpointError(f"{name}: unknown metric architecture {arch!r} (known: {', '.join(ARCHS)})")
        hidden = cfg.get("metric_hidden", HIDDEN)  # files written before the field existed
        if isinstance(hidden, bool) or not isinstance(hidden, int) or not 1 <= hidden <= MAX_METRIC_HIDDEN:
            raise CheckpointError(f"{name}: metric_hidden = {hidden!r} is not an integer in [1, {MAX_METRIC_HIDDEN}]")
        model = build_model(arch, f_b=f_b or stored_fb, a=a or stored_a, w_lb=w_lb, metric_hidden=hidden)
        sd = _check_state(obj.get("state_dict"), model.state_dict(), "state_dict", name)
        model.load_state_dict({k: v.to(torch.float64) for k, v in sd.items()})
        info.update(format=FORMAT, arch=arch, card=obj.get("card", {}))
    elif all(k in obj for k in AUTHORS_KEYS):
        model = CCMModel(f_b=f_b or 3.0, a=a or 0.3)
        for k in AUTHORS_KEYS:
            sd = _check_state(obj[k], getattr(model, k).state_dict(), k, name)
            getattr(model, k).load_state_dict(sd)
        precs = obj.get("precs")
        info.update(format="acc2026", arch=model.arch, epoch=obj.get("epoch"))
        if isinstance(precs, (tuple, list)) and len(precs) == 5:
            keys = ("test_loss", "p1", "p2", "c2", "control_penalty")
            info["precs"] = {k: float(v) for k, v in zip(keys, precs)}
    else:
        raise CheckpointError(
            f"{name}: neither a slungsim checkpoint nor the authors' format (keys: {sorted(map(str, obj))[:8]})"
        )
    model = model.to(torch.float64).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model, info


def save_checkpoint(
    path: str | os.PathLike,
    model: CCMModel,
    *,
    card: dict[str, Any] | None = None,
    dtype: torch.dtype | None = None,
) -> str:
    """Write ``model`` in our format (tensors and plain types only); returns the file's sha256.

    dtype: store the weights in this precision (default: as they are).
    """
    data = checkpoint_bytes(model, card=card, dtype=dtype)
    Path(path).write_bytes(data)
    return hashlib.sha256(data).hexdigest()


def checkpoint_bytes(model: CCMModel, *, card: dict[str, Any] | None = None, dtype: torch.dtype | None = None) -> bytes:
    """``save_checkpoint``'s file content, in memory (``load_checkpoint`` reads it back)."""
    obj = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "controller": {
            "arch": model.arch, "f_b": model.f_b, "a": model.a, "w_lb": model.w_lb, "metric_hidden": model.metric_hidden,
        },
        "state_dict": {k: v.detach().cpu().to(dtype or v.dtype).clone() for k, v in model.state_dict().items()},
        # Through JSON so the card holds plain types only (a str subclass would pickle as a class).
        "card": json.loads(json.dumps(card or {})),
    }
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()
