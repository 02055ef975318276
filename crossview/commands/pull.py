"""Download a run's results from a crossview server: ``crossview pull RUN --server URL --out DIR``.

Writes what the run has produced so far, each file whole or not at all (temporary name, then
renamed), in the offline run folder's layout where there is one:

    run.json          the run as the server keeps it (state, attempts, error, manifest hash)
    spec.json         its experiment spec (labeled cameras explicit)
    result.json       final metrics and per-camera metrics (when it succeeded)
    metrics.json      every metric series (min, max and last per bucket past 100,000 points)
    run.rrd           the rerun recording
    checkpoint.pt     the latest checkpoint
    log.txt           the tail of its log
    predictions/      masks/<camera>/<frame>.png and predictions.json (COCO RLE), when uploaded

What the run does not have yet (a queued run has no recording) is named on stderr and skipped.
The predictions zip comes from a worker: each of its members must be ``predictions.json`` or
``masks/<camera>/<frame>.png`` with a camera name and a frame name (crossview.names), and is
written through ``path_under`` (under the folder or refused); anything else refuses the whole zip
before a file of it is written.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

from crossview.commands.remote import add_server_arguments, call, client
from crossview.names import InvalidName, name_error, parse_frame_name, path_under

PREDICTIONS_LAYOUT = "predictions.json nor masks/<camera>/<frame>.png"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=int, help="the run's id")
    add_server_arguments(parser)
    parser.add_argument("--out", required=True, help="folder to write into (created; files replaced)")


def _write_atomic(path: Path, chunks) -> int:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    size = 0
    try:
        with os.fdopen(fd, "wb") as fh:
            for chunk in chunks:
                fh.write(chunk)
                size += len(chunk)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return size


def _json(path: Path, data) -> None:
    _write_atomic(path, [(json.dumps(data, indent=2) + "\n").encode()])


def _download(http, url: str, path: Path, what: str, params=None) -> bool:
    """Stream ``url`` into ``path``; False (and a note) when the run has no such thing yet."""
    from crossview.commands.remote import ServerError, detail_of

    import httpx

    try:
        with http.stream("GET", url, params=params) as reply:
            if reply.status_code == 404:
                reply.read()
                print(f"  {what}: none ({detail_of(reply)})", file=sys.stderr)
                return False
            if reply.status_code != 200:
                reply.read()
                raise ServerError(f"{what}: the server answered {reply.status_code}: {detail_of(reply)}")
            size = _write_atomic(path, reply.iter_bytes())
    except httpx.HTTPError as exc:
        raise ServerError(f"{what}: cannot reach {http.base_url}: {exc}") from None
    print(f"  {what}: {path} ({size} bytes)", file=sys.stderr)
    return True


def check_predictions_member(member: str) -> None:
    """Refuse (InvalidName) a zip member that is not predictions.json, masks/, masks/<camera>/ or
    masks/<camera>/<frame>.png."""
    parts = member.split("/")
    if member in ("predictions.json", "masks/"):
        return
    if len(parts) in (3, 4) and parts[0] == "masks" and (len(parts) == 3 or parts[3] == ""):
        camera, file = parts[1], parts[2]
        error = name_error(camera)
        if error is not None:
            raise InvalidName(f"predictions.zip: {member!r}: camera {error}")
        if len(parts) == 4 and file == "":  # masks/<camera>/ (a folder entry)
            return
        if len(parts) == 3 and file.endswith(".png") and parse_frame_name(file[:-4]) is not None:
            return
    raise InvalidName(f"predictions.zip: {member!r} is not {PREDICTIONS_LAYOUT}")


def _unpack_predictions(archive: Path, folder: Path) -> None:
    """The zip's members into ``folder``, each checked (all of them first) and placed under it."""
    import shutil
    import zipfile

    with zipfile.ZipFile(archive) as zipped:
        members = zipped.infolist()
        for member in members:
            check_predictions_member(member.filename)
        for member in members:
            target = path_under(folder, member.filename)
            if member.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            with zipped.open(member) as source, open(target, "wb") as out:
                shutil.copyfileobj(source, out, 1 << 20)


def run(args: argparse.Namespace) -> int:
    import shutil

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with client(args, timeout=600) as http:
        record = call(http, "GET", f"/api/runs/{args.run}", f"read run {args.run}").json()
        print(f"run {args.run}: {record['method']} L{record['labeled']}, {record['state']}", file=sys.stderr)
        _json(out / "run.json", {k: v for k, v in record.items() if k not in ("spec", "result")})
        _json(out / "spec.json", record["spec"])
        if record["result"] is not None:
            _json(out / "result.json", record["result"])
        metrics = call(http, "GET", f"/api/runs/{args.run}/metrics", "metrics", params={"max_points": 100_000}).json()
        _json(out / "metrics.json", metrics)
        _download(http, f"/api/runs/{args.run}/recording.rrd", out / "run.rrd", "recording")
        _download(http, f"/api/runs/{args.run}/checkpoint", out / "checkpoint.pt", "checkpoint")
        _download(http, f"/api/runs/{args.run}/log", out / "log.txt", "log")
        archive = out / "predictions.zip"
        if _download(http, f"/api/runs/{args.run}/predictions", archive, "predictions"):
            staged = Path(tempfile.mkdtemp(dir=out, prefix=".predictions-"))
            try:
                _unpack_predictions(archive, staged)
                shutil.rmtree(out / "predictions", ignore_errors=True)
                os.replace(staged, out / "predictions")
            finally:
                shutil.rmtree(staged, ignore_errors=True)
                archive.unlink(missing_ok=True)
    print(out)
    return 0
