"""Domain errors to HTTP answers (server/api/errors.py), subclasses included."""
from __future__ import annotations

import pytest
from fastapi import HTTPException

from server.core.domain import Conflict, Invalid, NotFound, TooLarge
from server.api.errors import http_errors
from server.store.rigs import ManifestRace


@pytest.mark.parametrize("error, code", [(NotFound("x"), 404), (Conflict("x"), 409), (Invalid("x"), 422),
                                         (TooLarge("x"), 413),
                                         # A rig edit that lost its race every retry (two uploads at once,
                                         # a loaded machine): 409, which the page retries; it answered 500.
                                         (ManifestRace("rig 'dome' changed while this request was handled"), 409)])
def test_each_domain_error_and_its_subclasses_answer_their_status(error, code):
    with pytest.raises(HTTPException) as raised:
        with http_errors():
            raise error
    assert (raised.value.status_code, raised.value.detail) == (code, error.detail)
