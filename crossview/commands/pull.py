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
before a file of it is written (crossview/client/files.py). Prints the folder, or with ``--json``
``{run, state, folder, files, missing}``. The work is crossview.client's ``Client.pull``.
"""
from __future__ import annotations

import argparse
import sys

from crossview.commands.remote import add_json_flag, add_server_arguments, client, print_json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", type=int, help="the run's id")
    add_server_arguments(parser)
    parser.add_argument("--out", required=True, help="folder to write into (created; files replaced)")
    add_json_flag(parser, "{run, state, folder, files, missing}")


def run(args: argparse.Namespace) -> int:
    with client(args, timeout=600) as cv:
        pulled = cv.pull(args.run, args.out, log=lambda line: print(line, file=sys.stderr))
    if args.json:
        print_json(pulled.as_json())
    else:
        print(pulled.folder)
    return 0
