"""deploy/k8s/, without a cluster (issue 21, point 4): every manifest validates against the
Kubernetes schemas kubernetes-validate bundles (strict: an unknown field fails; offline); the
server is probed on /api/health, its database URL and the workers' token come from Secrets, no
file holds a password; and the server container's command runs as a real process on loopback:
its first start prints the tokens, the probes as the kubelet sends them answer 200, and a worker
with the worker container's command and the printed token registers."""
from __future__ import annotations

import copy
import re
import socket
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import yaml

from tests.support.servers import free_port, stop_processes, wait_until_healthy
from tests.worker.service import wait_for

ROOT = Path(__file__).resolve().parents[2]
K8S = ROOT / "deploy" / "k8s"
# The oldest Kubernetes minor still supported upstream when this was written, and the newest bundled.
VERSIONS = ("1.34", "latest")


def documents() -> list[tuple[str, dict]]:
    found = [(f.name, d) for f in sorted(K8S.glob("*.yaml")) for d in yaml.safe_load_all(f.read_text()) if d]
    assert {f.name for f in K8S.iterdir()} == {"postgres.yaml", "server.yaml", "worker.yaml", "worker-gpu.yaml"}
    return found


def by_name(kind: str, name: str) -> dict:
    return next(d for _, d in documents() if d["kind"] == kind and d["metadata"]["name"] == name)


def container(kind: str, name: str) -> dict:
    (only,) = by_name(kind, name)["spec"]["template"]["spec"]["containers"]
    return only


@pytest.fixture
def offline(monkeypatch):
    """No connection leaves the process while it is in effect (the validator's schemas are bundled)."""
    def refuse(self, *args, **kwargs):
        raise AssertionError(f"a network connection was attempted: {args}")
    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket.socket, "connect_ex", refuse)


def test_every_manifest_validates_offline(offline):
    import kubernetes_validate

    kinds = []
    for file, doc in documents():
        for version in VERSIONS:
            version = kubernetes_validate.latest_version() if version == "latest" else version
            kubernetes_validate.validate(doc, version, strict=True)  # raises ValidationError naming the field
        kinds.append((file, doc["kind"], doc["metadata"]["name"]))
    assert sorted(kinds) == sorted([
        ("postgres.yaml", "Service", "crossview-postgres"), ("postgres.yaml", "StatefulSet", "crossview-postgres"),
        ("server.yaml", "PersistentVolumeClaim", "crossview-data"), ("server.yaml", "Service", "crossview-server"),
        ("server.yaml", "Deployment", "crossview-server"), ("worker.yaml", "Deployment", "crossview-worker"),
        ("worker-gpu.yaml", "Deployment", "crossview-worker-gpu")])


@pytest.mark.parametrize("break_it, field", [
    (lambda d: d["spec"].__setitem__("replica", 2), "replica"),                      # a misspelt field
    (lambda d: d["spec"].__setitem__("replicas", "two"), "two"),                     # a wrong type
    (lambda d: d["spec"]["template"]["spec"]["containers"][0].pop("name"), "name"),  # a required field
])
def test_the_validator_refuses_a_broken_manifest(offline, break_it, field):
    import kubernetes_validate

    broken = copy.deepcopy(by_name("Deployment", "crossview-worker"))
    break_it(broken)
    with pytest.raises(kubernetes_validate.ValidationError, match=field):
        kubernetes_validate.validate(broken, kubernetes_validate.latest_version(), strict=True)


def test_server_probes_point_at_health_and_secrets_hold_the_secrets():
    server = container("Deployment", "crossview-server")
    port = {p["name"]: p["containerPort"] for p in server["ports"]}
    for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
        get = server[probe]["httpGet"]
        assert get["path"] == "/api/health" and port[get["port"]] == 8000, probe
        assert {"name": "Host", "value": "localhost"} in get["httpHeaders"], probe
    claim = by_name("Deployment", "crossview-server")["spec"]["template"]["spec"]["volumes"][0]
    assert claim["persistentVolumeClaim"]["claimName"] == by_name("PersistentVolumeClaim", "crossview-data")[
        "metadata"]["name"]
    service = by_name("Service", "crossview-server")
    assert service["spec"]["selector"] == by_name("Deployment", "crossview-server")["spec"]["selector"]["matchLabels"]
    env = lambda c: {e["name"]: e for e in c["env"]}  # noqa: E731
    assert env(server)["CROSSVIEW_DATABASE_URL"]["valueFrom"]["secretKeyRef"] == {"name": "crossview-database",
                                                                                   "key": "url"}
    for name in ("crossview-worker", "crossview-worker-gpu"):
        worker = container("Deployment", name)
        assert env(worker)["CROSSVIEW_WORKER_TOKEN"]["valueFrom"]["secretKeyRef"] == {
            "name": "crossview-worker-token", "key": "token"}
        assert f"http://{service['metadata']['name']}:8000" in worker["command"]
        # The folder a spec's init / backbone_weights file may come from is mounted, read-only.
        weights = env(worker)["CROSSVIEW_WORKER_WEIGHTS_DIRS"]["value"]
        mount = next(m for m in worker["volumeMounts"] if m["mountPath"] == weights)
        assert mount["readOnly"] is True, name
        pod = by_name("Deployment", name)["spec"]["template"]["spec"]
        assert mount["name"] in {v["name"] for v in pod["volumes"]}, name
    assert by_name("Deployment", "crossview-worker")["spec"]["replicas"] >= 2
    gpu = container("Deployment", "crossview-worker-gpu")
    assert gpu["resources"]["limits"]["nvidia.com/gpu"] == 1 and env(gpu)["CROSSVIEW_WORKER_DEVICE"]["value"] == "cuda"
    postgres = container("StatefulSet", "crossview-postgres")
    assert env(postgres)["POSTGRES_PASSWORD"]["valueFrom"]["secretKeyRef"]["name"] == "crossview-database"
    # No secret in any file: every password or token variable is a Secret's, no Secret is shipped,
    # and no URL carries a password.
    for file, doc in documents():
        assert doc["kind"] != "Secret", file
        for spec in [doc["spec"].get("template", {}).get("spec", {})]:
            for c in spec.get("containers", []):
                for e in c.get("env", []):
                    if re.search(r"PASSWORD|TOKEN", e["name"]):
                        assert "value" not in e and "secretKeyRef" in e["valueFrom"], (file, e)
    for f in K8S.iterdir():
        assert not re.search(r"://[^/\s:@]+:[^@\s]+@", f.read_text()), f"a password in a URL of {f.name}"


