"""64 random initial tracking errors flown in one batch, on the figure-8.

    python examples/random_initial_errors.py              # 63 s
    python examples/random_initial_errors.py --duration 5

The errors are drawn uniformly in the box the paper uses: +-0.5 m on the payload position,
+-0.1 m on the cable projections, +-0.2 m/s on the payload velocity, +-0.05 m/s on the cable
velocities. All 64 scenarios are one batched ClosedLoop: one tensor of shape (64, 18).
"""

import argparse

import numpy as np
import torch

import sim_core

# A batch of 64 is a few hundred small tensor ops a step: more intra-op threads only add
# synchronisation (and stall each other when the cores are busy).
torch.set_num_threads(1)
from sim_core.reference import initial_reference
from sim_core.state import CABLE_PROJ, CABLE_VEL, N_STATE, PAYLOAD_POS, PAYLOAD_VEL

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--duration", type=float, default=63.0, help="seconds (default 63)")
ap.add_argument("--batch", type=int, default=64, help="scenarios (default 64)")
ap.add_argument("--seed", type=int, default=0)
args = ap.parse_args()

params = sim_core.preset("paper")
box = torch.zeros(N_STATE, dtype=torch.float64)
box[PAYLOAD_POS], box[CABLE_PROJ], box[PAYLOAD_VEL], box[CABLE_VEL] = 0.5, 0.1, 0.2, 0.05
gen = torch.Generator().manual_seed(args.seed)
errors = (2 * torch.rand(args.batch, N_STATE, generator=gen, dtype=torch.float64) - 1) * box
x0 = initial_reference("figure8", params.physical) + errors  # (B, 18)

traces = sim_core.simulate("figure8", duration=args.duration, params=params, x0=x0, progress=True)
err = np.linalg.norm(traces.to_npz_dict()["payload_error"], axis=-1)  # (B, N)
print(f"initial payload error: mean {err[:, 0].mean() * 100:.1f} cm, max {err[:, 0].max() * 100:.1f} cm")
print(f"final payload error:   mean {err[:, -1].mean() * 1000:.2f} mm, worst {err[:, -1].max() * 1000:.2f} mm")
print(f"scenarios that left the model's domain: {int((~traces.alive).sum())} of {args.batch}")
