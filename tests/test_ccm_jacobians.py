"""Vectorised Jacobians and conditions against the plain loop of autograd.grad."""

from __future__ import annotations

import pytest
import torch

from sim_core.ccm.data import Samples, generator, sample_envelope, sample_training
from sim_core.ccm.jacobians import controller_jacobian, dynamics_terms, loop_jacobian
from sim_core.ccm.losses import (
    all_below,
    generalised_below,
    screen,
    batch_loss,
    conditions,
    eig_hinge,
    normalised,
    rates,
    reference_conditions,
    training_loss,
)
from sim_core.ccm.model import ARCHS, build_model
from sim_core.dynamics import control_affine
from sim_core.params import PhysicalParams

P = PhysicalParams()


@pytest.fixture(scope="module")
def samples() -> Samples:
    x, x_ref, u_ref = sample_training(6, generator("validate", 123), P)
    return Samples.build(x, x_ref, u_ref, P)


def _model(arch: str, seed: int = 0, scale: float = 1.0):
    torch.manual_seed(seed)
    m = build_model(arch).to(torch.float64)
    with torch.no_grad():  # larger weights drive the tanh layers out of their linear range
        for prm in m.parameters():
            prm.mul_(scale)
    return m


@pytest.mark.parametrize("arch", ARCHS)
@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_controller_jacobian_matches_loop(samples, arch, scale):
    m = _model(arch, scale=scale)
    u_fb, K = controller_jacobian(m, samples.x, samples.x_ref)
    oracle = loop_jacobian(lambda xx: m.feedback(xx, samples.x_ref), samples.x)
    torch.testing.assert_close(u_fb, m.feedback(samples.x, samples.x_ref), rtol=0, atol=1e-13)
    assert K.abs().max() > 1e-3  # not trivially zero
    torch.testing.assert_close(K, oracle, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("arch", ARCHS)
def test_metric_directional_derivative_matches_loop(samples, arch):
    m = _model(arch, seed=1, scale=2.0)
    dirs = torch.randn(len(samples), 4, 18, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    W, dW = m.metric_jvp(samples.x, dirs)
    JW = loop_jacobian(m.metric, samples.x)  # (B, 18, 18, 18)
    torch.testing.assert_close(W, m.metric(samples.x), rtol=0, atol=1e-13)
    torch.testing.assert_close(dW, torch.einsum("bijk,bdk->bdij", JW, dirs), rtol=1e-10, atol=1e-11)


def test_dynamics_terms_match_loop(samples):
    x = samples.x
    t = dynamics_terms(x, P, chunk=4)  # chunking must not change anything
    f, G, _ = control_affine(x, P)
    torch.testing.assert_close(t.f, f, rtol=0, atol=1e-14)
    torch.testing.assert_close(t.b, G[:, 9:], rtol=0, atol=1e-14)
    torch.testing.assert_close(t.drift_jacobian(), loop_jacobian(lambda xx: control_affine(xx, P)[0], x), rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(t.control_jacobian(), loop_jacobian(lambda xx: control_affine(xx, P)[1], x), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("arch", ARCHS)
def test_conditions_match_reference(samples, arch):
    m = _model(arch, seed=2)
    fast = conditions(m, samples, with_c2=True)
    ref = reference_conditions(m, samples, P, with_c2=True)
    for name in ("W", "Q0", "C1_0", "C2"):
        torch.testing.assert_close(getattr(fast, name), getattr(ref, name), rtol=1e-9, atol=1e-10, msg=name)


def test_conditions_gradients_match_reference(samples):
    """The trainer's parameter gradients equal those through the loop Jacobians."""
    m = _model("c3m-structured", seed=3)
    grads = []
    for build in (lambda: conditions(m, samples), lambda: reference_conditions(m, samples, P)):
        m.zero_grad()
        c = build()
        (c.Q(0.5).square().sum() + c.C1(0.5).square().sum()).backward()
        grads.append(torch.cat([q.grad.flatten() for q in m.parameters()]))
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-8, atol=1e-9)


def test_envelope_samples_are_near_the_references():
    x, x_ref, u_ref = sample_envelope(30, generator("certify", 0), P, horizon_s=1.0)
    assert x.shape == x_ref.shape == (30, 18) and u_ref.shape == (30, 9)
    assert ((x - x_ref).abs()[:, :3] <= 0.5).all() and ((x - x_ref).abs()[:, 12:] <= 0.05).all()
    assert (x_ref[:, 9:12].abs() <= 0.31).all()  # reference speeds of the three paths


def _untrained(n: int, *, seed: int):
    """n validation samples, a small untrained structured model, its conditions and rates there."""
    x, x_ref, u_ref = sample_training(n, generator("validate", seed), P)
    s = Samples.build(x, x_ref, u_ref, P)
    m = _model("c3m-structured", seed=4, scale=0.3)
    with torch.no_grad():
        c = conditions(m, s)
        mu, nu = rates(c)
    return s, m, c, mu, nu


@pytest.mark.slow
def test_active_set_loss_equals_full_batch():
    """Differentiating only the samples with an active hinge changes neither value nor gradient,
    eagerly or through the compiled loss the trainer uses by default."""
    s, m, _, mu, nu = _untrained(64, seed=5)
    # An untrained model violates everything; shift the hinge so that about half the samples pass.
    kw = dict(lam=0.0, w_ub=10.0, margin=-float(torch.maximum(mu[:, -1], nu[:, -1]).median()))
    results = []
    for fn in (
        lambda: batch_loss(m, s, **kw)[:2],
        lambda: training_loss(conditions(m, s), **kw),
        lambda: batch_loss(m, s, **kw, compile=True)[:2],
    ):
        m.zero_grad()
        loss, parts = fn()
        loss.backward()
        results.append((loss.detach(), torch.cat([q.grad.flatten() for q in m.parameters()]), parts))
    (l1, g1, p1), (l2, g2, p2), (l3, g3, p3) = results
    assert 0.0 < p1["active"] < 1.0  # both kinds of samples are present
    for loss, grad, parts in ((l1, g1, p1), (l3, g3, p3)):
        torch.testing.assert_close(loss, l2, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(grad, g2, rtol=1e-8, atol=1e-10)
        assert parts["p1"] == p2["p1"] and parts["p2"] == p2["p2"]


def test_all_below_agrees_with_the_eigenvalues():
    g = torch.Generator().manual_seed(8)
    A = torch.randn(512, 18, 18, generator=g, dtype=torch.float64)
    X = A + A.mT
    top = torch.linalg.eigvalsh(X)[:, -1]
    for level in (float(top.quantile(q)) for q in (0.1, 0.5, 0.9)):  # between two samples
        assert torch.equal(all_below(X, level), top < level)


def test_generalised_below_agrees_with_the_normalised_eigenvalues():
    g = torch.Generator().manual_seed(9)
    A = torch.randn(512, 18, 18, generator=g, dtype=torch.float64)
    L = torch.randn(512, 18, 18, generator=g, dtype=torch.float64)
    X, W = A + A.mT, L @ L.mT + 0.1 * torch.eye(18, dtype=torch.float64)
    top = torch.linalg.eigvalsh(normalised(X, W))[:, -1]
    for level in (float(top.quantile(q)) for q in (0.1, 0.5, 0.9)):
        assert torch.equal(generalised_below(X, W, level), top < level)


def test_screen_verdicts_agree_with_the_rates():
    """With a positive margin the screen tests the conditions on the active samples only; its
    verdicts must still be those of the eigenvalues on every sample."""
    s, m, c, mu, nu = _untrained(256, seed=6)
    lam = -0.5 * float(mu[:, -1].quantile(0.5))  # between two samples; about half satisfy it
    margin = 0.1 * abs(lam)
    sc = screen(c, lam=lam, w_ub=1e3, margin=margin)
    assert 0 < sc.active.sum() < len(s) and 0 < sc.p1.sum() < len(s)
    assert torch.equal(sc.p1, mu[:, -1] < -2 * lam)
    assert torch.equal(sc.p2, nu[:, -1] < -2 * lam)
    assert torch.equal(sc.active, (mu[:, -1] >= -(2 * lam + margin)) | (nu[:, -1] >= -(2 * lam + margin)) | (torch.linalg.eigvalsh(c.W)[:, -1] >= 1e3))


@pytest.mark.parametrize("prescreen", [None, "gershgorin", "cholesky"])
def test_eig_hinge_value_and_gradient(prescreen):
    g = torch.Generator().manual_seed(0)
    A = torch.randn(40, 7, 7, dtype=torch.float64, generator=g)
    X = (A + A.transpose(-1, -2)) / 2
    X[::2] *= 0.01  # rows the Gershgorin prescreen clears without an eigendecomposition
    shift = -1.5
    a = X.clone().requires_grad_(True)
    value, top = eig_hinge(a, shift, prescreen=prescreen)
    value.backward()
    b = X.clone().requires_grad_(True)
    ref = torch.relu(torch.linalg.eigvalsh(b) + shift).sum()
    ref.backward()
    assert 0 < ref.item()
    torch.testing.assert_close(value, ref, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(a.grad, b.grad, rtol=1e-8, atol=1e-10)
    assert (top >= torch.linalg.eigvalsh(X)[:, -1] - 1e-12).all()  # exact, or an upper bound
