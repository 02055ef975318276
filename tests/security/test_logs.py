"""Issue 20, point 6: no token reaches the access log of ``crossview serve`` (a real process; its
stdout and stderr are the log file of tests/server/conftest.py's ``serve_process``)."""
from __future__ import annotations


import httpx

from tests.server.conftest import serve_process
from tests.support.servers import serve_log


def test_tokens_never_reach_the_access_log(settings, services):
    _, token = services.tokens.create("viewer", "user")
    _, worker = services.tokens.create("gpu-1", "worker")
    wrong = "cv_" + "x" * 43
    with serve_process(settings, "--workers", "0") as url:
        asked = [httpx.get(f"{url}/api/runs/1/recording.rrd?token={token}"),
                 httpx.get(f"{url}/api/runs/1/recording.rrd?segment=1&token={wrong}&x=1"),
                 httpx.get(f"{url}/api/runs/1/recording.rrd?%74oken={token}"),  # a name Starlette decodes
                 httpx.get(f"{url}/api/rigs?note={worker}"),
                 httpx.get(f"{url}/api/rigs", headers={"Authorization": f"Bearer {token}"})]
    # A token in the URL is refused (401: recordings take signed links, docs/security/origins.md),
    # and still must not reach the log.
    assert [a.status_code for a in asked] == [401, 401, 401, 401, 200]
    log = serve_log(settings.data_dir, url)
    for secret in (token, wrong, worker, token[3:]):
        assert secret not in log
    assert '"GET /api/runs/1/recording.rrd?token=<redacted> HTTP/1.1" 401' in log
    assert '"GET /api/runs/1/recording.rrd?segment=1&token=<redacted>&x=1 HTTP/1.1" 401' in log
    assert '"GET /api/runs/1/recording.rrd?%74oken=<redacted> HTTP/1.1" 401' in log
    assert '"GET /api/rigs?note=<redacted> HTTP/1.1" 401' in log
    assert '"GET /api/rigs HTTP/1.1" 200' in log


def test_redaction_of_query_strings_and_headers():
    from crossview.server.core.redaction import redact

    assert redact("/a?token=abc&b=2") == "/a?token=<redacted>&b=2"
    assert redact("/a?b=2&Access_Token=abc") == "/a?b=2&Access_Token=<redacted>"
    assert redact("/a?to%6Ben=abc") == "/a?to%6Ben=<redacted>"
    assert redact("/a?b=cv%5Fsecret-value_1-secret-value_2") == "/a?b=<redacted>"
    assert redact("/api/rigs/my_cv_rig?name=cv_dome") == "/api/rigs/my_cv_rig?name=cv_dome"
    assert redact("/api/blobs/cv_" + "a1_-" * 11) == "/api/blobs/<redacted>"
    assert redact("/a?token") == "/a?token"
    assert redact("Authorization: Bearer cv_abc.def") == "Authorization: <redacted>"
    assert redact("authorization=Bearer abc") == "authorization=<redacted>"
    assert redact("/api/rigs?limit=10") == "/api/rigs?limit=10"
