"""Scenario documents: the shipped files fly, events land on the step whose time they name as a
live command would, and every bad document is a one-line error naming the field."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from sim_core import assets
from sim_core.ccm.checkpoint import load_checkpoint
from sim_core.closed_loop import ClosedLoop
from sim_core.disturbance import ForceDisturbance, GustDisturbance
from sim_core.reference import ReferenceStream
from sim_core.scenario import Scenario, ScenarioError, load_scenario, parse_scenario, run_scenario

from support import REPO

SHIPPED = sorted(assets.scenarios_dir().glob("*.yaml"))


def test_the_shipped_scenarios_are_there():
    names = {p.stem for p in SHIPPED}
    assert {"figure8_paper", "gust_payload_ude_off_then_on", "wind_ramp", "dryden_turbulence", "checkpoint_swap"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_each_shipped_scenario_starts(path):
    """Each shipped file loads and flies its first steps (past its first event when that is
    early); test_each_shipped_scenario_does_what_it_says flies each to its end."""
    sc = load_scenario(path)
    assert sc.name and sc.description
    first = min((ev.at for ev in sc.events), default=0.0)
    T = min(sc.duration, (first if first <= 5 else 0.0) + 0.3)
    tr, log = run_scenario(sc, duration=T)
    assert bool(tr.alive.all()) and tr.count == round(T / 0.01)
    assert np.isfinite(tr.to_npz_dict()["x"]).all()
    assert [e.step for e in log] == [round(ev.at / 0.01) for ev in sorted(sc.events, key=lambda e: e.at) if ev.at / 0.01 < tr.count]


def _window(t: np.ndarray, e: np.ndarray, a: float, b: float) -> np.ndarray:
    return e[(t >= a) & (t < b)]


def _figure8_paper(t, e, d):
    # UDE on against the constant delta_c and the noise: the payload held on the path to a few mm ...
    assert _window(t, e, 10, 30).mean() < 0.005
    # ... the noise's end at 31.5 s a step in the disturbance, which the estimator takes out again
    assert _window(t, e, 31.5, 35).max() > 2 * _window(t, e, 25, 31.5).max()
    assert _window(t, e, 40, 63).max() < 0.005


def _gust(t, e, d):
    # hover; the same 1.2 N gust twice: with the UDE off at 5 s, with it on at 20 s
    before = _window(t, e, 3, 5).mean()
    off_peak = _window(t, e, 5, 10).max() - before
    on_peak = _window(t, e, 20, 25).max() - _window(t, e, 18, 20).mean()
    print(f"gust peaks above the level before: UDE off {off_peak * 100:.2f} cm, UDE on {on_peak * 100:.2f} cm")
    assert off_peak > 0.01 and on_peak < 0.5 * off_peak
    # and after the second gust, with the UDE on, the payload is back on its reference
    assert _window(t, e, 28, 30).mean() < max(2 * _window(t, e, 18, 20).mean(), 0.002)


def _wind_ramp(t, e, d):
    # UDE on: the 6 m/s wind's drag is estimated and taken out as it ramps, holds and goes
    assert _window(t, e, 5, 40).max() < 0.05
    assert _window(t, e, 35, 40).mean() < 0.01


def _dryden(t, e, d):
    # UDE on through light turbulence and a 5 m/s mean wind: tracked, never lost
    assert _window(t, e, 10, 63).max() < 0.05


def _checkpoint_swap(t, e, d):
    # the shipped networks track to under a cm; from 20 s the authors' networks (f_b 3, a 0.3)
    # leave a larger error (the monitor sees them violate the contraction condition)
    default, authors = _window(t, e, 10, 20).mean(), _window(t, e, 30, 40).mean()
    print(f"mean error: ccm_default {default * 100:.2f} cm, acc2026_authors {authors * 100:.2f} cm")
    assert default < 0.01 and authors > 2 * default


def _heavy_payload(t, e, d):
    # a 30 % heavier payload, UDE off: a steady error, the payload sagging below its path ...
    sag = _window(t, d["payload_error"][:, 2], 10, 31.5)
    assert _window(t, e, 10, 31.5).min() > 0.05 and sag.max() < -0.05
    # ... then the UDE on at 31.5 s takes the extra weight out: settled within 15 s
    assert _window(t, e, 45, 63).max() < 0.01


def _controller_switch(t, e, d):
    """Each phase flies the law it names: the recorded command at the recorded states is that
    controller's (LQR, then geometric, then the N-CCM), and the payload stays on the path."""
    from sim_core.controllers import CCMController, flown
    from sim_core.controllers.geometric import GeometricController
    from sim_core.controllers.lqr import LQRController
    from sim_core.params import preset
    from sim_core.reference import feedforward

    p = preset("paper")
    laws = [
        (0, 15, LQRController(p)),
        (15, 30, GeometricController(p)),
        (30, 45, CCMController(flown(load_checkpoint(REPO / "models" / "ccm_default.pt")[0], p))),
    ]
    for a, b, law in laws:
        i = np.nonzero((t >= a + 0.5) & (t < b))[0][::50]
        x, x_ref = torch.as_tensor(d["x"][i]), torch.as_tensor(d["x_ref"][i])
        k = feedforward("figure8", torch.as_tensor(t[i]), p.physical)
        with torch.no_grad():
            want = law(x, x_ref, k, None).double().numpy()
        # k* from the closed form here, from the loop's reference stream there (1e-9 N apart)
        np.testing.assert_allclose(d["zeta_nn"][i], want, rtol=0, atol=1e-6, err_msg=f"{a}-{b} s")
        assert _window(t, e, a + 5, b).max() < 0.2


