"""Schemathesis over every operation of a real ``crossview serve`` (issue 20, hardening;
docs/security.md, docs/benchmarks.md): for each backend, a server process on loopback that
requires tokens (a user token and a worker token), a loaded synthetic rig, a comparison whose
runs are succeeded (with metrics, log, checkpoint), running (held by a registered worker),
cancelled and queued; then

1. for EVERY operation of ``/openapi.json``, at least ``--examples`` drawn cases in each of the
   positive and negative generation modes (unless hypothesis runs out of distinct inputs first:
   the count printed is what ran), half of them with path parameters that name the real objects
   above; checks ``not_a_server_error``, ``status_code_conformance``,
   ``content_type_conformance``, ``response_schema_conformance``;
2. the stateful phase: schemathesis's state machine over the OpenAPI links
   (server/api/links.py), ``--stateful-scenarios`` scenarios of at most ``--stateful-steps``
   steps, the same checks.

Prints, per backend and operation, the examples run, the status codes seen and each distinct
failure with a reproduction (method, path, body, status, the failed check, a curl command);
then ``server errors: N, schema violations: M`` per backend. Exit status 1 when any is nonzero.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/fuzz_api.py [--backend sqlite|postgres|both]
        [--examples 200] [--stateful-scenarios 100] [--stateful-steps 10]
        [--operations REGEX] [--exclude REGEX] [--postgres-url URL] [--json OUT]

``--operations`` / ``--exclude`` match ``"METHOD /path"`` (e.g. ``--operations '^GET /api/runs'``).
Postgres: a fresh database created on ``--postgres-url`` (default the 127.0.0.1:5432 trust-auth
server the tests use) and dropped at the end.
"""
from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from collections import defaultdict
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import httpx  # noqa: E402
import requests  # noqa: E402
import schemathesis  # noqa: E402
from hypothesis import HealthCheck, Phase, given, settings, strategies as st  # noqa: E402
from hypothesis.errors import Flaky, Unsatisfiable  # noqa: E402
from schemathesis import GenerationMode  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402
from schemathesis.core.errors import NoLinksFound  # noqa: E402
from schemathesis.core.failures import Failure, FailureGroup  # noqa: E402
from schemathesis.specs.openapi.checks import (content_type_conformance, response_schema_conformance,  # noqa: E402
                                               status_code_conformance)

from tests.server import postgres  # noqa: E402
from tests.server.rigdata import loaded_rig, rig_json, write_synth_rig  # noqa: E402
from tests.support.servers import serve_process  # noqa: E402

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance]
DEFAULT_POSTGRES = "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
# The zip upload (PUT /api/worker/runs/{run}/predictions) is sent as bytes, as octet-stream is.
schemathesis.serializer.alias("application/zip", "application/octet-stream")


@dataclass
class Finding:
    """One distinct failure: the check, the answer's status, and the smallest case that showed it."""

    check: str
    status: int
    method: str
    path: str
    body: str
    message: str
    curl: str
    count: int = 1


@dataclass
class Tally:
    examples: int = 0
    statuses: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    # answers that failed: 5xx ones (server errors), and the others that broke a check
    server_errors: int = 0
    violations: int = 0
    findings: dict[tuple[int, str], Finding] = field(default_factory=dict)


class Recorder:
    """Runs the checks on every answer and keeps counts and findings per operation (never raises:
    one failure does not stop the draws of an operation). Counts answers, not failed checks: a
    500 also breaks status_code_conformance, and is one server error."""

    def __init__(self):
        self.tallies: dict[str, Tally] = defaultdict(Tally)

    def validate(self, label: str, case, response, headers: dict, transport_kwargs=None, recorder=None) -> None:
        tally = self.tallies[label]
        tally.examples += 1
        tally.statuses[response.status_code] += 1
        try:
            case.validate_response(response, checks=CHECKS, headers=headers, transport_kwargs=transport_kwargs,
                                   recorder=recorder)
            return
        except FailureGroup as group:
            failures = list(group.exceptions)
        except Failure as failure:
            failures = [failure]
        if response.status_code >= 500:
            tally.server_errors += 1
        else:
            tally.violations += 1
        for failure in failures:
            self.add(tally, case, response, failure)

    @staticmethod
    def add(tally: Tally, case, response, failure: Failure) -> None:
        check = "not_a_server_error" if response.status_code >= 500 else failure.title
        key = (response.status_code, failure.title)
        body = _short(case.body)
        found = tally.findings.get(key)
        if found is not None:
            found.count += 1
            if len(body) >= len(found.body):  # keep the smallest reproduction
                return
        try:
            curl = case.as_curl_command()  # the token is filtered out of it by schemathesis
        except Exception as exc:  # noqa: BLE001 - a reproduction we cannot format is still reported
            curl = f"(no curl: {exc})"
        first = (failure.message or "").strip().splitlines()
        tally.findings[key] = Finding(check, response.status_code, case.method, case.formatted_path, body,
                                      f"{failure.title}: {first[0] if first else ''}"[:400], curl,
                                      found.count if found else 1)

    def totals(self) -> tuple[int, int]:
        return (sum(t.server_errors for t in self.tallies.values()), sum(t.violations for t in self.tallies.values()))


