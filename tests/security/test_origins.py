"""Web pages in a user's browser against the loopback server (issue 20, point 5; docs/security/origins.md).

A page of another site can make the user's browser send requests to ``http://127.0.0.1:8000``: it
cannot read the answers (no CORS), but a "simple" request (a bodyless POST, a multipart upload, a
text/plain body) is executed all the same, and after a DNS rebinding the page's own origin *is*
the server, with only the Host header left to tell. Each test sends what such a browser sends to
a real server (uvicorn in a thread, or ``crossview serve`` as a process), on SQLite and Postgres,
and checks the exact answer and that a refused request changed nothing in the store.
"""
from __future__ import annotations

import json
import socket
import time
from urllib.parse import parse_qs, urlparse

import httpx
import pytest

from crossview.server.store.runs import NewRun
from tests.server import postgres
from tests.server.conftest import serve_process, serving
from tests.server.snapshot import unchanged

FOREIGN = "http://attacker.example"
ALLOWED_HOSTS = "127.0.0.1, localhost and [::1] on any port, and the names given with --allowed-host or " \
                "CROSSVIEW_ALLOWED_HOSTS"


def host_refused(host: str) -> dict:
    return {"detail": f"Host header {host!r} is not a name of this server (allowed: {ALLOWED_HOSTS})"}


def origin_refused(origin: str) -> dict:
    return {"detail": f"Origin {origin!r} is not this server's origin: a page of another origin may not make "
                      "this request (allowed: the server's own origin, and those given with --allowed-origin or "
                      "CROSSVIEW_ALLOWED_ORIGINS)"}


def site_refused(site: str) -> dict:
    return {"detail": f"Sec-Fetch-Site {site!r}: a page of another origin may not make this request"}


def queued_run(services) -> int:
    """A queued run on the rig "dome" (made on first use); nothing claims it (no worker runs)."""
    from crossview.server.core.domain import NotFound

    try:
        rig = services.rigs.get("dome")
    except NotFound:
        rig = services.rigs.create("dome")
    manifest = services.rigs.manifest(rig.id)
    [run] = services.runs.create([NewRun(rig.id, manifest.id, manifest.hash, {"method": "cross"}, "cross",
                                         ["cam00"])])
    return run.id


def running_run_with_recording(services, data: bytes = b"rrd-bytes") -> int:
    from crossview.server.store.worker_runs import WorkerRunStore

    run = queued_run(services)
    worker = services.runs.register_worker("w")
    claimed = services.runs.claim(worker, lease_seconds=600)
    assert claimed.id == run
    WorkerRunStore(services.db, services.blobs).add_chunk(run, worker, claimed.attempt, claimed.attempt, 0, data)
    return run


def raw_request(port: int, request: bytes) -> tuple[int, bytes]:
    """One request written byte for byte on a socket (what httpx cannot send: no Host at all)."""
    with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
        sock.sendall(request)
        answer = b""
        while chunk := sock.recv(65536):
            answer += chunk
    head, _, body = answer.partition(b"\r\n\r\n")
    return int(head.split(b" ")[1]), body


# ------------------------------------------------------------------------------------------ Host


def test_a_foreign_host_header_is_refused_with_400_and_changes_nothing(api):
    """DNS rebinding: the page's origin is http://attacker.example:PORT, resolved to 127.0.0.1; its
    requests are same-origin for the browser, and only the Host header names the attacker."""
    port = api.server.port
    run = queued_run(api.services)
    for host in ("attacker.example", f"attacker.example:{port}", "127.0.0.1.attacker.example", "localhost.",
                 "127.0.0.2", f"[::2]:{port}"):
        with unchanged(api.services):
            read = api.get("/api/rigs", headers={"Host": host})
            cancel = api.post(f"/api/runs/{run}/cancel", headers={"Host": host, "Origin": f"http://{host}"})
            created = api.post("/api/rigs", json={"name": "evil"}, headers={"Host": host})
        for answer in (read, cancel, created):
            assert (answer.status_code, answer.json()) == (400, host_refused(host)), host
    assert api.services.runs.get(run).state == "queued"
    # The UI, the viewer's files and the health check are behind the same rule.
    for path in ("/", "/viewer/", "/api/health", "/openapi.json"):
        assert api.get(path, headers={"Host": "attacker.example"}).status_code == 400, path


