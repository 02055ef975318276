"""Short-lived signed links to a run's recording (docs/security/origins.md, "Viewer links").

The viewer (``/viewer/?url=...``) and ``rerun <url>`` fetch a recording without sending an
Authorization header, so the link itself must carry the right to read it. Instead of a user's
long-lived token, ``recording.rrd?exp=E&sig=S`` carries an expiry (Unix seconds) and an
HMAC-SHA256 of the run id and that expiry, keyed by a secret of the data folder
(``recording-link.key``, created on first use, mode 0600, shared by every server process on the
folder). A link reads that one run's recording until E; deleting the key file revokes every link.
"""
from __future__ import annotations

import base64
import hashlib
import hmac
import math
import os
import re
import secrets
import tempfile
import time
from pathlib import Path

KEY_FILE = "recording-link.key"
KEY = re.compile(r"[0-9a-f]{64}")
EXPIRY = re.compile(r"[0-9]{1,12}")
SIGNATURE = re.compile(r"[A-Za-z0-9_-]{43}")
ROUND_SECONDS = 60  # expiries are rounded up to this, so repeated reads hand out the same link for a while


def _key(data_dir: Path) -> bytes:
    path = Path(data_dir) / KEY_FILE
    if not path.exists():
        Path(data_dir).mkdir(parents=True, exist_ok=True)
        fd, staged = tempfile.mkstemp(dir=data_dir, prefix=".recording-link-key-")  # mode 0600
        try:
            os.write(fd, secrets.token_hex(32).encode())
            os.fsync(fd)
            os.close(fd)
            try:
                os.link(staged, path)  # whole or not at all; another process's key wins a race
            except FileExistsError:
                pass
        finally:
            os.unlink(staged)
    text = path.read_text().strip()
    if not KEY.fullmatch(text):
        raise RuntimeError(f"{path}: not a recording link key (64 hex digits); delete it to make a new one")
    return bytes.fromhex(text)


def sign(data_dir: Path, run: int, expires: int) -> str:
    """The signature of ``run``'s recording link valid until ``expires`` (Unix seconds)."""
    digest = hmac.new(_key(data_dir), f"crossview recording link v1\n{run}\n{expires}".encode(), hashlib.sha256)
    return base64.urlsafe_b64encode(digest.digest()).rstrip(b"=").decode()


def recording_link(data_dir: Path, run: int, seconds: int, now: float | None = None) -> str:
    """``/api/runs/{run}/recording.rrd?exp=...&sig=...``, valid ``seconds`` (rounded up to a minute)."""
    now = time.time() if now is None else now
    expires = math.ceil((now + seconds) / ROUND_SECONDS) * ROUND_SECONDS
    return f"/api/runs/{run}/recording.rrd?exp={expires}&sig={sign(data_dir, run, expires)}"


def verify(data_dir: Path, run: int, expires: str | None, signature: str | None, now: float | None = None) -> bool:
    """Is ``?exp=&sig=`` a link to ``run``'s recording that has not expired?"""
    if not expires or not signature or not EXPIRY.fullmatch(expires) or not SIGNATURE.fullmatch(signature):
        return False
    if int(expires) < (time.time() if now is None else now):
        return False
    return hmac.compare_digest(sign(data_dir, run, int(expires)), signature)
