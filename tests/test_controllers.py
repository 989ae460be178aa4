"""Bring your own controller: the Protocol flown by simulate, a scenario (with a mid-flight
switch) and a campaign arm; the baselines' designs; the bound only for certified arms."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import sim_core
from sim_core import assets, controllers, dynamics
from sim_core.campaign import run_campaign, spec
from sim_core.controllers.geometric import GeometricController
from sim_core.controllers.lqr import LQRController, hover_linearization
from sim_core.params import preset
from sim_core.scenario import Scenario, ScenarioError, run_scenario

torch.set_num_threads(1)


class PD:
    """A user's few-line law: payload PD split evenly over the drones, a PD on each cable's swing."""

    def __call__(self, x, x_ref, k_ref, t, error=None):
        e = x - x_ref if error is None else error
        f = (-20.0 * e[:, 0:3] - 12.0 * e[:, 9:12]) / 3
        swing = torch.cat([(-10.0 * e[:, 3:9] - 4.0 * e[:, 12:18]).view(-1, 3, 2), torch.zeros_like(e[:, :3]).unsqueeze(-1)], -1)
        return k_ref + f.repeat(1, 3) + swing.flatten(1)


def test_user_controller_flies_through_the_protocol_in_simulate():
    pd = PD()
    assert isinstance(pd, controllers.Controller)
    tr = sim_core.simulate("figure8", duration=3.0, controller=pd)
    d = tr.to_npz_dict()
    assert bool(tr.alive.all())
    # the loop flew this law: its command at the recorded states is the PD's
    p = preset("paper")
    from sim_core.reference import feedforward

    k = feedforward("figure8", torch.as_tensor(d["t"]), p.physical)
    x, x_ref = torch.as_tensor(d["x"]), torch.as_tensor(d["x_ref"])
    np.testing.assert_allclose(d["zeta_nn"], pd(x, x_ref, k, None).numpy(), rtol=0, atol=1e-12)
    assert np.linalg.norm(d["payload_error"][-1]) < 0.1  # 0.05 m measured


def test_ccm_spec_and_model_fly_the_same_bits():
    a = sim_core.simulate("figure8", duration=0.5).to_npz_dict()
    b = sim_core.simulate("figure8", duration=0.5, controller="ccm").to_npz_dict()
    assert np.array_equal(a["x"], b["x"])


def test_lqr_is_the_riccati_solution_of_the_hover_linearization():
    from scipy.linalg import solve_continuous_are

    p = preset("paper")
    A, B, x_h, k_h = hover_linearization(p.physical)
    # an independent check of the Jacobians: central differences of the model
    eps = 1e-6
    d0 = torch.zeros(1, 12, dtype=torch.float64)
    col = (dynamics.xdot((x_h + eps * torch.eye(18)[4])[None], k_h[None], d0, p.physical) - dynamics.xdot((x_h - eps * torch.eye(18)[4])[None], k_h[None], d0, p.physical))[0] / (2 * eps)
    np.testing.assert_allclose(A[:, 4].numpy(), col.numpy(), atol=1e-6)
    K = LQRController(p).K.numpy()
    Q, R = controllers.lqr.bryson_weights(p.controller.f_b)
    S = solve_continuous_are(A.numpy(), B.numpy(), Q, R)
    np.testing.assert_allclose(K, np.linalg.solve(R, B.numpy().T @ S), rtol=1e-9)
    assert (np.linalg.eigvals(A.numpy() - B.numpy() @ K).real < 0).all()


@pytest.mark.parametrize("kind", ["lqr", "geometric"])
def test_baselines_hold_the_reference_and_are_bounded(kind):
    p = preset("paper")
    c = controllers.make_controller(kind, params=p)
    from sim_core.reference import feedforward, initial_reference

    x_ref = initial_reference("figure8", p.physical)[None]
    k = feedforward("figure8", torch.zeros(1, dtype=torch.float64), p.physical)
    # on the reference the command is k* exactly; far from it each component moves by <= f_b
    np.testing.assert_allclose(c(x_ref, x_ref, k, torch.tensor(0.0)).numpy(), k.numpy(), atol=1e-12)
    far = x_ref + torch.tensor([1.0, -1.0, 0.5] + [0.0] * 15, dtype=torch.float64)
    assert float((c(far, x_ref, k, torch.tensor(0.0)) - k).abs().max()) <= p.controller.f_b + 1e-12


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["lqr", "geometric"])
def test_baselines_fly_the_paper_figure8(kind):
    tr = sim_core.simulate("figure8", duration=10.0, controller=kind)
    e = np.linalg.norm(tr.to_npz_dict()["payload_error"], axis=-1)
    assert bool(tr.alive.all())
    assert e[-100:].max() < 0.05


def test_geometric_cites_its_source():
    doc = " ".join(controllers.geometric.__doc__.split())
    assert "T. Lee, K. Sreenath and V. Kumar" in doc and "CDC 2013" in doc


def test_bad_specs_get_one_line_errors():
    p = preset("paper")
    for spec_, msg in [("pid", "unknown controller"), ("lqr:x", "takes no argument"), ("ccm:", "nothing after"), ("", "non-empty")]:
        with pytest.raises(ValueError, match=msg):
            controllers.make_controller(spec_, params=p)
    with pytest.raises(FileNotFoundError):
        controllers.make_controller("ccm:no_such_checkpoint", params=p)
    with pytest.raises(ValueError, match="built in"):
        controllers.register("lqr", lambda *a: PD())


def test_scenario_switches_controller_mid_flight():
    sc = Scenario.model_validate(
        {"duration": 1.0, "controller": "lqr", "events": [{"at": 0.5, "action": "controller", "controller": "geometric"}]}
    )
    tr, log = run_scenario(sc)
    assert [e.what for e in log] == ["controller geometric"]
    d = tr.to_npz_dict()
    p = preset("paper")
    lqr, geo = LQRController(p), GeometricController(p)
    from sim_core.reference import feedforward

    k = feedforward("figure8", torch.as_tensor(d["t"]), p.physical)
    x, x_ref = torch.as_tensor(d["x"]), torch.as_tensor(d["x_ref"])
    i = log[0].step
    np.testing.assert_allclose(d["zeta_nn"][:i], lqr(x, x_ref, k, None).numpy()[:i], atol=1e-12)
    np.testing.assert_allclose(d["zeta_nn"][i:], geo(x, x_ref, k, None).numpy()[i:], atol=1e-12)
    with pytest.raises(ValueError, match="unknown controller"):
        Scenario.model_validate({"duration": 1.0, "controller": "nope"})
    with pytest.raises(ScenarioError):
        run_scenario(Scenario.model_validate({"duration": 1.0, "controller": "ccm:no_such_checkpoint"}))


def test_a_switch_to_ccm_flies_the_checkpoint_in_effect_not_the_folders_default():
    """``ccm`` means the N-CCM of the scenario's checkpoint, or of the last swap: not whatever
    the models folder's default is."""
    from sim_core.ccm.checkpoint import load_checkpoint
    from sim_core.scenario import build_loop, fly

    sc = Scenario.model_validate(
        {
            "duration": 0.3, "checkpoint": "acc2026_authors", "controller": "lqr",
            "events": [{"at": 0.1, "action": "controller", "controller": "ccm"}],
        }
    )
    loop, ctx = build_loop(sc)
    assert isinstance(loop.controller, LQRController)
    fly(loop, ctx, 30, sc.timeline(loop.params.dt))
    authors, _ = load_checkpoint(assets.checkpoint_path("acc2026_authors"))
    default, _ = load_checkpoint(assets.checkpoint_path(None))
    flown = dict(loop.model.named_parameters())
    same = [torch.equal(flown[k].double(), v.double()) for k, v in authors.named_parameters() if k.startswith("model_u")]
    assert same and all(same)
    assert not all(torch.equal(flown[k].double(), v.double()) for k, v in default.named_parameters() if k.startswith("model_u"))


