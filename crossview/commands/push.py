"""Upload a rig folder to a crossview server: ``crossview push RIG_FOLDER --server URL [--token T]``.

Creates the rig (named after rig.json's name, or --name), uploads its calibration (rig.json,
with its ROI), every image and every mask through the REST API, a batch of files per request,
with a progress bar on stderr (when it is a terminal), and prints the rig's id on stdout (with
``--json``, the rig as the server reads it). Each request is one new manifest on the server; a
refused file stops the push and names it. rig.json is read by the library first (camera names
are names, crossview.names), so files are only ever read from the folder's ``images/<camera>/``
and ``masks/<camera>/``. The work is crossview.client's ``Client.push``.
"""
from __future__ import annotations

import argparse
import sys

from crossview.commands.remote import add_json_flag, add_server_arguments, client, print_json
from crossview.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("folder", help="rig folder (rig.json, images/<camera>/<frame>.png, masks/...)")
    add_server_arguments(parser)
    parser.add_argument("--name", help="the rig's name on the server (default: rig.json's name, else the folder's)")
    parser.add_argument("--batch", type=int, default=16, help="files per upload request (default 16)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_json_flag(parser, "the rig")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tqdm import tqdm

    if args.batch < 1:
        raise UsageError(f"--batch: must be >= 1, got {args.batch}")
    folder = Path(args.folder)
    if not (folder / "rig.json").is_file():
        raise FileNotFoundError(f"{folder} has no rig.json")
    # disable=None: no bar when stderr is not a terminal (a log file, a pipe, a test).
    with client(args) as cv, tqdm(unit="file", desc=f"push {args.name or folder.name}", file=sys.stderr,
                                  disable=True if args.quiet else None) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)

        rig = cv.push(folder, args.name, batch=args.batch, progress=progress)
    print(f"pushed {folder} as rig {rig.id} {rig.name!r}: {rig.cameras} cameras, {rig.frames} frames, "
          f"{rig.images} images, {rig.masks} masks (manifest {rig.manifest.version} {rig.manifest.hash[:12]})",
          file=sys.stderr)
    if args.json:
        print_json(rig.raw)
    else:
        print(rig.id)
    return 0
