"""``train`` / ``certify`` subcommands: outputs, resume, and one-line errors on bad input."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sim_core.ccm import cli, train as train_mod
from sim_core.ccm.checkpoint import load_checkpoint, save_checkpoint
from sim_core.ccm.model import build_model

from support import AUTHORS as _AUTHORS, PICKLED as _PICKLED

ROOT = Path(__file__).resolve().parents[1]
AUTHORS = str(_AUTHORS)
PICKLED = str(_PICKLED)
TINY = {
    "n_train": 256,
    "n_val": 64,
    "batch": 128,
    "epochs": 1,
    "warmup_steps": 1,
    "certify_samples": 64,
    "certify_horizon_s": 0.5,
    # the shipped default is 2: two workers' runs would each spin two threads on two cores
    "threads": 1,
}


def _write(path: Path, obj) -> Path:
    path.write_text(json.dumps(obj))
    return path


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err and "Traceback" not in err, err
    return err


@pytest.mark.slow
def test_train_one_epoch_writes_checkpoint_and_card(tmp_path, capsys):
    # eager: what is written does not depend on how the loss was computed, and the compiled loss
    # (a two-minute build cold) is checked against the eager one in test_ccm_jacobians
    cfg = _write(tmp_path / "tiny.json", {**TINY, "compile": False})
    out = tmp_path / "new" / "models" / "tiny.pt"  # train creates the folder, as simulate --out does
    assert cli.main(["train", "--config", str(cfg), "--out", str(out), "--quiet", "--seed", "3"]) == 0
    assert "wrote" in capsys.readouterr().out
    model, info = load_checkpoint(out)
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["sha256"] == hashlib.sha256(out.read_bytes()).hexdigest() == info["sha256"]
    assert card["config"]["seed"] == 3 and card["seed"] == 3  # the flag overrides the file
    assert card["data"]["n_train"] == 256 and len(card["history"]) == 1
    assert card["train_wall_s"] > 0 and card["code_version"]
    assert card["certification"]["training_distribution"]["n"] == 64
    assert model.arch == "c3m-structured" and model.f_b == 3.0 and model.a == 0.3
    assert not train_mod.state_path(out).exists()  # a finished run leaves nothing to resume


def test_a_failed_compile_trains_eagerly(tmp_path, capsys, monkeypatch):
    from sim_core.ccm import losses

    def no_compiler(*a, **kw):
        raise RuntimeError("InductorError: no working C++ compiler found")

    monkeypatch.setattr(losses, "model_terms_compiled", no_compiler)
    cfg = _write(tmp_path / "tiny.json", {**TINY, "certify_samples": 0})
    out = tmp_path / "eager.pt"
    assert cli.main(["train", "--config", str(cfg), "--out", str(out), "--quiet"]) == 0
    assert "torch.compile failed (RuntimeError: InductorError: no working C++ compiler found); training eagerly" in capsys.readouterr().out
    assert out.exists()


def test_training_leaves_the_callers_thread_count(tmp_path):
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train_mod.train(train_mod.TrainConfig(**{**TINY, "threads": 2, "certify_samples": 0, "compile": False}), tmp_path / "m.pt", progress=False)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_resume_continues_to_the_same_result(tmp_path, monkeypatch):
    # hard steps on: the pool of hard samples must be saved and restored as well; the eager loss
    # (what is saved and restored does not depend on the step kind, and its build would take most of the time)
    cfg = train_mod.TrainConfig(**{**TINY, "epochs": 2, "certify_samples": 0, "hard_steps": 2, "hard_batch": 16, "compile": False})
    straight = tmp_path / "straight.pt"
    train_mod.train(cfg, straight, progress=False)

    resumed = tmp_path / "resumed.pt"
    real_validate, calls = train_mod._validate, []

    def stop_in_second_epoch(*a, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_validate(*a, **kw)

    monkeypatch.setattr(train_mod, "_validate", stop_in_second_epoch)
    with pytest.raises(KeyboardInterrupt):
        train_mod.train(cfg, resumed, progress=False)
    assert train_mod.state_path(resumed).exists() and not resumed.exists()
    monkeypatch.setattr(train_mod, "_validate", real_validate)

    cfg_file = _write(tmp_path / "c.json", json.loads(cfg.model_dump_json()))
    assert cli.main(["train", "--config", str(cfg_file), "--out", str(resumed), "--resume", "--quiet"]) == 0
    a, _ = load_checkpoint(straight)
    b, _ = load_checkpoint(resumed)
    for (k, va), vb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(va, vb), k
    assert len(json.loads(resumed.with_suffix(".json").read_text())["history"]) == 2


@pytest.mark.parametrize(
    "content, fragment",
    [
        ({"n_train": -5}, "n_train"),
        ({"no_such_field": 1}, "no_such_field"),
        ({"w_lb": 5.0, "w_ub": 1.0}, "w_lb"),
        ("{not json", "JSON"),
        ([1, 2], "JSON object"),
    ],
)
def test_bad_config_is_a_one_line_error(tmp_path, capsys, content, fragment):
    cfg = tmp_path / "bad.json"
    cfg.write_text(content if isinstance(content, str) else json.dumps(content))
    out = tmp_path / "m.pt"
    assert cli.main(["train", "--config", str(cfg), "--out", str(out), "--quiet"]) != 0
    assert fragment in _one_line_error(capsys)
    assert not out.exists()


def test_bad_flag_value_and_missing_resume_state(tmp_path, capsys):
    out = tmp_path / "m.pt"
    assert cli.main(["train", "--out", str(out), "--epochs", "zero"]) != 0
    assert "epochs" in _one_line_error(capsys)
    assert cli.main(["train", "--out", str(out), "--resume", "--n-train", "16"]) != 0
    assert "resume" in _one_line_error(capsys)


def test_nan_loss_stops_with_the_epoch_and_writes_no_model(tmp_path, capsys, monkeypatch):
    real = train_mod.batch_loss

    def nan_loss(*a, **kw):
        loss, parts, active = real(*a, **kw)
        return loss * float("nan"), parts, active

    monkeypatch.setattr(train_mod, "batch_loss", nan_loss)
    # eager: the check reads the loss's value, however it was computed (test_ccm_jacobians checks the compiled loss)
    cfg = _write(tmp_path / "tiny.json", {**TINY, "compile": False})
    out = tmp_path / "m.pt"
    assert cli.main(["train", "--config", str(cfg), "--out", str(out), "--quiet"]) != 0
    err = _one_line_error(capsys)
    assert "epoch 1" in err and "non-finite" in err
    assert not out.exists() and not out.with_suffix(".json").exists()


def test_certify_reads_both_formats(tmp_path, capsys):
    assert cli.main(["certify", AUTHORS, "--f-b", "5", "--samples", "256", "--no-envelope", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["settings"]["f_b"] == 5.0 and rep["checkpoint"]["format"] == "acc2026"
    assert rep["training_distribution"]["p1_lam0"] < 0.05
    ours = tmp_path / "ours.pt"
    save_checkpoint(ours, build_model("c3m-structured"))
    plot = tmp_path / "h.png"
    assert cli.main(["certify", str(ours), "--samples", "128", "--horizon", "0.5", "--plot", str(plot)]) == 0
    assert "envelope" in capsys.readouterr().out and plot.stat().st_size > 1000


def test_certify_bad_checkpoints_are_one_line_errors(tmp_path, capsys):
    good = tmp_path / "good.pt"
    save_checkpoint(good, build_model("c3m-structured"))
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:3000])
    obj = torch.load(good, weights_only=True)
    obj["state_dict"]["model_W.2.weight"] = torch.zeros(5, 5)
    mismatched = tmp_path / "mismatched.pt"
    torch.save(obj, mismatched)
    cases = [
        (truncated, "truncated"),
        (mismatched, "shape"),
        (tmp_path / "missing.pt", "no such"),
        (PICKLED, "pickled code"),
    ]
    for path, fragment in cases:
        assert cli.main(["certify", str(path), "--samples", "8"]) != 0
        assert fragment in _one_line_error(capsys)


@pytest.mark.parametrize("first", [b"", b"\x80"], ids=["random", "random after the pickle opcode"])
def test_module_entry_point_exits_cleanly_on_bad_input(tmp_path, first):
    # With 0x80 first the bytes pass the format sniff and reach the unpickler, which warns
    # before it fails (random bytes alone start so one time in 256).
    bad = tmp_path / "bad.pt"
    bad.write_bytes(first + os.urandom(512))
    proc = subprocess.run(
        [sys.executable, "-m", "sim_core.ccm.cli", "certify", str(bad)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode != 0
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr, proc.stderr


def test_envelope_fraction_draws_that_share_around_the_references():
    """The training set's last envelope_fraction of samples lies on the references (x* a row of
    a reference's rollout, x within the envelope's error box of it); the rest is the authors'
    distribution, with the fast model terms equal to the autodiff ones to rounding."""
    from sim_core.ccm.data import ENVELOPE_ERROR_HALF
    from sim_core.ccm.jacobians import dynamics_terms
    from sim_core.params import PhysicalParams
    from sim_core.reference import TRAJECTORIES, ReferenceStream

    p = PhysicalParams()
    cfg = train_mod.TrainConfig(n_train=64, envelope_fraction=0.25, certify_horizon_s=5.0)
    s = train_mod._build(64, "train", cfg, p, torch.float64, progress=False)
    refs = torch.cat([ReferenceStream(n, p, 0.01).rollout(500)[0] for n in TRAJECTORIES])
    on_ref = (s.x_ref[:, None, :] == refs[None]).all(-1).any(-1)
    assert on_ref[48:].all() and not on_ref[:48].any()
    assert ((s.x[48:] - s.x_ref[48:]).abs() <= ENVELOPE_ERROR_HALF).all()
    exact = dynamics_terms(s.x, p)
    for k in ("f", "b", "dfv", "db"):
        torch.testing.assert_close(getattr(s.terms, k), getattr(exact, k), rtol=1e-12, atol=1e-12)


def test_uref_half_sets_the_training_k_star_box_and_leaves_the_envelope_alone():
    """k* of the training-distribution share spans hover +- uref_half (a wider box than the
    +-3 N certify draws asks for robustness to k*, which neither network sees); the envelope's
    k* stay the references' own."""
    from sim_core.ccm.data import UREF_HALF, hover_feedforward
    from sim_core.params import PhysicalParams

    p = PhysicalParams()
    hover = hover_feedforward(p)
    spans = {}
    for half in (UREF_HALF, 4.5):
        cfg = train_mod.TrainConfig(n_train=4096, envelope_fraction=0.25, certify_horizon_s=5.0, uref_half=half)
        s = train_mod._build(4096, "train", cfg, p, torch.float64, progress=False)
        dev = (s.u_ref[:3072] - hover).abs()
        assert float(dev.max()) <= half
        spans[half] = float(dev.max())
        env = s.u_ref[3072:]
        if half == UREF_HALF:
            env_default = env
        else:
            torch.testing.assert_close(env, env_default, rtol=0, atol=0)
    assert spans[4.5] > UREF_HALF + 1.0  # the wider box is used, not clipped to the certified one
    val = train_mod._build(4096, "validate", cfg, p, torch.float64, progress=False)
    assert float((val.u_ref[:3072] - hover).abs().max()) <= UREF_HALF  # validation: the certified box
    with pytest.raises(ValueError, match="uref_half"):
        train_mod.load_config(None, {"uref_half": 0})


def test_the_config_may_be_yaml(tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("# a training config\nepochs: 3\nlam: 0.75\nuref_half: 3.6\n")
    got = train_mod.load_config(cfg, {"epochs": "5"})
    assert (got.epochs, got.lam, got.uref_half) == (5, 0.75, 3.6)  # the flag overrides the file
    (tmp_path / "bad.yaml").write_text("epochs: [1, 2\n")
    (tmp_path / "list.yml").write_text("- 1\n- 2\n")
    for name, fragment in (("bad.yaml", "not valid YAML"), ("list.yml", "YAML mapping")):
        assert cli.main(["train", "--config", str(tmp_path / name), "--out", str(tmp_path / "m.pt")]) == 2
        assert fragment in _one_line_error(capsys)
