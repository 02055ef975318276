"""``Client``: one crossview server's REST API as Python methods with typed answers
(crossview/client/models.py). What ``crossview push``, ``compare --server``, ``pull`` and ``runs``
do, they do through it.

httpx is imported when a Client is made, not with this module, so the command line stays light
to import (crossview/commands/__init__.py).
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from crossview.client.errors import ClientError, NotFound, ServerUnreachable, error_of
from crossview.client.files import (folder_files, ignore_files, replace_predictions, rig_name, write_atomic,
                                    write_json)
from crossview.client.models import Check, Comparison, Metrics, Pulled, Results, Rig, Run

DEFAULT_TIMEOUT = 120.0
# What a run may have produced, as GET /api/runs/{run}/<path> serves it, and the file pull writes.
DOWNLOADS = {"recording": ("recording.rrd", "run.rrd"), "checkpoint": ("checkpoint", "checkpoint.pt"),
             "log": ("log", "log.txt"), "predictions": ("predictions", "predictions.zip")}


class Client:
    """A crossview server at ``url``, with a user token (default ``$CROSSVIEW_TOKEN``).

    Use it in a ``with`` block, or call :meth:`close`. Every method raises ApiError (NotFound on a
    404) when the server refuses, ServerUnreachable when it does not answer.
    """

    def __init__(self, url: str, token: str | None = None, *, timeout: float = DEFAULT_TIMEOUT):
        import httpx

        self._httpx = httpx
        self.url = url.rstrip("/")
        token = token if token is not None else os.environ.get("CROSSVIEW_TOKEN")
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout)

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def __repr__(self) -> str:
        return f"Client({self.url!r})"

    # -- HTTP ----------------------------------------------------------------------------------

    def request(self, method: str, path: str, what: str, *, ok: Sequence[int] = (200, 201, 204), **kwargs):
        """``method path``; its httpx answer when its status is in ``ok``, else ApiError naming ``what``."""
        try:
            reply = self._http.request(method, path, **kwargs)
        except self._httpx.HTTPError as exc:
            raise ServerUnreachable(what, self.url, str(exc) or type(exc).__name__) from None
        if reply.status_code not in ok:
            raise error_of(what, reply.status_code, reply.content, reply.text)
        return reply

    def _json(self, method: str, path: str, what: str, **kwargs) -> Any:
        return self.request(method, path, what, **kwargs).json()

    def _pages(self, path: str, key: str, what: str, params: dict) -> list[dict]:
        """Every item of a paged list (``next_cursor``), in order."""
        items, cursor = [], None
        while True:
            page = self._json("GET", path, what, params={**params, **({"cursor": cursor} if cursor else {})})
            items.extend(page[key])
            cursor = page.get("next_cursor")
            if cursor is None:
                return items

    def download(self, run: int, what: str, path: str | Path) -> int:
        """Stream the run's ``what`` (recording, checkpoint, log or predictions) into ``path``, whole
        or not at all; the bytes written. NotFound when the run has none yet."""
        if what not in DOWNLOADS:
            raise ValueError(f"what: expected one of {', '.join(DOWNLOADS)}, got {what!r}")
        path = Path(path)
        try:
            with self._http.stream("GET", f"/api/runs/{run}/{DOWNLOADS[what][0]}") as reply:
                if reply.status_code != 200:
                    reply.read()
                    raise error_of(what, reply.status_code, reply.content, reply.text)
                return write_atomic(path, reply.iter_bytes())
        except self._httpx.HTTPError as exc:
            raise ServerUnreachable(what, self.url, str(exc) or type(exc).__name__) from None

    def download_recording(self, run: int, path: str | Path) -> int:
        return self.download(run, "recording", path)

    def download_checkpoint(self, run: int, path: str | Path) -> int:
        return self.download(run, "checkpoint", path)

    # -- the service ---------------------------------------------------------------------------

    def health(self) -> dict:
        return self._json("GET", "/api/health", "health")

    # -- rigs ----------------------------------------------------------------------------------

    def rigs(self) -> list[Rig]:
        return [Rig.of(r) for r in self._json("GET", "/api/rigs", "list rigs")]

    def rig(self, rig: int | str) -> Rig:
        """A rig by id or name."""
        return Rig.of(self._json("GET", f"/api/rigs/{rig}", f"read rig {rig!r}"))

    def create_rig(self, name: str, roi: dict | None = None) -> Rig:
        body = {"name": name, **({"roi": roi} if roi is not None else {})}
        return Rig.of(self._json("POST", "/api/rigs", f"create rig {name!r}", json=body))

    def delete_rig(self, rig: int | str) -> None:
        self.request("DELETE", f"/api/rigs/{rig}", f"delete rig {rig!r}")

    def upload_calibration(self, rig: int | str, path: str | Path) -> dict:
        """A calibration file (rig.json, or any format of docs/calibration-formats.md): a new manifest."""
        path = Path(path)
        with open(path, "rb") as fh:
            return self._json("POST", f"/api/rigs/{rig}/calibration", f"calibration {path}",
                              files=[("files", (path.name, fh, "application/octet-stream"))])

    def upload(self, rig: int | str, kind: str, files: Sequence[tuple[str, int, Path]]) -> dict:
        """Images (``kind="frames"``), masks (``"masks"``) or ignore masks (``"ignore"``: PNGs of
        views' ignored pixels, beside masks the rig has) of (camera, frame, path) in one request."""
        if kind not in ("frames", "masks", "ignore"):
            raise ValueError(f"kind: expected 'frames', 'masks' or 'ignore', got {kind!r}")
        noun = {"frames": "images", "masks": "masks", "ignore": "ignore masks"}[kind]
        what = f"{noun} {files[0][2]}..{files[-1][2].name}"
        handles = [open(p, "rb") for _, _, p in files]
        data = {"camera": [c for c, _, _ in files], "frame": [str(f) for _, f, _ in files]}
        if kind == "ignore":
            data["kind"] = ["ignore"] * len(files)
        try:
            return self._json("POST", f"/api/rigs/{rig}/{'frames' if kind == 'frames' else 'masks'}", what,
                              files=[("files", (p.name, fh, "application/octet-stream"))
                                     for (_, _, p), fh in zip(files, handles)], data=data)
        finally:
            for fh in handles:
                fh.close()

    def push(self, folder: str | Path, name: str | None = None, *, batch: int = 16,
             progress: Callable[[int, int], None] | None = None) -> Rig:
        """Upload a rig folder (rig.json, images/<camera>/<frame>.png, masks/...) as a new rig.

        Its calibration, then every image and mask, ``batch`` files a request; ``progress(done,
        total)`` after each request. Named ``name``, else rig.json's name, else the folder's. A
        refusal after the rig was made says so (the rig keeps what was uploaded before)."""
        from crossview.formats.rig_folder import read_rig_json

        folder = Path(folder)
        rig_json = folder / "rig.json"
        if not rig_json.is_file():
            raise FileNotFoundError(f"{folder} has no rig.json")
        if batch < 1:
            raise ValueError(f"batch: must be >= 1, got {batch}")
        cameras = read_rig_json(rig_json).names  # camera names are names: refused before any request
        images = folder_files(folder, "images", cameras)
        masks = folder_files(folder, "masks", cameras)
        ignores = ignore_files(folder, cameras, masks)
        name = rig_name(folder, json.loads(rig_json.read_text()), name)
        rig = self.create_rig(name)
        total, done = len(images) + len(masks) + len(ignores), 0
        try:
            self.upload_calibration(rig.id, rig_json)
            # Ignore masks last: each goes beside a mask the rig then has.
            for kind, files in (("frames", images), ("masks", masks), ("ignore", ignores)):
                for start in range(0, len(files), batch):
                    part = files[start:start + batch]
                    self.upload(rig.id, kind, part)
                    done += len(part)
                    if progress is not None:
                        progress(done, total)
        except ClientError as exc:  # refused, or the server went away: the rig stays, say so
            exc.args = (f"{exc} (rig {rig.id} {name!r} was created and holds what was uploaded before)",)
            raise
        return self.rig(rig.id)

    # -- comparisons ---------------------------------------------------------------------------

    def compare(self, rig: int | str, *, methods: Iterable[str] | None = None, labeled: Iterable[int] | None = None,
                label_pool: str | Sequence[str] = "half", base_spec: dict | None = None, name: str = "",
                cells: Sequence[dict] | None = None) -> Comparison:
        """Submit a comparison: the methods x labeled-counts grid (or explicit ``cells``) on the
        rig's latest manifest, every run with ``base_spec``'s fields (docs/spec.md)."""
        body: dict[str, Any] = {"rig": str(rig), "name": name, "base_spec": base_spec or {},
                                "label_pool": label_pool if isinstance(label_pool, str) else list(label_pool)}
        if methods is not None:
            body["methods"] = list(methods)
        if labeled is not None:
            body["labeled"] = list(labeled)
        if cells is not None:
            body["cells"] = list(cells)
        return Comparison.of(self._json("POST", "/api/comparisons", f"submit the comparison on rig {rig!r}",
                                        json=body))

    def comparisons(self, rig: int | None = None) -> list[Comparison]:
        params = {"rig": rig} if rig is not None else {}
        return [Comparison.of(c) for c in self._pages("/api/comparisons", "comparisons", "list comparisons", params)]

    def comparison(self, comparison: int) -> Comparison:
        return Comparison.of(self._json("GET", f"/api/comparisons/{comparison}", f"follow comparison {comparison}"))

    def wait(self, comparison: int, *, poll: float = 2.0, timeout: float | None = None,
             on_change: Callable[[Comparison], None] | None = None) -> Comparison:
        """The comparison once every run is final; ``on_change`` sees each new count of states.
        TimeoutError after ``timeout`` seconds."""
        deadline = None if timeout is None else time.monotonic() + timeout
        last = None
        while True:
            current = self.comparison(comparison)
            if current.states != last and on_change is not None:
                on_change(current)
            last = current.states
            if current.finished:
                return current
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"comparison {comparison} not finished after {timeout} s: {current.states}")
            time.sleep(poll)

    def results(self, comparison: int) -> Results:
        """Table 1 (cells of runs that have not succeeded are null)."""
        return Results.of(self._json("GET", f"/api/comparisons/{comparison}/results",
                                     f"results of comparison {comparison}"))

    def results_png(self, comparison: int) -> bytes:
        return self.request("GET", f"/api/comparisons/{comparison}/results.png", f"plot of comparison {comparison}").content

    # -- runs ----------------------------------------------------------------------------------

    def runs(self, comparison: int | None = None, state: str | None = None, rig: int | None = None) -> list[Run]:
        """Every run (of a comparison, of a rig, in a state), in id order, as the runs table lists them."""
        params = {k: v for k, v in {"comparison": comparison, "rig": rig, "state": state}.items() if v is not None}
        return [Run.of(r) for r in self._pages("/api/runs", "runs", "list runs", {**params, "limit": 1000})]

    def run(self, run: int) -> Run:
        return Run.of(self._json("GET", f"/api/runs/{run}", f"read run {run}"))

    def suggestions(self, run: int, count: int = 10) -> dict:
        """The views of the run's rig to label next (GET /api/runs/{run}/suggestions; docs/suggest.md)."""
        return self._json("GET", f"/api/runs/{run}/suggestions", f"read run {run}'s suggestions",
                          params={"count": count})

    def relaunch(self, comparison: int, add_labeled: Sequence[str] | None = None, name: str = "") -> Comparison:
        """The same comparison on its rig's latest manifest with more labeled cameras (POST
        /api/comparisons/{id}/relaunch; docs/suggest.md "Label, then launch")."""
        body = {"name": name} | ({"add_labeled": list(add_labeled)} if add_labeled is not None else {})
        return Comparison.of(self._json("POST", f"/api/comparisons/{comparison}/relaunch",
                                        f"relaunch comparison {comparison}", json=body))

    def cancel(self, run: int) -> Run:
        return Run.of(self._json("POST", f"/api/runs/{run}/cancel", f"cancel run {run}"))

    def retry(self, run: int) -> Run:
        return Run.of(self._json("POST", f"/api/runs/{run}/retry", f"retry run {run}"))

    def metrics(self, run: int, names: Sequence[str] | None = None, *, max_points: int = 1000) -> Metrics:
        """Every metric series of the run (or ``names``), at most ``max_points`` buckets each."""
        params: dict[str, Any] = {"max_points": max_points}
        if names:
            params["names"] = ",".join(names)
        return Metrics.of(self._json("GET", f"/api/runs/{run}/metrics", "metrics", params=params))

    def pull(self, run: int, out: str | Path, *, log: Callable[[str], None] | None = None) -> Pulled:
        """Write the run's results into ``out`` (docs/service.md "crossview pull": run.json,
        spec.json, result.json, metrics.json, run.rrd, checkpoint.pt, log.txt, predictions/), each
        file whole or not at all; what it has not produced yet is in ``missing``."""
        say = log or (lambda line: None)
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        record = self.run(run)
        say(f"run {run}: {record.method} L{record.labeled}, {record.state}")
        files: dict[str, Path] = {}
        write_json(out / "run.json", {k: v for k, v in record.raw.items() if k not in ("spec", "result")})
        write_json(out / "spec.json", record.spec)
        files["run.json"], files["spec.json"] = out / "run.json", out / "spec.json"
        if record.result is not None:
            write_json(out / "result.json", record.result)
            files["result.json"] = out / "result.json"
        write_json(out / "metrics.json", self.metrics(run, max_points=100_000).raw)
        files["metrics.json"] = out / "metrics.json"
        missing: dict[str, str] = {}
        for what, (_, file) in DOWNLOADS.items():
            try:
                size = self.download(run, what, out / file)
            except NotFound as exc:
                missing[what] = exc.message
                say(f"  {what}: none ({exc.message})")
                continue
            say(f"  {what}: {out / file} ({size} bytes)")
            if what == "predictions":
                files["predictions"] = replace_predictions(out / file, out)
            else:
                files[file] = out / file
        return Pulled(run=record, folder=out, files=files, missing=missing)

    # -- the check -----------------------------------------------------------------------------

    def check(self, rig: int | str, frame: int | None = None, *, version: int | None = None, wait: bool = True,
              poll: float = 1.0, timeout: float | None = None) -> Check:
        """The server's calibration-and-mask check of the rig's manifest (default the latest) at
        ``frame``; with ``wait``, polled until it is done or failed."""
        params = {k: v for k, v in {"frame": frame, "version": version}.items() if v is not None}
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            answer = Check.of(self._json("GET", f"/api/rigs/{rig}/check", f"check rig {rig!r}", params=params,
                                         ok=(200, 202)))
            if not wait or answer.state not in ("queued", "running"):
                return answer
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"check of rig {rig!r} not done after {timeout} s ({answer.done}/{answer.total})")
            time.sleep(poll)
