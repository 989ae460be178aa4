"""Certifier figures on the authors' checkpoint and on the shipped default."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from sim_core.ccm import DEFAULT_CHECKPOINT, load
from sim_core.ccm.certify import certify, plot_histogram, public
from sim_core.ccm.checkpoint import load_checkpoint

from conftest import AUTHORS as _AUTHORS

AUTHORS = str(_AUTHORS)


@pytest.mark.parametrize("f_b", [5.0, 3.0])
def test_authors_checkpoint_is_not_contracting(f_b, tmp_path):
    model, info = load_checkpoint(AUTHORS, f_b=f_b)
    rep = certify(model, samples=1024, horizon_s=2.0)
    td, env = rep["training_distribution"], rep["envelope"]
    # Their own record: p1 = 0.0 at lambda = 0; C2 residual 0.151 (C2 is not built in).
    assert td["p1_lam0"] < 0.01 and td["p1"] < 0.01 and env["p1"] < 0.01
    assert td["max_eig_quantiles_lam0"]["0.5"] > 0.5
    assert td["c2_residual"] == pytest.approx(info["precs"]["c2"], rel=0.1)
    assert td["p2"] > 0.9
    plot_histogram(rep, str(tmp_path / "h.png"))
    assert (tmp_path / "h.png").stat().st_size > 1000
    json.dumps(public(rep))  # JSON-ready


@pytest.mark.slow
def test_shipped_default_meets_the_thresholds():
    rep = certify(load(), samples=4096, envelope_samples=1536, horizon_s=20.0, seed=11)
    td, env = rep["training_distribution"], rep["envelope"]
    assert rep["settings"]["f_b"] == 3.0 and rep["settings"]["a"] == 0.3
    # the issue's thresholds on the authors' distribution
    assert td["p1"] >= 0.95 and td["p1_lam0"] >= 0.99 and td["p2"] >= 0.99
    assert td["c2_max_abs"] < 1e-10
    # around the references (on and near x*, which the authors' distribution never samples)
    assert env["p1_lam0"] >= 0.97 and env["p1"] >= 0.8 and env["p2"] >= 0.99


def test_shipped_default_has_a_matching_card():
    import hashlib

    card = json.loads(DEFAULT_CHECKPOINT.with_suffix(".json").read_text())
    assert card["sha256"] == hashlib.sha256(DEFAULT_CHECKPOINT.read_bytes()).hexdigest()
    assert card["config"]["f_b"] == 3.0 and card["config"]["a"] == 0.3
    assert card["certification"]["training_distribution"]["n"] >= 32768
    assert card["train_wall_s"] < 30 * 60
    assert Path(DEFAULT_CHECKPOINT).stat().st_size < 5 * 1024 * 1024
