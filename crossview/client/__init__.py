"""``crossview.client``: a typed Python client of a crossview server (docs/service.md "The Python
client")::

    from crossview.client import Client

    with Client("http://127.0.0.1:8000", token="...") as cv:    # token default: $CROSSVIEW_TOKEN
        rig = cv.push("rigs/dome")                               # a Rig
        comparison = cv.compare(rig.id, methods=["no_aug", "cross"], labeled=[2, 5],
                                base_spec={"preset": "tiny", "iterations": 200})
        cv.wait(comparison.id)
        print(cv.results(comparison.id).table)                  # the paper's Table 1

Answers are frozen dataclasses (crossview/client/models.py) keeping the JSON as ``raw``. A
refusal raises ApiError (``status``, the API's ``detail``; NotFound for a 404), no answer
ServerUnreachable; both are ClientError. It speaks HTTP: it imports neither server/ nor worker/
(worker/client.py is the worker's own client of the worker routes).
"""
from crossview.client.api import Client
from crossview.client.errors import ApiError, ClientError, NotFound, ServerUnreachable
from crossview.client.models import (FINAL_STATES, RUN_STATES, Cell, Check, Comparison, Manifest, Metrics, Pulled, Results,
                                     Rig, Run, Series)

__all__ = ["Client", "ClientError", "ApiError", "NotFound", "ServerUnreachable", "FINAL_STATES", "RUN_STATES", "Rig",
           "Manifest", "Run", "Comparison", "Results", "Cell", "Metrics", "Series", "Check", "Pulled"]
