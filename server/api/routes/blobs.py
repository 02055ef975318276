"""Blobs by content hash: images, thumbnails, masks (and later checkpoints, recordings)."""
from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request, Response, status

from crossview.server.store.blobs import SHA256_RE
from crossview.server.api.byte_ranges import RangedFileResponse
from crossview.server.api.deps import ServicesDep, TokenDep
from crossview.server.api.errors import ERRORS

router = APIRouter(prefix="/api", tags=["blobs"])

# What the store keeps (server/services/ingest.py, server/store/worker_runs.py): images and
# masks as PNG, images and thumbnails as JPEG, checkpoints and recordings as bytes, predictions
# as zips. A blob is served with its stored type, so each of them is documented.
BLOB_MEDIA_TYPES = ("image/png", "image/jpeg", "application/octet-stream", "application/zip")


@router.get("/blobs/{sha256}", response_class=Response,
            responses={**ERRORS, 200: {"content": {media_type: {} for media_type in BLOB_MEDIA_TYPES}},
                       206: {"content": {media_type: {} for media_type in BLOB_MEDIA_TYPES},
                             "description": "the range asked"},
                       304: {"description": "not modified (If-None-Match matched the ETag)"},
                       416: {"description": "the range starts past the end"}})
def read_blob(sha256: str, request: Request, services: ServicesDep, _: TokenDep) -> Response:
    """A stored file; its hash is its ETag (it never changes). HTTP Range (one range; server/api/byte_ranges.py)."""
    if not SHA256_RE.match(sha256):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"blob {sha256!r} not found")
    media_type = services.rigs.blob_media_type(sha256)
    if media_type is None or not services.blobs.exists(sha256):
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"blob {sha256!r} not found")
    etag = f'"{sha256}"'
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=status.HTTP_304_NOT_MODIFIED, headers={"ETag": etag})
    return RangedFileResponse(services.blobs.path(sha256), media_type=media_type,
                        headers={"ETag": etag, "Cache-Control": "private, max-age=31536000, immutable"})
