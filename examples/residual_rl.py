"""Train a small residual policy on top of the hover LQR with PPO (stable-baselines3).

    pip install -e '.[rl]'
    python examples/residual_rl.py                       # 8 environments, 4,096 steps
    python examples/residual_rl.py --steps 20000 --base ccm

The environments are ``slungsim/SlungPayload-v0`` in its vectorized form: one batched
ClosedLoop of ``--envs`` rows (``sim_core.envs``), seen by stable-baselines3 through the small
``VecEnv`` adapter below. The policy's action is a bounded residual force (9,) added to the base
controller's command; the reward is the payload error and the residual's effort. The mean reward
per step of the deterministic policy is printed before and after training, on the same seeded
scenarios, with the saved policy's path, as one JSON line.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

from sim_core.envs import SlungPayloadVectorEnv

torch.set_num_threads(1)


class BatchedVecEnv(VecEnv):
    """stable-baselines3's VecEnv view of one ``SlungPayloadVectorEnv``."""

    def __init__(self, env: SlungPayloadVectorEnv, seed: int = 0) -> None:
        self.env, self._seed, self._actions = env, seed, None
        super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)

    def reset(self):
        obs, _ = self.env.reset(seed=self._seed)
        return obs

    def step_async(self, actions) -> None:
        self._actions = actions

    def step_wait(self):
        obs, reward, term, trunc, infos = self.env.step(self._actions)
        out = [{} for _ in range(self.num_envs)]
        for b in np.nonzero(term | trunc)[0]:
            out[b] = {"terminal_observation": infos["final_obs"][b], "TimeLimit.truncated": bool(trunc[b] and not term[b])}
        return obs, reward.astype(np.float32), term | trunc, out

    def close(self) -> None:
        pass

    def get_attr(self, name, indices=None):
        return [getattr(self.env, name)] * len(self._indices(indices))

    def set_attr(self, name, value, indices=None) -> None:
        setattr(self.env, name, value)

    def env_method(self, name, *args, indices=None, **kwargs):
        return [getattr(self.env, name)(*args, **kwargs)] * len(self._indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * len(self._indices(indices))

    def _indices(self, indices):
        return range(self.num_envs) if indices is None else ([indices] if isinstance(indices, int) else indices)


def mean_reward(model: PPO, env: SlungPayloadVectorEnv, steps: int, seed: int) -> float:
    """Mean reward per step of the deterministic policy over ``steps`` steps of every row."""
    obs, _ = env.reset(seed=seed)
    total = 0.0
    for _ in range(steps):
        action, _ = model.predict(obs, deterministic=True)
        obs, r, _, _, _ = env.step(action)
        total += float(r.mean())
    return total / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4096, help="PPO timesteps, all environments together (default 4096)")
    ap.add_argument("--envs", type=int, default=8, help="environments in the batched loop (default 8)")
    ap.add_argument("--base", default="lqr", help="base controller: ccm, lqr, geometric or none (default lqr)")
    ap.add_argument("--duration", type=float, default=5.0, help="episode length [s] (default 5)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/residual_rl", help="folder for the trained policy")
    args = ap.parse_args()

    base = None if args.base == "none" else args.base
    env = SlungPayloadVectorEnv(args.envs, base=base, duration=args.duration, max_residual=0.5)
    n_steps = max(16, min(256, args.steps // args.envs))
    model = PPO("MlpPolicy", BatchedVecEnv(env, args.seed), n_steps=n_steps, batch_size=min(64, n_steps * args.envs), seed=args.seed, verbose=0, device="cpu")
    eval_env = SlungPayloadVectorEnv(args.envs, base=base, duration=args.duration, max_residual=0.5)
    eval_steps = int(round(args.duration / env.params.dt))
    before = mean_reward(model, eval_env, eval_steps, seed=10_000 + args.seed)
    model.learn(total_timesteps=args.steps)
    after = mean_reward(model, eval_env, eval_steps, seed=10_000 + args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / "residual_ppo")
    print(json.dumps({"timesteps": int(model.num_timesteps), "base": args.base, "mean_reward_before": before, "mean_reward_after": after, "policy": str(out / "residual_ppo.zip")}))


if __name__ == "__main__":
    main()
