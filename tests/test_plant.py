"""The flown plant apart from the model: no overrides fly exactly as before, overrides change
only the integrated bodies, and bad overrides are one-line errors naming the field."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import sim_core
from sim_core.ccm.checkpoint import load_checkpoint
from sim_core.closed_loop import ClosedLoop
from sim_core.params import PlantParams, preset, with_plant

from support import REPO

DEFAULT = REPO / "models" / "ccm_default.pt"


@pytest.fixture(scope="module")
def model():
    return load_checkpoint(DEFAULT)[0]


def _run(p, model, n=80, **kw):
    return ClosedLoop(p, model, seed=4, **kw).run(n).to_npz_dict()


@pytest.mark.parametrize("name", ["paper", "acc2026-code"])
def test_no_overrides_is_bit_identical(model, name):
    p = preset(name)
    base = _run(p, model)
    empty = _run(with_plant(p, {}), model)
    # the nominal values given explicitly: a separate plant object, the same numbers
    same = _run(with_plant(p, {"physical": {"m_p": 1.3, "m_q": 1.5, "l": 0.98, "J": (0.1, 0.1, 0.3)}, "drag": {"rho": 1.225}}), model)
    assert with_plant(p, {}).plant_physical() is p.physical
    for other in (empty, same):
        for k in base:
            assert np.array_equal(base[k], other[k]), k


def test_overrides_change_the_bodies_not_the_controller(model):
    p = preset("paper")
    heavy = with_plant(p, {"physical": {"m_p": 1.69, "m_q": 1.8, "J": (0.12, 0.12, 0.35)}})
    assert heavy.physical == p.physical and heavy.plant_physical().m_p == 1.69
    a, b = _run(p, model, n=40), _run(heavy, model, n=40)
    # the same first command (the controller sees the same state and reads the model), a different flight
    assert np.array_equal(a["zeta_nn"][0], b["zeta_nn"][0])
    assert np.array_equal(a["x_ref"], b["x_ref"])
    assert np.abs(a["x"][-1] - b["x"][-1]).max() > 1e-3
    # a heavier payload sags: the plant falls behind the reference in z at first
    assert b["x"][10, 2] < a["x"][10, 2] - 1e-4


def test_no_attitude_loop_feels_the_plants_weight(model):
    p = sim_core.run.with_switches(preset("paper"), attitude=False)
    a = _run(p, model, n=20)
    b = _run(with_plant(p, {"physical": {"m_q": 2.0}}), model, n=20)
    assert b["x"][-1, 2] < a["x"][-1, 2] - 1e-4  # heavier drones, same lift: the system sinks


def test_domain_uses_the_plants_cable(model):
    # the reference's start has |r_j| = 0.98 sin 15 deg = 0.254 m: a 0.2 m cable cannot hold it
    with pytest.raises(ValueError, match=r"\|r\| = 0.254 m >= l = 0.2 m"):
        ClosedLoop(with_plant(preset("paper"), {"physical": {"l": 0.2}}), model)


@pytest.mark.parametrize(
    "bad, where",
    [
        ({"physical": {"mp": 2.0}}, "plant.physical.mp: unknown field"),
        ({"physical": {"m_p": 500}}, "plant.physical.m_p: Input should be less than or equal to 100"),
        ({"physical": {"J": (0.1, 0.1)}}, "plant.physical.J: too few values"),
        ({"drag": {"rho": -1}}, "plant.drag.rho: Input should be greater than 0"),
        ({"wind": {}}, "plant.wind: unknown field"),
    ],
)
def test_bad_overrides_name_the_field(bad, where):
    with pytest.raises(ValueError) as e:
        with_plant(preset(), bad)
    assert str(e.value) == where


def test_cli_plant(tmp_path, capsys):
    from slungsim.cli import main

    args = ["simulate", "--duration", "0.05", "--quiet", "--out", str(tmp_path / "t.npz")]
    ok = subprocess.run(
        [sys.executable, "-m", "slungsim", *args, "--plant", "physical.m_p=1.69", "--plant", "drag.cda_payload=0.05"],
        capture_output=True, text=True, timeout=300, cwd=REPO,
    )
    assert ok.returncode == 0, ok.stderr
    meta = np.load(tmp_path / "t.npz")["meta"]
    assert '"m_p": 1.69' in str(meta) and '"cda_payload": 0.05' in str(meta)
    for arg, msg in [
        ("physical.mass=2", "--plant physical.mass: unknown field"),
        ("physical.l=50", "--plant physical.l: Input should be less than or equal to 20"),
        ("physical.J=1,2", "--plant physical.J: too few values"),
        ("physical.m_p", "expected KEY=VALUE"),
    ]:
        code = main([*args, "--plant", arg])
        err = capsys.readouterr().err
        assert code == 2 and msg in err and len(err.strip().splitlines()) == 1, err


def test_python_api_takes_a_plant(model):
    a = sim_core.simulate("hover", duration=0.2, checkpoint=model, plant={"physical": {"m_p": 2.0}})
    b = sim_core.simulate("hover", duration=0.2, checkpoint=model, params=with_plant(preset(), PlantParams.model_validate({"physical": {"m_p": 2.0}})))
    c = sim_core.simulate("hover", duration=0.2, checkpoint=model)
    assert np.array_equal(a.to_npz_dict()["x"], b.to_npz_dict()["x"])
    assert not np.array_equal(a.to_npz_dict()["x"], c.to_npz_dict()["x"])


@pytest.mark.slow
def test_heavier_payload_leaves_a_larger_error_without_the_ude(model):
    """The paper's figure-8 with a payload 30 % heavier than the model's (1.3 -> 1.69 kg)."""
    rms = {}
    for ude in (True, False):
        tr = sim_core.simulate("figure8", duration=63.0, checkpoint=model, ude=ude, plant={"physical": {"m_p": 1.69}}, compile=True).to_npz_dict()
        e = np.linalg.norm(tr["payload_error"], axis=-1)
        rms[ude] = (float(e[-1]), float(np.sqrt(np.mean(e[tr["t"] >= 31.5] ** 2))))
    assert rms[False][1] > 2 * rms[True][1], rms
    assert rms[False][0] > 2 * rms[True][0], rms