def test_loopback_names_pass_on_any_port(api):
    port = api.server.port
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}", f"[::1]:{port}", "127.0.0.1",
                 "localhost:1", "[::1]"):
        answer = api.get("/api/rigs", headers={"Host": host})
        assert answer.status_code == 200, (host, answer.text)


def test_a_request_without_a_host_header_is_refused(api):
    status, body = raw_request(api.server.port, b"GET /api/rigs HTTP/1.0\r\n\r\n")
    assert status == 400 and b"Host header ''" in body


def test_hosts_given_to_crossview_serve_and_in_the_setting_pass(settings):
    env = {"CROSSVIEW_ALLOWED_HOSTS": '["lab.example.org"]'}
    with serve_process(settings, "--workers", "0", "--allowed-host", "lab-server",
                       "--allowed-host", "gpu-box:8443", env=env) as url:
        port = urlparse(url).port
        for host, status in ((f"lab-server:{port}", 200), ("lab-server", 200), ("LAB-SERVER:1", 200),
                             ("lab.example.org", 200), (f"lab.example.org:{port}", 200), ("gpu-box:8443", 200),
                             ("gpu-box:8000", 400), ("gpu-box", 400), ("attacker.example", 400),
                             ("lab-server.attacker.example", 400)):
            answer = httpx.get(f"{url}/api/rigs", headers={"Host": host}, timeout=30)
            assert answer.status_code == status, (host, answer.text)
            if status == 400:
                assert answer.json() == host_refused(host)


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)  # refused before any database is opened
def test_a_malformed_allowed_host_stops_crossview_serve(settings):
    import os
    import subprocess
    import sys

    env = {**os.environ, "CROSSVIEW_DATA_DIR": str(settings.data_dir),
           "CROSSVIEW_DATABASE_URL": settings.resolved_database_url}
    for args, extra, message in (
            (["--allowed-host", "lab/server"], {}, "'lab/server' is not a host name"),
            (["--allowed-origin", "lab.example.org"], {}, "'lab.example.org' is not an origin"),
            ([], {"CROSSVIEW_ALLOWED_HOSTS": '["lab server"]'}, "'lab server' is not a host name")):
        done = subprocess.run([sys.executable, "-m", "crossview.cli", "serve", "--workers", "0", "--port",
                               str(postgres.free_port()), *args], env={**env, **extra}, capture_output=True,
                              text=True, timeout=300)
        assert done.returncode == 2 and message in done.stderr, (args, extra, done.stderr[-2000:])


# ---------------------------------------------------------------------------------------- Origin


def test_a_cross_origin_bodyless_post_is_refused_and_the_run_stays_queued(api):
    """``fetch(url, {method: "POST", mode: "no-cors"})`` from any page: no preflight, so the
    browser sends it; before this rule the server executed it (200, the run cancelled)."""
    run = queued_run(api.services)
    port = api.server.port
    for origin in (FOREIGN, f"http://127.0.0.1:{port + 1}", f"http://localhost:{port}", "null",
                   f"https://127.0.0.1:{port}.attacker.example"):
        with unchanged(api.services):
            answer = api.post(f"/api/runs/{run}/cancel", headers={"Origin": origin})
        assert (answer.status_code, answer.json()) == (403, origin_refused(origin)), origin
    assert api.services.runs.get(run).state == "queued"


def test_sec_fetch_site_of_another_site_is_refused_when_there_is_no_origin(api):
    run = queued_run(api.services)
    for site in ("cross-site", "same-site"):
        with unchanged(api.services):
            answer = api.post(f"/api/runs/{run}/cancel", headers={"Sec-Fetch-Site": site})
        assert (answer.status_code, answer.json()) == (403, site_refused(site))
    assert api.services.runs.get(run).state == "queued"


def test_every_unsafe_method_and_a_multipart_upload_are_refused_from_another_origin(api, synth_folder):
    from tests.server.rigdata import create_rig, files_of

    rig = create_rig(api, "dome")
    evil = {"Origin": FOREIGN}
    calibration = files_of([synth_folder / "rig.json"])
    with unchanged(api.services):
        answers = [
            api.post(f"/api/rigs/{rig['id']}/calibration", files=calibration, headers=evil),  # a simple request
            api.post("/api/rigs", content=b'{"name": "evil"}', headers={**evil, "Content-Type": "text/plain"}),
            api.patch(f"/api/rigs/{rig['id']}", json={"name": "renamed"}, headers=evil),
            api.delete(f"/api/rigs/{rig['id']}", headers=evil),
            api.put("/api/worker/runs/1/checkpoint?worker=1&attempt=1&iteration=1", content=b"x", headers=evil),
        ]
    for answer in answers:
        assert (answer.status_code, answer.json()) == (403, origin_refused(FOREIGN)), answer.request.method
    assert api.get(f"/api/rigs/{rig['id']}").json()["cameras"] == 0


