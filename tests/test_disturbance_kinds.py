"""The set of per-kind disturbances draws exactly what the single sampler it replaced drew: the
same numbers, bit for bit, for constant, noise, pushes with durations and ramps, and wind."""

from __future__ import annotations

import torch

from sim_core.disturbance import (
    _TARGET_ROWS,
    DisturbanceSet,
    ForceDisturbance,
    NoiseDisturbance,
    WindDisturbance,
    drag_forces,
    noise_sample,
)
from sim_core.params import NoiseParams, PhysicalParams, preset
from sim_core.reference import ReferenceStream
from sim_core.state import N_DIST


def _legacy_sample(ds: DisturbanceSet, t: float, x: torch.Tensor) -> torch.Tensor:
    """The former ``DisturbanceSet.sample``: one isinstance chain, winds summed, drag at the end."""
    B = x.shape[0]
    n = ds.base.noise
    if n.kind != "none" and (n.off_at is None or t < n.off_at):
        delta = noise_sample(n, (B, N_DIST), ds.gen, x.dtype).add_(ds._constant)
    else:
        delta = ds._constant.to(x.dtype).expand(B, N_DIST).clone()
    wind = None
    for d in ds.items.values():
        s = d.envelope(t)
        if s == 0.0:
            continue
        if isinstance(d, ForceDisturbance):
            f = s * torch.tensor(d.force, dtype=x.dtype)
            for row in _TARGET_ROWS[d.target]:
                delta[:, 3 * row : 3 * row + 3] += f
        elif isinstance(d, WindDisturbance):
            w = s * torch.tensor(d.wind_velocity, dtype=x.dtype)
            wind = w if wind is None else wind + w
        elif d.noise.off_at is None or t < d.noise.off_at:
            delta += s * noise_sample(d.noise, (B, N_DIST), ds.gen, x.dtype)
    if wind is None:
        return delta
    return delta + drag_forces(x, wind, ds.physical, ds.drag)


ITEMS = [
    ForceDisturbance(force=(1.0, 2.0, -1.0), target="drone2", start_t=0.2, duration_s=0.5, ramp_s=0.1),
    ForceDisturbance(force=(-3.0, 0.5, 0.25), target="all", start_t=0.05, ramp_s=0.3),
    WindDisturbance(wind_velocity=(3.0, -1.0, 0.5), start_t=0.1, ramp_s=0.3),
    NoiseDisturbance(noise=NoiseParams(kind="gaussian", scale=0.5, off_at=0.8), start_t=0.3),
    WindDisturbance(wind_velocity=(-1.0, 2.0, 0.0), start_t=0.4, duration_s=0.3),
    NoiseDisturbance(noise=NoiseParams(kind="uniform", scale=0.2), start_t=0.0, duration_s=0.6, ramp_s=0.2),
]


def test_kinds_sum_to_what_the_single_sampler_drew():
    p = preset("paper")
    x0 = ReferenceStream("figure8", p.physical, p.dt).at(0)[0]
    gen = torch.Generator().manual_seed(0)
    for name in ("paper", "acc2026-code"):
        p = preset(name)
        new = DisturbanceSet(p.disturbance, PhysicalParams(), p.drag, seed=9)
        old = DisturbanceSet(p.disturbance, PhysicalParams(), p.drag, seed=9)
        for d in ITEMS:
            new.add(d), old.add(d)
        for k in range(100):
            t = k * 0.01
            # moving states, so the drag sees each body's own velocity
            x = x0 + 0.05 * torch.randn(4, 18, generator=gen, dtype=torch.float64)
            a, _ = new.sample(t, x)
            b = _legacy_sample(old, t, x)
            assert torch.equal(a, b), (name, t, float((a - b).abs().max()))
            new.prune(t + 0.01), old.prune(t + 0.01)
        assert torch.equal(new.gen.get_state(), old.gen.get_state())
