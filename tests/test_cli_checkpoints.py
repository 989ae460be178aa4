"""The CLI and the checkpoint loader: normal use, and every bad input a one-line error."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from sim_core.ccm.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from sim_core.ccm.model import CCMModel

from support import AUTHORS, DATA, PICKLED, REPO, slungsim


@pytest.mark.slow
def test_the_console_entry_point(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "slungsim", "simulate", "--checkpoint", "/etc/passwd", "--out", tmp_path / "o.npz"],
        capture_output=True, text=True, timeout=300, cwd=REPO,
    )
    assert r.returncode == 1 and r.stderr.strip() == "slungsim simulate: error: passwd: not a checkpoint: a text file", r.stderr


def test_authors_checkpoint_matches_their_samples():
    model, info = load_checkpoint(AUTHORS, f_b=5.0)
    d = np.load(DATA / "dynamics_samples.npz")
    u = model.control(torch.tensor(d["x"]), torch.tensor(d["x_ref"]), torch.tensor(d["u_ref"]))
    assert np.abs(u.numpy() - d["u_ccm"]).max() < 1e-6
    assert np.abs(model.metric(torch.tensor(d["x"])).numpy() - d["W"]).max() < 1e-6
    assert info["format"] == "acc2026" and info["precs"]["p1"] == 0.0


def test_pickled_module_is_refused_without_running_it(tmp_path, monkeypatch):
    # if the loader unpickled it, importing the authors' module would be attempted
    with pytest.raises(CheckpointError, match="execute pickled code"):
        load_checkpoint(PICKLED)
    assert "model_MUAV_point_mass" not in sys.modules


def _bytes_of(obj) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def test_bad_checkpoints_are_refused_with_reasons(tmp_path):
    good = AUTHORS.read_bytes()
    cases = {
        "truncated": (good[: len(good) // 2], "truncated or damaged zip"),
        "garbage": (b"not a checkpoint at all" * 10, "not a checkpoint: a text file"),
        "binary": (b"\x00\x01garbage" * 10, "not a checkpoint: unrecognised binary data"),
        "empty": (b"", "not a checkpoint: an empty file"),
        "truncated pickle": (b"\x80\x02}q\x00", "unreadable or truncated"),
        "not a dict": (_bytes_of([1, 2, 3]), "not a checkpoint dict"),
        "unknown keys": (_bytes_of({"weights": torch.zeros(3)}), "neither a slungsim checkpoint"),
    }
    sd = CCMModel().state_dict()
    sd["model_W.0.weight"] = torch.zeros(128, 16)
    cases["wrong shape"] = (_bytes_of({"format": "slungsim-ccm", "version": 1, "controller": {}, "state_dict": sd}), "has shape")
    sd = CCMModel().state_dict()
    sd["model_u_w1.2.bias"] = torch.full_like(sd["model_u_w1.2.bias"], float("nan"))
    cases["nan"] = (_bytes_of({"format": "slungsim-ccm", "version": 1, "controller": {}, "state_dict": sd}), "NaN")
    for name, (data, msg) in cases.items():
        with pytest.raises(CheckpointError, match=msg):
            load_checkpoint(data)
    with pytest.raises(CheckpointError, match="limit"):
        load_checkpoint(good, max_bytes=1000)
    with pytest.raises(CheckpointError, match="no such"):
        load_checkpoint(tmp_path / "missing.pt")


def test_our_format_roundtrip(tmp_path):
    m, _ = load_checkpoint(AUTHORS)
    save_checkpoint(tmp_path / "m.pt", m, card={"note": "x"})
    m2, info = load_checkpoint(tmp_path / "m.pt")
    x = torch.randn(4, 18, dtype=torch.float64)
    assert torch.equal(m.metric(x), m2.metric(x)) and info["card"] == {"note": "x"}


@pytest.mark.slow
def test_simulate_writes_traces_csv_plot_and_summary(tmp_path):
    out = tmp_path / "tr.npz"
    r = slungsim("simulate", "--trajectory", "circle", "--duration", "0.5", "--checkpoint", AUTHORS, "--out", out,
                 "--csv", tmp_path / "tr.csv", "--plot", tmp_path / "fig.png", "--quiet")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert {"final_error_m", "max_error_m", "rms_error_m", "steps_per_s"} <= summary.keys()
    d = np.load(out)
    assert d["t"].shape == (50,) and d["x"].shape == (50, 18) and d["x_ref"].shape == (50, 18)
    assert d["zeta_applied"].shape == (50, 9) and d["ude_T_err"].shape == (50,) and d["ude_perp_err"].shape == (50, 3)
    assert np.all(np.diff(d["t"]) > 0)
    assert (tmp_path / "fig.png").stat().st_size > 10_000
    header = (tmp_path / "tr.csv").read_text().splitlines()[0]
    assert header.startswith("t,x_0,")


def test_simulate_batch_has_leading_dimension(tmp_path):
    x0 = np.tile(np.load(DATA / "golden_hover_ude_on.npz")["xinit"], (3, 1))
    x0[1, :3] += 0.2
    np.save(tmp_path / "x0.npy", x0)
    r = slungsim("simulate", "--trajectory", "hover", "--duration", "0.2", "--x0", tmp_path / "x0.npy",
                 "--out", tmp_path / "b.npz", "--quiet", "--checkpoint", AUTHORS)
    assert r.returncode == 0, r.stderr
    d = np.load(tmp_path / "b.npz")
    assert d["x"].shape == (3, 20, 18) and d["ude_T_err"].shape == (3, 20)
    assert not np.allclose(d["x"][0], d["x"][1])
    assert json.loads(str(d["meta"]))["controller"]["network_dtype"] == "float32"  # the preset's
    r = slungsim("simulate", "--trajectory", "hover", "--duration", "0.2", "--network-dtype", "float64",
                 "--out", tmp_path / "c.npz", "--quiet", "--checkpoint", AUTHORS)
    assert r.returncode == 0, r.stderr
    assert json.loads(str(np.load(tmp_path / "c.npz")["meta"]))["controller"]["network_dtype"] == "float64"


@pytest.mark.parametrize(
    "args, expect",
    [
        (["simulate", "--trajectory", "loop"], "invalid choice"),
        (["simulate", "--out", "o.npz", "--dt", "-1"], "outside"),
        (["simulate", "--out", "o.npz", "--duration", "abc"], "not a number"),
        (["simulate", "--out", "o.npz", "--disturbance", "1,2,3"], "12 finite"),
        (["simulate", "--out", "o.npz", "--noise-std", "1", "--noise-uniform", "1"], "not allowed with"),
        (["simulate", "--out", "o.npz", "--checkpoint", PICKLED], "execute pickled code"),
        (["simulate", "--out", "o.npz", "--checkpoint", "/nonexistent.pt"], "no such"),
        (["simulate", "--out", "o.npz", "--network-dtype", "half"], "invalid choice"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(args, expect, tmp_path):
    r = slungsim(*args)
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("note:")]
    assert len(lines) == 1, r.stderr
    assert expect in lines[0] and "Traceback" not in r.stderr


def _not_checkpoints(d) -> dict:
    """One of each thing a new user might pass as a checkpoint, and what the error must call it."""
    (d / "notes.txt").write_text("KeyError bait: a small text file\n")
    (d / "card.json").write_text('{"description": "a model card"}')
    (d / "empty.pt").write_bytes(b"")
    (d / "folder").mkdir()
    with zipfile.ZipFile(d / "other.zip", "w") as z:
        z.writestr("readme.txt", "hello")
    (d / "cut.zip").write_bytes(b"PK\x03\x04" + b"\x00" * 64)
    (d / "image.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 64)
    return {
        "/etc/passwd": "passwd: not a checkpoint: a text file",
        d / "notes.txt": "notes.txt: not a checkpoint: a text file",
        d / "card.json": "card.json: not a checkpoint: a JSON text file",
        d / "empty.pt": "empty.pt: not a checkpoint: an empty file",
        d / "folder": "folder: is a directory, not a checkpoint file",
        d / "other.zip": "other.zip: not a checkpoint: a zip archive without data.pkl (it holds readme.txt)",
        d / "cut.zip": "cut.zip: not a readable checkpoint: a truncated or damaged zip archive",
        d / "image.png": "image.png: not a checkpoint: a PNG image",
        DATA / "dynamics_samples.npz": "dynamics_samples.npz: not a checkpoint: a numpy .npz archive (arrays: x.npy,",
        "/dev/null": "/dev/null: not a regular file",
    }


def test_non_checkpoints_are_named_by_the_loader(tmp_path):
    for path, expect in _not_checkpoints(tmp_path).items():
        if not Path(path).exists():
            continue
        with pytest.raises(CheckpointError) as e:
            load_checkpoint(path)
        assert expect in str(e.value), (path, str(e.value))


def test_non_checkpoints_are_named_by_the_cli(tmp_path):
    """The same, as a new user sees it: one line from ``simulate --checkpoint``. The cases that
    printed an IndexError, a KeyError and "no such checkpoint file", and an npz (each run
    imports torch: ~7 s on 2 cores)."""
    cases = _not_checkpoints(tmp_path)
    for path in ("/etc/passwd", tmp_path / "notes.txt", tmp_path / "folder", DATA / "dynamics_samples.npz"):
        expect = cases[path]
        if not Path(path).exists():
            continue
        r = slungsim("simulate", "--checkpoint", path, "--out", tmp_path / "o.npz", "--quiet")
        lines = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("note:")]
        assert r.returncode == 1 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
        assert lines[0].startswith("slungsim simulate: error: ") and expect in lines[0], (path, lines[0])


def test_bad_x0_files(tmp_path):
    np.save(tmp_path / "short.npy", np.zeros(17))
    bad = np.zeros(18)
    bad[3] = 1.5  # |r_1| > l: no cable can do that
    np.save(tmp_path / "outside.npy", bad)
    np.save(tmp_path / "vertical.npy", np.zeros(18))  # every cable vertical: the allocation is singular
    (tmp_path / "junk.npy").write_text("junk")
    for f, msg in [("short.npy", "shape"), ("outside.npy", "outside the model's domain"),
                   ("vertical.npy", "force allocation [n_1 n_2 n_3] is singular"), ("junk.npy", "cannot read")]:
        r = slungsim("simulate", "--x0", tmp_path / f, "--out", tmp_path / "o.npz", "--checkpoint", AUTHORS, "--quiet")
        assert r.returncode != 0 and msg in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_divergence_is_reported_not_hidden(tmp_path):
    """A push far beyond what the controller can hold drives a cable out of the model's domain."""
    dist = ",".join(["60", "0", "0"] + ["0"] * 9)
    r = slungsim("simulate", "--trajectory", "hover", "--duration", "5", "--disturbance", dist, "--no-noise",
                 "--no-ude", "--out", tmp_path / "o.npz", "--checkpoint", AUTHORS, "--quiet")
    assert r.returncode == 3, r.stderr
    assert "left the model's domain" in r.stderr
    d = np.load(tmp_path / "o.npz")
    assert not d["alive"].all()
    x = d["x"]
    assert np.isfinite(x).all()  # frozen at the last good state, never garbage
    assert (np.linalg.norm(x[:, 3:9].reshape(-1, 3, 2), axis=-1) < 0.98).all()
