"""Domain errors to HTTP answers, in the routes only (docs/architecture.md "The store's rules": HTTPException only in the API layer)."""
from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

from typing import Any

from fastapi import HTTPException, status
from pydantic import BaseModel

from server.store.blobs import BlobTooLarge
from server.core.domain import Conflict, Invalid, NotFound, TooLarge

STATUS = {NotFound: status.HTTP_404_NOT_FOUND, Conflict: status.HTTP_409_CONFLICT,
          Invalid: status.HTTP_422_UNPROCESSABLE_CONTENT, TooLarge: status.HTTP_413_CONTENT_TOO_LARGE}


class ErrorRead(BaseModel):
    """Every error: ``detail`` names the field or file (a list for request validation errors)."""

    detail: str | list[Any] | dict[str, Any]


# For the OpenAPI document: what the endpoints may answer besides success.
ERRORS = {400: {"model": ErrorRead, "description": "the body could not be parsed (e.g. malformed multipart)"},
          401: {"model": ErrorRead, "description": "missing or unknown token (once the server has tokens)"},
          403: {"model": ErrorRead, "description": "a worker token on a user endpoint"},
          404: {"model": ErrorRead, "description": "no such rig, frame, mask or manifest"},
          409: {"model": ErrorRead, "description": "conflicting state (name taken, rig in use, concurrent change)"},
          413: {"model": ErrorRead, "description": "upload over CROSSVIEW_MAX_UPLOAD_BYTES"},
          422: {"model": ErrorRead, "description": "bad field or file; detail names it"}}


@contextmanager
def http_errors() -> Iterator[None]:
    try:
        yield
    except (NotFound, Conflict, Invalid, TooLarge) as exc:
        # By class or base class: a subclass (rig store's ManifestRace, a Conflict) is its base's answer.
        code = next(code for kind, code in STATUS.items() if isinstance(exc, kind))
        raise HTTPException(code, exc.detail) from None
    except BlobTooLarge as exc:
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, f"upload {exc}") from None
