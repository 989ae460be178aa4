"""Property-based fuzzing of the OpenAPI schema against a live service: the schemathesis CLI,
exactly ``schemathesis run URL/openapi.json --checks all``, must find nothing.

--checks all holds the checks an earlier Python-API fuzz here ran (no 5xx, response schema and
content type conformance) and adds status codes, headers, Allow, positive and negative data.
It reads the repository's schemathesis.toml (``--config-file``): the operations whose
schema-valid bodies can still be refused with a documented 422 (a physically impossible x0, a
file that is not a checkpoint, a campaign naming a checkpoint that the models folder lacks). It
runs in a temporary folder, so that nothing it writes lands in the repository.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from server.testing import ROOT, is_our_child, models_copy, wait_until
from support import shipped_service

SCHEMATHESIS = Path(sys.executable).parent / "schemathesis"
# Per operation and phase; the coverage phase's boundary cases come on top. The default (100)
# gives ~1,300 cases in ~30 s on 2 cores and has found nothing either.
MAX_EXAMPLES = 15


# the shipped compiled step, built cold once on one worker: the others after it load it from the compile cache
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("compiled_shipped")]


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    """The service as ``slungsim serve`` ships it (compiled step, sim process, FIFO where granted,
    the shipped default): a scenario with another preset builds a step there (202, 409 meanwhile)."""
    with shipped_service(models_copy(tmp_path_factory.mktemp("models"), default=True)) as s:
        yield s
        left = [(j.pid, j.folder) for j in s.campaigns.jobs()]
    # the campaigns the fuzzer started: none outlives the service, neither its worker nor its folder
    assert not [pid for pid, folder in left if is_our_child(pid) or folder.exists()]


def test_schemathesis_finds_nothing(service, tmp_path):
    cmd = [str(SCHEMATHESIS), "--config-file", str(ROOT / "schemathesis.toml"), "run", f"{service.api_url}/openapi.json", "--checks", "all"]
    r = subprocess.run(
        [*cmd, "--max-examples", str(MAX_EXAMPLES)], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    out = r.stdout + r.stderr
    m = re.search(r"(\d+) generated, (\d+) passed", out)
    assert r.returncode == 0 and m, out[-6000:]
    generated, passed = map(int, m.groups())
    assert generated == passed > 100, out[-3000:]
    # Whatever the fuzzer did (pushed the run out of its domain, paused it, started a build...),
    # the service serves and recovers with a reset once a build it started is done.
    assert service.runner.running
    with httpx.Client(base_url=service.api_url, timeout=10) as c:
        assert c.get("/health").status_code == 200
        wait_until(lambda: (c.get("/state").json()["build"] or {}).get("state") != "building", timeout=600, what="the fuzz's build", every=0.5)
        assert c.post("/reset", json={}).json()["state"] == "running"
