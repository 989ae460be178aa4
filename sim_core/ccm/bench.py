"""Timing of one training step: the vectorised trainer against the loop-of-autograd.grad baseline.

The model is freshly initialised, so every sample's hinge is active (the trainer's active-set
saving does not apply) and both sides run the same full-batch loss. The eigendecompositions of
the loss are shared work, so ``conditions_speedup`` also gives the ratio for the Jacobians and
matrices alone.

Both run the same loss, model, batch and precision; the baseline builds every Jacobian with a
loop of ``autograd.grad`` (the C3M way) and recomputes the dynamics Jacobians per step, while the
trainer has them precomputed per dataset (that one-off cost is reported separately).
"""

from __future__ import annotations

import statistics
import time
from typing import Callable

import torch

from sim_core.ccm.data import Samples, generator, sample_training
from sim_core.ccm.losses import conditions, reference_conditions, training_loss
from sim_core.ccm.model import build_model
from sim_core.ccm.train import TrainConfig
from sim_core.params import PhysicalParams


def _median_time(fn: Callable[[], None], repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def bench_train(
    batch: int = 256,
    *,
    repeats: int = 5,
    baseline_repeats: int = 2,
    arch: str = "c3m-structured",
    dtype: str = TrainConfig.model_fields["dtype"].default,
) -> dict:
    """Seconds per training step (forward, backward, Adam) for both implementations, and their ratio.

    dtype: of model and data for both (default: the trainer's default precision).
    """
    p = PhysicalParams()
    x, x_ref, u_ref = sample_training(batch, generator("train", 0), p)
    t = time.perf_counter()
    s = Samples.build(x, x_ref, u_ref, p).to(getattr(torch, dtype))
    terms_s = time.perf_counter() - t
    torch.manual_seed(0)
    model = build_model(arch).to(getattr(torch, dtype))
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    with_c2 = not model.c2_by_construction

    def step(cond) -> None:
        loss, _ = training_loss(cond(), lam=0.5, w_ub=10.0, margin=0.1)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    def jacobians_only(cond) -> None:
        c = cond()
        (c.Q0.square().sum() + c.C1_0.square().sum()).backward()

    fast = _median_time(lambda: step(lambda: conditions(model, s, with_c2=with_c2)), repeats)
    slow = _median_time(lambda: step(lambda: reference_conditions(model, s, p, with_c2=with_c2)), baseline_repeats)
    fast_j = _median_time(lambda: jacobians_only(lambda: conditions(model, s, with_c2=with_c2)), repeats)
    slow_j = _median_time(lambda: jacobians_only(lambda: reference_conditions(model, s, p, with_c2=with_c2)), baseline_repeats)
    return {
        "train_step_s": fast,
        "train_step_loop_baseline_s": slow,
        "train_speedup": slow / fast,
        # the matrices alone, forward and backward: what the vectorised Jacobians replace
        "conditions_speedup": slow_j / fast_j,
        "dynamics_terms_once_s": terms_s,
        "batch": batch,
        "dtype": dtype,
        "threads": torch.get_num_threads(),
    }