def test_a_refused_request_s_body_arriving_while_it_is_answered_does_not_reset_the_answer(api):
    """The refusal reaches the client whole whenever the body arrives. A server that answers the
    headers and closes while body bytes sit unread in its socket resets the connection, and the
    client loses the 403 it was sent (CI, 2026-12-21: httpx.ReadError on a refused upload). Before
    the guard read the body, 50-69 of these 300 connections were reset (2026-12-21)."""
    body = b"x" * 4096
    head = (f"POST /api/rigs/dome/calibration HTTP/1.1\r\nHost: 127.0.0.1:{api.server.port}\r\n"
            f"Origin: {FOREIGN}\r\nContent-Type: application/octet-stream\r\n"
            f"Content-Length: {len(body)}\r\n\r\n").encode()
    answers, resets = [], []
    with unchanged(api.services):
        for attempt in range(300):
            with socket.create_connection(("127.0.0.1", api.server.port), timeout=30) as sock:
                sock.sendall(head)
                time.sleep((attempt % 20) * 0.0002)  # 0-4 ms: the body lands before, during or after the answer
                answer = b""
                try:
                    sock.sendall(body)
                    time.sleep(0.002)
                    while chunk := sock.recv(65536):
                        answer += chunk
                except ConnectionResetError:
                    resets.append(attempt)
                    continue
            answers.append(answer)
    assert resets == []
    for answer in answers:
        status_line, _, rest = answer.partition(b"\r\n")
        assert status_line == b"HTTP/1.1 403 Forbidden", answer[:300]
        assert json.loads(rest.partition(b"\r\n\r\n")[2]) == origin_refused(FOREIGN)


def test_requests_without_origin_and_from_the_servers_own_origin_pass(api, synth_folder):
    """curl, the worker and the CLI send no Origin; the UI's own pages send their origin."""
    from tests.server.rigdata import create_rig, files_of

    port = api.server.port
    first, second, third = (queued_run(api.services) for _ in range(3))
    assert api.post(f"/api/runs/{first}/cancel").status_code == 200
    own = api.post(f"/api/runs/{second}/cancel", headers={"Origin": f"http://127.0.0.1:{port}",
                                                           "Sec-Fetch-Site": "same-origin"})
    assert own.status_code == 200
    # The UI opened as http://localhost:PORT: its origin is the Host it sends.
    assert api.post(f"/api/runs/{third}/cancel", headers={"Host": f"localhost:{port}",
                                                           "Origin": f"http://localhost:{port}"}).status_code == 200
    rig = create_rig(api, "upload")
    upload = api.post(f"/api/rigs/{rig['id']}/calibration", files=files_of([synth_folder / "rig.json"]),
                      headers={"Origin": f"http://127.0.0.1:{port}"})
    assert upload.status_code == 200, upload.text
    # A user typing into the address bar (Sec-Fetch-Site: none) is no other page.
    assert api.delete(f"/api/rigs/{rig['id']}", headers={"Sec-Fetch-Site": "none"}).status_code == 204


def test_a_configured_origin_may_write(settings):
    """Behind a TLS proxy that rewrites Host, the page's origin is the proxy's: CROSSVIEW_ALLOWED_ORIGINS."""
    with serving(settings.model_copy(update={"allowed_origins": ["https://crossview.lab.example.org"]})) as api:
        run = queued_run(api.services)
        assert api.post(f"/api/runs/{run}/cancel", headers={"Origin": "https://crossview.lab.example.org",
                                                             "Sec-Fetch-Site": "cross-site"}).status_code == 200
        other = queued_run(api.services)
        refused = api.post(f"/api/runs/{other}/cancel", headers={"Origin": "https://lab.example.org"})
        assert (refused.status_code, refused.json()) == (403, origin_refused("https://lab.example.org"))


