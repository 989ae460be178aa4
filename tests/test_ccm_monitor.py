"""The live certificate: the certifier's numbers at flown states, and its signals in simulate's npz."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sim_core.ccm import load
from sim_core.ccm.certify import evaluate
from sim_core.ccm.checkpoint import load_checkpoint
from sim_core.ccm.data import Samples, generator, sample_envelope, sample_training
from sim_core.ccm.monitor import certificate, flown_model, trace_certificate
from sim_core.params import PhysicalParams, preset
from sim_core.reference import TRAJECTORIES, ReferenceStream
from sim_core.run import certificate_signals, simulate

from support import AUTHORS, contraction_by_autograd

P = PhysicalParams()


def _points(n: int = 48):
    gen = generator("certify", 9)
    parts = [sample_training(n, gen, P), sample_envelope(n, gen, P, horizon_s=1.0)]
    return tuple(torch.cat(v) for v in zip(*parts))


def test_monitor_gives_the_certifiers_numbers_at_the_same_points():
    x, x_ref, u_ref = _points()
    for model in (load(), load_checkpoint(AUTHORS, f_b=5.0)[0]):
        ref = evaluate(model, Samples.build(x, x_ref, u_ref, P), lam=0.5)
        assert torch.equal(certificate(model, x, x_ref, u_ref, lam=0.5, exact_terms=True).max_eig, ref["max_eig"])
        cert = certificate(model, x, x_ref, u_ref, lam=0.5)
        assert torch.allclose(cert.max_eig, ref["max_eig"], rtol=0, atol=1e-12)
        assert torch.equal(cert.violated, ~(ref["max_eig"] < 0))
        e = (x - x_ref).unsqueeze(-1)
        energy = (e.mT @ torch.linalg.inv(model.metric(x)) @ e).squeeze((-1, -2))
        assert torch.allclose(cert.energy, energy, rtol=1e-10, atol=0)
    # another lambda moves the eigenvalue: the argument reaches the condition
    ours = load()
    assert not torch.allclose(certificate(ours, x, x_ref, u_ref, lam=0.0).max_eig, certificate(ours, x, x_ref, u_ref).max_eig)


def test_shipped_default_certifies_every_reference_with_zero_error():
    model = load()
    for name in TRAJECTORIES:
        xs, ks = ReferenceStream(name, P, 0.01).rollout(400)
        c = certificate(model, xs[::40], xs[::40], ks[::40])
        assert bool((c.max_eig < 0).all()), name
        assert bool((c.energy == 0).all())


def test_authors_checkpoint_violates_along_its_flights():
    model, _ = load_checkpoint(AUTHORS, f_b=5.0)
    params = preset("acc2026-code")  # f_b = 5, the authors' setting
    for name in ("hover", "figure8"):
        tr = simulate(name, duration=0.3, params=params, checkpoint=model).to_npz_dict()
        sig = certificate_signals(tr, model, params, trajectory=name)
        assert sig["ccm_max_eig"].shape == sig["ccm_energy"].shape == tr["t"].shape
        assert np.isfinite(sig["ccm_max_eig"]).all() and (sig["ccm_max_eig"] > 0).all(), name
        assert (sig["ccm_energy"] >= 0).all()


def test_bad_shapes_and_states_outside_the_domain():
    model, _ = load_checkpoint(AUTHORS, f_b=5.0)
    x, x_ref, u_ref = _points(4)
    with pytest.raises(ValueError, match=r"\(B, 18\)"):
        certificate(model, x[:, :9], x_ref, u_ref)
    with pytest.raises(ValueError, match=r"\(B, 9\)"):
        certificate(model, x, x_ref, u_ref[:1])
    bad = x.clone()
    bad[0, 3] = 5.0  # |r_1| beyond the cable length
    bad[1, 0] = float("nan")
    c = certificate(model, bad, x_ref, u_ref)
    ref = certificate(model, x[2:], x_ref[2:], u_ref[2:])
    assert torch.isnan(c.max_eig[:2]).all() and torch.isnan(c.energy[:2]).all() and bool(c.violated[:2].all())
    assert torch.equal(c.max_eig[2:], ref.max_eig)


def test_trace_certificate_keeps_the_batch_layout():
    model, _ = load_checkpoint(AUTHORS, f_b=5.0)
    x, x_ref, u_ref = (v.numpy().reshape(2, 48, -1) for v in _points())
    eig, energy = trace_certificate(model, x, x_ref, u_ref, chunk=40)
    assert eig.shape == energy.shape == (2, 48)
    flat = certificate(model, *(torch.as_tensor(v[1]) for v in (x, x_ref, u_ref)))
    assert np.allclose(eig[1], flat.max_eig.numpy(), rtol=0, atol=1e-12)
    m = flown_model(model, f_b=2.0, a=0.1)
    assert (m.f_b, m.a, model.f_b) == (2.0, 0.1, 5.0)  # a copy; the loaded model is untouched


def test_simulate_writes_the_certificate_into_its_npz(tmp_path):
    from slungsim.cli import main

    out = tmp_path / "t.npz"
    assert main(["simulate", "--trajectory", "circle", "--duration", "0.2", "--out", str(out), "--quiet"]) == 0
    d = np.load(out)
    n = d["t"].shape[0]
    assert d["ccm_max_eig"].shape == (n,) and d["ccm_energy"].shape == (n,)
    # what the monitor gives at the recorded states with the loop's k*
    ff = ReferenceStream("circle", P, 0.01).rollout(n)[1]
    ref = contraction_by_autograd(load().double(), torch.as_tensor(d["x"]), torch.as_tensor(d["x_ref"]), ff.double(), lam=0.5)
    eig = ref["max_eig"].numpy()
    np.testing.assert_allclose(d["ccm_max_eig"], eig, rtol=0, atol=1e-8 * np.abs(eig).max())
    np.testing.assert_allclose(d["ccm_energy"], ref["energy"].numpy(), rtol=1e-8, atol=1e-15)
    assert d["ccm_energy"][0] == 0.0  # the run starts on the reference
    out2 = tmp_path / "u.npz"
    assert main(["simulate", "--duration", "0.05", "--out", str(out2), "--quiet", "--no-certificate"]) == 0
    assert "ccm_max_eig" not in np.load(out2)