WHAT_EACH_IS_FOR = {
    "controller_switch": _controller_switch,
    "figure8_paper": _figure8_paper,
    "gust_payload_ude_off_then_on": _gust,
    "wind_ramp": _wind_ramp,
    "dryden_turbulence": _dryden,
    "checkpoint_swap": _checkpoint_swap,
    "heavy_payload": _heavy_payload,
}


def test_every_shipped_scenario_has_its_check():
    assert set(WHAT_EACH_IS_FOR) == {p.stem for p in SHIPPED}


@pytest.mark.slow
@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_each_shipped_scenario_does_what_it_says(path):
    """Flown to its end, headless, on the compiled step (a few ms less a step than the eager one,
    over up to 6,300 steps): every event applied, and what its description says it shows."""
    sc = load_scenario(path)
    tr, log = run_scenario(sc, compile=True)
    d = tr.to_npz_dict()
    assert bool(tr.alive.all()) and tr.count == round(sc.duration / 0.01)
    assert len(log) == len(sc.events)
    t, e = d["t"], np.linalg.norm(d["payload_error"], axis=-1)
    print(path.stem, "mean | max payload error [cm] per 5 s:",
          " ".join(f"{a}:{100 * _window(t, e, a, a + 5).mean():.2f}|{100 * _window(t, e, a, a + 5).max():.2f}" for a in range(0, int(sc.duration), 5)))
    WHAT_EACH_IS_FOR[path.stem](t, e, d)


TIMELINE = """
name: every-event
trajectory: circle
duration: 0.7
seed: 11
events:
  - {at: 0.2, action: add, name: push, disturbance: {kind: force, force: [0, 0, 4], target: drone2, ramp_s: 0.05}}
  - {at: 0.25, action: add, name: g, disturbance: {kind: gust, amplitude: 10, rise_s: 0.1, start_t: 0.02}}
  - {at: 0.3, action: ude, enabled: false}
  - {at: 0.35, action: noise, enabled: false}
  - {at: 0.4, action: checkpoint, name: acc2026_authors}
  - {at: 0.45, action: pause, note: look}
  - {at: 0.5, action: remove, name: push}
  - {at: 0.55, action: ude, enabled: true}
"""


def test_events_apply_between_steps_as_live_commands_do():
    sc = parse_scenario(TIMELINE)
    tr, log = run_scenario(sc)
    assert [(e.step, e.what) for e in log] == [
        (20, "add push (force)"), (25, "add g (gust)"), (30, "UDE off"), (35, "noise off"),
        (40, "checkpoint acc2026_authors"), (45, "pause look"), (50, "remove push"), (55, "UDE on"),
    ]
    # the same run by hand: the calls a live service makes between steps
    default, _ = load_checkpoint(REPO / "models" / "ccm_default.pt")
    authors, _ = load_checkpoint(REPO / "models" / "acc2026_authors.pt")
    cl = ClosedLoop(sc.params(), default, trajectory="circle", seed=11)
    x, delta = [], []
    for i in range(70):
        t = cl.state.t
        if i == 20:
            push = cl.disturbances.add(ForceDisturbance(force=(0, 0, 4), target="drone2", ramp_s=0.05, start_t=t))
        if i == 25:
            cl.disturbances.add(GustDisturbance(amplitude=10, rise_s=0.1, start_t=t + 0.02))
        if i == 30:
            cl.set_ude(False)
        if i == 35:
            cl.disturbances.noise_enabled = False
        if i == 40:
            cl.set_model(authors)
        if i == 50:
            cl.disturbances.remove(push)
        if i == 55:
            cl.set_ude(True)
        rec = cl.step()
        x.append(rec.x[0].clone())
        delta.append(rec.delta[0].clone())
    d = tr.to_npz_dict()
    assert np.array_equal(d["x"], torch.stack(x).numpy())
    assert np.array_equal(d["delta"], torch.stack(delta).numpy())
    # the push starts at its step, ramps, and ends at its removal
    assert d["delta"][19, 8] < 1.5 and d["delta"][26, 8] > 4.0 and d["delta"][52, 8] < 1.5
    # the noise stops at 0.35 s; once the gust is over (0.47 s) drone 1 feels delta_c alone
    assert np.all(d["delta"][10:35, 3:6] != 0.3) and np.all(d["delta"][48:, 3:6] == 0.3)
    assert np.abs(d["delta"][30:45, 3:6] - 0.3).max() > 1e-4  # the gust's drag
    # the UDE off: the command is the networks' alone
    assert np.array_equal(d["zeta_cmd"][31:55], d["zeta_nn"][31:55])
    assert not np.array_equal(d["zeta_cmd"][56:], d["zeta_nn"][56:])