def test_cross_site_reads_by_subresources_are_refused_and_navigations_pass(api):
    """``<img src>``, ``<script src>`` and no-cors fetches of another site cannot read the answer,
    but they do run the route (``GET /api/rigs/{rig}/check`` starts a check) and tell by load or
    error what exists; a link followed from another site (a navigation) still opens."""
    rig = api.services.rigs.create("dome")
    for mode in ("no-cors", "cors"):
        with unchanged(api.services):
            answer = api.get(f"/api/rigs/{rig.id}/check", headers={"Sec-Fetch-Site": "cross-site",
                                                                    "Sec-Fetch-Mode": mode})
        assert (answer.status_code, answer.json()) == (403, site_refused("cross-site"))
    assert api.get(f"/api/rigs/{rig.id}", headers={"Sec-Fetch-Site": "cross-site",
                                                  "Sec-Fetch-Mode": "navigate"}).status_code == 200
    assert api.get("/", headers={"Sec-Fetch-Site": "cross-site", "Sec-Fetch-Mode": "no-cors"}).status_code == 200


def test_pages_may_not_be_framed_by_another_origin(api):
    for path in ("/", "/viewer/"):
        answer = api.get(path)
        assert answer.headers["x-frame-options"] == "SAMEORIGIN", path
        assert answer.headers["content-security-policy"] == "frame-ancestors 'self'", path


# ------------------------------------------------------------------------------- recording CORS


def test_recordings_are_cors_open_only_to_the_bundled_viewers_origin_by_default(api):
    """The viewer is served by this server (/viewer/), so its fetches of recording.rrd come from the
    server's own origin; every other site gets no CORS answer and cannot read the recording."""
    run = running_run_with_recording(api.services)
    port = api.server.port
    path = f"/api/runs/{run}/recording.rrd"
    for origin in (FOREIGN, "https://app.rerun.io", f"http://127.0.0.1:{port + 1}", "null"):
        answer = api.get(path, headers={"Origin": origin})
        assert answer.status_code == 200 and "access-control-allow-origin" not in answer.headers, origin
        preflight = api.options(path, headers={"Origin": origin, "Access-Control-Request-Method": "GET"})
        assert preflight.status_code == 403 and "access-control-allow-origin" not in preflight.headers, origin
        # What a browser adds to a cross-site fetch: refused before the route runs.
        site = api.get(path, headers={"Origin": origin, "Sec-Fetch-Site": "cross-site", "Sec-Fetch-Mode": "cors"})
        assert (site.status_code, site.json()) == (403, site_refused("cross-site")), origin
    own = f"http://127.0.0.1:{port}"
    answer = api.get(path, headers={"Origin": own, "Sec-Fetch-Site": "same-origin"})
    assert (answer.status_code, answer.content) == (200, b"rrd-bytes")
    assert answer.headers["access-control-allow-origin"] == own


def test_recording_cors_origins_are_configurable(settings):
    configured = settings.model_copy(update={"recording_cors_origins": ["https://app.rerun.io"]})
    with serving(configured) as api:
        run = running_run_with_recording(api.services)
        path = f"/api/runs/{run}/recording.rrd"
        cross = {"Origin": "https://app.rerun.io", "Sec-Fetch-Site": "cross-site", "Sec-Fetch-Mode": "cors"}
        answer = api.get(path, headers=cross)
        assert (answer.status_code, answer.content) == (200, b"rrd-bytes")
        assert answer.headers["access-control-allow-origin"] == "https://app.rerun.io"
        preflight = api.options(path, headers={**cross, "Access-Control-Request-Method": "GET"})
        assert preflight.status_code == 204 and preflight.headers["access-control-allow-origin"] == "https://app.rerun.io"
        # Only recording reads: the same origin gets nothing else.
        other = api.get(f"/api/runs/{run}", headers=cross)
        assert (other.status_code, other.json()) == (403, site_refused("cross-site"))
        assert api.post(f"/api/runs/{run}/cancel", headers=cross).status_code == 403


# -------------------------------------------------------------------------------- signed links


def tokens_before_start(settings):
    """A user and a worker token, made before the server starts (a server with tokens)."""
    from crossview.server.services.container import Services

    services = Services.open(settings)
    try:
        return services.tokens.create("alice", "user")[1], services.tokens.create("gpu", "worker")[1]
    finally:
        services.close()