def _short(body) -> str:
    if body is None or type(body).__name__ == "NotSet":
        return ""
    text = body.decode("latin-1") if isinstance(body, bytes) else json.dumps(body, default=str)
    return text if len(text) <= 300 else text[:300] + f"... ({len(text)} chars)"


# --- the server and its data ------------------------------------------------------------------

def create_token(data_dir: Path, database_url: str, name: str, role: str) -> str:
    env = {**os.environ, "CROSSVIEW_DATA_DIR": str(data_dir), "CROSSVIEW_DATABASE_URL": database_url}
    done = subprocess.run([sys.executable, "-m", "crossview.cli", "token", "create", name, "--role", role],
                          env=env, capture_output=True, text=True, timeout=120, check=True)
    return done.stdout.strip().splitlines()[-1]


def populate(url: str, user: str, worker: str, synth: Path) -> dict:
    """A loaded rig, a comparison of four runs (succeeded with files, running, cancelled, queued)
    and a registered worker: the path parameters that name real objects."""
    api = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {user}"}, timeout=120)
    wapi = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {worker}"}, timeout=120)
    rig = loaded_rig(api, synth)
    comparison = api.post("/api/comparisons", json={
        "rig": rig["name"], "methods": ["no_aug", "cross"], "labeled": [1, 2],
        "base_spec": {"preset": "tiny", "iterations": 5}}).raise_for_status().json()
    runs = [r["id"] for r in comparison["runs"]]
    worker_id = wapi.post("/api/worker/register", json={"name": "fuzz-worker"}).raise_for_status().json()["id"]
    held = {}
    for _ in range(2):
        claim = wapi.post("/api/worker/claim", json={"worker": worker_id}).raise_for_status().json()
        run, attempt = claim["run"], claim["attempt"]
        lease = {"worker": worker_id, "attempt": attempt}
        wapi.post(f"/api/worker/runs/{run}/metrics", json={**lease, "points": [
            {"name": "loss/total", "iteration": i, "value": 1.0 / (i + 1)} for i in range(50)]}).raise_for_status()
        wapi.put(f"/api/worker/runs/{run}/log", json={**lease, "text": "log\n"}).raise_for_status()
        wapi.put(f"/api/worker/runs/{run}/checkpoint", params={**lease, "iteration": 5},
                 content=b"checkpoint").raise_for_status()
        held[run] = (attempt, claim["segment"])
    done_run = next(iter(held))
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        archive.writestr("predictions.json", json.dumps({"images": [], "annotations": []}))
    attempt = held[done_run][0]
    predictions = wapi.put(f"/api/worker/runs/{done_run}/predictions",
                           params={"worker": worker_id, "attempt": attempt}, content=buffer.getvalue(),
                           headers={"Content-Type": "application/zip"})
    result = {"metrics": {"iou": 0.5, "pixel_acc": 0.9}}
    if predictions.status_code == 200:
        result.update(predictions.json())
    wapi.post(f"/api/worker/runs/{done_run}/result", json={
        "worker": worker_id, "attempt": attempt, "state": "succeeded", "result": result})
    running = [r for r in held if r != done_run][0]
    queued = [r for r in runs if r not in held]
    api.post(f"/api/runs/{queued[0]}/cancel").raise_for_status()
    manifest = api.get(f"/api/rigs/{rig['id']}/manifest").raise_for_status().json()
    cams = [c["name"] for c in rig_json(synth)["cameras"]]
    image = next(iter(manifest["images"]), {}) if isinstance(manifest["images"], list) else {}
    api.close()
    wapi.close()
    return {"rig": rig["id"], "rig_name": rig["name"], "comparison": comparison["id"], "runs": runs,
            "done_run": done_run, "running": running, "running_attempt": held[running][0],
            "segment": held[running][1], "worker": worker_id, "camera": cams[0], "frame": 0,
            "digest": manifest["hash"], "sha256": image.get("sha256")}


