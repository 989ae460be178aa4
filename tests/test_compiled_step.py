"""The compiled step computes what the eager one does, also across the things the server changes
between steps (checkpoint swap, UDE toggle, reset), and the float32 networks fly like float64 ones.

The compiled step keeps tensor guards only (``closed_loop._compiled``); these tests are what
would catch a stale graph after a change that guard filtering let through.
"""

from __future__ import annotations

import pytest

import numpy as np
import torch

from sim_core.ccm.checkpoint import load_checkpoint
from sim_core.closed_loop import ClosedLoop
from sim_core.params import preset

from support import REPO

AUTHORS = REPO / "models" / "acc2026_authors.pt"
DEFAULT = REPO / "models" / "ccm_default.pt"


def _states(cl: ClosedLoop) -> torch.Tensor:
    s = cl.state
    return torch.cat([s.x.flatten(), s.q.flatten(), s.w.flatten(), s.est.delta_T_hat.flatten()])


@pytest.mark.slow
def test_compiled_matches_eager_across_swap_toggle_and_reset():
    authors, _ = load_checkpoint(AUTHORS)
    default, _ = load_checkpoint(DEFAULT)
    # float64 networks: float32 GEMMs round differently compiled and eager, and the attitude
    # loop's finite differences amplify that to ~1e-6 rad/s; the arithmetic should agree to ~1e-12
    p = preset("paper")
    p = p.model_copy(update={"controller": p.controller.model_copy(update={"network_dtype": "float64"})})
    eager = ClosedLoop(p, default, trajectory="figure8", seed=3)
    comp = ClosedLoop(p, default, trajectory="figure8", seed=3, compile=True)
    worst = 0.0
    for i in range(60):
        if i == 20:
            for cl in (eager, comp):
                cl.set_model(authors)
        if i == 35:
            for cl in (eager, comp):
                cl.set_ude(False)
        if i == 45:
            for cl in (eager, comp):
                cl.set_ude(True)
                cl.reset(trajectory="circle")
        re, rc = eager.step(), comp.step()
        worst = max(worst, float((_states(eager) - _states(comp)).abs().max()))
        torch.testing.assert_close(rc.zeta_cmd, re.zeta_cmd, rtol=0, atol=1e-9)
        torch.testing.assert_close(rc.x_ref, re.x_ref, rtol=0, atol=1e-12)
    assert worst < 1e-8, f"compiled and eager states differ by {worst:.2e}"
    # the swap really changed the flown networks (the comparison above is not vacuous)
    fresh = ClosedLoop(p, default, trajectory="circle", seed=3)
    for _ in range(15):
        fresh.step()
    assert float((fresh.last_record.zeta_nn - comp.last_record.zeta_nn).abs().max()) > 1e-3


@pytest.mark.slow
def test_float32_networks_fly_like_float64():
    model, _ = load_checkpoint(DEFAULT)
    runs = {}
    for dtype in ("float32", "float64"):
        p = preset("paper")
        p = p.model_copy(update={"controller": p.controller.model_copy(update={"network_dtype": dtype})})
        cl = ClosedLoop(p, model, trajectory="figure8")
        assert cl.model.model_u_w1[0].weight.dtype == getattr(torch, dtype)
        runs[dtype] = cl.run(1000).to_npz_dict()
        assert runs[dtype]["x"].dtype == np.float64
    dev = np.abs(runs["float32"]["x"][:, :3] - runs["float64"]["x"][:, :3]).max()
    assert 0 < dev < 1e-5, f"payload paths differ by {dev:.2e} m over 10 s"


@pytest.mark.slow  # two more compiles, ~60 s each
def test_compiled_loops_fly_their_own_plants():
    """Two compiled loops in one process, the model's plant and another, each as its eager twin
    flies: the compiled graphs keep only tensor guards, so one loop's graph must never serve
    the other's constants."""
    from sim_core.disturbance import DrydenTurbulence
    from sim_core.params import with_plant

    default, _ = load_checkpoint(DEFAULT)
    p = preset("paper")
    p = p.model_copy(update={"controller": p.controller.model_copy(update={"network_dtype": "float64"})})
    heavy = with_plant(p, {"physical": {"m_p": 1.69, "m_q": 1.6, "l": 1.05, "J": (0.12, 0.11, 0.32)}, "drag": {"cda_drone": 0.06}})
    loops = {
        (name, comp): ClosedLoop(params, default, trajectory="figure8", seed=3, compile=comp)
        for name, params in (("model", p), ("heavy", heavy))
        for comp in (False, True)
    }
    for cl in loops.values():
        cl.disturbances.add(DrydenTurbulence(mean_wind=(4.0, 1.0, 0.0), wind_speed_20ft=8.0))
    for _ in range(40):
        for cl in loops.values():
            cl.step()
    for name in ("model", "heavy"):
        worst = float((_states(loops[name, False]) - _states(loops[name, True])).abs().max())
        assert worst < 1e-8, f"{name}: compiled and eager states differ by {worst:.2e}"
    assert float((_states(loops["model", True]) - _states(loops["heavy", True])).abs().max()) > 1e-3  # the plant is flown
