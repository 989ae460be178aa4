"""sim_core.twin: a fork copies the whole run, the lockstep shares pushes, winds and noise."""

from __future__ import annotations

import pytest
import torch

from sim_core.ccm.checkpoint import load_checkpoint
from sim_core.closed_loop import ClosedLoop
from sim_core.disturbance import ForceDisturbance, NoiseDisturbance, WindDisturbance
from sim_core.params import NoiseParams
from sim_core.params import preset as make_preset
from sim_core.twin import Lockstep, divergence, fork

from server.checkpoints import DEFAULT_NAME, FALLBACK_NAME, MODELS_DIR


@pytest.fixture(scope="module")
def models():
    return load_checkpoint(MODELS_DIR / FALLBACK_NAME)[0], load_checkpoint(MODELS_DIR / DEFAULT_NAME)[0]


def _flying(model, steps: int = 30) -> ClosedLoop:
    loop = ClosedLoop(make_preset("paper"), model, trajectory="figure8", seed=3)
    for _ in range(steps):
        loop.step()
    return loop


def test_unchanged_fork_is_bitwise_equal_under_pushes_wind_and_noise(models):
    main = _flying(models[0])
    main.disturbances.add(WindDisturbance(wind_velocity=(4.0, -2.0, 0.0), start_t=0.0, duration_s=1.0, ramp_s=0.3))
    twin = fork(main, ude_enabled=main.ude_enabled)
    pair = Lockstep(main, twin)
    assert divergence(main, twin) == 0.0
    for k in range(150):
        rm, rt = pair.step()
        if k == 20:
            main.disturbances.add(ForceDisturbance(target="drone1", force=(1.0, 0.0, 0.5), start_t=main.state.t, duration_s=0.3))
        if k == 40:  # an extra noise source draws from both generators
            main.disturbances.add(NoiseDisturbance(noise=NoiseParams(kind="gaussian", scale=0.2), start_t=main.state.t))
        assert torch.equal(rm.delta, rt.delta)
    assert divergence(main, twin) == 0.0 and main.state.t == twin.state.t
    assert not main.disturbances.items.keys() - twin.disturbances.items.keys()


def test_wind_drag_uses_each_bodys_own_velocity(models):
    main = _flying(models[0])
    twin = fork(main, controller=models[1])
    pair = Lockstep(main, twin)
    for _ in range(30):
        pair.step()
    main.disturbances.add(WindDisturbance(wind_velocity=(5.0, 0.0, 0.0), start_t=main.state.t))
    rm, rt = pair.step()
    assert divergence(main, twin) > 0
    assert not torch.equal(rm.delta, rt.delta), "the twin's drag came from the main run's velocities"


def test_variants_change_what_they_say(models):
    main = _flying(models[0])
    x0 = main.state.x.clone()
    off = fork(main, ude_enabled=False)
    assert off.ude_enabled is False and main.ude_enabled is True
    no_att = fork(main, attitude=False)
    assert no_att.params.attitude.enabled is False and main.params.attitude.enabled is True
    other = fork(main, controller=models[1])
    w = next(other.model.parameters())
    assert not torch.equal(w, next(main.model.parameters()))
    for twin in (off, no_att, other):
        assert torch.equal(twin.state.x, x0) and twin.state.i == main.state.i
        Lockstep(main, twin)  # all at main's step
    for _ in range(60):
        for twin in (off, no_att, other):
            twin.step()
        main.step()
    assert min(divergence(main, t) for t in (off, no_att, other)) > 0


def test_lockstep_refuses_a_loop_not_forked_from_main(models):
    main = _flying(models[0])
    stranger = _flying(models[0])
    with pytest.raises(ValueError, match="share"):
        Lockstep(main, stranger)
    late = fork(main)
    main.step()
    with pytest.raises(ValueError, match="step"):
        Lockstep(main, late)
