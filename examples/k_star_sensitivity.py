"""Where a checkpoint violates the contraction condition on the training distribution, by k*.

    python examples/k_star_sensitivity.py                       # shipped default, 32,768 samples
    python examples/k_star_sensitivity.py --checkpoint X.pt --samples 4096

Neither network sees the feed-forward k*: the gains and the metric are functions of (x, x*), and
the condition's matrix is affine in k*. So at every (x, x*) the condition must hold across the
k* box, which the training distribution draws independently of x*. This prints, on the samples
``slungsim certify`` checks first (the ``certify`` stream, same seed): the share violating at
lambda by fifths of |k* - hover| and of the cable velocities' size, and p1 with every k* moved
towards hover by a factor.
"""

import argparse

import torch

import sim_core
from sim_core.ccm.certify import evaluate
from sim_core.ccm.data import Samples, generator, hover_feedforward, sample_training
from sim_core.state import CABLE_VEL

torch.set_num_threads(2)

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--checkpoint", default=None, help="checkpoint (default: models/ccm_default.pt)")
ap.add_argument("--samples", type=int, default=32768, help="samples (default 32768, as certify)")
ap.add_argument("--lambda", dest="lam", type=float, default=0.5, help="contraction rate (default 0.5)")
ap.add_argument("--seed", type=int, default=0, help="certify stream seed (default 0)")
args = ap.parse_args()
if not 16 <= args.samples <= 1_048_576:
    ap.error("--samples must be in [16, 1048576]")

p = sim_core.PhysicalParams()
model = sim_core.ccm.load(args.checkpoint)
x, x_ref, u_ref = sample_training(args.samples, generator("certify", args.seed), p)
hover = hover_feedforward(p)


def figures(u: torch.Tensor) -> dict:
    """``certify``'s figures (float64) on the samples with k* = u."""
    return evaluate(model, Samples.build(x, x_ref, u, p, fast=True), lam=args.lam)


own = figures(u_ref)
violated = ~(own["max_eig"] < 0)  # certify's verdict: NaN counts as a violation
print(f"{args.samples} samples, lambda {args.lam}: p1 {own['p1']:.4f} (k = {own['k']})")
for name, v in (("|k* - hover| [N]", (u_ref - hover).norm(dim=-1)), ("|cable velocities| [1/s]", x[:, CABLE_VEL].norm(dim=-1))):
    edges = torch.quantile(v, torch.linspace(0, 1, 6, dtype=v.dtype))
    fifth = torch.bucketize(v, edges[1:-1])
    cells = [f"{edges[i]:.2f}-{edges[i + 1]:.2f}: {100 * violated[fifth == i].double().mean().item():.2f} %" for i in range(5)]
    print(f"violating, by fifths of {name}: " + " | ".join(cells))
for scale in (0.8, 0.5, 0.0):
    print(f"p1 with k* - hover scaled by {scale}: {figures(hover + scale * (u_ref - hover))['p1']:.4f}")
