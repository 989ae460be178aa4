"""``slungsim sweep``: the document and its draws, the ranking, the CLI's errors, and two tiny
two-trial sweeps on a local Ray instance (one ranked by held-out p1, one where ASHA stops the
poor trial)."""

from __future__ import annotations

import hashlib
import json
import socket

import pytest
import torch

from support import REPO
from sim_core.sweep import results, spec
from sim_core.sweep.trial import METRIC
from slungsim.cli import main

torch.set_num_threads(1)

TINY = {
    "trials": 2,
    "certify_samples": 256,
    "certify_horizon_s": 2.0,
    "train": {"n_train": 2048, "n_val": 256, "batch": 32, "epochs": 2, "warmup_steps": 0, "lr_final": 0.0, "compile": False},
    "space": {"lr": {"choice": [1e-5, 2e-2]}, "metric_hidden": {"choice": [16, 24]}},
}
GOOD, POOR = 2e-2, 1e-5  # after 2 x 64 steps: p1 well above 0, and still 0


def _seed_with(lrs: list[float]) -> int:
    """A document seed whose trials draw these learning rates, in order."""
    for s in range(200):
        sw = spec.parse({**TINY, "seed": s})
        if [spec.draw(sw, i)["lr"] for i in range(len(lrs))] == lrs:
            return s
    raise AssertionError("no seed in 0..199 draws that order")


# ----- the document -----


def test_draws_depend_on_seed_trial_and_setting_only():
    doc = {"trials": 5, "seed": 7, "space": {"lr": {"loguniform": [1e-4, 1e-2]}, "epochs": {"int": [2, 9]}, "margin": {"uniform": [0.1, 0.3]}}}
    a = spec.parse(doc)
    draws = [spec.draw(a, i) for i in range(5)]
    assert all(1e-4 <= d["lr"] <= 1e-2 and 0.1 <= d["margin"] <= 0.3 for d in draws)
    assert all(isinstance(d["epochs"], int) and 2 <= d["epochs"] <= 9 for d in draws)
    assert len({d["lr"] for d in draws}) == 5
    fewer = spec.parse({**doc, "trials": 3})
    more_space = spec.parse({**doc, "space": {**doc["space"], "lam": {"choice": [0.25, 0.5]}}})
    for i in range(3):
        assert spec.draw(fewer, i) == draws[i]
        assert {k: v for k, v in spec.draw(more_space, i).items() if k != "lam"} == draws[i]
    other = spec.parse({**doc, "seed": 8})
    assert [spec.draw(other, i) for i in range(5)] != draws


def test_trial_configs_carry_the_sweeps_own_settings():
    sw = spec.parse({**TINY, "seed": 3, "cpus_per_trial": 2, "certify_lambda": 0.25})
    cfgs = spec.trial_configs(sw)
    assert len(cfgs) == 2
    for i, c in enumerate(cfgs):
        assert (c.seed, c.threads, c.device, c.certify_lam, c.certify_samples) == (3, 2, "cpu", 0.25, 256)
        assert c.lr == spec.draw(sw, i)["lr"] and c.n_train == 2048


