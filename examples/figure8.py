"""The paper's figure-8 experiment from Python: UDE on and off, one figure.

    python examples/figure8.py                 # 63 s, writes figure8.png
    python examples/figure8.py --duration 10 --out out/f8.png

The paper preset: f_b = 3, a = 0.3, the constant disturbance delta_c plus 0.3 U(0,1) noise
switched off at 31.5 s, attitude loop on, the shipped default checkpoint.
"""

import argparse
from pathlib import Path

import numpy as np
import torch

import sim_core
from sim_core.plots import plot_runs

# One scenario is a few hundred tiny tensor ops a step: a second intra-op thread only adds
# synchronisation.
torch.set_num_threads(1)

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--duration", type=float, default=63.0, help="seconds (default 63)")
ap.add_argument("--out", default="figure8.png", help="figure to write")
args = ap.parse_args()

model = sim_core.ccm.load()  # models/ccm_default.pt
runs = {}
for ude in (True, False):
    traces = sim_core.simulate("figure8", duration=args.duration, params="paper", checkpoint=model, ude=ude)
    tr = traces.to_npz_dict()  # numpy arrays: t (N,), x (N, 18), payload_error (N, 3), ...
    err = np.linalg.norm(tr["payload_error"], axis=-1)
    label = f"UDE {'on' if ude else 'off'}"
    print(f"{label}: final payload error {err[-1] * 100:.2f} cm, max {err.max() * 100:.2f} cm")
    runs[label] = tr

Path(args.out).parent.mkdir(parents=True, exist_ok=True)
plot_runs(runs, args.out, title=f"paper preset, figure-8, {args.duration:g} s")
print(f"wrote {args.out}")
