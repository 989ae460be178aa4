"""Contraction and dual conditions (paper eqs. "contraction condition", "contraction condition
bound", "dual condition 1", "dual condition 2") and the C3M-style training losses.

Notation: W the dual metric, M = W^-1, A_cl = A + G K the closed-loop Jacobian with
A = df/dx + sum_i dg_i/dx zeta_i, and xdot = f + G zeta. G = [0; b] with b invertible, so the
annihilator of G is G_ann = [I_9; 0] and G_ann^T X G_ann is the position block X[:9, :9].

The contraction condition is congruent to its dual form
    Q = -dW[xdot] + A_cl W + W A_cl^T + 2 lam W      (P-form = M Q M),
so both have eigenvalues of the same sign. Q is normalised by the Cholesky factor W = R R^T:
R^-1 Q R^-T has eigenvalues mu + 2 lam, mu the local contraction rates of the metric, which makes
the hinge scale-free (and shifting lam a pure shift).
"""

from __future__ import annotations

import functools

from dataclasses import dataclass
from typing import Literal

import torch

from sim_core.ccm.data import Samples
from sim_core.ccm.jacobians import controller_jacobian, loop_jacobian
from sim_core.ccm.model import CCMModel
from sim_core.dynamics import control_affine
from sim_core.params import PhysicalParams
from sim_core.state import CABLE_PROJ, NET_INPUT, POSITIONS, VELOCITIES

Q_BLOCK = POSITIONS  # G_ann^T X G_ann = X[:9, :9]


@dataclass
class Conditions:
    """Per-sample matrices; B samples.

    W (B, 18, 18); Q0 (B, 18, 18): the dual-form contraction matrix at lam = 0;
    C1_0 (B, 9, 9): dual condition 1 at lam = 0; C2 (B, 9, 9, 9) (input i first) or None.
    """

    W: torch.Tensor
    Q0: torch.Tensor
    C1_0: torch.Tensor
    C2: torch.Tensor | None

    def Q(self, lam: float) -> torch.Tensor:
        return self.Q0 + 2 * lam * self.W

    def C1(self, lam: float) -> torch.Tensor:
        return self.C1_0 + 2 * lam * self.W[:, Q_BLOCK, Q_BLOCK]


def conditions(model: CCMModel, s: Samples, *, with_c2: bool = False) -> Conditions:
    """Evaluate the conditions of ``model`` at the samples (differentiable in its parameters)."""
    t = s.terms
    u_fb, K = controller_jacobian(model, s.x, s.x_ref)
    u = u_fb + s.u_ref
    # Bottom rows of A_cl; the top rows of A (and A_cl) are [0 I].
    dbu = (t.db @ u[:, None, :, None]).squeeze(-1)  # (B, 9, 6): sum_i db_i/dr u_i
    A_bot = torch.nn.functional.pad(t.dfv, (NET_INPUT.start, 0))
    A_bot = A_bot + torch.nn.functional.pad(dbu, (CABLE_PROJ.start, A_bot.shape[-1] - CABLE_PROJ.stop))
    Acl_bot = A_bot + t.b @ K
    Gu = torch.nn.functional.pad((t.b @ u.unsqueeze(-1)).squeeze(-1), (VELOCITIES.start, 0))
    dirs = [t.f, Gu]
    if with_c2:
        dirs += list(torch.nn.functional.pad(t.b, (0, 0, VELOCITIES.start, 0)).unbind(-1))
    W, dW = model.metric_jvp(s.x, torch.stack(dirs, 1))
    AW = torch.cat([W[:, VELOCITIES, :], Acl_bot @ W], 1)
    Q0 = -(dW[:, 0] + dW[:, 1]) + AW + AW.transpose(-1, -2)
    # Dual condition 1: G_ann^T (-dW[f] + sym(df/dx W)) G_ann, and (df/dx W)[:9, :9] = W[9:, :9].
    Wvq = W[:, VELOCITIES, Q_BLOCK]
    C1_0 = -dW[:, 0, Q_BLOCK, Q_BLOCK] + Wvq + Wvq.transpose(-1, -2)
    # Dual condition 2: the dg_i/dx W terms vanish in the position block (g_i = [0; b_i]).
    C2 = dW[:, 2:, Q_BLOCK, Q_BLOCK] if with_c2 else None
    return Conditions(W, Q0, C1_0, C2)


