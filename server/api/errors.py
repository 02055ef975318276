"""Domain errors to HTTP answers: the app's exception handlers (docs/architecture.md "The store's rules":
stores and services raise domain errors, HTTPException is raised in the API layer only)."""
from __future__ import annotations

import json
import math
from typing import Any

from fastapi import FastAPI, Request, status
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel

from crossview.server.store.blobs import BlobTooLarge
from crossview.server.core.domain import Conflict, Invalid, NotFound, TooLarge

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


class AsciiJSONResponse(JSONResponse):
    """JSON with \\u escapes: an error that quotes the request (a validation error's ``input``)
    may hold a lone surrogate, which has no UTF-8 form; starlette's JSONResponse then failed with
    a 500 (benchmarks/fuzz_api.py found it)."""

    def render(self, content: Any) -> bytes:
        return json.dumps(content, ensure_ascii=True, allow_nan=False, separators=(",", ":")).encode("ascii")


def _answer(code: int, detail) -> JSONResponse:
    return AsciiJSONResponse({"detail": detail}, status_code=code)


def _json_safe(value: Any) -> Any:
    """``value`` with every non-finite float as its JSON text (``"Infinity"``, ``"NaN"``): a 422
    echoes the input, and JSON has no Infinity (JSON's ``1e999`` parses to inf, and the answer
    that echoed it raised ValueError: a 500; docs/security/bounds.md)."""
    if isinstance(value, float) and not math.isfinite(value):
        return json.dumps(value)
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def install(app: FastAPI) -> None:
    """Answer every domain error a route lets through with its status (by class or base class: a
    subclass such as the rig store's ManifestRace, a Conflict, is its base's answer) and its
    ``detail``, so routes never translate errors themselves."""
    async def domain_error(request: Request, exc: Exception) -> JSONResponse:
        code = next(code for kind, code in STATUS.items() if isinstance(exc, kind))
        return _answer(code, exc.detail)

    async def blob_too_large(request: Request, exc: Exception) -> JSONResponse:
        return _answer(status.HTTP_413_CONTENT_TOO_LARGE, f"upload {exc}")

    async def validation_error(request: Request, exc: Exception) -> JSONResponse:
        # FastAPI's own answer (422, the errors with their location), made JSON-safe: a refused NaN
        # or Infinity echoed in an error's "input" cannot make the 422 itself a 500 (issue 20, points 4, 7).
        return _answer(status.HTTP_422_UNPROCESSABLE_CONTENT, _json_safe(jsonable_encoder(exc.errors())))

    for kind in STATUS:
        app.add_exception_handler(kind, domain_error)
    app.add_exception_handler(RequestValidationError, validation_error)
    app.add_exception_handler(BlobTooLarge, blob_too_large)
