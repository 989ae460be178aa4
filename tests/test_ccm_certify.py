"""Certifier figures on the authors' checkpoint and on the shipped default."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from sim_core.ccm import DEFAULT_CHECKPOINT, load
from sim_core.ccm import certify as cert
from sim_core.ccm.certify import certify, plot_histogram, public
from sim_core.ccm.checkpoint import load_checkpoint
from sim_core.ccm.data import Samples, generator, sample_envelope, sample_training
from sim_core.ccm.jacobians import dynamics_terms, dynamics_terms_fast
from sim_core.ccm.losses import conditions
from sim_core.ccm.stats import binomial_cdf, clopper_pearson_upper
from sim_core.params import PhysicalParams

from support import AUTHORS as _AUTHORS
from support import contraction_by_autograd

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
    assert td["k"] == round((1 - td["p1"]) * td["n"]) and td["k"] > 0.99 * td["n"]
    assert td["cp_upper"] == clopper_pearson_upper(td["k"], td["n"], rep["settings"]["confidence"])
    plot_histogram(rep, str(tmp_path / "h.png"))
    assert (tmp_path / "h.png").stat().st_size > 1000
    json.dumps(public(rep))  # JSON-ready


@pytest.mark.slow
def test_shipped_default_meets_the_thresholds():
    rep = certify(load(), samples=4096, envelope_samples=1536, horizon_s=20.0, seed=11)
    td, env = rep["training_distribution"], rep["envelope"]
    assert rep["settings"]["f_b"] == 3.0 and rep["settings"]["a"] == 0.3
    # on the authors' distribution (the card: p1 0.986, 0.998 at lambda = 0); 4,096 samples
    assert td["p1"] >= 0.975 and td["p1_lam0"] >= 0.995 and td["p2"] >= 0.99
    assert td["c2_max_abs"] < 1e-10
    assert rep["settings"]["c2_evaluated"] is False
    # evaluated, C2 is zero in the structured metric: what the screen relies on to skip it
    exact = certify(load(), samples=256, envelope=False, seed=11, exact=True)
    assert exact["settings"]["c2_evaluated"] is True and exact["training_distribution"]["c2_max_abs"] == 0.0
    # around the references (on and near x*, which the authors' distribution never samples): the
    # issue's goals, p1 >= 0.99 at lambda = 0.5 and >= 0.999 at 0 (the card: 0.999 and 1.000)
    assert env["p1"] >= 0.99 and env["p1_lam0"] >= 0.999 and env["p2"] >= 0.99


def test_shipped_default_has_a_matching_card():
    import hashlib

    card = json.loads(DEFAULT_CHECKPOINT.with_suffix(".json").read_text())
    assert card["sha256"] == hashlib.sha256(DEFAULT_CHECKPOINT.read_bytes()).hexdigest()
    assert card["config"]["f_b"] == 3.0 and card["config"]["a"] == 0.3
    # the loaded networks are the ones the card describes: its configuration is what the file holds
    assert card["config"]["f_b"] == load().f_b and card["config"]["a"] == load().a
    assert card["certification"]["training_distribution"]["n"] >= 32768
    assert Path(DEFAULT_CHECKPOINT).stat().st_size < 5 * 1024 * 1024


@pytest.mark.parametrize("which", ["default", "authors"])
def test_certifier_values_match_an_autograd_derivation(which):
    """The certifier's per-sample contraction rate, and its verdict at lam (rate < -2 lam), agree
    with the condition built from the closed loop's Jacobian and the metric's derivative by autograd."""
    model = copy.deepcopy(_models()[which]).double()
    gen = generator("certify", 8)
    raw = [torch.cat(t) for t in zip(sample_training(6, gen, P), sample_envelope(6, gen, P, horizon_s=20.0))]
    raw = [t.double() for t in raw]
    got = cert.evaluate(model, Samples.build(*raw, P), lam=0.5)
    want = contraction_by_autograd(model, *raw, lam=0.5)["rate"]
    scale = want.abs().max()
    assert (got["max_rate"] - want).abs().max() <= 1e-9 * scale, (got["max_rate"], want)
    assert torch.equal(got["max_eig"] < 0, want < -2 * 0.5)
    assert got["k"] == int((want >= -1.0).sum())


P = PhysicalParams()


def _binomial_cdf_by_pmf(k: int, n: int, p: float) -> float:
    """P(Binomial(n, p) <= k) summed term by term in log space: independent of the beta route."""
    j = np.arange(k + 1)
    logc = np.array([math.lgamma(n + 1) - math.lgamma(i + 1) - math.lgamma(n - i + 1) for i in j])
    t = logc + j * math.log(p) + (n - j) * math.log1p(-p)
    return float(np.exp(t - t.max()).sum() * math.exp(t.max()))


def test_clopper_pearson_bound_on_known_binomial_cases():
    for n in (1, 10, 32768, 1_000_000):
        for c in (0.95, 0.999):
            assert clopper_pearson_upper(0, n, c) == pytest.approx(1 - (1 - c) ** (1 / n), rel=1e-12)
            assert clopper_pearson_upper(n, n, c) == 1.0
    # n = 1, k = 0: the bound is c itself (P(X <= 0) = 1 - p)
    assert clopper_pearson_upper(0, 1, 0.999) == pytest.approx(0.999, rel=1e-12)
    for n, k in [(10, 1), (100, 5), (32768, 55), (32768, 3319), (1_000_000, 1300), (50, 49)]:
        for c in (0.9, 0.999):
            b = clopper_pearson_upper(k, n, c)
            assert k / n < b < 1
            assert _binomial_cdf_by_pmf(k, n, b) == pytest.approx(1 - c, rel=1e-6)
            assert binomial_cdf(k, n, b) == pytest.approx(1 - c, rel=1e-9)
    bounds = [clopper_pearson_upper(k, 2000) for k in range(0, 2001, 50)]
    assert all(a < b for a, b in zip(bounds, bounds[1:]))
    assert clopper_pearson_upper(3, 100, 0.999) > clopper_pearson_upper(3, 100, 0.99)
    for bad in [(-1, 10, 0.9), (11, 10, 0.9), (1, 0, 0.9), (1, 10, 1.0), (1, 10, 0.0), (1.5, 10, 0.9)]:
        with pytest.raises(ValueError):
            clopper_pearson_upper(*bad)


def test_fast_dynamics_terms_match_the_reference_terms():
    x = torch.cat([sample_training(300, generator("certify", 5), P)[0],
                   sample_envelope(300, generator("certify", 5), P, horizon_s=2.0)[0]])
    a, b = dynamics_terms(x, P), dynamics_terms_fast(x, P, chunk=256)
    for k in ("f", "b", "dfv", "db"):
        ref, got = getattr(a, k), getattr(b, k)
        assert got.shape == ref.shape
        assert (got - ref).abs().max() <= 1e-12 * ref.abs().max(), k


def _models():
    return {"default": load(), "authors": load_checkpoint(AUTHORS, f_b=5.0)[0]}


@pytest.mark.slow
def test_screen_error_stays_well_inside_its_bound():
    """The float32 screen's margin: measured |v32 - v64| against the bound it is given."""
    worst = 0.0
    gen = generator("certify", 21)
    sets = [sample_training(1024, gen, P), sample_envelope(1024, gen, P, horizon_s=20.0)]
    for model in _models().values():
        m32 = copy.deepcopy(model).float()
        for raw in sets:
            x, xr, ur = (t.float() for t in raw)
            with torch.no_grad():
                v32, rad = cert.screen_values(conditions(m32, Samples(x, xr, ur, dynamics_terms_fast(x, P)), with_c2=True), 0.5)
            v64, _, _ = cert._exact_values(model, Samples.build(*raw, P), lam=0.5, c2=False)
            for k in cert.VALUES:
                ratio = (v32[k].double() - v64[k]).abs() / (cert.EPS32 * rad[k].double())
                worst = max(worst, ratio.max().item())
    # the bound SCREEN_REL = 256 eps32 must keep a factor of 8 or more over what is seen
    assert 0 < worst < cert.SCREEN_REL / cert.EPS32 / 8, worst


