"""OpenAPI links (``responses.<code>.links``) from the operations that create or hand out an
object to the operations that take it: a client, or schemathesis's stateful phase
(benchmarks/fuzz_api.py, tests/server/test_openapi_links.py), can follow them from a created
rig to its frames, from a comparison to its runs, from a claim to the worker's writes.

FastAPI has no way to declare links, so ``add_links`` post-processes the generated schema
(server/api/app.py). A link names its target by ``operationId``, looked up here from the
target's method and path, so a renamed route function cannot leave a dangling link: a missing
operation raises at the first ``/openapi.json``.
"""
from __future__ import annotations

from typing import Any

RIG_ID = {"path.rig": "$response.body#/id"}
RUN_OF_COMPARISON = {"path.run": "$response.body#/runs/0/id"}
LEASE = {"worker": "$request.body#/worker", "attempt": "$response.body#/attempt"}
LEASE_QUERY = {"path.run": "$response.body#/run", "query.worker": "$request.body#/worker",
               "query.attempt": "$response.body#/attempt"}

# (source method, source path, status) -> [(link name, target method, target path, parameters, request body)]
LINKS: dict[tuple[str, str, str], list[tuple[str, str, str, dict, dict | None]]] = {
    ("post", "/api/rigs", "201"): [
        ("GetRig", "get", "/api/rigs/{rig}", RIG_ID, None),
        ("UpdateRig", "patch", "/api/rigs/{rig}", RIG_ID, None),
        ("DeleteRig", "delete", "/api/rigs/{rig}", RIG_ID, None),
        ("UploadCalibration", "post", "/api/rigs/{rig}/calibration", RIG_ID, None),
        ("ListCameras", "get", "/api/rigs/{rig}/cameras", RIG_ID, None),
        ("EstimateRoi", "post", "/api/rigs/{rig}/roi/estimate", RIG_ID, None),
        ("GetManifest", "get", "/api/rigs/{rig}/manifest", RIG_ID, None),
        ("ListManifests", "get", "/api/rigs/{rig}/manifests", RIG_ID, None),
        ("UploadFrames", "post", "/api/rigs/{rig}/frames", RIG_ID, None),
        ("ListFrames", "get", "/api/rigs/{rig}/frames", RIG_ID, None),
        ("UploadVideos", "post", "/api/rigs/{rig}/videos", RIG_ID, None),
        ("UploadMasks", "post", "/api/rigs/{rig}/masks", RIG_ID, None),
        ("ListMasks", "get", "/api/rigs/{rig}/masks", RIG_ID, None),
        ("CheckRig", "get", "/api/rigs/{rig}/check", RIG_ID, None),
        ("ListComparisonsOfRig", "get", "/api/comparisons", {"query.rig": "$response.body#/id"}, None),
    ],
    ("patch", "/api/rigs/{rig}", "200"): [
        ("GetRig", "get", "/api/rigs/{rig}", RIG_ID, None),
    ],
    ("get", "/api/rigs/{rig}/manifest", "200"): [
        ("GetManifestByHash", "get", "/api/manifests/{digest}", {"path.digest": "$response.body#/hash"}, None),
    ],
    ("post", "/api/comparisons", "201"): [
        ("GetComparison", "get", "/api/comparisons/{comparison}", {"path.comparison": "$response.body#/id"}, None),
        ("GetResults", "get", "/api/comparisons/{comparison}/results", {"path.comparison": "$response.body#/id"},
         None),
        ("GetResultsPng", "get", "/api/comparisons/{comparison}/results.png",
         {"path.comparison": "$response.body#/id"}, None),
        ("GetComparisonMetrics", "get", "/api/comparisons/{comparison}/metrics",
         {"path.comparison": "$response.body#/id"}, None),
        ("GetRun", "get", "/api/runs/{run}", RUN_OF_COMPARISON, None),
        ("CancelRun", "post", "/api/runs/{run}/cancel", RUN_OF_COMPARISON, None),
        ("RetryRun", "post", "/api/runs/{run}/retry", RUN_OF_COMPARISON, None),
        ("GetRunMetrics", "get", "/api/runs/{run}/metrics", RUN_OF_COMPARISON, None),
        ("GetRunLog", "get", "/api/runs/{run}/log", RUN_OF_COMPARISON, None),
        ("GetRecording", "get", "/api/runs/{run}/recording.rrd", RUN_OF_COMPARISON, None),
        ("GetCheckpoint", "get", "/api/runs/{run}/checkpoint", RUN_OF_COMPARISON, None),
        ("GetPredictions", "get", "/api/runs/{run}/predictions", RUN_OF_COMPARISON, None),
    ],
    ("post", "/api/runs/{run}/cancel", "200"): [
        ("RetryRun", "post", "/api/runs/{run}/retry", {"path.run": "$request.path.run"}, None),
        ("GetRun", "get", "/api/runs/{run}", {"path.run": "$request.path.run"}, None),
    ],
    ("post", "/api/worker/register", "201"): [
        ("Claim", "post", "/api/worker/claim", {}, {"worker": "$response.body#/id"}),
    ],
    ("post", "/api/worker/claim", "200"): [
        ("Heartbeat", "post", "/api/worker/runs/{run}/heartbeat", {"path.run": "$response.body#/run"}, LEASE),
        ("InitCheckpoint", "post", "/api/worker/runs/{run}/init", {"path.run": "$response.body#/run"}, LEASE),
        ("SendMetrics", "post", "/api/worker/runs/{run}/metrics", {"path.run": "$response.body#/run"}, LEASE),
        ("SendRecording", "put", "/api/worker/runs/{run}/recording/{segment}",
         {**LEASE_QUERY, "path.segment": "$response.body#/segment"}, None),
        ("SendCheckpoint", "put", "/api/worker/runs/{run}/checkpoint", LEASE_QUERY, None),
        ("SendPredictions", "put", "/api/worker/runs/{run}/predictions", LEASE_QUERY, None),
        ("SendLog", "put", "/api/worker/runs/{run}/log", {"path.run": "$response.body#/run"}, LEASE),
        ("Release", "post", "/api/worker/runs/{run}/release", {"path.run": "$response.body#/run"}, LEASE),
        ("SendResult", "post", "/api/worker/runs/{run}/result", {"path.run": "$response.body#/run"}, LEASE),
    ],
}


def add_links(schema: dict[str, Any]) -> dict[str, Any]:
    """Add :data:`LINKS` to the OpenAPI ``schema`` in place (and return it). KeyError naming the
    operation when a source, a target or a source's status code is not in the schema."""
    paths = schema["paths"]

    def operation(method: str, path: str) -> dict[str, Any]:
        try:
            return paths[path][method]
        except KeyError:
            raise KeyError(f"OpenAPI link names {method.upper()} {path}, which the app does not have") from None

    for (method, path, status), links in LINKS.items():
        responses = operation(method, path)["responses"]
        if status not in responses:
            raise KeyError(f"OpenAPI link from {method.upper()} {path} {status}: the operation has no such response")
        target_links = responses[status].setdefault("links", {})
        for name, target_method, target_path, parameters, body in links:
            link: dict[str, Any] = {"operationId": operation(target_method, target_path)["operationId"]}
            if parameters:
                link["parameters"] = dict(parameters)
            if body is not None:
                link["requestBody"] = dict(body)
            target_links[name] = link
    return schema
