"""The trainer benchmark runs both implementations on the same batch and reports their ratio."""

from __future__ import annotations

import pytest

from sim_core.ccm.bench import bench_train


@pytest.mark.slow
def test_bench_train_reports_both_timings():
    r = bench_train(batch=4, repeats=1, baseline_repeats=1)
    assert {"train_step_s", "train_step_loop_baseline_s", "train_speedup"} <= set(r)
    assert r["train_step_s"] > 0 and r["train_step_loop_baseline_s"] > 0
    assert r["train_speedup"] == r["train_step_loop_baseline_s"] / r["train_step_s"]
    assert r["train_speedup"] > 1.0  # the loop of autograd.grad is never the faster one
