"""Comparisons: a grid of runs (methods x labeled views) on a rig's current manifest; its Table 1."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Response, status

from crossview.server.api.deps import ServicesDep, UserDep
from crossview.server.api.errors import ERRORS, ErrorRead
from crossview.server.api.schemas.bounds import MAX_INT, Count, Id
from crossview.server.api.schemas.runs import (ComparisonCreate, ComparisonMetricsRead, ComparisonRelaunch, ComparisonPage, ComparisonRead, MetricsRead,
                                ResultsRead)

router = APIRouter(prefix="/api/comparisons", tags=["comparisons"], responses=ERRORS)
ComparisonId = Id
NOT_FOUND = {404: {"model": ErrorRead, "description": "no such comparison"}}


def _store(services):
    from crossview.server.store.comparisons import ComparisonStore

    return ComparisonStore(services.db, services.runs)


def _check_init(services, base_spec: dict) -> None:
    """``init: run:ID`` names a run with a checkpoint (server/services/init_source.py), or 422."""
    from crossview.server.services.init_source import check_init_source
    from crossview.server.store.worker_runs import WorkerRunStore

    check_init_source(base_spec, services.runs, WorkerRunStore(services.db, services.blobs))


@router.post("", response_model=ComparisonRead, status_code=status.HTTP_201_CREATED,
             responses={404: {"model": ErrorRead, "description": "no such rig"},
                        409: {"model": ErrorRead, "description": "the rig changed while the comparison was created"},
                        422: {"model": ErrorRead, "description": "a bad field, in the body or in any cell's spec; "
                                                                 "nothing is created"}})
def create_comparison(body: ComparisonCreate, services: ServicesDep, _: UserDep) -> ComparisonRead:
    """One queued run per cell, on the rig's current manifest (the runs record its hash). Every
    cell is validated first; one bad cell and nothing is created."""
    from crossview.server.services.comparison_grid import plan_grid

    rig = services.rigs.get(body.rig)
    manifest = services.rigs.manifest(rig.id, rig.manifest_version)
    cells = plan_grid(manifest, rig.name, body.base_spec, methods=body.methods, labeled=body.labeled,
                      label_pool=body.label_pool,
                      cells=[c.model_dump() for c in body.cells] if body.cells is not None else None)
    _check_init(services, body.base_spec)
    return ComparisonRead.of(_store(services).create(manifest, body.name, body.base_spec, cells),
                             max_attempts=services.settings.max_attempts)


@router.post("/{comparison}/relaunch", response_model=ComparisonRead, status_code=status.HTTP_201_CREATED,
             responses={**NOT_FOUND,
                        409: {"model": ErrorRead, "description": "nothing to add: no new masks since the "
                                                                 "comparison's manifest, or every camera already labeled"},
                        422: {"model": ErrorRead, "description": "a bad field, or an added camera without a mask "
                                                                 "in the run's frames; nothing is created"}})
def relaunch_comparison(comparison: ComparisonId, body: ComparisonRelaunch, services: ServicesDep,
                        _: UserDep) -> ComparisonRead:
    """A new comparison: the same methods, seeds and base spec as ``comparison``, on its rig's latest
    manifest, each run's labeled cameras its old ones plus ``add_labeled`` (default: the cameras
    whose masks were added since the comparison's manifest). docs/suggest.md "Label, then launch"."""
    from crossview.server.services.comparison_grid import cameras_with_new_masks, plan_grid, relaunch_cells

    old = _store(services).get(comparison)
    rig = services.rigs.get(old.rig_id)
    manifest = services.rigs.manifest(rig.id, rig.manifest_version)
    add = body.add_labeled
    if add is None:
        add = cameras_with_new_masks(services.rigs.manifest(rig.id, old.manifest_version), manifest)
        if not add:
            raise HTTPException(status.HTTP_409_CONFLICT, f"comparison {comparison}: rig {rig.name!r} has no mask "
                                f"added since manifest version {old.manifest_version} (upload the new masks "
                                "first, or name add_labeled)")
    if all(set(add) <= set(run.labeled_cameras) for run in old.runs):
        raise HTTPException(status.HTTP_409_CONFLICT, f"comparison {comparison}: cameras {list(add)} are labeled "
                            "in every run already; nothing to add")
    cells = plan_grid(manifest, rig.name, old.base_spec, methods=None, labeled=None, label_pool="half",
                      cells=relaunch_cells(old.runs, manifest, list(add)))
    _check_init(services, old.base_spec)
    name = body.name or f"{old.name or f'comparison {comparison}'} + {', '.join(add)}"[:255]
    return ComparisonRead.of(_store(services).create(manifest, name, old.base_spec, cells),
                             max_attempts=services.settings.max_attempts)