@pytest.mark.slow
def test_screened_certificate_has_the_float64_verdicts():
    for name, model in _models().items():
        gen = generator("certify", 4)
        for raw in (sample_training(2048, gen, P), sample_envelope(2048, gen, P, horizon_s=20.0)):
            fast = cert.evaluate_screened(model, *raw, lam=0.5, p=P)
            ref = cert.evaluate(model, Samples.build(*raw, P), lam=0.5)
            for k in ("n", "p1", "p1_lam0", "p2", "k", "k_lam0", "cp_upper", "cp_upper_lam0", "finite"):
                assert fast[k] == ref[k], (name, k)
            assert torch.equal(fast["max_eig"] < 0, ref["max_eig"] < 0)
            for key in ("max_eig_quantiles", "max_eig_quantiles_lam0", "max_rate_quantiles"):
                for q, v in ref[key].items():
                    assert fast[key][q] == pytest.approx(v, abs=1e-4), (name, key, q)
            assert fast["c2_residual"] == pytest.approx(ref["c2_residual"], rel=1e-4, abs=1e-12)
            assert fast["recomputed"] < 0.05 * fast["n"]
            assert fast["c2_evaluated"] == (name == "authors")  # the structured metric builds C2 in


def test_a_screen_that_misses_its_bound_falls_back_to_float64(monkeypatch):
    model = _models()["authors"]
    raw = sample_training(256, generator("certify", 2), P)
    real = cert.screen_values

    def wrong(c, lam):  # a screened value the float64 pass contradicts (the authors' is ~ +0.5)
        v, r = real(c, lam)
        v["max_eig"][0] = 0.0
        return v, r

    monkeypatch.setattr(cert, "screen_values", wrong)
    with pytest.warns(RuntimeWarning, match="float64"):
        res = cert.evaluate_screened(model, *raw, lam=0.5, p=P)
    ref = cert.evaluate(model, Samples.build(*raw, P), lam=0.5)
    assert res["recomputed"] == 256 and res["k"] == ref["k"] and res["max_eig_quantiles"] == ref["max_eig_quantiles"]