def fixed_parameters(objects: dict, operation) -> list[dict]:
    """Path (and, for worker writes, query) overrides naming real objects, for ``operation``."""
    names = {p.name for p in operation.path_parameters}
    query = {p.name for p in operation.query}
    base = {"rig": str(objects["rig"]), "comparison": objects["comparison"], "camera": objects["camera"],
            "frame": objects["frame"], "digest": objects["digest"], "segment": objects["segment"]}
    if objects.get("sha256"):
        base["sha256"] = objects["sha256"]
    variants = []
    for run in (objects["running"], objects["done_run"], *objects["runs"]):
        path = {k: v for k, v in {**base, "run": run}.items() if k in names}
        lease = {"worker": objects["worker"], "attempt": objects["running_attempt"]}
        variants.append({"path_parameters": path or None,
                         "query": {k: v for k, v in lease.items() if k in query} or None})
        if "run" not in names:
            break
    return variants


# --- the two phases ---------------------------------------------------------------------------

def auth_for(path: str, user: str, worker: str) -> dict:
    return {"Authorization": f"Bearer {worker if path.startswith('/api/worker') else user}"}


def fuzz_operations(schema, url: str, user: str, worker: str, objects: dict, examples: int,
                    recorder: Recorder) -> None:
    session = requests.Session()
    for result in schema.get_all_operations():
        operation = result.ok()
        label = operation.label
        headers = auth_for(operation.path, user, worker)
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            strategies = [operation.as_strategy(generation_mode=mode, headers=headers)]
            strategies += [operation.as_strategy(generation_mode=mode, headers=headers, **fixed)
                           for fixed in fixed_parameters(objects, operation)]
            # Half the draws from the free strategy, half from those that name real objects.
            strategy = st.one_of(strategies[0], st.one_of(strategies[1:])) if len(strategies) > 1 else strategies[0]
            started = time.monotonic()

            @settings(max_examples=examples, deadline=None, derandomize=True, database=None,
                      phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))
            @given(case=strategy)
            def fuzz(case):
                response = case.call(base_url=url, session=session, headers=headers, timeout=60)
                recorder.validate(label, case, response, headers)

            before = recorder.tallies[label].examples
            note = ""
            try:
                fuzz()
            except Unsatisfiable:  # e.g. no parameter to make invalid: no negative case exists
                note = " (no more distinct inputs of this mode)"
            ran = recorder.tallies[label].examples - before
            print(f"  {label:<58} {mode.value:<8} {ran:>5} examples {time.monotonic() - started:6.1f} s{note}",
                  flush=True)


def fuzz_stateful(schema, url: str, user: str, worker: str, scenarios: int, steps: int,
                  recorder: Recorder) -> str:
    """Run ``scenarios`` scenarios; returns a note on how it went. The server's state moves under
    hypothesis (a rig created in one scenario makes the same draw a 409 in the next), which it
    may report as an inconsistent replay (Flaky): as schemathesis's own runner does, that counts
    as no failure, and the remaining scenarios run again from a fresh draw (at most 5 times)."""
    session = requests.Session()
    completed = [0]

    class Workflow(schema.as_state_machine()):
        def get_call_kwargs(self, case):
            return {"base_url": url, "session": session, "headers": auth_for(case.operation.path, user, worker),
                    "timeout": 60}

        def validate_response(self, response, case, additional_checks=None, **kwargs):
            label = f"stateful: {case.method.upper()} {case.operation.path}"
            recorder.validate(label, case, response, kwargs.get("headers") or {}, transport_kwargs=kwargs,
                              recorder=self.recorder)

        def teardown(self):
            completed[0] += 1
            super().teardown()

    try:
        Workflow()  # builds the rules: NoLinksFound when --operations / --exclude leave no link
    except NoLinksFound:
        return "no links among the selected operations"
    completed[0] = 0
    restarts = 0
    while True:
        try:
            # Not derandomized: a restart after a Flaky report must not replay the same draws.
            Workflow.run(settings=settings(max_examples=max(1, scenarios - completed[0]), stateful_step_count=steps,
                                           deadline=None, database=None, phases=[Phase.generate],
                                           suppress_health_check=list(HealthCheck)))
            break
        except Flaky as exc:
            restarts += 1
            print(f"  stateful: hypothesis reported an inconsistent replay ({type(exc).__name__}) after "
                  f"{completed[0]} scenarios; restart {restarts}", flush=True)
            if restarts >= 5 or completed[0] >= scenarios:
                break
    return f"{completed[0]} scenarios run, {restarts} restart(s) after an inconsistent replay"