@router.get("", response_model=ComparisonPage)
def list_comparisons(services: ServicesDep, _: UserDep,
                     rig: Annotated[Id | None, Query(description="only this rig's")] = None,
                     cursor: Annotated[Count | None, Query(description="next_cursor of the "
                                                         "previous page")] = None,
                     limit: Annotated[int, Query(ge=1, le=200)] = 50) -> ComparisonPage:
    page = _store(services).list(rig_id=rig, after=cursor, limit=limit + 1)
    more = len(page) > limit
    page = page[:limit]
    cap = services.settings.max_attempts
    return ComparisonPage(comparisons=[ComparisonRead.of(c, max_attempts=cap) for c in page],
                          next_cursor=page[-1].id if more else None)


@router.get("/{comparison}", response_model=ComparisonRead, responses=NOT_FOUND)
def read_comparison(comparison: ComparisonId, services: ServicesDep, _: UserDep) -> ComparisonRead:
    return ComparisonRead.of(_store(services).get(comparison), max_attempts=services.settings.max_attempts)


@router.get("/{comparison}/results", response_model=ResultsRead, responses=NOT_FOUND)
def comparison_results(comparison: ComparisonId, services: ServicesDep, _: UserDep) -> ResultsRead:
    """The paper's Table 1 (methods x labeled counts, IoU and pixel accuracy, per-camera detail),
    filled in as runs succeed."""
    from crossview.server.api.results import results

    return results(_store(services).get(comparison))


@router.get("/{comparison}/results.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}, "description": "IoU and pixel accuracy per method"},
                       **NOT_FOUND})
def comparison_plot(comparison: ComparisonId, services: ServicesDep, _: UserDep) -> Response:
    from crossview.server.api.results import results_png

    record = _store(services).get(comparison)
    title = record.name or f"comparison {record.id}"
    return Response(results_png(record, title), media_type="image/png", headers={"Cache-Control": "no-cache"})


@router.get("/{comparison}/metrics", response_model=ComparisonMetricsRead,
            responses={**NOT_FOUND, 422: {"model": ErrorRead, "description": "a bad query field, or runs not in "
                                                                              "this comparison"}})
def comparison_metrics(comparison: ComparisonId, services: ServicesDep, _: UserDep,
                       names: Annotated[list[str] | None, Query(description="metric names (repeat, or comma "
                                                                "separated); default all")] = None,
                       max_points: Annotated[int, Query(ge=1, le=2000, description="buckets per series at most; "
                                                        "each keeps its min, max and last value")] = 300,
                       runs: Annotated[list[str] | None, Query(description="only these runs of the comparison "
                                                               "(ids, repeat or comma separated); default all")]
                       = None) -> Response:
    """Every run's series in one answer, downsampled as ``/api/runs/{run}/metrics`` does: what the
    comparison page draws, without a request per run."""
    from crossview.server.api.routes.runs import metric_names, series_read
    from crossview.server.store.metrics import comparison_series

    wanted_runs = None
    if runs is not None:
        try:
            wanted_runs = [int(r) for item in runs for r in item.split(",") if r.strip()]
        except ValueError:
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, [{
                "loc": ["query", "runs"], "type": "int_parsing",
                "msg": "runs: run ids, comma separated (e.g. runs=3,4,7)"}]) from None
        if any(not 1 <= r <= MAX_INT for r in wanted_runs):
            raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, [{
                "loc": ["query", "runs"], "type": "value_error", "msg": f"runs: run ids are 1 to {MAX_INT}"}])
    by_run = comparison_series(services.db, comparison, metric_names(names), max_points, wanted_runs)
    body = ComparisonMetricsRead.model_construct(comparison=comparison, max_points=max_points, runs=[
        MetricsRead.model_construct(run=run, max_points=max_points, series=series_read(series))
        for run, series in by_run.items()])
    # Unvalidated on the way out, as /api/runs/{run}/metrics (200 runs x 2 series x 300 points).
    return Response(body.model_dump_json(), media_type="application/json")