@pytest.mark.slow  # two sets of 32768 samples and the 63 s references: 1-3 min on a loaded 2-core machine
def test_certify_reproduces_the_shipped_card(capsys):
    from sim_core.ccm import cli

    card = json.loads(DEFAULT_CHECKPOINT.with_suffix(".json").read_text())["certification"]
    s = card["settings"]
    argv = ["certify", str(DEFAULT_CHECKPOINT), "--samples", str(s["samples"]), "--seed", str(s["seed"]),
            "--lambda", str(s["lam"]), "--horizon", str(s["horizon_s"]), "--confidence", str(s["confidence"]), "--json"]
    assert cli.main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["settings"] == s
    for name in ("training_distribution", "envelope"):
        got, want = out[name], card[name]
        assert set(got) == set(want)
        for k in ("n", "lam", "p1", "p1_lam0", "p2", "k", "k_lam0", "cp_upper", "cp_upper_lam0", "c2_residual", "c2_max_abs", "finite"):
            assert got[k] == want[k], (name, k)
        for key in ("max_eig_quantiles", "max_eig_quantiles_lam0", "max_rate_quantiles"):
            # float32 screen values: another CPU's kernels round differently (1.3e-6 measured
            # between the Intel Xeon that wrote the card and an AMD EPYC of the same 2-core type)
            assert got[key] == pytest.approx(want[key], abs=1e-5), (name, key)
