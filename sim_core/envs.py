"""A Gymnasium interface for residual control of the slung payload; importing this module
registers ``slungsim/SlungPayload-v0``.

    >>> import gymnasium, sim_core.envs
    >>> env = gymnasium.make("slungsim/SlungPayload-v0", base="lqr", duration=10.0)
    >>> envs = gymnasium.make_vec("slungsim/SlungPayload-v0", num_envs=1024, vectorization_mode="vector_entry_point")

- observation (36,) float32: the error state x - x* (18) and the reference x* (18);
- action (9,) in [-1, 1]: a residual force ``max_residual * action`` [N] added to the base
  controller's command (``base``: ``ccm``, ``lqr``, ``geometric``, a registered name, or None for
  the feed-forward k* alone); the UDE's compensation and the attitude loop act on the sum;
- reward per step: -(|x_p - x_p*| / ERROR_SCALE)^2 - effort_weight |action|^2 / 9, and
  -TERMINAL_PENALTY on the step that leaves the model's domain;
- ``terminated`` when the flight leaves the model's domain (a cable reaches its drone's level, or
  the state is not finite); ``truncated`` after ``duration`` seconds.

Scenarios come from a campaign document (``sim_core.campaign.spec``; ``campaign=`` a dict or a
``Campaign``, default ``DEFAULT_CAMPAIGN``): ``reset(seed=s)`` flies scenarios 0, 1, ... of the
campaign with seed s, each with the initial error, disturbance, noise and turbulence streams a
campaign gives that scenario (``sim_core.campaign.streams``).

The vectorized form is one batched ``ClosedLoop`` of ``num_envs`` rows on one reference clock.
It resets finished rows in the same step (``AutoresetMode.SAME_STEP``; the finished episode's
last observation is in ``infos["final_obs"]``): a restarted row begins at the reference's
current time, x*(t) plus its scenario's initial error, with level drones and a fresh UDE.
"""

from __future__ import annotations

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from sim_core import ude
from sim_core.campaign.spec import MAX_SCENARIOS, Arm, Campaign, draws, parse
from sim_core.state import N_INPUT, N_STATE, PAYLOAD_POS

ENV_ID = "slungsim/SlungPayload-v0"
ERROR_SCALE = 0.1  # m: a payload error of 10 cm costs 1 per step
TERMINAL_PENALTY = 100.0
# the paper's figure-8 disturbances (delta_c +- 0.2 N, uniform noise, s in [0.2, 0.4] N) and the
# initial-error box of campaigns/figure8_ude.yaml
DEFAULT_CAMPAIGN = {
    "trajectory": "figure8",
    "preset": "paper",
    "constant": {"payload": {"center": [0.3, -0.2, 0.5], "half_width": 0.2}, "drones": {"center": [0.3, 0.3, 0.3], "half_width": 0.2}},
    "noise": {"kind": "uniform", "scale": [0.2, 0.4]},
}


class Residual:
    """base(x, x*, k*, t) + u: the base controller's command plus the residual u (B, 9) the
    environment sets before each step (k* + u without a base)."""

    certified = False

    def __init__(self, base, batch: int) -> None:
        self.base = base
        self.u = torch.zeros(batch, N_INPUT, dtype=torch.float64)

    def __call__(self, x, x_ref, k_ref, t, error=None):
        cmd = k_ref.expand(x.shape[0], -1) if self.base is None else self.base(x, x_ref, k_ref, t, error)
        return cmd + self.u


