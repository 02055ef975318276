"""Tokens and roles, the upload limit, CORS: exact answers, and refusals change nothing."""
from __future__ import annotations

import pytest

from tests.server.conftest import serving
from tests.server.rigdata import create_rig, files_of, image_path, upload_calibration
from tests.server.snapshot import unchanged


@pytest.fixture
def tokens(api):
    _, user = api.services.tokens.create("alice", "user")
    _, worker = api.services.tokens.create("gpu-1", "worker")
    return {"user": {"Authorization": f"Bearer {user}"}, "worker": {"Authorization": f"Bearer {worker}"}}


def test_without_any_token_the_loopback_server_is_open(api):
    assert api.get("/api/rigs").status_code == 200


def test_once_a_token_exists_every_route_but_health_needs_one(api, tokens):
    with unchanged(api.services):
        missing = api.post("/api/rigs", json={"name": "dome"})
        wrong = api.post("/api/rigs", json={"name": "dome"}, headers={"Authorization": "Bearer cv_nope"})
        listing = api.get("/api/rigs")
    assert (missing.status_code, missing.json()) == (401, {"detail": "missing bearer token "
                                                                     "(Authorization: Bearer <token>)"})
    assert missing.headers["www-authenticate"] == "Bearer"
    assert (wrong.status_code, wrong.json()) == (401, {"detail": "unknown or revoked token"})
    assert listing.status_code == 401
    assert api.get("/api/health").status_code == 200
    created = api.post("/api/rigs", json={"name": "dome"}, headers=tokens["user"])
    assert created.status_code == 201


def test_a_worker_token_reaches_only_worker_reads(api, tokens):
    rig = api.post("/api/rigs", json={"name": "dome"}, headers=tokens["user"]).json()
    for method, path, body in [("POST", "/api/rigs", {"name": "x"}), ("GET", "/api/rigs", None),
                               ("PATCH", f"/api/rigs/{rig['id']}", {"name": "y"}),
                               ("DELETE", f"/api/rigs/{rig['id']}", None),
                               ("GET", f"/api/rigs/{rig['id']}/check", None)]:
        with unchanged(api.services):
            reply = api.request(method, path, json=body, headers=tokens["worker"])
        assert (reply.status_code, reply.json()) == (403, {"detail": "a worker token reaches only the worker "
                                                                     "endpoints"}), (method, path)
    manifest = api.get(f"/api/manifests/{rig['manifest']['hash']}", headers=tokens["worker"])
    assert manifest.status_code == 200 and manifest.json()["hash"] == rig["manifest"]["hash"]


def test_a_revoked_token_is_refused(api, tokens):
    api.services.tokens.revoke("alice")
    assert api.get("/api/rigs", headers=tokens["user"]).status_code == 401


@pytest.mark.parametrize("database_url", ["sqlite", "postgres"], indirect=True)
def test_uploads_over_the_limit_answer_413(settings, synth_folder):
    small = settings.model_copy(update={"max_upload_bytes": 50_000})
    with serving(small) as api:
        rig = create_rig(api, "dome")
        upload_calibration(api, rig["id"], synth_folder)
        big = image_path(synth_folder, "cam00", 0).read_bytes() + b"\0" * 60_000
        with unchanged(api.services):
            reply = api.post(f"/api/rigs/{rig['id']}/frames", files=[("files", ("a.png", big, "image/png"))],
                             data={"camera": "cam00", "frame": "0"})
        assert (reply.status_code, reply.json()) == (413, {
            "detail": "request body over the upload limit of 50000 bytes (CROSSVIEW_MAX_UPLOAD_BYTES)"})

        # A body without Content-Length (chunked) is cut off while it streams.
        def chunks():
            yield b"--x\r\nContent-Disposition: form-data; name=\"files\"; filename=\"a.png\"\r\n\r\n"
            for _ in range(20):
                yield b"\0" * 10_000
        with unchanged(api.services):
            streamed = api.post(f"/api/rigs/{rig['id']}/frames", content=chunks(),
                                headers={"Content-Type": "multipart/form-data; boundary=x"})
        assert streamed.status_code == 413


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_cors_is_closed_except_for_reads_of_recordings(api):
    # By default only the server's own origin (its bundled viewer) is answered; configured origins
    # and refusals of others: tests/security/test_origins.py.
    own = f"http://127.0.0.1:{api.server.port}"
    origin = {"Origin": own}
    preflight = {**origin, "Access-Control-Request-Method": "POST"}
    assert "access-control-allow-origin" not in api.get("/api/rigs", headers=origin).headers
    assert "access-control-allow-origin" not in api.options("/api/rigs", headers=preflight).headers
    viewer = api.options("/api/runs/1/recording.rrd", headers={**origin, "Access-Control-Request-Method": "GET"})
    assert viewer.status_code == 204
    assert viewer.headers["access-control-allow-origin"] == own
    assert viewer.headers["access-control-allow-methods"] == "GET, HEAD"
    refused = api.options("/api/runs/1/recording.rrd", headers={**origin, "Access-Control-Request-Method": "PUT"})
    assert refused.status_code == 403 and "access-control-allow-origin" in refused.headers
    assert "access-control-allow-origin" in api.get("/api/runs/1/recording.rrd", headers=origin).headers