def test_initial_error_is_added_to_the_reference_start():
    err = [0.1, -0.2, 0.05] + [0.0] * 15
    sc = Scenario.model_validate({"trajectory": "hover", "duration": 0.05, "initial": {"error": err}})
    tr, _ = run_scenario(sc)
    start = ReferenceStream("hover", sc.params().physical, 0.01).at(0)[0].numpy()
    assert np.array_equal(tr.to_npz_dict()["x"][0], start + np.array(err))


@pytest.mark.parametrize(
    "doc, msg",
    [
        ({"duration": 63, "events": [{"at": 1, "action": "ude", "enabled": True}, {"at": 70, "action": "ude", "enabled": False}]},
         "events.1.at: 70.0 s is past the duration (63.0 s)"),
        ({"duration": 10, "events": [{"at": 1, "action": "add", "name": "a", "disturbance": {"kind": "tornado"}}]},
         "events.0.add.disturbance: Input tag 'tornado' found using 'kind' does not match any of the expected tags"),
        ({"duration": 10, "events": [{"at": 1, "action": "add", "name": "a", "disturbance": {"kind": "gust", "amplitude": 99, "rise_s": 1}}]},
         "events.0.add.disturbance.gust.amplitude: Input should be less than or equal to 50"),
        ({"duration": 10, "events": [{"at": 1, "action": "remove", "name": "b"}]}, "events.0.name: no disturbance 'b' is active at 1.0 s"),
        ({"duration": 10, "events": [{"at": 1, "action": "jump"}]}, "events.0: Input tag 'jump' found using 'action'"),
        ({"duration": 10, "plant": {"physical": {"m_p": -1}}}, "plant.physical.m_p: Input should be greater than 0"),
        ({"duration": 10, "trajectory": "spiral"}, "trajectory: Input should be"),
        ({"duration": 5000}, "duration: Input should be less than or equal to 3600"),
        ({"duration": 10, "initial": {"x0": [0.0] * 18, "error": [0.0] * 18}}, "initial: give exactly one of x0 or error"),
        ({"duration": 10, "wind": 3}, "wind: unknown field"),
        ({}, "duration: Field required"),
    ],
)
def test_bad_scenarios_name_the_field(doc, msg):
    with pytest.raises(ScenarioError) as e:
        parse_scenario(json.dumps(doc), yaml_syntax=False)
    assert str(e.value).startswith(f"scenario: {msg}"), str(e.value)
    assert "\n" not in str(e.value)


def test_bad_files_are_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("duration: 5\nevents: [\n  - at: 1\n")
    with pytest.raises(ScenarioError, match=r"bad.yaml: line \d+ not valid YAML"):
        load_scenario(bad)
    with pytest.raises(ScenarioError, match="No such file"):
        load_scenario(tmp_path / "missing.yaml")
    sc = Scenario.model_validate({"duration": 1, "events": [{"at": 0.5, "action": "checkpoint", "name": "nope"}]})
    with pytest.raises(ScenarioError, match="no checkpoint file 'nope'"):
        run_scenario(sc)


def _slungsim(*args, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "slungsim", *map(str, args)], capture_output=True, text=True, timeout=300, cwd=cwd)


def test_cli_scenario(tmp_path, capsys):
    from slungsim.cli import main

    out = tmp_path / "t.npz"
    r = _slungsim("simulate", "--scenario", "gust_payload_ude_off_then_on", "--duration", "0.1", "--quiet", "--out", out)
    assert r.returncode == 0, r.stderr
    meta = json.loads(str(np.load(out)["meta"]))
    assert meta["scenario"]["name"] == "gust-payload-ude-off-then-on" and meta["ude"]["enabled"] is False
    assert np.load(out)["x"].shape == (10, 18)
    f = tmp_path / "s.json"
    f.write_text(json.dumps({"duration": 1, "events": [{"at": 2, "action": "ude", "enabled": True}]}))
    for args, msg in [
        (("--scenario", f), "events.0.at: 2.0 s is past the duration (1.0 s)"),
        (("--scenario", f, "--seed", "3"), "--seed: set by the scenario file"),
        (("--scenario", f, "--no-ude"), "--ude: set by the scenario file"),
        (("--scenario", "no_such_scenario"), "no scenario file 'no_such_scenario'"),
    ]:
        code = main(["simulate", *map(str, args), "--quiet", "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and msg in err and len(err.strip().splitlines()) == 1, err
