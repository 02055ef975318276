"""Uploaded zips read within caps (docs/security/memory.md): how many entries, how much they
expand to in all, and how much any large one expands, all known before any entry is read.

The entry count is bounded before Python's zipfile parses the central directory (it builds an
object per entry, whatever the end record claims): every central directory entry begins with
the signature ``PK\\x01\\x02``, so their number is at most the signature's count over the file,
read in blocks. The sizes come from the parsed directory; zipfile never returns more of an entry
than the size the directory declares for it, so the caps hold for what is read too.
"""
from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

from crossview.server.core.domain import Invalid

CENTRAL_ENTRY = b"PK\x01\x02"
BLOCK = 1 << 20
# The ratio cap applies to entries over this size: a small entry costs little however it expands.
RATIO_FROM = 1 << 20


@dataclass(frozen=True)
class ZipLimits:
    total_bytes: int   # CROSSVIEW_MAX_ZIP_BYTES
    entries: int       # CROSSVIEW_MAX_ZIP_ENTRIES
    ratio: int         # CROSSVIEW_MAX_ZIP_RATIO

    @classmethod
    def of(cls, settings) -> "ZipLimits":
        return cls(settings.max_zip_bytes, settings.max_zip_entries, settings.max_zip_ratio)


def _central_entries_at_most(path: Path) -> int:
    count, tail = 0, b""
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(BLOCK), b""):
            window = tail + block
            count += window.count(CENTRAL_ENTRY)
            tail = window[-(len(CENTRAL_ENTRY) - 1):]  # a signature across two blocks counts once
    return count


def check_zip(path: Path, limits: ZipLimits, what: str = "body") -> list[str]:
    """The names of the zip's entries, once the zip is within ``limits``; Invalid naming the cap
    it breaks (or that it is no zip) otherwise."""
    entries = _central_entries_at_most(path)
    if entries > limits.entries:
        raise Invalid(f"{what}: the zip has {entries} entries, over the limit of {limits.entries} "
                      f"(CROSSVIEW_MAX_ZIP_ENTRIES)")
    try:
        with zipfile.ZipFile(path) as archive:
            infos = archive.infolist()
    except (zipfile.BadZipFile, EOFError, OSError, ValueError):  # what crafted headers raise
        raise Invalid(f"{what}: not a zip file") from None
    total = sum(info.file_size for info in infos)
    if total > limits.total_bytes:
        raise Invalid(f"{what}: the zip's entries expand to {total} bytes, over the limit of {limits.total_bytes} "
                      f"(CROSSVIEW_MAX_ZIP_BYTES)")
    for info in infos:
        ratio = info.file_size // max(1, info.compress_size)
        if info.file_size > RATIO_FROM and ratio > limits.ratio:
            raise Invalid(f"{what}: zip entry {info.filename!r} expands {ratio}x ({info.file_size} bytes), over the "
                          f"limit of {limits.ratio}x (CROSSVIEW_MAX_ZIP_RATIO)")
    return [info.filename for info in infos]
