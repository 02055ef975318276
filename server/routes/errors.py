"""Domain errors to HTTP answers, in the routes only (DESIGN.md: HTTPException only in routes)."""
from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

from fastapi import HTTPException, status

from server.blobs import BlobTooLarge
from server.domain import Conflict, Invalid, NotFound, TooLarge

STATUS = {NotFound: status.HTTP_404_NOT_FOUND, Conflict: status.HTTP_409_CONFLICT,
          Invalid: status.HTTP_422_UNPROCESSABLE_CONTENT, TooLarge: status.HTTP_413_CONTENT_TOO_LARGE}

# For the OpenAPI document: what the rig endpoints may answer besides success.
ERRORS = {404: {"description": "no such rig, frame or mask"},
          409: {"description": "conflicting state (name taken, rig in use, concurrent change)"},
          413: {"description": "upload over CROSSVIEW_MAX_UPLOAD_BYTES"},
          422: {"description": "bad field or file; detail names it"}}


@contextmanager
def http_errors() -> Iterator[None]:
    try:
        yield
    except (NotFound, Conflict, Invalid, TooLarge) as exc:
        raise HTTPException(STATUS[type(exc)], exc.detail) from None
    except BlobTooLarge as exc:
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, f"upload {exc}") from None
