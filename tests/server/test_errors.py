"""Domain errors to HTTP answers (server/api/errors.py, the app's exception handlers), subclasses
included, through a real route of a served app."""
from __future__ import annotations

import httpx
import pytest
from fastapi import FastAPI

from crossview.server.api import errors
from crossview.server.core.domain import Conflict, Invalid, NotFound, TooLarge
from crossview.server.store.blobs import BlobTooLarge
from crossview.server.store.rigs import ManifestRace
from tests.server.conftest import ThreadedServer


@pytest.mark.parametrize("error, code, detail", [
    (NotFound("x"), 404, "x"), (Conflict("x"), 409, "x"), (Invalid("x"), 422, "x"), (TooLarge("x"), 413, "x"),
    # A rig edit that lost its race every retry (two uploads at once, a loaded machine): 409, which
    # the page retries; it answered 500.
    (ManifestRace("rig 'dome' changed while this request was handled"), 409,
     "rig 'dome' changed while this request was handled"),
    (BlobTooLarge(10), 413, "upload larger than the limit of 10 bytes")])
def test_each_domain_error_and_its_subclasses_answer_their_status(error, code, detail):
    app = FastAPI()
    errors.install(app)

    @app.get("/sync")
    def sync_route():
        raise error

    @app.get("/async")
    async def async_route():
        raise error

    with ThreadedServer(app) as server:
        for path in ("/sync", "/async"):
            answer = httpx.get(server.url + path, timeout=30)
            assert (answer.status_code, answer.json()) == (code, {"detail": detail}), path
