"""Timing of one training step: the vectorised trainer against the loop-of-autograd.grad baseline.

The model is freshly initialised, so every sample's hinge is active (the trainer's active-set
saving does not apply) and both sides run the same full-batch loss. The eigendecompositions of
the loss are shared work, so ``conditions_speedup`` also gives the ratio for the Jacobians and
matrices alone.

Both run the same loss, model, batch and precision; the baseline builds every Jacobian with a
loop of ``autograd.grad`` (the C3M way) and recomputes the dynamics Jacobians per step, while the
trainer has them precomputed per dataset (that one-off cost is reported separately). The
trainer's side runs as ``slungsim train`` does by default: through the compiled loss (its build,
once per process, is reported as ``train_compile_s``) and fused Adam. ``conditions_speedup``
compares the two eagerly.
"""

from __future__ import annotations

import statistics
import time
from typing import Callable

import torch

from sim_core.ccm.data import Samples, generator, sample_training
from sim_core.ccm.losses import conditions, model_loss, reference_conditions, training_loss
from sim_core.ccm.model import build_model
from sim_core.ccm.train import TrainConfig, make_optimizer
from sim_core.params import PhysicalParams


def _timed(fn: Callable[[], None]) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def _paired_medians(fast: Callable[[], None], slow: Callable[[], None], repeats: int, baseline_repeats: int) -> tuple[float, float]:
    """Median seconds of ``fast`` (``repeats`` timings) and ``slow`` (``baseline_repeats``).

    The timings are interleaved, a slow one after each run of fast ones, so that both sides see
    the same machine: on a shared 2-core machine its speed drifts by tens of % within a minute,
    which timed back to back would show up in the ratio.
    """
    fast()  # warm-up
    slow()
    per_round = -(-repeats // baseline_repeats)
    tf: list[float] = []
    ts: list[float] = []
    for _ in range(baseline_repeats):
        tf += [_timed(fast) for _ in range(per_round)]
        ts.append(_timed(slow))
    return statistics.median(tf), statistics.median(ts)


def bench_train(
    batch: int = 256,
    *,
    repeats: int = 20,
    baseline_repeats: int = 5,
    arch: str = "c3m-structured",
    dtype: str = TrainConfig.model_fields["dtype"].default,
    compile: bool = TrainConfig.model_fields["compile"].default,
) -> dict:
    """Seconds per training step (forward, backward, Adam) for both implementations, and their ratio.

    dtype: of model and data for both (default: the trainer's default precision).
    compile: the trainer's step through ``losses.model_terms_compiled``, as ``slungsim train`` runs it
    by default (the baseline stays eager: its loops of ``autograd.grad`` do not compile).
    """
    p = PhysicalParams()
    x, x_ref, u_ref = sample_training(batch, generator("train", 0), p)
    t = time.perf_counter()
    s = Samples.build(x, x_ref, u_ref, p).to(getattr(torch, dtype))
    terms_s = time.perf_counter() - t
    torch.manual_seed(0)
    model = build_model(arch).to(getattr(torch, dtype))
    opt = make_optimizer(model, 1e-4)
    with_c2 = not model.c2_by_construction
    kw = dict(lam=0.5, w_ub=10.0, margin=0.1)

    def step(loss_fn) -> None:
        loss, _ = loss_fn()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    def jacobians_only(cond) -> None:
        c = cond()
        (c.Q0.square().sum() + c.C1_0.square().sum()).backward()

    t = time.perf_counter()
    step(lambda: model_loss(model, s, **kw, compile=compile))  # builds the compiled loss
    build_s = time.perf_counter() - t
    fast, slow = _paired_medians(
        lambda: step(lambda: model_loss(model, s, **kw, compile=compile)),
        lambda: step(lambda: training_loss(reference_conditions(model, s, p, with_c2=with_c2), **kw)),
        repeats,
        baseline_repeats,
    )
    fast_j, slow_j = _paired_medians(
        lambda: jacobians_only(lambda: conditions(model, s, with_c2=with_c2)),
        lambda: jacobians_only(lambda: reference_conditions(model, s, p, with_c2=with_c2)),
        repeats,
        baseline_repeats,
    )
    return {
        "train_step_s": fast,
        "train_step_loop_baseline_s": slow,
        "train_speedup": slow / fast,
        # the matrices alone, forward and backward: what the vectorised Jacobians replace
        "conditions_speedup": slow_j / fast_j,
        "dynamics_terms_once_s": terms_s,
        "train_compiled": compile,
        "train_compile_s": build_s,
        "batch": batch,
        "dtype": dtype,
        "threads": torch.get_num_threads(),
    }
