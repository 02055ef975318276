"""Upload a rig folder to a crossview server: ``crossview push RIG_FOLDER --server URL [--token T]``.

Creates the rig (named after rig.json's name, or --name), uploads its calibration (rig.json,
with its ROI), every image and every mask through the REST API, a batch of files per request,
with a progress bar on stderr, and prints the rig's id on stdout. Each request is one new
manifest on the server; a refused file stops the push and names it. rig.json is read by the
library first (camera names are names, crossview.names), so files are only ever read from the
folder's ``images/<camera>/`` and ``masks/<camera>/``.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from crossview.commands.remote import ServerError, add_server_arguments, call, client
from crossview.names import name_from, parse_frame_name

FRAME_SUFFIXES = (".png", ".jpg", ".jpeg")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", help="rig folder (rig.json, images/<camera>/<frame>.png, masks/...)")
    add_server_arguments(parser)
    parser.add_argument("--name", help="the rig's name on the server (default: rig.json's name, else the folder's)")
    parser.add_argument("--batch", type=int, default=16, help="files per upload request (default 16)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def folder_files(root: Path, kind: str, cameras: list[str]) -> list[tuple[str, int, Path]]:
    """(camera, frame, path) of ``root/kind/<camera>/<frame>.<ext>``, in frame then camera order."""
    found = []
    for camera in cameras:
        for path in sorted((root / kind / camera).glob("*")):
            frame = parse_frame_name(path.stem)
            if frame is not None and path.suffix.lower() in FRAME_SUFFIXES and path.is_file():
                found.append((camera, frame, path))
    return sorted(found, key=lambda item: (item[1], cameras.index(item[0])))


def rig_name(folder: Path, rig: dict, given: str | None) -> str:
    if given:
        return given
    name = name_from(str(rig.get("name") or folder.resolve().name))
    return name if not name.isdigit() else f"rig-{name}"[:100]


def upload(http, path: str, what: str, files: list[tuple[str, int, Path]], batch: int, bar) -> None:
    for start in range(0, len(files), batch):
        part = files[start:start + batch]
        handles = [open(p, "rb") for _, _, p in part]
        try:
            call(http, "POST", path, f"{what} {part[0][2]}..{part[-1][2].name}",
                 files=[("files", (p.name, fh, "application/octet-stream")) for (_, _, p), fh in zip(part, handles)],
                 data={"camera": [c for c, _, _ in part], "frame": [str(f) for _, f, _ in part]})
        finally:
            for fh in handles:
                fh.close()
        bar.update(len(part))


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    folder = Path(args.folder)
    rig_json = folder / "rig.json"
    if not rig_json.is_file():
        raise FileNotFoundError(f"{folder} has no rig.json")
    if args.batch < 1:
        raise ValueError(f"--batch: must be >= 1, got {args.batch}")
    from crossview.formats.rig_folder import read_rig_json

    cameras = read_rig_json(rig_json).names  # refuses camera names that are not names, before any request
    rig = json.loads(rig_json.read_text())
    images = folder_files(folder, "images", cameras)
    masks = folder_files(folder, "masks", cameras)
    name = rig_name(folder, rig, args.name)
    with client(args) as http:
        created = call(http, "POST", "/api/rigs", f"create rig {name!r}", json={"name": name}).json()
        rig_id = created["id"]
        try:
            with open(rig_json, "rb") as fh:
                call(http, "POST", f"/api/rigs/{rig_id}/calibration", f"calibration {rig_json}",
                     files=[("files", ("rig.json", fh, "application/json"))])
            with tqdm(total=len(images) + len(masks), unit="file", desc=f"push {name}", disable=args.quiet,
                      file=sys.stderr) as bar:
                upload(http, f"/api/rigs/{rig_id}/frames", "images", images, args.batch, bar)
                upload(http, f"/api/rigs/{rig_id}/masks", "masks", masks, args.batch, bar)
        except ServerError as exc:
            raise ServerError(f"{exc} (rig {rig_id} {name!r} was created and holds what was uploaded before)") from None
        final = call(http, "GET", f"/api/rigs/{rig_id}", "read the rig").json()
    print(f"pushed {folder} as rig {rig_id} {name!r}: {final['cameras']} cameras, {final['frames']} frames, "
          f"{final['images']} images, {final['masks']} masks (manifest {final['manifest']['version']} "
          f"{final['manifest']['hash'][:12]})", file=sys.stderr)
    print(rig_id)
    return 0