class SlungPayloadVectorEnv(VectorEnv):
    """``num_envs`` residual-control flights as one batched closed loop; see the module's docstring.

    base: the controller the residual is added to (a spec of ``sim_core.controllers``, or None).
    campaign: the scenarios' spread (a campaign document as a dict, or a ``Campaign``); its
    ``duration`` is replaced by ``duration``, its arms by one with ``ude``.
    max_residual: the residual's bound per component [N]; effort_weight: the action's cost.
    compile: fly ``torch.compile``'s step (``ClosedLoop(compile=True)``).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        base: str | None = "ccm",
        campaign: dict | Campaign | None = None,
        duration: float = 10.0,
        ude: bool = True,
        max_residual: float = 1.0,
        effort_weight: float = 0.1,
        models_dir: str | None = None,
        compile: bool = False,
    ) -> None:
        from sim_core.campaign import engine
        from sim_core.campaign.streams import ScenarioDisturbances
        from sim_core.controllers import make_controller

        if not 1 <= int(num_envs) <= 65536:
            raise ValueError(f"num_envs: {num_envs} is outside [1, 65536]")
        if not 0 < max_residual <= 50:
            raise ValueError(f"max_residual: {max_residual} N is outside (0, 50]")
        if not 0 <= effort_weight <= 1e3:
            raise ValueError(f"effort_weight: {effort_weight} is outside [0, 1000]")
        doc = campaign.model_dump(mode="json") if isinstance(campaign, Campaign) else dict(campaign or DEFAULT_CAMPAIGN)
        doc.update(duration=duration, scenarios=MAX_SCENARIOS, arms=[Arm(name="env", ude=ude).model_dump()])
        self.campaign = c = parse(doc, models_dir=models_dir, source="campaign")
        if c.plant.active:
            raise ValueError("campaign.plant: a plant spread is not supported by the environment")
        self.num_envs = B = int(num_envs)
        self.params = p = engine.arm_params(c, 0)
        self.max_residual, self.effort_weight = float(max_residual), float(effort_weight)
        self.steps = int(round(duration / p.dt))
        self._streams = ScenarioDisturbances
        base_ctrl = None if base is None else make_controller(base, params=p, models_dir=models_dir)
        self.controller = Residual(base_ctrl, B)
        self.loop = engine._loop_class()(p, self.controller, trajectory=c.trajectory, batch=B, compile=compile)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (2 * N_STATE,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (N_INPUT,), np.float32)
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, B)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, B)
        self._seed = 0
        self._next = 0
        self._t0 = np.zeros(B, dtype=np.int64)  # each row's episode start step

    # ----- scenarios -----

    def _take(self, n: int) -> np.ndarray:
        idx = np.arange(self._next, self._next + n)
        self._next += n
        return idx

    def _obs(self) -> np.ndarray:
        s = self.loop.state
        x_ref = self.loop.reference.at(s.i)[0].expand_as(s.x)
        return torch.cat([s.x - x_ref, x_ref], -1).numpy().astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start every row on the next scenarios of the campaign: with ``seed``, the campaign's
        seed becomes it and the scenarios count from 0 again."""
        if seed is not None:
            if not 0 <= int(seed) <= 2**63 - 1:
                raise ValueError(f"seed: {seed} is outside [0, 2^63 - 1]")
            self._seed, self._next = int(seed), 0
            self.campaign = self.campaign.model_copy(update={"seed": self._seed})
        from sim_core.reference import initial_reference

        c, p = self.campaign, self.params
        idx = self._take(self.num_envs)
        d = draws(c, idx)
        x0 = initial_reference(c.trajectory, p.physical).unsqueeze(0) + torch.as_tensor(d["e0"])
        self.loop.reset(trajectory=c.trajectory, seed=0, x0=x0)
        self.loop.disturbances = self._streams(c, idx, d, self.loop.plant, p.plant_drag(), p.dt)
        self.controller.u.zero_()
        self._t0[:] = 0
        self._index = idx
        return self._obs(), {"scenario": idx.copy()}

    def _restart(self, rows: np.ndarray) -> None:
        """Rows ``rows`` begin their next scenarios at the loop's current time."""
        s, p = self.loop.state, self.params
        idx = self._take(len(rows))
        d = draws(self.campaign, idx)
        x_ref = self.loop.reference.at(s.i)[0]
        r = torch.as_tensor(rows)
        x0 = x_ref.unsqueeze(0) + torch.as_tensor(d["e0"])
        s.x = s.x.clone()
        s.x[r] = x0
        s.q, s.w, s.R_hist = s.q.clone(), s.w.clone(), s.R_hist.clone()
        s.q[r] = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
        s.w[r] = 0.0
        s.R_hist[r] = 0.0
        est = s.est
        integ = est.integral.clone()
        if p.ude.zero_initial_momentum:  # as a loop's first update: delta_hat_T starts at 0
            integ[r] = ude.momentum(x0, p.physical)
        else:
            integ[r] = 0.0
        dh, dT = est.delta_hat.clone(), est.delta_T_hat.clone()
        dh[r], dT[r] = 0.0, 0.0
        s.est = ude.UDEState(dh, integ, dT)
        s.alive = s.alive.clone()
        s.alive[r] = True
        for b in rows.tolist():
            s.reason[b] = None
        self.loop.disturbances.restart(rows.tolist(), idx.tolist(), d)
        self._t0[rows] = s.i
        self._index[rows] = idx

    # ----- one step -----

    def _advance(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(observation, reward, terminated, truncated) of one step of every row, no reset."""
        a = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.num_envs, N_INPUT), -1.0, 1.0)
        if not np.isfinite(a).all():
            raise ValueError("actions must be finite")
        self.controller.u.copy_(torch.from_numpy(a * self.max_residual))
        was = self.loop.state.alive.numpy().copy()
        self.loop.step()
        s = self.loop.state
        alive = s.alive.numpy()
        x_ref = self.loop.reference.at(s.i)[0]
        e = (s.x[:, PAYLOAD_POS] - x_ref[PAYLOAD_POS]).norm(dim=-1).numpy()
        reward = -((e / ERROR_SCALE) ** 2) - self.effort_weight * (a * a).sum(-1) / N_INPUT
        terminated = was & ~alive
        reward = np.where(terminated, reward - TERMINAL_PENALTY, reward)
        reward = np.where(np.isfinite(reward), reward, -TERMINAL_PENALTY)
        truncated = ~terminated & (s.i - self._t0 >= self.steps)
        return self._obs(), reward.astype(np.float64), terminated, truncated

    def step(self, actions):
        obs, reward, terminated, truncated = self._advance(actions)
        infos: dict = {}
        done = terminated | truncated
        if done.any():
            rows = np.nonzero(done)[0]
            infos["final_obs"] = np.where(done[:, None], obs, 0.0).astype(np.float32)
            infos["_final_obs"] = done.copy()
            infos["final_info"] = {"scenario": self._index.copy(), "_scenario": done.copy()}
            self._restart(rows)
            obs = self._obs()
        return obs, reward, terminated, truncated, infos


class SlungPayloadEnv(gymnasium.Env):
    """One residual-control flight (``SlungPayloadVectorEnv`` of one row, without its autoreset);
    the keywords are the vector form's."""

    metadata = {"render_modes": []}

    def __init__(self, **kwargs) -> None:
        self.vec = SlungPayloadVectorEnv(1, **kwargs)
        self.observation_space = self.vec.single_observation_space
        self.action_space = self.vec.single_action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.vec.reset(seed=seed, options=options)
        return obs[0], {"scenario": int(info["scenario"][0])}

    def step(self, action):
        obs, reward, terminated, truncated = self.vec._advance(np.asarray(action)[None])
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), {}


gymnasium.register(
    id=ENV_ID,
    entry_point="sim_core.envs:SlungPayloadEnv",
    vector_entry_point="sim_core.envs:SlungPayloadVectorEnv",
)