@pytest.mark.parametrize(
    "change, expected",
    [
        ({"space": {}}, "space: "),
        ({"space": {"seed": {"choice": [1]}}}, "space.seed: set by the sweep (the document's seed)"),
        ({"space": {"threads": {"choice": [2]}}}, "space.threads: set by the sweep (the document's cpus_per_trial)"),
        ({"space": {"width": {"choice": [2]}}}, "space.width: not a training setting"),
        ({"space": {"lr": {"choice": [1e-3], "uniform": [1e-3, 1e-2]}}}, "space.lr: give exactly one of"),
        ({"space": {"lr": {"loguniform": [0, 1e-2]}}}, "space.lr: loguniform: the low end must be positive"),
        ({"space": {"lr": {"uniform": [1e-2, 1e-3]}}}, "space.lr: uniform: need finite low <= high"),
        ({"space": {"epochs": {"uniform": [1, 4]}}}, "space.epochs: uniform draws real numbers"),
        ({"space": {"margin": {"int": [1, 4]}}}, "space.margin: int draws integers"),
        ({"space": {"epochs": {"int": [0, 4]}}}, "space.epochs: 0: Input should be greater than or equal to 1"),
        ({"space": {"metric_hidden": {"choice": [64, 100000]}}}, "space.metric_hidden: 100000:"),
        ({"space": {"arch": {"choice": ["transformer"]}}}, "space.arch: 'transformer':"),
        ({"space": {"lr": {"uniform": [1e-6, 1e-3]}}}, "space.lr: 1e-06: lr_final (5e-05) must not exceed lr"),
        ({"space": {"lr": {"choice": [1e-3, 2e-3]}, "lr_final": {"choice": [1e-4, 1.5e-3]}}, "trials": 40}, "lr_final (0.0015) must not exceed lr (0.001)"),
        ({"train": {"epochs": 0}}, "train.epochs: Input should be greater than or equal to 1"),
        ({"train": {"lr": 1e-3}, "space": {"lr": {"choice": [1e-3]}}}, "space.lr: also fixed in train"),
        ({"train": {"device": "cuda"}}, "train.device: set by the sweep (trials train on cpu)"),
        ({"trials": 0}, "trials: Input should be greater than or equal to 1"),
        ({"trials": 5000}, "trials: Input should be less than or equal to 1024"),
        ({"certify_samples": 0}, "certify_samples: Input should be greater than or equal to 1"),
        ({"early_stopping": {"kind": "hyperband"}}, "early_stopping.kind:"),
        ({"early_stopping": {"reduction_factor": 1}}, "early_stopping.reduction_factor:"),
        ({"name": "../evil"}, "name: String should match pattern"),
        ({"colour": "red"}, "colour: unknown field"),
    ],
)
def test_bad_documents_name_the_field(change, expected):
    spec.parse({"space": {"lr": {"choice": [1e-3]}}})  # the base is valid: each change breaks it
    with pytest.raises(spec.SweepError) as e:
        spec.parse({"space": {"lr": {"choice": [1e-3]}}, **change})
    msg = str(e.value)
    assert expected in msg, msg
    assert "\n" not in msg


def test_unreadable_documents_are_one_line(tmp_path):
    (tmp_path / "a.yaml").write_text("space: [unclosed\n")
    (tmp_path / "b.json").write_text("{nope")
    (tmp_path / "c.yaml").write_text("- 1\n- 2\n")
    for name, expected in (("a.yaml", "not valid YAML"), ("b.json", "not valid JSON"), ("c.yaml", "expected a mapping"), ("d.yaml", "cannot read")):
        with pytest.raises(spec.SweepError, match=expected):
            spec.load(tmp_path / name)


def test_the_shipped_example_is_valid():
    sw = spec.load(REPO / "sweeps" / "default.yaml")
    cfgs = spec.trial_configs(sw)
    assert len(cfgs) == sw.trials >= 4
    assert {"lam", "margin", "metric_hidden", "n_train", "epochs", "lr"} <= set(sw.space)
    assert sw.early_stopping.kind == "asha"


# ----- what a trial needs from the trainer and the checkpoint format -----


@pytest.mark.slow  # a small training run, ~60 s on two loaded cores
def test_train_reports_every_epoch_and_validates_at_the_certified_rate(tmp_path):
    from sim_core.ccm.train import TrainConfig, train

    small = dict(n_train=64, n_val=64, batch=64, epochs=2, warmup_steps=0, compile=False, certify_samples=0, metric_hidden=8)
    seen = []
    card = train(TrainConfig(**small, certify_lam=0.0), tmp_path / "a.pt", progress=False, on_epoch=seen.append)
    assert seen == card["history"] and [r["epoch"] for r in seen] == [1, 2]
    for r in seen:  # the condition at lam = 0.5 implies it at 0
        assert r["val"]["p1_certify"] >= r["val"]["p1"]
    same = train(TrainConfig(**small), tmp_path / "b.pt", progress=False)
    assert all(r["val"]["p1_certify"] == r["val"]["p1"] for r in same["history"])


