"""Synthetic rig data for the API tests, and helpers that upload it through the API."""
from __future__ import annotations

import json
import zlib
import struct
from pathlib import Path


def write_synth_rig(out: Path, cameras: int = 4, frames: int = 2, size=(64, 48)) -> Path:
    from crossview.synth.make import make_scene

    return make_scene("dome", cameras=cameras, frames=frames, size=size, seed=0).write(out)


def files_of(paths: list[Path], field: str = "files") -> list[tuple[str, tuple[str, bytes, str]]]:
    return [(field, (p.name, p.read_bytes(), "application/octet-stream")) for p in paths]


def rig_json(folder: Path) -> dict:
    return json.loads((folder / "rig.json").read_text())


def create_rig(api, name: str = "dome", **body) -> dict:
    reply = api.post("/api/rigs", json={"name": name, **body})
    assert reply.status_code == 201, reply.text
    return reply.json()


def upload_calibration(api, rig, folder: Path) -> dict:
    reply = api.post(f"/api/rigs/{rig}/calibration", files=files_of([folder / "rig.json"]))
    assert reply.status_code == 200, reply.text
    return reply.json()


def image_path(folder: Path, camera: str, frame: int) -> Path:
    return folder / "images" / camera / f"{frame:06d}.png"


def mask_path(folder: Path, camera: str, frame: int) -> Path:
    return folder / "masks" / camera / f"{frame:06d}.png"


def _upload_views(api, rig, kind: str, path_of, folder: Path, cameras: list[str], frames: list[int]) -> dict:
    """POST /api/rigs/{rig}/{kind} of the folder's files ``path_of(folder, camera, frame)``."""
    pairs = [(c, f) for f in frames for c in cameras]
    reply = api.post(f"/api/rigs/{rig}/{kind}", files=files_of([path_of(folder, c, f) for c, f in pairs]),
                     data={"camera": [c for c, _ in pairs], "frame": [str(f) for _, f in pairs]})
    assert reply.status_code == 200, reply.text
    return reply.json()


def upload_frames(api, rig, folder: Path, cameras: list[str], frames: list[int]) -> dict:
    return _upload_views(api, rig, "frames", image_path, folder, cameras, frames)


def upload_masks(api, rig, folder: Path, cameras: list[str], frames: list[int]) -> dict:
    return _upload_views(api, rig, "masks", mask_path, folder, cameras, frames)


def loaded_rig(api, folder: Path, name: str = "dome", masks: bool = True) -> dict:
    """A rig with the synthetic folder's calibration, every frame, and (by default) every mask."""
    rig = create_rig(api, name)
    cams = [c["name"] for c in rig_json(folder)["cameras"]]
    frames = sorted(int(p.stem) for p in (folder / "images" / cams[0]).glob("*.png"))
    upload_calibration(api, rig["id"], folder)
    upload_frames(api, rig["id"], folder, cams, frames)
    if masks:
        upload_masks(api, rig["id"], folder, cams, frames)
    return api.get(f"/api/rigs/{rig['id']}").json()


def png_bomb(width: int, height: int) -> bytes:
    """A valid grayscale PNG of width x height zeros: tiny on the wire, huge once decoded."""
    compressor = zlib.compressobj(9)
    row = bytes(width + 1)  # filter byte + pixels
    parts = [compressor.compress(row) for _ in range(height)]
    raw = b"".join(parts) + compressor.flush()

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", raw) + chunk(b"IEND", b"")


def framed_rig(api, folder: Path, cameras: list[str], frames=(0, 1), name: str = "dome") -> int:
    """A rig with the synthetic folder's calibration and the images of ``frames``, no masks: its id."""
    rig = create_rig(api, name)
    upload_calibration(api, rig["id"], folder)
    upload_frames(api, rig["id"], folder, cameras, list(frames))
    return rig["id"]


def stored_masks(api, rig: int, url: str = "url") -> dict:
    """(camera, frame) -> the rig's stored masks read back through the API as bool arrays: the
    subject (``url``), or with ``url="ignore_url"`` the ignored pixels of the views that have them."""
    import cv2
    import numpy as np

    out = {}
    for entry in api.get(f"/api/rigs/{rig}/masks").json():
        if entry.get(url):
            png = api.get(entry[url]).content
            out[(entry["camera"], entry["frame"])] = cv2.imdecode(np.frombuffer(png, np.uint8),
                                                                  cv2.IMREAD_GRAYSCALE) > 0
    return out
