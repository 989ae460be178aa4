"""The acc2026-code preset reproduces the authors' recorded runs (63 s, hover and circle, UDE on
and off) with their checkpoint."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sim_core.ccm.checkpoint import load_checkpoint
from sim_core.closed_loop import ClosedLoop
from sim_core.params import NoiseParams, preset

from support import DATA

PAYLOAD_TOL = 1e-3  # m, max |x_p - recorded x_p| over the run
REFERENCE_TOL = 0.5e-3  # m, max |x* - recorded x*| over the whole reference state


def run_like_authors(trajectory: str, ude_on: bool, steps: int | None = None, compile: bool = True) -> tuple[dict, dict]:
    """Our run and the recording (both dicts of arrays, one row per step; the first ``steps``
    of the recording's when given)."""
    golden = dict(np.load(DATA / f"golden_{trajectory}_ude_{'on' if ude_on else 'off'}.npz"))
    if steps is not None:
        golden = {k: v[..., :steps] if k == "ude_perp_err" else v[:steps] if v.ndim and len(v) == len(golden["t"]) else v for k, v in golden.items()}
    p = preset("acc2026-code")
    p = p.model_copy(
        update={
            "ude": p.ude.model_copy(update={"enabled": ude_on}),
            "disturbance": p.disturbance.model_copy(update={"noise": NoiseParams(kind="none")}),
        }
    )
    model, _ = load_checkpoint(DATA / "acc2026_model_best.pth.tar", f_b=5.0)
    # compiled: 63 s in seconds; it agrees with the eager step to ~1e-8 (test_compiled_step)
    cl = ClosedLoop(p, model, trajectory=trajectory, x0=torch.tensor(golden["xinit"]), compile=compile)
    tr = cl.run(len(golden["t"])).to_npz_dict()
    return tr, golden


@pytest.mark.slow
@pytest.mark.parametrize("trajectory", ["hover", "circle"])
@pytest.mark.parametrize("ude_on", [True, False], ids=["ude_on", "ude_off"])
def test_reproduces_authors_traces(trajectory, ude_on):
    tr, g = run_like_authors(trajectory, ude_on)
    assert tr["x"].shape == g["x"].shape
    np.testing.assert_allclose(tr["t"], g["t"], atol=1e-9)
    dev = np.linalg.norm(tr["x"][:, :3] - g["x"][:, :3], axis=1)
    assert dev.max() <= PAYLOAD_TOL, f"payload deviates {dev.max() * 1e3:.2f} mm from the recorded run"
    ref_dev = np.linalg.norm(tr["x_ref"] - g["xstar"], axis=1)
    assert ref_dev.max() <= REFERENCE_TOL, f"reference deviates {ref_dev.max() * 1e3:.3f} mm"
    # the recorded force after the attitude loop, and the attitudes, agree too
    assert np.abs(tr["zeta_applied"] - g["u_applied"]).max() < 0.05
    assert np.abs(tr["attitude"][:, :12] - g["attitude"][:, :12]).max() < 0.02
    if ude_on:
        # the estimator's output, from the step its updates start (index 2 in their traces)
        assert np.abs(tr["ude_T_hat"][2:] - g["ude_T_hat"][2:]).max() < 0.01
        assert np.abs(tr["ude_perp_err"][2:].T - g["ude_perp_err"][:, 2:]).max() < 0.01
    # and the recording's headline figure, the final error, follows
    err = np.linalg.norm(tr["payload_error"], axis=1)
    assert abs(err[-1] - np.linalg.norm(g["x"][-1, :3] - g["xstar"][-1, :3])) < 2e-3


@pytest.mark.parametrize("trajectory", ["hover", "circle"])
def test_the_estimator_follows_the_recording_from_its_first_steps(trajectory):
    """The first 2 s with the UDE on, eagerly: the estimator's outputs and the payload against
    the authors' recording (the 63 s runs are the slow tier's)."""
    tr, g = run_like_authors(trajectory, True, steps=200, compile=False)
    assert tr["x"].shape == g["x"].shape == (200, 18)
    assert np.abs(tr["ude_T_hat"][2:] - g["ude_T_hat"][2:]).max() < 0.01
    assert np.abs(tr["ude_perp_err"][2:].T - g["ude_perp_err"][:, 2:]).max() < 0.01
    assert np.linalg.norm(tr["x"][:, :3] - g["x"][:, :3], axis=1).max() <= PAYLOAD_TOL
    assert np.abs(g["ude_T_hat"][199]).max() > 0.1  # the estimate has moved: the check is not of zeros
