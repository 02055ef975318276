"""A comparison's Table 1 from its runs' results, with the same table text and plot as
``crossview compare`` (:func:`crossview.compare.format_table`, :func:`crossview.compare.plot`)."""
from __future__ import annotations

import io
import threading

from crossview.server.api.schemas.runs import CameraScores, ResultCell, ResultRow, ResultsRead, readable_result
from crossview.server.core.run_states import RunState
from crossview.server.store.comparisons import ComparisonRecord

SCORES = ("iou", "pixel_acc", "iou_full", "pixel_acc_full", "views")
_pyplot = threading.Lock()  # pyplot keeps global state; requests are served from a thread pool


def result_rows(comparison: ComparisonRecord) -> list[dict]:
    """The rows ``crossview compare`` keeps per run (method, labeled, scores), succeeded runs only."""
    rows = []
    for run in comparison.runs:
        result, _ = readable_result(run.result)  # an unreadable one (an older server's row) is no result
        if run.state != RunState.SUCCEEDED or not result:
            continue
        overall = result.get("metrics") or {}
        rows.append({"method": run.method, "labeled": len(run.labeled_cameras), "run": run.id,
                     **{k: overall.get(k) for k in SCORES}})
    return rows


def results(comparison: ComparisonRecord) -> ResultsRead:
    from crossview.compare import format_table

    rows = result_rows(comparison)
    done = {(r["method"], r["labeled"]): r for r in rows}
    cells = []
    for run in comparison.runs:
        stored, error = readable_result(run.result)
        result = (stored or {}) if run.state == RunState.SUCCEEDED else {}
        overall = result.get("metrics") or {}
        per_camera = {name: CameraScores(**{k: v.get(k) for k in SCORES})
                      for name, v in (result.get("per_camera") or {}).items()}
        cells.append(ResultCell(method=run.method, labeled=len(run.labeled_cameras),
                                labeled_cameras=run.labeled_cameras, run=run.id, state=run.state,
                                per_camera=per_camera, result_error=error, **{k: overall.get(k) for k in SCORES}))
    table_rows = [ResultRow(method=m, iou=[(done.get((m, k)) or {}).get("iou") for k in comparison.labeled],
                            pixel_acc=[(done.get((m, k)) or {}).get("pixel_acc") for k in comparison.labeled])
                  for m in comparison.methods]
    return ResultsRead(comparison=comparison.id, methods=comparison.methods, labeled=comparison.labeled,
                       complete=bool(cells) and all(c.state == RunState.SUCCEEDED for c in cells), rows=table_rows,
                       cells=cells, table=format_table(rows, comparison.methods, comparison.labeled))


def results_png(comparison: ComparisonRecord, title: str) -> bytes:
    """IoU and pixel accuracy against labeled views per method (matplotlib, Agg)."""
    from crossview.compare import plot

    buffer = io.BytesIO()
    with _pyplot:
        plot(result_rows(comparison), comparison.methods, comparison.labeled, buffer, title)
    return buffer.getvalue()
