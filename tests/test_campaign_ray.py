"""The Ray engine: the same rows as the local engine whatever the shards and workers, and every
scenario exactly once when a worker dies mid-campaign."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sim_core import campaign
from sim_core.campaign import spec

ray = pytest.importorskip("ray")
torch.set_num_threads(1)

DOC = {
    "scenarios": 70,
    "duration": 0.5,
    "seed": 11,
    "noise": {"kind": "uniform", "scale": [0.2, 0.4]},
    "constant": {"payload": {"center": [0.3, -0.2, 0.5], "half_width": 0.2}},
    "wind": {"mean": [[0, 1], [0, 0], [0, 0]], "wind_speed_20ft": [0, 4]},
    "plant": {"m_p": [0.9, 1.2]},
    "arms": [{"name": "on", "ude": True}, {"name": "off", "ude": False}],
}


@pytest.fixture(scope="module")
def ray_local():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _equal(a, b):
    for k in a:
        if a[k].dtype == object:
            assert list(a[k]) == list(b[k]), k
        else:
            assert np.array_equal(a[k], b[k], equal_nan=True), k


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one local Ray instance at a time on a small machine
def test_ray_two_workers_match_local_and_survive_a_killed_worker(ray_local, tmp_path):
    c = spec.parse(DOC)
    local = campaign.run_campaign(c, shard=64)
    marker = tmp_path / "killed-once"
    remote = campaign.run_campaign(c, engine_name="ray", shard=37, ray_options={"fault_marker": str(marker)})
    assert marker.exists()  # a worker did die on its first task
    _equal(local["rows"], remote["rows"])
    pairs = list(zip(remote["rows"]["arm"], remote["rows"]["scenario"]))
    assert len(pairs) == len(set(pairs)) == 2 * 70  # every scenario exactly once per arm
    for name in ("on", "off"):
        assert np.array_equal(local["bands"][name].hist, remote["bands"][name].hist)


def test_ray_engine_refuses_a_gpu():
    c = spec.parse({**DOC, "scenarios": 2})
    with pytest.raises(ValueError, match="cpu only"):
        campaign.run_campaign(c, engine_name="ray", device="cuda")