def test_checkpoints_keep_the_metric_width(tmp_path):
    import io

    from sim_core.ccm.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
    from sim_core.ccm.model import HIDDEN, build_model

    m = build_model("c3m-structured", metric_hidden=24)
    save_checkpoint(tmp_path / "w.pt", m)
    back, _ = load_checkpoint(tmp_path / "w.pt")
    assert back.metric_hidden == 24 and back.model_W[0].out_features == 24 and back.model_u_w1[0].out_features == HIDDEN
    x = torch.randn(4, 18, dtype=torch.float64) * 0.1
    assert torch.allclose(back.metric(x), m.double().metric(x))
    assert load_checkpoint(REPO / "models" / "ccm_default.pt")[0].metric_hidden == HIDDEN  # written before the field
    obj = torch.load(tmp_path / "w.pt", weights_only=True)
    for bad in (0, 5000, "wide", True):
        obj["controller"]["metric_hidden"] = bad
        buf = io.BytesIO()
        torch.save(obj, buf)
        with pytest.raises(CheckpointError, match="metric_hidden"):
            load_checkpoint(buf.getvalue())
    obj["controller"]["metric_hidden"] = 32  # a width the weights do not have
    buf = io.BytesIO()
    torch.save(obj, buf)
    with pytest.raises(CheckpointError, match="has shape"):
        load_checkpoint(buf.getvalue())


# ----- the ranking -----


def _certified(trial: int, p1_env: float, p1_train: float) -> dict:
    m = {"certified": True, "epoch": 2, METRIC: 0.5, "time_total_s": 1.0, "sha256": "x", "selected_epoch": 2}
    for c in results.CERT_COLUMNS:
        m[c] = 0
    m["p1_envelope"], m["p1_training"] = p1_env, p1_train
    return results.row(trial, {"lr": 1e-3}, 2, m, None)


def test_rank_puts_certified_trials_first_by_envelope_then_training_p1():
    stopped = results.row(0, {"lr": 1e-3}, 4, {"epoch": 1, METRIC: 0.9, "time_total_s": 1.0}, None)
    failed = results.row(5, {"lr": 1e-3}, 4, None, "TrainError: epoch 1, step 3: non-finite loss")
    stopped_worse = results.row(6, {"lr": 1e-3}, 4, {"epoch": 2, METRIC: 0.1}, None)
    never = results.row(4, {"lr": 1e-3}, 4, {}, None)
    rows = [stopped, never, _certified(1, 0.80, 0.9), failed, _certified(2, 0.95, 0.5), _certified(3, 0.80, 0.99), stopped_worse]
    ranked = results.rank(rows)
    assert [r["trial"] for r in ranked] == [2, 3, 1, 0, 6, 4, 5]
    assert [r["rank"] for r in ranked] == [1, 2, 3, 4, 5, 6, 7]
    assert never["status"] == "not run" and not never["stopped_early"]
    assert stopped["status"] == "stopped early" and stopped["stopped_early"] and stopped["epochs_run"] == 1
    assert all(stopped[c] is None for c in results.CERT_COLUMNS)
    assert failed["status"] == "error" and not failed["stopped_early"] and "non-finite" in failed["error"]


