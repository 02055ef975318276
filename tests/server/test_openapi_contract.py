"""What benchmarks/fuzz_api.py found outside the documented OpenAPI, held against a real server on
both backends: every stored blob is served with a Content-Type its operation documents; the
OpenAPI links (server/api/links.py) resolve to operations and, followed from real answers, name
real objects; and a short stateful schemathesis run over them finds no server error and no
answer outside the schema.
"""
from __future__ import annotations

import json
import os

import pytest
import requests
from sqlalchemy import select

from crossview.server.api.links import LINKS
from crossview.server.store.models import Blob
from tests.server.rigdata import loaded_rig
from tests.server.test_openapi_fuzz_runs import runs_in_every_state

schemathesis = pytest.importorskip("schemathesis")

from hypothesis import HealthCheck, Phase, settings  # noqa: E402
from hypothesis.errors import Flaky  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.specs.openapi.checks import (content_type_conformance, response_schema_conformance,  # noqa: E402
                                               status_code_conformance)

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]
STATEFUL_SCENARIOS = int(os.environ.get("CROSSVIEW_FUZZ_STATEFUL_SCENARIOS", "15"))


def documented_types(api, method: str, path: str, status: str) -> set[str]:
    return set(api.get("/openapi.json").json()["paths"][path][method]["responses"][status].get("content", {}))


def test_every_stored_blob_is_served_with_a_documented_content_type(api, synth_folder):
    runs_in_every_state(api, synth_folder)  # images, thumbnails, masks, a checkpoint, a recording, predictions
    documented = documented_types(api, "get", "/api/blobs/{sha256}", "200")
    with api.services.db.read() as s:
        blobs = s.execute(select(Blob.sha256, Blob.media_type)).all()
    served = set()
    for sha, stored in blobs:
        reply = api.get(f"/api/blobs/{sha}")
        assert reply.status_code == 200, (sha, stored, reply.text)
        served.add(reply.headers["content-type"].split(";")[0])
    # Every kind of blob the store holds was among them, and each was documented.
    assert {"image/png", "image/jpeg", "application/octet-stream", "application/zip"} <= served
    assert served <= documented, served - documented


def test_the_links_are_in_the_openapi_and_every_one_is_a_state_machine_transition(api):
    schema = schemathesis.openapi.from_dict(api.get("/openapi.json").json())
    machine = schema.as_state_machine()  # raises InvalidStateMachine on a link to no operation
    transitions = machine._transitions.operations
    # schemathesis also infers links of its own (is_inferred); ours are the declared ones.
    found = {(link.source.label, link.status_code, link.name, link.target.label)
             for labels in transitions.values() for link in labels.outgoing if not link.is_inferred}
    expected = {(f"{m.upper()} {p}", status, name, f"{tm.upper()} {tp}")
                for (m, p, status), links in LINKS.items() for name, tm, tp, _, _ in links}
    assert found == expected


def _follow(body: dict, pointer: str):
    for part in pointer.split("/")[1:]:
        body = body[int(part)] if isinstance(body, list) else body[part]
    return body


def test_following_a_link_from_a_created_object_reaches_it(api, synth_folder):
    """The GET targets of the links, with the parameters the link takes from the source's answer,
    answer 200: the links name the fields that hold the ids."""
    loaded = loaded_rig(api, synth_folder, name="dome")  # POST /api/rigs's answer, with frames and masks
    comparison = api.post("/api/comparisons", json={"rig": "dome", "methods": ["no_aug"], "labeled": [1],
                                                    "base_spec": {"preset": "tiny", "iterations": 5}})
    assert comparison.status_code == 201, comparison.text
    manifest = api.get(f"/api/rigs/{loaded['id']}/manifest")
    answers = {("post", "/api/rigs"): loaded, ("post", "/api/comparisons"): comparison.json(),
               ("get", "/api/rigs/{rig}/manifest"): manifest.json()}
    followed = 0
    for (method, path, _), links in LINKS.items():
        if (method, path) not in answers:
            continue
        for name, target_method, target_path, parameters, body in links:
            if target_method != "get" or body is not None or any(not k.startswith("path.") for k in parameters):
                continue
            url = target_path
            for key, expression in parameters.items():
                value = _follow(answers[(method, path)], expression.removeprefix("$response.body#"))
                url = url.replace("{" + key.removeprefix("path.") + "}", str(value))
            reply = api.get(url)
            # The check of a fresh rig answers 202 (being computed); a queued run's files 404 saying
            # it has none yet. Never a 404 of the object itself ("... not found").
            fine = reply.status_code in (200, 202) or (reply.status_code == 404 and "not found" not in reply.text)
            assert fine, (name, url, reply.status_code, reply.text[:300])
            followed += 1
    assert followed >= 15, followed