def test_viewer_links_are_short_lived_signed_urls_and_the_token_stays_out_of_them(settings):
    user, worker = tokens_before_start(settings)
    bearer = {"Authorization": f"Bearer {user}"}
    with serving(settings) as api:
        run = running_run_with_recording(api.services)
        other = queued_run(api.services)
        read = api.get(f"/api/runs/{run}", headers=bearer).json()
        link = read["recording_url"]
        parsed = urlparse(link)
        query = parse_qs(parsed.query)
        assert parsed.path == f"/api/runs/{run}/recording.rrd" and sorted(query) == ["exp", "sig"]
        assert user not in link and "token" not in link
        expires = int(query["exp"][0])
        lifetime = settings.recording_link_seconds
        assert time.time() + lifetime - 5 <= expires <= time.time() + lifetime + 65
        # The link alone opens the recording (what the viewer and `rerun <url>` do: no header).
        assert api.get(f"/api/runs/{run}/recording.rrd").status_code == 401
        answer = api.get(link)
        assert (answer.status_code, answer.content) == (200, b"rrd-bytes")
        assert api.head(link).headers["content-length"] == str(len(b"rrd-bytes"))
        assert api.get(link, headers={"Range": "bytes=0-2"}).content == b"rrd"
        # Tampered, expired, or another run's: refused with 401, saying so.
        sig, exp = query["sig"][0], query["exp"][0]
        bad = {"detail": f"recording link: invalid or expired signature (GET /api/runs/{run} gives a fresh "
                         "recording_url)"}
        for params in ({"exp": exp, "sig": sig[:-2] + ("AA" if not sig.endswith("AA") else "BB")},
                       {"exp": str(int(exp) + 60), "sig": sig}, {"exp": exp}, {"sig": sig},
                       {"exp": "1" + "0" * 40, "sig": sig}, {"exp": "-5", "sig": sig}):
            refused = api.get(f"/api/runs/{run}/recording.rrd", params=params)
            assert (refused.status_code, refused.json()) == (401, bad), params
        assert api.get(f"/api/runs/{other}/recording.rrd", params={"exp": exp, "sig": sig}).status_code == 401
        from crossview.server.services.recording_links import sign

        past = int(time.time()) - 1
        expired = api.get(f"/api/runs/{run}/recording.rrd",
                          params={"exp": past, "sig": sign(settings.data_dir, run, past)})
        assert (expired.status_code, expired.json()) == (401, bad)
        # The long-lived token is no longer taken from the URL.
        in_query = api.get(f"/api/runs/{run}/recording.rrd", params={"token": user})
        assert (in_query.status_code, in_query.json()) == (401, {
            "detail": "?token= is not accepted (a token in a URL reaches logs and histories): send "
                      f"Authorization: Bearer, or use the run's recording_url, a signed link (GET /api/runs/{run})"})
        assert api.get(f"/api/runs/{run}/recording.rrd", headers=bearer).content == b"rrd-bytes"
        # A worker token gets no link (it reads no user routes).
        assert api.get(f"/api/runs/{run}", headers={"Authorization": f"Bearer {worker}"}).status_code == 403
    # The key is a file of the data folder, readable by its owner only; another server process on
    # the same folder and database honours the same link.
    secret = settings.data_dir / "recording-link.key"
    assert secret.stat().st_mode & 0o777 == 0o600
    with serve_process(settings, "--workers", "0") as url:
        answer = httpx.get(f"{url}{link}", timeout=30)
        assert (answer.status_code, answer.content) == (200, b"rrd-bytes")


def test_without_tokens_the_run_still_carries_a_signed_link(api):
    run = running_run_with_recording(api.services)
    link = api.get(f"/api/runs/{run}").json()["recording_url"]
    assert link.startswith(f"/api/runs/{run}/recording.rrd?exp=")
    assert api.get(link).content == b"rrd-bytes"


# ----------------------------------------------------------------------------------- live proxy


def listening_addresses(port: int) -> set[str]:
    """The local addresses with a socket listening on ``port`` (from /proc/net/tcp and tcp6)."""
    out = set()
    for table, width in (("/proc/net/tcp", 8), ("/proc/net/tcp6", 32)):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            address, port_hex = fields[1].split(":")
            if fields[3] == "0A" and int(port_hex, 16) == port:
                raw = bytes.fromhex(address)
                if width == 8:
                    out.add(socket.inet_ntop(socket.AF_INET, raw[::-1]))
                else:
                    words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
                    out.add(socket.inet_ntop(socket.AF_INET6, words))
    return out


def proxy_preflight(port: int, origin: str) -> httpx.Response:
    url = f"http://127.0.0.1:{port}/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages"
    return httpx.options(url, headers={"Origin": origin, "Access-Control-Request-Method": "POST",
                                       "Access-Control-Request-Headers": "content-type,x-grpc-web"}, timeout=30)


