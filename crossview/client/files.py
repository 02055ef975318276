"""The local files the client reads and writes: a rig folder's images and masks (push), and a
run's results written whole or not at all (pull), a predictions zip checked before any member of
it is written."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Iterable

from crossview.names import InvalidName, name_error, name_from, parse_frame_name, path_under

FRAME_SUFFIXES = (".png", ".jpg", ".jpeg")
PREDICTIONS_LAYOUT = "predictions.json nor masks/<camera>/<frame>.png"


def folder_files(root: Path, kind: str, cameras: list[str]) -> list[tuple[str, int, Path]]:
    """(camera, frame, path) of ``root/kind/<camera>/<frame>.<ext>``, in frame then camera order."""
    found = []
    for camera in cameras:
        for path in sorted((root / kind / camera).glob("*")):
            frame = parse_frame_name(path.stem)
            if frame is not None and path.suffix.lower() in FRAME_SUFFIXES and path.is_file():
                found.append((camera, frame, path))
    return sorted(found, key=lambda item: (item[1], cameras.index(item[0])))


def ignore_files(root: Path, cameras: list[str], masks: list[tuple[str, int, Path]]) -> list[tuple[str, int, Path]]:
    """(camera, frame, path) of ``root/masks/<camera>/<frame>.ignore.png`` beside the ``masks``
    (folder_files' listing), in its order: a view's ignored pixels (an ignore file without its
    mask labels nothing and is left out, as the library reads the folder)."""
    found = []
    for camera, frame, path in masks:
        ignore = path.with_name(path.name[:-len(path.suffix)] + ".ignore.png")
        if ignore.is_file():
            found.append((camera, frame, ignore))
    return found


def rig_name(folder: Path, rig: dict, given: str | None) -> str:
    """The rig's name on the server: ``given``, else rig.json's name, else the folder's (a name,
    crossview.names; all digits would read as an id, so it gets a ``rig-`` prefix)."""
    if given:
        return given
    name = name_from(str(rig.get("name") or folder.resolve().name))
    return name if not name.isdigit() else f"rig-{name}"[:100]


def write_atomic(path: Path, chunks: Iterable[bytes]) -> int:
    """``chunks`` into ``path`` through a temporary name in its folder; the bytes written."""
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


def write_json(path: Path, data) -> None:
    write_atomic(path, [(json.dumps(data, indent=2) + "\n").encode()])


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


def unpack_predictions(archive: Path, folder: Path) -> None:
    """The zip's members into ``folder``, each checked (all of them first) and placed under it."""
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


def replace_predictions(archive: Path, out: Path) -> Path:
    """Unpack ``archive`` beside ``out/predictions`` and swap it in; the archive is removed."""
    staged = Path(tempfile.mkdtemp(dir=out, prefix=".predictions-"))
    try:
        unpack_predictions(archive, staged)
        shutil.rmtree(out / "predictions", ignore_errors=True)
        os.replace(staged, out / "predictions")
    finally:
        shutil.rmtree(staged, ignore_errors=True)
        archive.unlink(missing_ok=True)
    return out / "predictions"
