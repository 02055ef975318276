"""Schema fuzzing of the whole OpenAPI with schemathesis, against a real server on loopback:
no 5xx, and every answer within the documented status codes, content types and schemas.

Bounded: CROSSVIEW_FUZZ_EXAMPLES examples (default 60) per backend and generation mode, drawn
derandomized so a run repeats. Half the cases name a loaded rig, so the deeper code runs too.
"""
from __future__ import annotations

import os

import pytest
import requests

from tests.server.rigdata import loaded_rig

schemathesis = pytest.importorskip("schemathesis")

from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402
from schemathesis import GenerationMode  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (content_type_conformance, response_schema_conformance,  # noqa: E402
                                               status_code_conformance)

# The worker's predictions upload takes a zip body (server/api/routes/worker.py, its schema left
# open): sent as bytes, as schemathesis sends application/octet-stream. Without a serializer a draw
# that reaches it fails before any request (first seen when GET /api/spec/schema moved the draws).
schemathesis.serializer.alias("application/zip", "application/octet-stream")

EXAMPLES = int(os.environ.get("CROSSVIEW_FUZZ_EXAMPLES", "60"))
CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]


@pytest.mark.slow
@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE], ids=["positive", "negative"])
def test_fuzzing_the_openapi_finds_no_server_error_and_no_schema_break(api, synth_folder, mode):
    rig = loaded_rig(api, synth_folder)
    schema = schemathesis.openapi.from_dict(api.get("/openapi.json").json())
    _, token = api.services.tokens.create("fuzzer", "user")
    auth = {"Authorization": f"Bearer {token}"}
    strategy = st.one_of(schema.as_strategy(mode, headers=auth),
                         schema.as_strategy(mode, headers=auth, path_parameters={"rig": str(rig["id"])}))
    session = requests.Session()
    seen: dict[str, set[int]] = {}

    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(case=strategy)
    def fuzz(case):
        response = case.call_and_validate(base_url=api.server.url, session=session, checks=CHECKS, timeout=60)
        seen.setdefault(f"{case.method} {case.path}", set()).add(response.status_code)

    fuzz()
    # The fuzzing reached most operations, not only one.
    assert len(seen) >= 10, seen
