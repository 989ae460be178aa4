"""sim_core.envs: Gymnasium's checker, the zero residual against ``slungsim simulate`` bit for bit,
the vectorized form (one batched loop, same-step autoreset, campaign streams) and the example."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch

import sim_core.envs as envs_mod
from sim_core.campaign import spec
from sim_core.params import PAPER_DELTA_C

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]

# the paper's figure-8 as `slungsim simulate --no-noise` flies it: no initial error, delta_c exactly
PAPER_NO_NOISE = {
    "initial_error": {"scale": 0.0},
    "constant": {"payload": {"center": list(PAPER_DELTA_C[:3])}, "drones": {"center": list(PAPER_DELTA_C[3:6])}},
    "noise": {"kind": "none"},
}


def test_check_env_passes():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(envs_mod.ENV_ID, base="lqr", duration=0.3)
    check_env(env.unwrapped, skip_render_check=True)


def test_zero_residual_on_ccm_flies_the_simulate_trajectory_bit_for_bit(tmp_path):
    assert PAPER_DELTA_C[3:6] == PAPER_DELTA_C[6:9] == PAPER_DELTA_C[9:12]  # one centre for the drones
    out = tmp_path / "traces.npz"
    cmd = [sys.executable, "-m", "slungsim", "simulate", "--duration", "2", "--no-noise", "--no-certificate", "--quiet", "--out", str(out)]
    subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True)
    x_cli = np.load(out)["x"]
    env = envs_mod.SlungPayloadEnv(base="ccm", campaign=PAPER_NO_NOISE, duration=2.0)
    obs, _ = env.reset(seed=0)
    xs = []
    for _ in range(len(x_cli)):
        xs.append(env.vec.loop.state.x[0].numpy().copy())
        obs, r, term, trunc, _ = env.step(np.zeros(9, dtype=np.float32))
        assert not term
    assert trunc
    assert np.array_equal(np.stack(xs), x_cli)
    # and a residual is felt: the same flight with a push leaves the CLI's trajectory
    env.reset(seed=0)
    env.step(np.full(9, 0.5, dtype=np.float32))
    env.step(np.zeros(9, dtype=np.float32))
    assert not np.array_equal(env.vec.loop.state.x[0].numpy(), x_cli[2])


def test_vector_env_is_one_batched_loop_with_same_step_autoreset():
    venv = gymnasium.make_vec(envs_mod.ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", base="lqr", duration=0.05)
    inner = venv.unwrapped if hasattr(venv, "unwrapped") else venv
    assert isinstance(inner, envs_mod.SlungPayloadVectorEnv) and inner.loop.batch == 4
    obs, info = venv.reset(seed=7)
    assert obs.shape == (4, 36) and list(info["scenario"]) == [0, 1, 2, 3]
    # the first observation is the error the campaign draws for scenarios 0..3 with seed 7
    c = inner.campaign
    np.testing.assert_allclose(obs[:, :18], spec.draws(c, range(4))["e0"], atol=1e-6)
    zero = np.zeros((4, 9), dtype=np.float32)
    for k in range(5):
        obs, r, term, trunc, infos = venv.step(zero)
    assert trunc.all() and not term.any()
    assert infos["_final_obs"].all() and list(infos["final_info"]["scenario"]) == [0, 1, 2, 3]
    # the restarted rows start their next scenarios at x*(t) plus those scenarios' errors
    np.testing.assert_allclose(obs[:, :18], spec.draws(c, range(4, 8))["e0"], atol=1e-6)
    assert (r < 0).all()


def test_leaving_the_domain_terminates_with_the_penalty():
    env = envs_mod.SlungPayloadEnv(base=None, duration=5.0, max_residual=50.0)
    env.reset(seed=1)
    push = np.array([1, -1, 1, 1, 1, -1, -1, 1, 1], dtype=np.float32)
    for _ in range(500):
        _, r, term, trunc, _ = env.step(push)
        if term or trunc:
            break
    assert term and r <= -envs_mod.TERMINAL_PENALTY


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="num_envs"):
        envs_mod.SlungPayloadVectorEnv(0)
    with pytest.raises(ValueError, match="max_residual"):
        envs_mod.SlungPayloadVectorEnv(1, max_residual=-1)
    with pytest.raises(ValueError, match="unknown controller"):
        envs_mod.SlungPayloadVectorEnv(1, base="nope")


@pytest.mark.slow
def test_residual_rl_example_trains_tiny(tmp_path):
    if importlib.util.find_spec("stable_baselines3") is None:
        pytest.skip("stable-baselines3 is not installed (pip install -e '.[rl]')")
    cmd = [sys.executable, str(ROOT / "examples" / "residual_rl.py"), "--steps", "256", "--envs", "4", "--duration", "0.5", "--out", str(tmp_path)]
    res = subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True, text=True)
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["timesteps"] >= 256 and np.isfinite(summary["mean_reward_after"])
    assert (tmp_path / "residual_ppo.zip").is_file()