def normalised(X: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
    """R^-1 X R^-T with W = R R^T: X, W (B, n, n) -> (B, n, n)."""
    return _solve_sym(torch.linalg.cholesky(W), X)


def _solve_sym(R: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """R^-1 X R^-T for lower-triangular R."""
    Y = torch.linalg.solve_triangular(R, X, upper=False)
    return torch.linalg.solve_triangular(R, Y.transpose(-1, -2), upper=False)


def paper_matrix(Q: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
    """P-form contraction matrix M Q M (M = W^-1) of paper eq. "contraction condition": (B, 18, 18)."""
    MQ = torch.linalg.solve(W, Q)
    X = torch.linalg.solve(W, MQ.transpose(-1, -2))
    return 0.5 * (X + X.transpose(-1, -2))


def rates(c: Conditions) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised eigenvalues (ascending) of (Q0, W) and of (C1_0, W_qq): (B, 18), (B, 9).

    The contraction condition at lam holds iff the largest of the first is < -2 lam.
    """
    Wq = c.W[:, Q_BLOCK, Q_BLOCK]
    return (
        torch.linalg.eigvalsh(normalised(c.Q0, c.W)),
        torch.linalg.eigvalsh(normalised(c.C1_0, Wq)),
    )


def all_below(X: torch.Tensor, level: float) -> torch.Tensor:
    """(B,) bool: every eigenvalue of the symmetric X (B, n, n) is below ``level``.

    Exactly when level I - X is positive definite, so one Cholesky factorisation answers it,
    about ten times cheaper than the eigenvalues for these small matrices.
    """
    eye = torch.eye(X.shape[-1], dtype=X.dtype, device=X.device)
    return torch.linalg.cholesky_ex(level * eye - X).info == 0


@dataclass
class Screen:
    """Which samples a no-grad pass finds with a non-zero hinge of ``training_loss`` (active),
    and which satisfy the contraction condition (p1) and dual condition 1 (p2) at lam: (B,) bool."""

    active: torch.Tensor
    p1: torch.Tensor
    p2: torch.Tensor


def generalised_below(X: torch.Tensor, W: torch.Tensor, level: float) -> torch.Tensor:
    """(B,) bool: every eigenvalue of R^-1 X R^-T (W = R R^T) is below ``level``.

    By congruence with R, exactly when level W - X is positive definite: one Cholesky
    factorisation, with no factorisation of W and no triangular solves.
    """
    return torch.linalg.cholesky_ex(level * W - X).info == 0


def screen(c: Conditions, *, lam: float, w_ub: float, margin: float) -> Screen:
    """The hinges' and conditions' verdicts per sample, by Cholesky tests.

    With margin >= 0 a sample whose hinges are all zero satisfies both conditions, so the
    conditions themselves are tested on the active samples only.
    """
    with torch.no_grad():
        Wq = c.W[:, Q_BLOCK, Q_BLOCK]
        hinge = -(2 * lam + margin)
        active = ~generalised_below(c.Q0, c.W, hinge) | ~generalised_below(c.C1_0, Wq, hinge) | ~all_below(c.W, w_ub)
        test = active if margin >= 0 else torch.ones_like(active)
        p1, p2 = ~test, ~test
        idx = test.nonzero().squeeze(-1)
        if idx.numel():
            p1 = p1.index_put((idx,), generalised_below(c.Q0[idx], c.W[idx], -2 * lam))
            p2 = p2.index_put((idx,), generalised_below(c.C1_0[idx], Wq[idx], -2 * lam))
        return Screen(active, p1, p2)


def _model_terms(
    model: CCMModel, s: Samples, *, lam: float, w_ub: float, margin: float, c2_weight: float = 1.0
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    c = conditions(model, s, with_c2=not model.c2_by_construction)
    return loss_terms(c, lam=lam, w_ub=w_ub, margin=margin, c2_weight=c2_weight)


# Fusing the elementwise work around the GEMMs, forward and backward, takes 1-17 % off a full
# batch-256 step (three back-to-back timings: 0.035 / 0.038 / 0.048 s against 0.042 / 0.045 /
# 0.048 s eager; the machine's drift moves both), the C++ wrapper included. Shapes are automatic-dynamic: the first
# batch size gets a static graph, the varying active subsets of ``batch_loss`` one dynamic graph.
# It returns tensors only: a ``.item()`` inside would be a graph break (and a dynamo warning).
# Made at the first call: torch.compile imports dynamo and inductor (~2 s), which every process
# that imports this module (the CLI, the certificate monitor) would otherwise pay.
@functools.cache
def _compiled_terms():
    return torch.compile(_model_terms, options={"cpp_wrapper": True})


def model_terms_compiled(*args, **kwargs) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """``_model_terms`` through torch.compile."""
    return _compiled_terms()(*args, **kwargs)


def model_loss(
    model: CCMModel,
    s: Samples,
    *,
    lam: float,
    w_ub: float,
    margin: float,
    c2_weight: float = 1.0,
    compile: bool = False,
) -> tuple[torch.Tensor, dict[str, float]]:
    """``training_loss(conditions(model, s))``, with C2 when the metric does not build it in.

    compile: through ``model_terms_compiled``.
    """
    fn = model_terms_compiled if compile else _model_terms
    loss, parts = fn(model, s, lam=lam, w_ub=w_ub, margin=margin, c2_weight=c2_weight)
    return loss, _floats(parts)


def batch_loss(
    model: CCMModel,
    s: Samples,
    *,
    lam: float,
    w_ub: float,
    margin: float,
    c2_weight: float = 1.0,
    compile: bool = False,
) -> tuple[torch.Tensor, dict[str, float], torch.Tensor]:
    """``training_loss`` of the batch, with the same value and gradient, computed cheaply,
    and which samples have a non-zero hinge: (B,) bool.

    With C2 built into the metric every term is a hinge, so samples that satisfy all conditions
    contribute nothing: a no-grad pass finds the active ones and only those are differentiated.
    Otherwise (the C2 penalty is active everywhere) the whole batch is differentiated, and every
    sample counts as active.
    compile: differentiate through ``model_terms_compiled``.
    """
    if not model.c2_by_construction:
        loss, parts = model_loss(model, s, lam=lam, w_ub=w_ub, margin=margin, c2_weight=c2_weight, compile=compile)
        return loss, parts, torch.ones(len(s), dtype=torch.bool, device=s.x.device)
    with torch.no_grad():
        sc = screen(conditions(model, s), lam=lam, w_ub=w_ub, margin=margin)
    idx = sc.active.nonzero().squeeze(-1)
    stats = {"p1": sc.p1.double().mean().item(), "p2": sc.p2.double().mean().item(), "active": idx.numel() / len(s)}
    if idx.numel() == 0:
        zero = sum(q.sum() for q in model.parameters()) * 0.0  # keeps backward() valid
        return zero, {"contraction": 0.0, "dual1": 0.0, "bound": 0.0, **stats}, sc.active
    loss, parts = model_loss(model, s.index(idx), lam=lam, w_ub=w_ub, margin=margin, compile=compile)
    frac = idx.numel() / len(s)
    parts = {k: v * frac for k, v in parts.items() if k not in ("p1", "p2")}
    return loss * frac, {**parts, **stats}, sc.active


def eig_hinge(
    X: torch.Tensor, shift: float, *, prescreen: Literal[None, "gershgorin", "cholesky"] = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """sum_b sum_k relu(eig_k(X_b) + shift) with its exact gradient, and the largest eigenvalues.

    X: (B, n, n) symmetric -> (scalar, (B,)). One eigendecomposition without autograd: the
    gradient of eig_k is v_k v_k^T, which is what sum_k [eig_k + shift > 0] v_k^T X v_k gives
    with the eigenvectors held. prescreen: skip the eigendecomposition of the rows that a cheap
    test already clears of the hinge, the Gershgorin bound (the returned value for those rows is
    that bound) or a Cholesky test of -shift I - X (the returned value is -shift, above their
    largest eigenvalue).
    """
    with torch.no_grad():
        Xr = X
        if prescreen == "gershgorin":
            d = X.diagonal(dim1=-2, dim2=-1)
            top = (d + X.abs().sum(-1) - d.abs()).amax(-1)
            rows = (top + shift > 0).nonzero().squeeze(-1)
        elif prescreen == "cholesky":
            below = all_below(X, -shift)
            top = torch.full(below.shape, -shift, dtype=X.dtype, device=X.device)
            rows = (~below).nonzero().squeeze(-1)
        if prescreen:
            Xr = X[rows]
        lam, V = torch.linalg.eigh(Xr)
        top = lam[:, -1] if not prescreen else top.index_put((rows,), lam[:, -1])
        mask = lam + shift > 0
    if prescreen:
        Xr = X[rows]  # again, outside no_grad, for the gradient
    quad = torch.einsum("bik,bij,bjk->bk", V, Xr, V)
    return ((quad + shift) * mask).sum(), top


def loss_terms(
    c: Conditions, *, lam: float, w_ub: float, margin: float, c2_weight: float = 1.0
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Hinges on the eigenvalues (not random directions) plus the C2 residual when present.

    Returns the scalar loss and its parts as 0-d tensors (with the batch's p1 and p2 at lam).
    """
    B = c.W.shape[0]
    R = torch.linalg.cholesky(c.W)
    # W_qq = R_qq R_qq^T with R_qq the leading block of R: no second factorisation for C1.
    contraction, mu_top = eig_hinge(_solve_sym(R, c.Q0), 2 * lam + margin)
    # Dual condition 1 rarely binds once trained (its hinge is active in about 3 % of the samples
    # active at all); with a margin, the rows a Cholesky test clears still count as satisfied.
    dual1, nu_top = eig_hinge(
        _solve_sym(R[:, Q_BLOCK, Q_BLOCK], c.C1_0), 2 * lam + margin, prescreen="cholesky" if margin > 0 else None
    )
    bound, _ = eig_hinge(c.W, -w_ub, prescreen="gershgorin")
    contraction, dual1, bound = contraction / B, dual1 / B, bound / B
    loss = contraction + dual1 + bound
    parts = {"contraction": contraction, "dual1": dual1, "bound": bound}
    if c.C2 is not None:
        parts["c2"] = c.C2.square().sum((-1, -2)).mean(0).sum()
        loss = loss + c2_weight * parts["c2"]
    with torch.no_grad():
        parts["p1"] = (mu_top < -2 * lam).double().mean()
        parts["p2"] = (nu_top < -2 * lam).double().mean()
    return loss, parts


def training_loss(
    c: Conditions, *, lam: float, w_ub: float, margin: float, c2_weight: float = 1.0
) -> tuple[torch.Tensor, dict[str, float]]:
    """``loss_terms`` with the parts as floats."""
    loss, parts = loss_terms(c, lam=lam, w_ub=w_ub, margin=margin, c2_weight=c2_weight)
    return loss, _floats(parts)


def _floats(parts: dict[str, torch.Tensor]) -> dict[str, float]:
    return {k: v.item() for k, v in parts.items()}


def reference_conditions(model: CCMModel, s: Samples, p: PhysicalParams, *, with_c2: bool = False) -> Conditions:
    """The same conditions built the plain way: every Jacobian by a loop of ``autograd.grad``
    (dynamics included, recomputed per call) and full 18x18 products, as C3M does.

    Test oracle for ``conditions`` and the benchmark baseline; differentiable in the parameters.
    """
    x, x_ref, u_ref = s.x, s.x_ref, s.u_ref
    f, G, _ = control_affine(x, p)
    Jf = loop_jacobian(lambda xx: control_affine(xx, p)[0], x)  # (B, 18, 18)
    JG = loop_jacobian(lambda xx: control_affine(xx, p)[1], x)  # (B, 18, 9, 18)
    u = model.control(x, x_ref, u_ref)
    K = loop_jacobian(lambda xx: model.control(xx, x_ref, u_ref), x, create_graph=True)
    A = Jf + torch.einsum("bijk,bj->bik", JG, u)
    Acl = A + G @ K
    W = model.metric(x)
    JW = loop_jacobian(model.metric, x, create_graph=True)  # (B, 18, 18, 18)
    xdot = f + (G @ u.unsqueeze(-1)).squeeze(-1)
    Q0 = -torch.einsum("bijk,bk->bij", JW, xdot) + Acl @ W + W @ Acl.transpose(-1, -2)
    C1_full = -torch.einsum("bijk,bk->bij", JW, f) + Jf @ W + W @ Jf.transpose(-1, -2)
    C2 = None
    if with_c2:
        C2 = torch.stack(
            [
                torch.einsum("bijk,bk->bij", JW, G[:, :, i]) - JG[:, :, i] @ W - W @ JG[:, :, i].transpose(-1, -2)
                for i in range(G.shape[-1])
            ],
            1,
        )[:, :, Q_BLOCK, Q_BLOCK]
    return Conditions(W, Q0, C1_full[:, Q_BLOCK, Q_BLOCK], C2)
