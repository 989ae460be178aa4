"""Campaigns: the document's refusals, per-scenario determinism (shard size, engine), the
per-row plant, the bands' merge, the bound and the command line."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sim_core import campaign
from sim_core.campaign import engine, results, spec
from sim_core.campaign.bound import Bound

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]

BASE = {
    "scenarios": 20,
    "duration": 1.0,
    "seed": 3,
    "noise": {"kind": "gaussian", "scale": [0.1, 0.5]},
    "constant": {"payload": {"center": [0.3, -0.2, 0.5], "half_width": 0.2}, "drones": {"center": [0.3, 0.3, 0.3], "half_width": 0.2}},
    "wind": {"mean": [[0, 2], [-1, 1], [0, 0]], "wind_speed_20ft": [0, 5]},
    "arms": [{"name": "ude-on", "ude": True}, {"name": "ude-off", "ude": False}],
}


def doc(**upd):
    return {**BASE, **upd}


def same_tables(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        va, vb = a[k], b[k]
        if va.dtype == object:
            assert list(va) == list(vb), k
        else:
            assert np.array_equal(va, vb, equal_nan=True), k


# ----- the document -----


@pytest.mark.parametrize(
    "bad, where",
    [
        ({"scenarios": 0}, "scenarios:"),
        ({"initial_error": {"scale": -1}}, "initial_error.scale:"),
        ({"arms": [{"name": "a", "foo": 1}]}, "arms.0.foo: unknown field"),
        ({"arms": [{"name": "a", "checkpoint": "no_such_net"}]}, "arms.0.checkpoint:"),
        ({"checkpoint": "no_such_net"}, "checkpoint:"),
        ({"noise": {"kind": "uniform", "scale": [0.5, 0.1]}}, "noise.scale:"),
        ({"arms": [{"name": "a"}, {"name": "a"}]}, "arms:"),
        ({"trajectory": "square"}, "trajectory:"),
        ({"plant": {"l": [0.5, 1.0]}}, "plant.l.0:"),
        ({"surprise": 1}, "surprise: unknown field"),
    ],
)
def test_bad_documents_name_the_field(bad, where):
    with pytest.raises(spec.CampaignError) as e:
        spec.parse(doc(**bad))
    msg = str(e.value)
    assert where in msg and "\n" not in msg, msg


def test_yaml_and_json_read_alike(tmp_path):
    import yaml

    (tmp_path / "c.yaml").write_text(yaml.safe_dump(BASE))
    (tmp_path / "c.json").write_text(json.dumps(BASE))
    assert campaign.load(tmp_path / "c.yaml") == campaign.load(tmp_path / "c.json")
    (tmp_path / "bad.yaml").write_text("scenarios: [1,\n")
    with pytest.raises(spec.CampaignError, match="not valid YAML"):
        campaign.load(tmp_path / "bad.yaml")


def test_shipped_example_is_valid():
    c = campaign.load(ROOT / "campaigns" / "figure8_ude.yaml")
    assert c.scenarios == 1024 and [a.ude for a in c.arms] == [True, False]


# ----- draws -----


def test_draws_depend_on_seed_and_index_only():
    c = spec.parse(doc())
    one = spec.draw(c, 7)
    stacked = spec.draws(c, [3, 7, 11])
    for k, v in one.items():
        assert np.array_equal(stacked[k][1], v), k
    other = spec.draw(spec.parse(doc(seed=4)), 7)
    assert not np.array_equal(other["e0"], one["e0"])
    # a spread of one quantity leaves the others' draws alone
    wider = spec.draw(spec.parse(doc(plant={"m_p": [0.5, 1.5]})), 7)
    assert np.array_equal(wider["e0"], one["e0"]) and wider["m_p_factor"] != 1.0


def test_ball_draws_stay_in_their_ball():
    c = spec.parse(doc(initial_error={"shape": "ball", "scale": 2.0, "payload_pos": 0.1}))
    e0 = spec.draws(c, range(200))["e0"]
    r = np.linalg.norm(e0[:, :3], axis=1)
    assert r.max() <= 0.2 + 1e-12 and r.max() > 0.15  # uniform in the ball reaches near its edge


# ----- determinism and the local engine -----


def test_shard_size_does_not_change_any_row():
    c = spec.parse(doc(scenarios=80, duration=0.2))
    a = campaign.run_campaign(c, shard=64)["rows"]
    b = campaign.run_campaign(c, shard=37)["rows"]
    same_tables(a, b)
    assert len(a["scenario"]) == 160
    # arms fly identical draws (common random numbers) and differ in outcome
    on, off = a["arm"] == "ude-on", a["arm"] == "ude-off"
    assert np.array_equal(a["e0_0"][on], a["e0_0"][off]) and np.array_equal(a["noise_scale"][on], a["noise_scale"][off])
    assert not np.array_equal(a["final_error_m"][on], a["final_error_m"][off])


def test_short_shards_match_long_ones():
    c = spec.parse(doc(scenarios=9, duration=0.3, arms=[{"name": "a"}]))
    b = Bound(0.1, 10.0, 0.5, 1.0)
    whole = engine.run_shard(c, 0, np.arange(9), b)["rows"]
    for lo, hi in ((0, 1), (1, 4), (4, 9)):
        part = engine.run_shard(c, 0, np.arange(lo, hi), b)["rows"]
        same_tables({k: v[lo:hi] for k, v in whole.items()}, part)


@pytest.mark.parametrize("attitude", [True, False])
def test_row_plant_flies_like_simulate_with_that_plant(attitude):
    from sim_core import preset, simulate
    from sim_core.params import DisturbanceParams, NoiseParams

    d = doc(
        scenarios=8, duration=0.5, noise={"kind": "none"}, wind={}, initial_error={"scale": 0.0},
        plant={"m_p": [0.7, 1.4], "m_q": [0.8, 1.2], "l": [0.9, 1.1]}, arms=[{"name": "a", "attitude": attitude}],
    )
    c = spec.parse(d)
    rows = engine.run_shard(c, 0, np.arange(8), Bound(0.1, 10.0, 0.5, 1.0))["rows"]
    p = preset("paper")
    p = p.model_copy(update={"disturbance": DisturbanceParams(constant=tuple(spec.draw(c, 2)["delta_c"]), noise=NoiseParams(kind="none"))})
    P = p.physical
    plant = {"physical": {"m_p": P.m_p * rows["plant_m_p_factor"][2], "m_q": P.m_q * rows["plant_m_q_factor"][2], "l": P.l * rows["plant_l_factor"][2]}}
    tr = simulate("figure8", duration=0.5, params=p, plant=plant, batch=8, attitude=attitude).to_npz_dict()
    e = np.linalg.norm(tr["payload_error"][0], axis=-1)  # (B, N, 3) -> row 0
    assert abs(e[-1] - rows["final_error_m"][2]) < 1e-9
    assert abs(e.max() - rows["max_error_m"][2]) < 1e-9
    assert len(set(np.round(rows["final_error_m"], 9))) == 8  # each row its own plant


def test_leaving_the_domain_is_a_row_not_a_failure():
    # 25 N on every drone, far beyond f_b = 3 N, throws the cables out within a second
    c = spec.parse(doc(scenarios=8, duration=1.0, constant={"payload": {"center": [0, 0, 0]}, "drones": {"center": [25, 0, 0], "half_width": 0}}, arms=[{"name": "a"}], noise={"kind": "none"}, wind={}))
    out = campaign.run_campaign(c)
    rows = out["rows"]
    assert rows["left_domain"].all()
    assert all("cable" in r or "NaN" in r for r in rows["reason"])
    assert np.isfinite(rows["left_at_s"]).all() and np.isnan(rows["final_error_m"]).all()
    assert not rows["inside_bound"].any()
    assert out["bands"]["a"].table()["flying_fraction"][-1] == 0.0


@pytest.mark.slow
def test_the_command_fails_when_flights_leave_the_domain(tmp_path, capsys):
    from sim_core.cli_base import EXIT_LEFT_DOMAIN
    from slungsim.cli import main

    d = doc(scenarios=2, duration=1.0, constant={"payload": {"center": [0, 0, 0]}, "drones": {"center": [25, 0, 0], "half_width": 0}}, arms=[{"name": "a"}], noise={"kind": "none"}, wind={})
    (tmp_path / "c.json").write_text(json.dumps(d))
    rc = main(["campaign", str(tmp_path / "c.json"), "--out", str(tmp_path / "o"), "--json"])
    out, err = capsys.readouterr()
    assert rc == EXIT_LEFT_DOMAIN == 3, err
    assert json.loads(out)["arms"]["a"]["left_domain"] == 2 and "left the model's domain" in err
    torch.set_num_threads(1)


# ----- bands -----


def test_histogram_percentiles_bracket_the_exact_ones():
    rng = np.random.default_rng(0)
    t = np.zeros(1)
    whole, parts = results.BandAccumulator(t), [results.BandAccumulator(t) for _ in range(3)]
    errs = np.exp(rng.normal(-4, 1.5, 3000))
    live = rng.random(3000) > 0.01
    whole.add(0, errs, live)
    for k, acc in enumerate(parts):
        acc.add(0, errs[k::3], live[k::3])
    merged = results.BandAccumulator(t)
    for acc in parts:
        merged.merge(acc.state())
    assert np.array_equal(merged.hist, whole.hist) and merged.max[0] == errs[live].max()
    vals = np.where(live, errs, np.inf)
    for q in results.PERCENTILES:
        exact = np.sort(vals)[int(np.ceil(q / 100 * len(vals))) - 1]
        got = merged.percentile(q)[0]
        assert exact <= got <= exact * 1.024, (q, exact, got)


# ----- the bound -----


def _worst_linear_flight(lam: float, d_bar: float, x0: np.ndarray, t_end: float, n: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """|x(t)| of xdot = -lam x + d with the worst disturbance |d| = d_bar pushing along x, by RK4:
    a contracting system (rate lam, metric I) the bound must hold for, and meets exactly."""
    dt = t_end / n
    f = lambda x: -lam * x + d_bar * x / np.linalg.norm(x)  # noqa: E731
    x, out = x0.astype(float), [np.linalg.norm(x0)]
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + dt / 2 * k1)
        k3 = f(x + dt / 2 * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(np.linalg.norm(x))
    return np.linspace(0.0, t_end, n + 1), np.asarray(out)


def test_bound_meets_the_worst_flight_of_a_contracting_system():
    x0 = np.array([0.3, -0.1, 0.2])
    for lam, d_bar in ((0.5, 0.2), (2.0, 1.5), (1.0, 0.0)):
        t, e = _worst_linear_flight(lam, d_bar, x0, 8.0)
        b = Bound(w_lb=1.0, w_ub=1.0, lam=lam, d_bar=d_bar)
        np.testing.assert_allclose(b.curve(t, np.linalg.norm(x0)), e, rtol=1e-9)
        np.testing.assert_allclose(b.at(8.0, np.linalg.norm(x0)), e[-1], rtol=1e-9)
    # a metric W = diag(w_lb, .., w_ub): the same flight in the coordinates z = W^(-1/2) x contracts
    # at lam with |d_z| <= d_bar / sqrt(w_lb); back in x the error may grow by sqrt(w_ub / w_lb) at most
    w = np.array([0.1, 1.0, 10.0])
    lam, d_bar = 0.5, 0.2
    z0 = x0 / np.sqrt(w)
    t, ez = _worst_linear_flight(lam, d_bar / np.sqrt(w.min()), z0, 8.0)
    b = Bound(w_lb=w.min(), w_ub=w.max(), lam=lam, d_bar=d_bar)
    assert np.all(np.sqrt(w.max()) * ez <= b.curve(t, np.linalg.norm(x0)) * (1 + 1e-9))


def test_campaign_rows_say_whether_they_stay_inside_the_bound():
    c = spec.parse(doc(scenarios=8, duration=0.5, arms=[{"name": "a"}]))
    tight = Bound(w_lb=1.0, w_ub=1.0, lam=50.0, d_bar=0.0)  # error must vanish at once: it cannot
    rows = engine.run_shard(c, 0, np.arange(8), tight)["rows"]
    assert not rows["inside_bound"].any() and (rows["bound_margin_m"] < 0).all()
    loose = Bound(w_lb=0.1, w_ub=10.0, lam=0.5, d_bar=100.0)
    rows = engine.run_shard(c, 0, np.arange(8), loose)["rows"]
    assert rows["inside_bound"].all() and (rows["bound_margin_m"] > 0).all()


def test_bound_of_the_shipped_checkpoint():
    from sim_core.campaign.run import bounds

    c = spec.parse(doc(arms=[{"name": "a"}]))
    (b,), (info,) = bounds(c)
    assert 0.1 <= b.w_lb < b.w_ub and b.lam == 0.5 and b.d_bar > 0
    assert info["delta_bound"]["noise_N"] == pytest.approx(0.5 * math.sqrt(12) * 3)


# ----- outputs and the command line -----


@pytest.mark.slow
def test_command_line_writes_every_output(tmp_path, capsys):
    import pyarrow.parquet as pq

    from slungsim.cli import main

    (tmp_path / "c.json").write_text(json.dumps(doc(scenarios=10, duration=0.5)))
    rc = main(["campaign", str(tmp_path / "c.json"), "--out", str(tmp_path / "o"), "--quiet", "--shard", "4"])
    assert rc == 0, capsys.readouterr().err
    assert json.loads(capsys.readouterr().out)["arms"]["ude-on"]["scenarios"] == 10
    tab = pq.read_table(tmp_path / "o" / "table.parquet").to_pydict()
    assert len(tab["scenario"]) == 20 and sorted(set(tab["arm"])) == ["ude-off", "ude-on"]
    bands = pq.read_table(tmp_path / "o" / "bands.parquet").to_pydict()
    assert set(bands) >= {"arm", "t", "p5", "p50", "p95", "max"} and len(bands["t"]) == 2 * 5
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert set(summary["arms"]) == {"ude-on", "ude-off"} and "inside_bound_fraction" in summary["arms"]["ude-on"]
    assert (tmp_path / "o" / "figure.png").stat().st_size > 10_000
    (tmp_path / "bad.json").write_text(json.dumps(doc(scenarios=0)))
    for args, text in (
        ([str(tmp_path / "c.json"), "--device", "cuda"], "unrecognized arguments: --device cuda"),  # cpu only: no such option
        ([str(tmp_path / "c.json"), "--address", "auto"], "--address applies to --engine ray"),
        ([str(tmp_path / "bad.json")], "scenarios:"),
        ([str(tmp_path / "missing.yaml")], "cannot read"),
    ):
        rc = main(["campaign", *args, "--out", str(tmp_path / "x")])
        err = capsys.readouterr().err
        assert rc == 2 and text in err and len(err.strip().splitlines()) == 1, err
    torch.set_num_threads(1)


def test_local_engine_needs_no_ray():
    code = "import sys; sys.modules['ray'] = None\nimport sim_core.campaign as c, sim_core.campaign.engine, sim_core.campaign.run\nprint('ok')"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr
