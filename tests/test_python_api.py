"""The documented Python surface: presets, ccm.load, ClosedLoop, simulate and Traces.plot, and
the two scripts in examples/."""

from __future__ import annotations

import subprocess
import sys

import matplotlib.figure
import numpy as np
import pytest
import torch

import sim_core

from support import REPO


def test_public_names():
    for name in ("preset", "SimParams", "PhysicalParams", "ClosedLoop", "ccm", "simulate", "Traces"):
        assert name in sim_core.__all__ and hasattr(sim_core, name)
    assert set(sim_core.PRESET_NAMES) == {"paper", "acc2026-code"}


def test_simulate_is_the_closed_loop_run():
    model = sim_core.ccm.load()
    p = sim_core.preset("paper")
    tr = sim_core.simulate("circle", duration=0.5, params=p, checkpoint=model, ude=False, seed=4).to_npz_dict()
    off = p.model_copy(update={"ude": p.ude.model_copy(update={"enabled": False})})
    direct = sim_core.ClosedLoop(off, model, trajectory="circle", seed=4).run(50).to_npz_dict()
    assert tr["x"].shape == (50, 18)
    np.testing.assert_array_equal(tr["x"], direct["x"])
    # and the switch did something: only with the UDE on does compensation enter the command
    on = sim_core.simulate("circle", duration=0.5, checkpoint=model, seed=4).to_npz_dict()
    np.testing.assert_array_equal(tr["zeta_cmd"], tr["zeta_nn"])
    assert np.abs(on["zeta_cmd"] - on["zeta_nn"]).max() > 1e-3


def test_batched_initial_states_and_plot(tmp_path):
    x0 = sim_core.reference.initial_reference("figure8", sim_core.preset().physical).repeat(3, 1)
    x0[:, 0] += torch.tensor([0.0, 0.1, -0.1], dtype=torch.float64)
    traces = sim_core.simulate("figure8", duration=0.2, x0=x0)
    tr = traces.to_npz_dict()
    assert tr["x"].shape == (3, 20, 18) and bool(traces.alive.all())
    assert not np.allclose(tr["x"][1], tr["x"][2])
    fig = traces.plot()
    assert isinstance(fig, matplotlib.figure.Figure) and len(fig.axes) == 3
    assert traces.plot(tmp_path / "f.png") is None and (tmp_path / "f.png").stat().st_size > 10_000


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="unknown preset"):
        sim_core.simulate(duration=0.1, params="fast")
    with pytest.raises(FileNotFoundError, match="no checkpoint file"):
        sim_core.simulate(duration=0.1, checkpoint="no_such_model")


def _example(name: str, *args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(REPO / "examples" / name), *args], cwd=cwd, capture_output=True, text=True, timeout=600
    )


@pytest.mark.slow
def test_example_figure8(tmp_path):
    r = _example("figure8.py", "--duration", "3", "--out", "f8.png", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    on, off = (float(line.split("final payload error ")[1].split(" cm")[0]) for line in r.stdout.splitlines()[:2])
    # what it prints is what the library flies (the same 3 s, in this process)
    for ude, printed in ((True, on), (False, off)):
        tr = sim_core.simulate("figure8", duration=3.0, params="paper", checkpoint=sim_core.ccm.load(), ude=ude).to_npz_dict()
        assert printed == pytest.approx(100 * np.linalg.norm(tr["payload_error"][-1]), abs=0.006)
    # after 3 s the UDE has already taken out much of the constant disturbance: a third or less of the error left
    assert on < off / 3, (on, off)
    assert (tmp_path / "f8.png").stat().st_size > 10_000


@pytest.mark.slow
def test_example_random_initial_errors(tmp_path):
    r = _example("random_initial_errors.py", "--duration", "3", "--batch", "16", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    lines = dict(line.split(":", 1) for line in r.stdout.splitlines() if ":" in line)
    assert lines["scenarios that left the model's domain"].strip() == "0 of 16"
    initial = float(lines["initial payload error"].split("mean ")[1].split(" cm")[0]) * 10
    final = float(lines["final payload error"].split("mean ")[1].split(" mm")[0])
    # the initial errors are the box draw the example documents (uniform, +-0.5 m on the payload, seed 0)
    box = (2 * torch.rand(16, 18, generator=torch.Generator().manual_seed(0), dtype=torch.float64) - 1)[:, :3] * 0.5
    assert initial == pytest.approx(1000 * float(box.norm(dim=1).mean()), abs=0.51)  # printed to 0.1 cm
    # converging (mm against mm); at the contraction rate only in the metric's distance, which
    # the printed Euclidean errors do not give (468 mm to 232 mm in 3 s, above e^(-lam t) = 0.22)
    assert final < 0.75 * initial, (initial, final)


@pytest.mark.slow
def test_example_k_star_sensitivity(tmp_path):
    # The shipped default's violations come with k* far from hover (neither network sees k*):
    # the same samples with k* at hover satisfy the condition more often.
    r = _example("k_star_sensitivity.py", "--samples", "2048", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    own = float(lines[0].split("p1 ")[1].split(" ")[0])
    at_hover = float(lines[-1].rsplit(" ", 1)[1])
    assert lines[1].startswith("violating, by fifths of |k* - hover|") and len(lines) == 6
    assert at_hover > own
    bad = _example("k_star_sensitivity.py", "--samples", "3", cwd=tmp_path)
    assert bad.returncode == 2 and "--samples must be in" in bad.stderr
