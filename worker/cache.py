"""The worker's blob cache and the rig folders it materializes from manifests.

Blobs are fetched by sha256 into ``<cache>/blobs/ab/cdef...``, verified against their hash
before they are renamed into place, and kept for later runs (the frames of one rig are shared
by every run of a comparison). A run's rig folder (docs/architecture.md, "Data on disk") is made of hard
links into the cache where the file system allows, copies otherwise, written into a temporary
folder renamed into place, so a half-made folder is never used. A manifest's camera names and
frames are checked by the library's rule (crossview.names) and every file is placed with
``view_path`` (resolved under the folder or refused) before anything is written: a server that
let a path in as a camera name cannot make the worker write outside its cache.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

from crossview.formats.rig_folder import ignore_path, view_path
from crossview.names import check_frame, check_name

from crossview.worker.client import ServerClient

SHA256_RE = re.compile(r"^[0-9a-f]{64}$")


class HashMismatch(Exception):
    pass


def image_extension(head: bytes) -> str:
    """The rig folder's file extension for an image blob, from its content."""
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return ".png"
    if head.startswith(b"\xff\xd8"):
        return ".jpg"
    raise ValueError(f"an image blob that is neither PNG nor JPEG (starts {head[:8]!r})")


class BlobCache:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.tmp = self.root / "tmp"
        self.tmp.mkdir(parents=True, exist_ok=True)

    def path(self, sha256: str) -> Path:
        if not SHA256_RE.match(sha256):
            raise ValueError(f"not a sha256: {sha256!r}")
        return self.root / "blobs" / sha256[:2] / sha256[2:]

    def fetch(self, client: ServerClient, sha256: str) -> Path:
        """The blob's cached file, downloaded first if absent; raises HashMismatch if the bytes lie."""
        final = self.path(sha256)
        if final.is_file():
            return final
        fd, tmp = tempfile.mkstemp(dir=self.tmp, prefix="blob-")
        try:
            with os.fdopen(fd, "w+b") as fh:
                client.download(f"/api/blobs/{sha256}", fh)
                fh.flush()
                fh.seek(0)
                digest = hashlib.sha256()
                while block := fh.read(1 << 20):
                    digest.update(block)
            if digest.hexdigest() != sha256:
                raise HashMismatch(f"blob {sha256}: the server sent bytes hashing to {digest.hexdigest()}")
            final.parent.mkdir(parents=True, exist_ok=True)
            os.replace(tmp, final)
        finally:
            Path(tmp).unlink(missing_ok=True)
        return final

    def materialize(self, client: ServerClient, manifest: dict, out: str | Path) -> Path:
        """Write the manifest's rig folder to ``out`` (kept if it exists: a manifest never changes)."""
        _check_names(manifest)
        out = Path(out)
        if (out / "rig.json").is_file():
            return out
        out.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".rig-", dir=out.parent))
        try:
            rig = {"name": f"manifest-{manifest['hash'][:12]}", "roi": manifest.get("roi"),
                   "cameras": manifest["cameras"]}
            if manifest.get("classes"):  # a rig of several classes: its mask blobs are class maps
                rig["classes"] = [c["name"] if isinstance(c, dict) else c for c in manifest["classes"]]
            for image in manifest["images"]:
                cached = self.fetch(client, image["sha256"])
                with open(cached, "rb") as fh:
                    ext = image_extension(fh.read(8))
                _place(cached, view_path(staging, "images", image["camera"], image["frame"], ext))
            for mask in manifest["masks"]:
                cached = self.fetch(client, mask["sha256"])
                _place(cached, view_path(staging, "masks", mask["camera"], mask["frame"], ".png"))
                if mask.get("ignore_sha256"):  # its ignored pixels, beside it (docs/training.md)
                    _place(self.fetch(client, mask["ignore_sha256"]),
                           ignore_path(staging, mask["camera"], mask["frame"]))
            (staging / "rig.json").write_text(json.dumps(rig, indent=1))
            try:
                os.replace(staging, out)
            except OSError:
                if not (out / "rig.json").is_file():  # another worker sharing this cache made it first
                    raise
                shutil.rmtree(staging, ignore_errors=True)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        return out


def _check_names(manifest: dict) -> None:
    """Every camera name and frame of the manifest by the library's rule, before anything is
    fetched or written (crossview.names.InvalidName, a ValueError, naming the entry)."""
    digest = manifest.get("hash")
    if not isinstance(digest, str) or not SHA256_RE.match(digest):  # it names the folder: rigs/<hash>
        raise ValueError(f"manifest: hash {str(digest)[:80]!r} is not a sha256")
    where = f"manifest {digest[:12]}"
    for k, camera in enumerate(manifest["cameras"]):
        check_name(camera.get("name") if isinstance(camera, dict) else None, f"{where}: cameras[{k}].name")
    for kind in ("images", "masks"):
        for k, entry in enumerate(manifest[kind]):
            check_name(entry["camera"], f"{where}: {kind}[{k}].camera")
            check_frame(entry["frame"], f"{where}: {kind}[{k}].frame")


def _place(cached: Path, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(cached, target)
    except OSError:
        shutil.copyfile(cached, target)