# ----- the command line -----


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_cli_errors_are_one_line(tmp_path, capsys):
    good = tmp_path / "s.json"
    good.write_text(json.dumps(TINY))
    bad = tmp_path / "bad.yaml"
    bad.write_text("trials: 2\nspace:\n  margin: {uniform: [0.3, 0.1]}\n")
    port = _closed_port()
    cases = [
        ([str(bad)], "space.margin: uniform: need finite low <= high"),
        ([str(good), "--address", "auto"], "--address applies to --engine ray"),
        ([str(good), "--engine", "ray", "--workers", "2"], "--workers applies to --engine local"),
        ([str(good), "--engine", "ray", "--address", "http://x"], "expected auto, HOST:PORT or ray://HOST:PORT"),
        ([str(good), "--engine", "ray", "--address", f"127.0.0.1:{port}"], f"--address 127.0.0.1:{port}: no Ray cluster answers there"),
        ([str(good), "--engine", "ray", "--address", f"ray://127.0.0.1:{port}"], f"--address ray://127.0.0.1:{port}: no Ray cluster answers"),
    ]
    for argv, expected in cases:
        rc = main(["sweep", *argv, "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err.strip()
        assert rc == 2, (argv, err)
        assert expected in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_help_explains_engines_and_outputs(capsys):
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    out = capsys.readouterr().out
    for word in ("--engine", "ray start --head", "trials.parquet", "best.pt", "--storage", "ASHA", "envelope"):
        assert word in out, word


# ----- two-trial sweeps on a local Ray instance -----


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    pytest.importorskip("ray.tune")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one local Ray instance at a time on a small machine
def test_two_trials_ranked_by_envelope_p1_and_the_best_checkpoint_has_its_card(local_ray, tmp_path):
    import pyarrow.parquet as pq

    import sim_core.ccm
    from sim_core.sweep import run_sweep

    seed = _seed_with([POOR, GOOD])  # the better trial is the second: the rank is not the index
    sw = spec.parse({**TINY, "seed": seed, "early_stopping": {"kind": "none"}})
    res = run_sweep(sw, tmp_path, progress=False)
    rows = res["rows"]
    assert [r["status"] for r in rows] == ["certified", "certified"]
    assert [r["trial"] for r in rows] == [1, 0] and [r["rank"] for r in rows] == [1, 2]
    assert rows[0]["p1_envelope"] > rows[1]["p1_envelope"]
    for r in rows:
        assert 0 <= r["p1_envelope"] <= r["p1_envelope_lam0"] <= 1 and r["wall_s"] > 0 and not r["stopped_early"]
        assert r["k_envelope"] == round((1 - r["p1_envelope"]) * 256)
        assert r["k_envelope"] / 256 <= r["cp_upper_envelope"] <= 1
        assert r["lr"] == spec.draw(sw, r["trial"])["lr"] and r["epochs_run"] == 2
    table = pq.read_table(tmp_path / "trials.parquet").to_pylist()
    assert [t["trial"] for t in table] == [1, 0] and table[0]["p1_envelope"] == rows[0]["p1_envelope"]
    assert len((tmp_path / "trials.csv").read_text().splitlines()) == 3

    card = json.loads((tmp_path / "best.json").read_text())
    assert card["checkpoint"] == "best.pt" and card["kind"] == "slungsim N-CCM checkpoint"
    assert card["sha256"] == hashlib.sha256((tmp_path / "best.pt").read_bytes()).hexdigest() == rows[0]["sha256"]
    assert card["config"]["lr"] == rows[0]["lr"] and card["config"]["threads"] == sw.cpus_per_trial
    assert card["platform"].endswith(f"{sw.cpus_per_trial} threads")
    model = sim_core.ccm.load(tmp_path / "best.pt")
    assert model.metric_hidden == rows[0]["metric_hidden"]
    # the card's figures are the trial's (the certifier itself is checked against an independent
    # derivation in test_ccm_certify.py): the one file, the one set of numbers
    assert card["certification"]["envelope"]["p1"] == rows[0]["p1_envelope"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["best"]["trial"] == 1 and summary["certified"] == 2


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one local Ray instance at a time on a small machine
def test_asha_stops_the_poor_trial_early(local_ray, tmp_path):
    from sim_core.sweep import run_sweep

    seed = _seed_with([GOOD, POOR])  # one at a time: the poor trial meets the good one's epoch-1 p1
    sw = spec.parse({**TINY, "seed": seed, "max_concurrent": 1, "early_stopping": {"grace_epochs": 1, "reduction_factor": 2}})
    res = run_sweep(sw, tmp_path, progress=False)
    good, poor = res["rows"]
    assert (good["trial"], good["status"], good["epochs_run"]) == (0, "certified", 2)
    assert (poor["trial"], poor["status"], poor["stopped_early"], poor["epochs_run"]) == (1, "stopped early", True, 1)
    assert poor["val_p1_certify"] < good["val_p1_certify"]
    assert all(poor[c] is None for c in results.CERT_COLUMNS) and poor["sha256"] is None
    assert res["stopped_early"] == 1 and (tmp_path / "best.pt").is_file()