@pytest.mark.slow
def test_a_short_stateful_run_over_the_links_finds_no_server_error_and_no_schema_break(api, synth_folder):
    loaded_rig(api, synth_folder)
    schema = schemathesis.openapi.from_dict(api.get("/openapi.json").json())
    _, user = api.services.tokens.create("stateful-user", "user")
    _, worker = api.services.tokens.create("stateful-worker", "worker")
    session = requests.Session()
    failures: list[str] = []
    steps: dict[str, int] = {}

    class Workflow(schema.as_state_machine()):
        def get_call_kwargs(self, case):
            token = worker if case.operation.path.startswith("/api/worker") else user
            return {"base_url": api.server.url, "session": session, "timeout": 60,
                    "headers": {"Authorization": f"Bearer {token}"}}

        def validate_response(self, response, case, additional_checks=None, **kwargs):
            steps[case.operation.label] = steps.get(case.operation.label, 0) + 1
            try:
                case.validate_response(response, checks=CHECKS, transport_kwargs=kwargs, recorder=self.recorder)
            except AssertionError as exc:  # schemathesis's Failure / FailureGroup
                failures.append(f"{case.method} {case.formatted_path} -> {response.status_code}: {exc}"[:2000])

    # The server's state moves under hypothesis (a rig name taken by an earlier scenario), which it
    # may report as an inconsistent replay (Flaky): no failure of the server; as schemathesis's
    # runner does, run again from fresh draws (benchmarks/fuzz_api.py does the same).
    for attempt in range(3):
        try:
            Workflow.run(settings=settings(max_examples=STATEFUL_SCENARIOS, stateful_step_count=6, deadline=None,
                                           derandomize=attempt == 0, database=None, phases=[Phase.generate],
                                           suppress_health_check=list(HealthCheck)))
            break
        except Flaky:
            continue
    assert not failures, "\n\n".join(failures)
    # The links were followed: operations only a link feeds real ids to were reached.
    assert len(steps) >= 5, steps


# --- NUL characters and lone surrogates in text (found on Postgres: 500s) ---------------------
# PostgreSQL cannot store U+0000 in text, and no database can store a lone surrogate (it has no
# UTF-8 form): a text field with either answers 422 naming the field, on both backends, and
# nothing is written.

BAD_TEXT = ["a\x00b", "a\udc00b"]


def _send(api, method: str, url: str, body: dict):
    """``body`` as JSON with \\u escapes (httpx's json= cannot encode a lone surrogate as UTF-8)."""
    return api.request(method, url, content=json.dumps(body), headers={"Content-Type": "application/json"})


def _locations(reply) -> list[list]:
    assert reply.status_code == 422, reply.text
    return [error["loc"] for error in reply.json()["detail"]]


@pytest.mark.parametrize("text", BAD_TEXT, ids=["nul", "surrogate"])
@pytest.mark.parametrize("field", ["host", "device", "torch_version"])
def test_a_worker_registered_with_unstorable_text_is_refused_naming_the_field(api, field, text):
    reply = _send(api, "POST", "/api/worker/register", {"name": "w", field: text})
    assert _locations(reply) == [["body", field]]
    assert "NUL character" in reply.text or "unicode string" in reply.text
    with api.services.db.read() as s:
        from crossview.server.store.models import Worker

        assert s.scalar(select(Worker.id)) is None


@pytest.mark.parametrize("text", BAD_TEXT, ids=["nul", "surrogate"])
def test_a_log_tail_with_unstorable_text_is_refused_and_the_tail_kept(api, synth_folder, text):
    _, ids = runs_in_every_state(api, synth_folder)
    run = ids[1]  # running, held by worker "w" (attempt 1), its tail "log\n"
    worker = api.services.runs.get(run).lease_owner
    reply = _send(api, "PUT", f"/api/worker/runs/{run}/log", {"worker": worker, "attempt": 1, "text": text})
    assert _locations(reply) == [["body", "text"]]
    assert api.get(f"/api/runs/{run}/log").text == "log\n"


@pytest.mark.parametrize("text", BAD_TEXT, ids=["nul", "surrogate"])
def test_a_comparison_with_unstorable_text_is_refused_and_nothing_is_created(api, synth_folder, text):
    loaded_rig(api, synth_folder)
    body = {"rig": "dome", "methods": ["no_aug"], "labeled": [1], "base_spec": {"preset": "tiny"}}
    for field, value in [("name", text), ("rig", text)]:
        reply = _send(api, "POST", "/api/comparisons", {**body, field: value})
        assert _locations(reply) == [["body", field]], field
    reply = _send(api, "POST", "/api/comparisons", {**body, "label_pool": ["cam00", text]})
    assert {tuple(loc[:2]) for loc in _locations(reply)} == {("body", "label_pool")}  # each branch of its union
    assert api.get("/api/comparisons").json()["comparisons"] == []


@pytest.mark.parametrize("text", ["a\x00b", "../x", "a" * 300], ids=["nul", "path", "long"])
def test_metric_names_that_cannot_exist_are_refused_naming_names(api, synth_folder, text):
    comparison, ids = runs_in_every_state(api, synth_folder)
    for url in (f"/api/runs/{ids[0]}/metrics", f"/api/comparisons/{comparison}/metrics"):
        reply = api.get(url, params={"names": f"loss/total,{text}"})
        assert reply.status_code == 422, (url, reply.text)
        assert reply.json()["detail"].startswith("names: "), reply.text
    # A real name still reads.
    assert api.get(f"/api/runs/{ids[0]}/metrics", params={"names": "loss/total"}).status_code == 200
