"""GET /api/spec/schema: ExperimentSpec's JSON Schema, its defaults the model's own."""
from __future__ import annotations

import pytest
from pydantic_core import to_jsonable_python

from crossview.train.spec import ExperimentSpec, spec_json_schema

# The schema does not depend on the store: SQLite only.
pytestmark = pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)


def test_the_schema_serves_every_default_bound_and_choice_of_experiment_spec(api):
    reply = api.get("/api/spec/schema")
    assert (reply.status_code, reply.headers["content-type"]) == (200, "application/json")
    schema = reply.json()
    assert schema == spec_json_schema()
    assert list(schema["properties"]) == list(ExperimentSpec.model_fields)
    assert schema["required"] == ["rig"]
    defaults = {name: field.get_default(call_default_factory=True)
                for name, field in ExperimentSpec.model_fields.items() if not field.is_required()}
    served = {name: schema["properties"][name]["default"] for name in defaults}
    assert served == to_jsonable_python(defaults)
    assert served["cross_supervision"] == {"labeled_per_triplet": 1, "labeled_belief": "mask",
                                           "unlabeled_bound": "soft_raises_sources", "forward_labeled": True}
    assert schema["properties"]["preset"]["enum"] == ["tiny", "small", "paper"]
    assert schema["properties"]["input_size"]["minimum"] == 32


def test_the_schema_needs_a_user_token_once_tokens_exist(api):
    _, user = api.services.tokens.create("alice", "user")
    _, worker = api.services.tokens.create("gpu-1", "worker")
    missing = api.get("/api/spec/schema")
    assert (missing.status_code, missing.json()) == (401, {"detail": "missing bearer token "
                                                                     "(Authorization: Bearer <token>)"})
    refused = api.get("/api/spec/schema", headers={"Authorization": f"Bearer {worker}"})
    assert (refused.status_code, refused.json()) == (403, {"detail": "a worker token reaches only the worker "
                                                                     "endpoints"})
    assert api.get("/api/spec/schema", headers={"Authorization": f"Bearer {user}"}).status_code == 200


def test_the_openapi_document_lists_the_route_and_its_answers(api):
    operation = api.get("/openapi.json").json()["paths"]["/api/spec/schema"]["get"]
    assert sorted(operation["responses"]) == ["200", "401", "403"]
