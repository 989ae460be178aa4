"""Property-based fuzzing of the OpenAPI schema (schemathesis) against a live service: no 5xx."""

from __future__ import annotations

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import content_type_conformance, response_schema_conformance

from server.api import create_app
from server.app import Service
from server.checkpoints import MODELS_DIR
from server.testing import models_copy

# The schema is built without a service (routes only read the runner when called) because
# schemathesis' fixture-based loader does not work with pytest 9; the live one is compared below.
SCHEMA = create_app(None, models_dir=MODELS_DIR).openapi()  # type: ignore[arg-type]
schema = schemathesis.openapi.from_dict(SCHEMA)


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    with Service(api_port=0, viser_port=0, models_dir=models_copy(tmp_path_factory.mktemp("models"))) as s:
        yield s


def test_the_live_schema_is_the_fuzzed_one(service):
    assert httpx.get(f"{service.api_url}/openapi.json").json() == SCHEMA


@schema.parametrize()
@settings(max_examples=100, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_errors(case, service):
    case.call_and_validate(
        base_url=service.api_url, checks=[not_a_server_error, response_schema_conformance, content_type_conformance]
    )
    # Whatever the fuzzer did (pushed the run out of its domain, paused it...), the service answers.
    assert service.runner.running


def test_still_serving_after_the_fuzz(service):
    with httpx.Client(base_url=service.api_url, timeout=10) as c:
        assert c.get("/health").status_code == 200
        assert c.post("/reset", json={}).json()["state"] == "running"
