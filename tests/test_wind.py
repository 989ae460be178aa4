"""Dryden turbulence and the 1-cosine gust: the spectrum, the timing, the seeding, the checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from pydantic import TypeAdapter, ValidationError

from sim_core import wind
from sim_core.disturbance import AnyDisturbance, DisturbanceSet, DrydenTurbulence, GustDisturbance, WindDisturbance
from sim_core.params import DisturbanceParams, DragParams, PhysicalParams, preset
from sim_core.reference import ReferenceStream

FS = 100.0


def _hover(B: int = 1) -> torch.Tensor:
    return ReferenceStream("hover", PhysicalParams(), 0.01).at(0)[0].expand(B, 18).clone()


def _field(item: DrydenTurbulence, seed: int, n: int, B: int) -> np.ndarray:
    """(n, B, 3) turbulent velocity sampled at FS through a DisturbanceSet (as a run draws it)."""
    ds = DisturbanceSet(DisturbanceParams(constant=(0.0,) * 12), PhysicalParams(), DragParams(), seed=seed)
    i = ds.add(item)
    d = ds.items[i]
    return np.stack([d.turbulence(k / FS, B).numpy() for k in range(n)])


def _welch(x: np.ndarray, nper: int) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD [unit^2/Hz] of x (n, ...) along axis 0: Hann, 50 % overlap, averaged over segments and the rest."""
    win = np.hanning(nper)
    scale = 2.0 / (FS * (win**2).sum())
    acc, count = 0.0, 0
    for s in range(0, x.shape[0] - nper + 1, nper // 2):
        seg = x[s : s + nper]
        seg = (seg - seg.mean(0)) * win.reshape(-1, *([1] * (x.ndim - 1)))
        acc = acc + (np.abs(np.fft.rfft(seg, axis=0)) ** 2).reshape(nper // 2 + 1, -1).mean(1)
        count += 1
    return np.fft.rfftfreq(nper, 1 / FS), scale * acc / count


def test_low_altitude_rules():
    L_u, L_v, L_w = wind.low_altitude_scales(10.0)
    h_ft = 10 / 0.3048
    assert L_w == pytest.approx(0.5 * 10.0) and L_v == pytest.approx(0.5 * L_u)
    assert L_u == pytest.approx(h_ft / (0.177 + 0.000823 * h_ft) ** 1.2 * 0.3048)
    su, sv, sw = wind.low_altitude_intensities(15.0, 10.0)
    assert sw == pytest.approx(1.5) and su == sv == pytest.approx(1.5 / (0.177 + 0.000823 * h_ft) ** 0.4)
    f = np.geomspace(1e-4, 1e3, 400)
    for axis, L in (("u", L_u), ("v", L_v), ("w", L_w)):
        np.testing.assert_allclose(wind.psd(f, 2.0, L, 5.0, axis), _handbook_psd(f, 2.0, L, 5.0, axis), rtol=1e-12)


def _handbook_psd(f_hz: np.ndarray, sigma: float, L: float, V: float, axis: str) -> np.ndarray:
    """MIL-HDBK-1797's Dryden spectra (the low-altitude form, L_v = L_u / 2), one-sided, written out
    here from the handbook: in spatial frequency Omega [rad/m]

        Phi_u(Omega) = sigma_u^2 (2 L_u / pi) / (1 + (L_u Omega)^2)
        Phi_v,w(Omega) = sigma^2 (2 L / pi) (1 + 12 (L Omega)^2) / (1 + 4 (L Omega)^2)^2

    each integrating to sigma^2; in time at airspeed V, Omega = omega / V, Phi(omega) = Phi(Omega) / V,
    and per Hz 2 pi Phi(omega). Returns (m/s)^2/Hz."""
    Om = 2 * np.pi * np.asarray(f_hz, dtype=float) / V
    x = (L * Om) ** 2
    shape = 1 / (1 + x) if axis == "u" else (1 + 12 * x) / (1 + 4 * x) ** 2
    return 2 * np.pi * sigma**2 * (2 * L / np.pi) * shape / V


def test_dryden_samples_have_the_handbooks_spectra_and_variances():
    item = DrydenTurbulence(mean_wind=(4.0, 3.0, 0.0), altitude_m=10.0)  # |V| = 5 m/s, u along (0.8, 0.6)
    d = item.design()
    nper = 4096
    psd = mean_square = 0.0
    seeds = (1, 2)
    for seed in seeds:
        v = _field(item, seed, 8 * nper, 16)  # (n, B, 3) inertial
        uvw = v @ d["axes"].numpy()  # back to wind axes
        mean_square = mean_square + np.square(uvw).mean((0, 1)) / len(seeds)
        psd_s = []
        for k in range(3):
            f, p = _welch(uvw[..., k], nper)
            psd_s.append(p)
        psd = psd + np.stack(psd_s) / len(seeds)
    edges = np.geomspace(0.1, 10.0, 13)
    worst = 0.0
    for k, axis in enumerate("uvw"):
        want = _handbook_psd(f, d["sigma"][k], d["L"][k], d["V"], axis)
        # and the handbook's variance (the process has zero mean), from every sample of every seed
        ms = mean_square[k] / d["sigma"][k] ** 2
        print(f"{axis}: mean square / sigma^2 = {ms:.3f}")
        assert ms == pytest.approx(1.0, rel=0.2), axis
        for lo, hi in zip(edges[:-1], edges[1:]):
            band = (f >= lo) & (f < hi)
            ratio = psd[k][band].mean() / want[band].mean()
            worst = max(worst, abs(ratio - 1))
            assert abs(ratio - 1) < 0.10, (axis, lo, hi, ratio)
    print(f"worst band ratio error 0.1-10 Hz: {worst:.3f}")


def test_dryden_seeding():
    item = DrydenTurbulence(mean_wind=(5.0, 0.0, 0.0), wind_speed_20ft=10.0)
    a, b, c = (_field(item, s, 200, 2) for s in (7, 7, 8))
    assert np.array_equal(a, b)
    assert np.abs(a - c).max() > 0.1
    assert np.abs(a[:, 0] - a[:, 1]).max() > 0.1  # each scenario of a batch its own field
    # a reset starts the same field over
    ds = DisturbanceSet(DisturbanceParams(constant=(0.0,) * 12), PhysicalParams(), DragParams(), seed=7)
    d = ds.items[ds.add(item)]
    first = [d.turbulence(k / FS, 2) for k in range(50)]
    ds.reseed(7)
    assert all(torch.equal(x, d.turbulence(k / FS, 2)) for k, x in enumerate(first))


def test_turbulence_leaves_the_noise_stream_alone():
    base = preset("paper").disturbance
    no_drag = DragParams(cda_payload=0.0, cda_drone=0.0)
    x = _hover(3)
    plain = DisturbanceSet(base, PhysicalParams(), no_drag, seed=5)
    turb = DisturbanceSet(base, PhysicalParams(), no_drag, seed=5)
    turb.add(DrydenTurbulence(mean_wind=(6.0, 0.0, 0.0)))
    for k in range(20):
        (a, _), (b, air) = plain.sample(k * 0.01, x), turb.sample(k * 0.01, x)
        assert torch.equal(a, b) and air.shape == (3, 4, 3)
    # all four bodies of a scenario share one field
    assert torch.equal(air[:, :1].expand(-1, 4, -1), air)


def test_gust_peaks_at_its_time_and_targets_its_bodies():
    g = GustDisturbance(amplitude=8.0, length_m=10.0, speed=5.0, direction=(0.0, 2.0, 0.0), start_t=1.0, target="payload")
    assert g.rise == 2.0 and g.peak_t == 3.0
    ds = DisturbanceSet(DisturbanceParams(constant=(0.0,) * 12), PhysicalParams(), DragParams(), seed=0)
    ds.add(g)
    x = _hover()
    ts = np.round(np.arange(0, 600) * 0.01, 10)
    speed, fy = [], []
    for t in ts:
        delta, air = ds.sample(float(t), x)
        speed.append(0.0 if air is None else float(air[0, 0, 1]))
        fy.append(float(delta[0, 1]))
        if air is not None:
            assert float(air[0, 1:].abs().max()) == 0.0 and float(air[0, 0, [0, 2]].abs().max()) == 0.0
        ds.prune(float(t) + 0.01)
    k = int(np.argmax(speed))
    assert ts[k] == pytest.approx(3.0) and speed[k] == pytest.approx(8.0)
    assert speed[int(np.searchsorted(ts, 2.0))] == pytest.approx(4.0)  # half way up: A/2
    assert ts[np.nonzero(speed)[0][0]] > 1.0 and ts[np.nonzero(speed)[0][-1]] < 5.0
    assert max(fy) == pytest.approx(0.5 * 1.225 * 0.02 * 64.0)  # drag at the peak on a payload at rest
    assert not ds.items  # pruned once over


def test_wind_and_gust_air_velocities_add_before_the_drag():
    x = _hover()
    ds = DisturbanceSet(DisturbanceParams(constant=(0.0,) * 12), PhysicalParams(), DragParams(), seed=0)
    ds.add(WindDisturbance(wind_velocity=(3.0, 0.0, 0.0)))
    ds.add(GustDisturbance(amplitude=2.0, rise_s=1.0))
    delta, air = ds.sample(1.0, x)
    assert float(air[0, 0, 0]) == pytest.approx(5.0)
    assert float(delta[0, 0]) == pytest.approx(0.5 * 1.225 * 0.02 * 25.0)  # (3 + 2)^2, not 3^2 + 2^2


@pytest.mark.parametrize(
    "doc, msg",
    [
        ({"kind": "gust", "amplitude": 3.0}, "exactly one of rise_s or length_m"),
        ({"kind": "gust", "amplitude": 3.0, "length_m": 5.0}, "length_m needs speed"),
        ({"kind": "gust", "amplitude": 3.0, "rise_s": 1.0, "direction": (0, 0, 0)}, "non-zero"),
        ({"kind": "gust", "amplitude": 300.0, "rise_s": 1.0}, "less than or equal to 50"),
        ({"kind": "dryden", "intensity": (1, 1, 1), "wind_speed_20ft": 5}, "not both"),
        ({"kind": "dryden", "altitude_m": 500}, "altitude_m"),
        ({"kind": "dryden", "intensity": (1, 30, 1)}, "intensity.1"),
        ({"kind": "tornado"}, "tornado"),
    ],
)
def test_bad_documents_are_refused(doc, msg):
    with pytest.raises(ValidationError, match=msg):
        TypeAdapter(AnyDisturbance).validate_python(doc)


def test_one_minus_cosine_shape():
    assert wind.one_minus_cosine(0.5, 0.0, 1.0, 2.0) == pytest.approx(1.0)
    assert wind.one_minus_cosine(2.0, 0.0, 1.0, 2.0) == pytest.approx(0.0, abs=1e-12)
    assert wind.one_minus_cosine(-0.1, 0.0, 1.0, 2.0) == 0.0 and wind.one_minus_cosine(2.1, 0.0, 1.0, 2.0) == 0.0
    assert math.isclose(wind.one_minus_cosine(1.0, 0.0, 1.0, 2.0), 2.0)