def test_the_live_proxy_binds_loopback_and_answers_cors_to_the_servers_origins_only(settings):
    """``serve --host 0.0.0.0 --live``: the proxy has no token, so it stays on loopback unless
    ``--live-host`` says otherwise, and only pages of the server's own names may read its stream
    (it was started with ``--cors-allow-origin '*'``: any site could read every live run)."""
    tokens_before_start(settings)  # binding 0.0.0.0 needs one
    live = postgres.free_port()
    with serve_process(settings, "--workers", "0", "--host", "0.0.0.0", "--live", "--live-port", str(live),
                       env={"CROSSVIEW_ALLOWED_HOSTS": '["lab-server"]'}) as url:
        port = urlparse(url).port
        assert listening_addresses(live) == {"127.0.0.1"}
        for origin in (FOREIGN, f"{FOREIGN}:{port}", "https://app.rerun.io", "null"):
            answer = proxy_preflight(live, origin)
            assert "access-control-allow-origin" not in answer.headers, (origin, dict(answer.headers))
        for origin in (f"http://[::1]:{port}", f"http://lab-server:{port}", f"https://lab-server:{port}",
                       f"http://127.0.0.1:{port}"):
            answer = proxy_preflight(live, origin)
            assert answer.headers.get("access-control-allow-origin") == origin, (origin, dict(answer.headers))
        # What stays open (docs/security/origins.md, "What a page can still do"): rerun answers CORS
        # to every loopback origin, and checks no Host, so a page on another local port, or a page
        # rebound to 127.0.0.1 on the proxy's port, can still read the live stream.
        assert proxy_preflight(live, "http://localhost:1").headers.get("access-control-allow-origin") == \
            "http://localhost:1"
        rebound = httpx.options(f"http://127.0.0.1:{live}/rerun.sdk_comms.v1alpha1.MessageProxyService/ReadMessages",
                                headers={"Host": f"attacker.example:{live}"}, timeout=30)
        assert rebound.status_code == 200


def test_the_live_proxy_binds_another_address_only_when_asked(settings):
    tokens_before_start(settings)
    live = postgres.free_port()
    with serve_process(settings, "--workers", "0", "--host", "0.0.0.0", "--live", "--live-port", str(live),
                       "--live-host", "0.0.0.0"):
        assert listening_addresses(live) == {"0.0.0.0"}


def test_the_live_url_is_given_only_to_authenticated_users(settings):
    user, worker = tokens_before_start(settings)
    with serving(settings.model_copy(update={"live": True, "live_port": 9876})) as api:
        run = running_run_with_recording(api.services)
        anonymous = api.get(f"/api/runs/{run}")
        assert anonymous.status_code == 401 and "rerun+http" not in anonymous.text
        assert api.get(f"/api/runs/{run}", headers={"Authorization": f"Bearer {worker}"}).status_code == 403
        read = api.get(f"/api/runs/{run}", headers={"Authorization": f"Bearer {user}"}).json()
        assert read["live_url"] == "rerun+http://127.0.0.1:9876/proxy"
        # The URL is built from the Host the client used, so only an allowed name can shape it.
        refused = api.get(f"/api/runs/{run}", headers={"Authorization": f"Bearer {user}", "Host": "attacker.example"})
        assert (refused.status_code, refused.json()) == (400, host_refused("attacker.example"))


def test_the_live_url_names_a_loopback_proxy_only_to_loopback_clients(settings):
    """Without --live-host the proxy listens on 127.0.0.1: a client that came by a lab name (a
    browser, a remote worker's claim) gets no URL it could not reach; with --live-host it does."""
    lab = settings.model_copy(update={"live": True, "live_port": 9876, "allowed_hosts": ["lab-server"]})
    with serving(lab) as api:
        run = running_run_with_recording(api.services)
        assert api.get(f"/api/runs/{run}").json()["live_url"] == "rerun+http://127.0.0.1:9876/proxy"
        assert api.get(f"/api/runs/{run}", headers={"Host": "lab-server:8000"}).json()["live_url"] is None
    with serving(lab.model_copy(update={"live_host": "0.0.0.0"})) as api:
        run = api.services.runs.list(state="running")[0].id
        assert api.get(f"/api/runs/{run}", headers={"Host": "lab-server:8000"}).json()["live_url"] == \
            "rerun+http://lab-server:9876/proxy"