def report(backend: str, recorder: Recorder) -> dict:
    print(f"\n== {backend}: per operation ==")
    out = {}
    for label in sorted(recorder.tallies):
        tally = recorder.tallies[label]
        codes = " ".join(f"{code}x{n}" for code, n in sorted(tally.statuses.items()))
        print(f"{label:<68} {tally.examples:>6}  {codes}")
        for finding in tally.findings.values():
            print(f"    FAIL {finding.check} ({finding.count}x): {finding.method} {finding.path} -> {finding.status}")
            if finding.body:
                print(f"         body: {finding.body}")
            print(f"         {finding.message}")
            print(f"         {finding.curl.splitlines()[0]}")
        out[label] = {"examples": tally.examples, "statuses": dict(tally.statuses),
                      "server_errors": tally.server_errors, "schema_violations": tally.violations,
                      "failures": [vars(f) for f in tally.findings.values()]}
    server, violations = recorder.totals()
    print(f"{backend}: server errors: {server}, schema violations: {violations}")
    return {"operations": out, "server_errors": server, "schema_violations": violations}


def run_backend(backend: str, args, synth: Path, stack: ExitStack) -> dict:
    tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix=f"fuzz-{backend}-")))
    data_dir = tmp / "data"
    if backend == "sqlite":
        database_url = f"sqlite:///{tmp / 'crossview.db'}"
    else:
        database_url = stack.enter_context(postgres.fresh_database(args.postgres_url))
    user = create_token(data_dir, database_url, "fuzzer", "user")
    worker = create_token(data_dir, database_url, "fuzz-worker", "worker")
    url = stack.enter_context(serve_process(data_dir, database_url, "--workers", "0", "--log-level", "warning",
                                            timeout=120))
    objects = populate(url, user, worker, synth)
    schema = schemathesis.openapi.from_dict(httpx.get(f"{url}/openapi.json").json())
    # --operations / --exclude match the operation's label, "METHOD /path".
    if args.operations:
        schema = schema.include(name_regex=args.operations)
    if args.exclude:
        schema = schema.exclude(name_regex=args.exclude)
    recorder = Recorder()
    print(f"\n== {backend}: {url}, {args.examples} examples per operation and mode ==", flush=True)
    started = time.monotonic()
    fuzz_operations(schema, url, user, worker, objects, args.examples, recorder)
    per_operation_s = time.monotonic() - started
    report(f"{backend} (per-operation phase)", recorder)  # printed now too: the stateful phase may take long
    stateful_s, note = 0.0, "not run"
    if args.stateful_scenarios > 0:
        print(f"== {backend}: stateful, {args.stateful_scenarios} scenarios of <= {args.stateful_steps} steps ==",
              flush=True)
        started = time.monotonic()
        note = fuzz_stateful(schema, url, user, worker, args.stateful_scenarios, args.stateful_steps, recorder)
        stateful_s = time.monotonic() - started
    result = report(backend, recorder)
    result.update(seconds_per_operation_phase=round(per_operation_s, 1), seconds_stateful=round(stateful_s, 1),
                  stateful=note)
    print(f"{backend}: {per_operation_s:.0f} s per-operation phase, {stateful_s:.0f} s stateful phase ({note})")
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", choices=["sqlite", "postgres", "both"], default="both")
    parser.add_argument("--examples", type=int, default=200, help="examples per operation and generation mode")
    parser.add_argument("--stateful-scenarios", type=int, default=100, help="scenarios of the stateful phase (0: none)")
    parser.add_argument("--stateful-steps", type=int, default=10, help="most steps per stateful scenario")
    parser.add_argument("--operations", help="only operations whose 'METHOD /path' matches this regex")
    parser.add_argument("--exclude", help="leave out operations whose 'METHOD /path' matches this regex")
    parser.add_argument("--postgres-url", default=os.environ.get("CROSSVIEW_TEST_POSTGRES_URL", DEFAULT_POSTGRES))
    parser.add_argument("--json", type=Path, help="write the results here as JSON")
    args = parser.parse_args(argv)
    backends = ["sqlite", "postgres"] if args.backend == "both" else [args.backend]
    results = {}
    with ExitStack() as stack:
        synth = write_synth_rig(Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fuzz-rig-"))) / "rig")
        for backend in backends:
            with ExitStack() as per_backend:
                results[backend] = run_backend(backend, args, synth, per_backend)
    print()
    bad = 0
    for backend, result in results.items():
        print(f"{backend}: server errors: {result['server_errors']}, schema violations: {result['schema_violations']}")
        bad += result["server_errors"] + result["schema_violations"]
    if args.json:
        args.json.write_text(json.dumps({"args": {k: (str(v) if isinstance(v, Path) else v)
                                                  for k, v in vars(args).items()}, "results": results}, indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