def shell_command(c: dict, port: int) -> list[str]:
    return [part.replace("--port 8000", f"--port {port}").replace("crossview-server:8000", f"127.0.0.1:{port}")
            for part in c["command"]]


def test_the_server_pod_prints_its_tokens_once_answers_its_probes_and_a_worker_pod_registers(database_url,
                                                                                             tmp_path):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    bindir = str(Path(sys.executable).parent)  # `crossview` is the project's entry point
    # The Secret's url key becomes the variable; the data volume a folder.
    env = {"PATH": f"{bindir}:/usr/bin:/bin", "PYTHONPATH": str(ROOT), "HOME": str(tmp_path),
           "CROSSVIEW_DATABASE_URL": database_url, "CROSSVIEW_DATA_DIR": str(tmp_path / "data")}
    server = container("Deployment", "crossview-server")
    assert {e["name"]: e.get("value") for e in server["env"]}["CROSSVIEW_DATA_DIR"] == "/data"
    procs, logs = [], []

    def start(c: dict, extra: dict) -> subprocess.Popen:
        log = tmp_path / f"{c['name']}-{len(procs)}.log"
        with open(log, "wb") as out:
            procs.append(subprocess.Popen(shell_command(c, port), env={**env, **extra}, stdout=out,
                                          stderr=subprocess.STDOUT))
        logs.append(log)
        return procs[-1]

    text = lambda: "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}" for p in logs)  # noqa: E731
    try:
        pod = start(server, {})
        wait_until_healthy(url, pod, 240, what="the server pod", logs=text)
        first = logs[0].read_text()
        user = re.findall(r"created user token 'admin' \(.*\): (cv_\S+)", first)
        worker = re.findall(r"created worker token 'workers': (cv_\S+)", first)
        assert len(user) == 1 and len(worker) == 1, first
        # The probes as the kubelet sends them: its Host header is the pod's IP unless the probe names one.
        for probe in ("startupProbe", "readinessProbe", "livenessProbe"):
            get = server[probe]["httpGet"]
            headers = {"Host": "10.244.0.7:8000", **{h["name"]: h["value"] for h in get.get("httpHeaders", [])}}
            assert httpx.get(f"{url}{get['path']}", headers=headers, timeout=10).status_code == 200, probe
        assert httpx.get(f"{url}/api/health", headers={"Host": "10.244.0.7:8000"}).status_code == 400
        assert httpx.get(f"{url}/api/rigs", timeout=10).status_code == 401
        assert httpx.get(f"{url}/api/rigs", headers={"Authorization": f"Bearer {user[0]}"}).status_code == 200

        worker_pod = container("Deployment", "crossview-worker")
        start(worker_pod, {"CROSSVIEW_WORKER_TOKEN": worker[0], "CROSSVIEW_WORKER_THREADS": "1"})
        auth = {"Authorization": f"Bearer {user[0]}"}
        workers = wait_for(lambda: httpx.get(f"{url}/api/workers", headers=auth, timeout=30).json()["workers"] or None,
                           120, "the worker pod to register: " + text())
        assert len(workers) == 1 and workers[0]["device"].startswith("cpu (")

        # The pod restarted on the same volume and database: nothing created, nothing printed.
        stop_processes([pod], timeout=60)
        pod = start(server, {})
        wait_until_healthy(url, pod, 240, what="the restarted server pod", logs=text)
        again = logs[-1].read_text()
        assert "first start: done before" in again and "cv_" not in again, again
        assert httpx.get(f"{url}/api/rigs", headers=auth, timeout=30).status_code == 200
    finally:
        stop_processes(reversed(procs), timeout=60)