def test_user_controller_flies_in_a_campaign_arm_and_only_ccm_gets_the_bound():
    controllers.register("test_pd", lambda params, arg, models_dir: PD())
    c = spec.parse(
        {
            "scenarios": 8,
            "duration": 1.0,
            "seed": 5,
            "noise": {"kind": "uniform", "scale": [0.3, 0.3]},
            "arms": [{"name": "ccm", "controller": "ccm"}, {"name": "pd", "controller": "test_pd"}, {"name": "lqr", "controller": "lqr"}],
        }
    )
    res = run_campaign(c)
    arms = res["summary"]["arms"]
    assert arms["ccm"]["inside_bound_fraction"] is not None
    assert arms["pd"]["inside_bound_fraction"] is None and arms["lqr"]["inside_bound_fraction"] is None
    assert res["summary"]["bound"]["pd"]["applies"] is False
    assert arms["pd"]["left_domain"] == 0
    rows = res["rows"]
    pd_rows, ccm_rows = rows["arm"] == "pd", rows["arm"] == "ccm"
    assert not np.allclose(rows["rms_error_m"][pd_rows], rows["rms_error_m"][ccm_rows])  # another law flew
    with pytest.raises(spec.CampaignError, match="has no checkpoint"):
        spec.parse({"scenarios": 1, "arms": [{"name": "a", "controller": "lqr", "checkpoint": "x"}]})
    with pytest.raises(spec.CampaignError, match="unknown controller"):
        spec.parse({"scenarios": 1, "arms": [{"name": "a", "controller": "nope"}]})


