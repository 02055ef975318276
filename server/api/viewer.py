"""The rerun web viewer that ships inside the installed rerun-sdk, served same-origin under /viewer/.

rerun-sdk carries its web viewer (HTML, JS, Wasm) inside its native bindings and serves it only
from its own little HTTP server (``rerun --web-viewer``). So the files are taken from that server
once, on loopback, in a child process that then ends, and kept under
``<data dir>/viewer/<rerun version>/``: the same version as the writer of the recordings, offline,
and on the same origin as the recordings, so the viewer needs no CORS to fetch them.
"""
from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from importlib.metadata import version
from pathlib import Path

# What the bundled viewer's index.html loads (re_web_viewer_server's file list); the first three
# are required, the others are icons and the service worker.
REQUIRED = ("index.html", "re_viewer.js", "re_viewer_bg.wasm")
OPTIONAL = ("favicon.ico", "favicon.svg", "apple-touch-icon.png", "sw.js", "signed-in.html", "signed-out.html")
# The page links a web font from the internet; offline it only delays the first paint, so it goes.
ONLINE_LINK = re.compile(r"<link[^>]*https://fonts\.(?:googleapis|gstatic)\.com[^>]*>")

_lock = threading.Lock()


class ViewerUnavailable(RuntimeError):
    """The installed rerun-sdk did not hand out its web viewer (message says why)."""


def rerun_version() -> str:
    return version("rerun-sdk")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fetch(url: str, timeout: float) -> bytes | None:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as response:
            return response.read() if response.status == 200 else None
    except OSError:
        return None


def _strip_online(index_html: bytes) -> bytes:
    """index.html without its <link> elements to the web-font hosts."""
    return ONLINE_LINK.sub("", index_html.decode("utf-8")).encode("utf-8")


def _extract(target: Path, timeout: float = 60.0) -> None:
    port = _free_port()
    code = ("import sys, time, rerun_bindings; rerun_bindings.start_web_viewer_server(int(sys.argv[1])); "
            "time.sleep(float(sys.argv[2]))")
    child = subprocess.Popen([sys.executable, "-c", code, str(port), str(timeout)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    staging = Path(tempfile.mkdtemp(prefix=".viewer-", dir=target.parent))
    try:
        base = f"http://127.0.0.1:{port}/"
        deadline = time.monotonic() + timeout
        while _fetch(base, 1.0) is None:
            if child.poll() is not None or time.monotonic() > deadline:
                err = child.stderr.read().decode(errors="replace")[-500:] if child.poll() is not None else ""
                raise ViewerUnavailable(f"rerun-sdk {rerun_version()}: its web viewer server did not start {err}")
            time.sleep(0.1)
        for name in REQUIRED + OPTIONAL:
            body = _fetch(base + name, timeout)
            if body is None:
                if name in REQUIRED:
                    raise ViewerUnavailable(f"rerun-sdk {rerun_version()}: its web viewer has no {name}")
                continue
            if name == "index.html":
                body = _strip_online(body)
            (staging / name).write_bytes(body)
        for f in staging.iterdir():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(staging, target)  # all files appear at once
    finally:
        child.kill()
        child.wait()
        shutil.rmtree(staging, ignore_errors=True)


def viewer_dir(data_dir: Path) -> Path:
    """The folder holding the viewer's files, extracted on first use (a few seconds)."""
    target = Path(data_dir) / "viewer" / rerun_version()
    if (target / REQUIRED[-1]).exists():
        return target
    with _lock:
        if not (target / REQUIRED[-1]).exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            _extract(target)
    return target