def test_simulate_cli_flies_a_baseline_and_refuses_bad_choices(tmp_path, capsys):
    import json

    from slungsim.cli import main

    out = tmp_path / "t.npz"
    assert main(["simulate", "--controller", "lqr", "--duration", "0.3", "--quiet", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["diverged"] == 0
    z = np.load(out)
    assert json.loads(str(z["meta"]))["flown_controller"] == "lqr" and "ccm_max_eig" not in z.files  # no certificate applies
    for argv, msg in [
        (["--controller", "pid"], "unknown controller"),
        (["--controller", "lqr", "--checkpoint", "acc2026_authors"], "has no checkpoint"),
        (["--controller", "ccm:acc2026_authors", "--checkpoint", "acc2026_authors"], "give it once"),
    ]:
        assert main(["simulate", *argv, "--duration", "0.1", "--quiet", "--out", str(out)]) == 2
        assert msg in capsys.readouterr().err


@pytest.mark.slow  # two compiled steps, a minute or more each
def test_a_compiled_loop_flies_each_controller_it_switches_to():
    """The compiled step keeps tensor guards only, so a switch must not fly the previous
    controller's graph: ccm -> lqr -> ccm, compiled, as its eager twin flies it."""
    from sim_core.closed_loop import ClosedLoop

    p = preset("paper")
    p = p.model_copy(update={"controller": p.controller.model_copy(update={"network_dtype": "float64"})})
    lqr = LQRController(p)
    model = sim_core.ccm.load()
    loops = [ClosedLoop(p, model, trajectory="figure8", seed=3, compile=c) for c in (False, True)]
    for i in range(40):
        if i in (10, 25):
            for cl in loops:
                cl.set_controller(lqr if i == 10 else model)
        re, rc = (cl.step() for cl in loops)
        torch.testing.assert_close(rc.zeta_nn, re.zeta_nn, rtol=0, atol=1e-9)
        if 10 <= i < 25:
            ref = lqr(re.x, re.x_ref, loops[0].reference.stage_feedforward(i)[0], None)
            torch.testing.assert_close(re.zeta_nn, ref, rtol=0, atol=1e-12)


def test_user_controller_flies_as_a_twin_forked_from_the_n_ccm():
    from sim_core.ccm.checkpoint import load_checkpoint
    from sim_core.closed_loop import ClosedLoop
    from sim_core.reference import feedforward
    from sim_core.twin import Lockstep, fork

    from server.checkpoints import DEFAULT_NAME, MODELS_DIR

    p = preset("paper")
    main = ClosedLoop(p, load_checkpoint(MODELS_DIR / DEFAULT_NAME)[0], trajectory="figure8")
    for _ in range(50):
        main.step()
    pd = PD()
    pair = Lockstep(main, fork(main, controller=pd))
    assert pair.twin.state.t == main.state.t and torch.equal(pair.twin.state.x, main.state.x)
    recs = [pair.step() for _ in range(200)]
    assert bool(pair.twin.state.alive.all()) and bool(main.state.alive.all())
    for rm, rt in recs[::25]:
        k = feedforward("figure8", torch.tensor([rt.t]), p.physical)
        # the twin's command at its own states is the PD's, the main run's is the N-CCM's (k* from
        # the closed form here, from the loop's reference stream there: 5e-10 N apart)
        torch.testing.assert_close(rt.zeta_nn, pd(rt.x, rt.x_ref, k, None), rtol=0, atol=1e-8)
        assert not torch.allclose(rm.zeta_nn, pd(rm.x, rm.x_ref, k, None), atol=1e-3)


def test_a_twin_flies_its_main_compiled_step_and_a_baseline_gets_its_own():
    """No step is flown here, so nothing compiles: which compiled step each loop would call."""
    from sim_core import twin
    from sim_core.closed_loop import ClosedLoop

    p = preset("paper")
    model = sim_core.ccm.load()
    main = ClosedLoop(p, model, trajectory="figure8", compile=True)
    t = twin.fork(main)
    assert t._core is main._core  # the N-CCM twin forks without a build
    t.set_controller(LQRController(p))
    assert t._core is not main._core
    t.set_model(model)
    assert t._core is main._core
    main.set_controller(LQRController(p))
    assert main._core is not t._core
    assert twin.fork(main)._core is main._core  # an LQR twin of an LQR run: one step for the kind
