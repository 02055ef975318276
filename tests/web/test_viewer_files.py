"""The rerun web viewer bundled in the installed rerun-sdk, served same-origin under /viewer/:
its files come from the SDK itself (server/api/viewer.py), offline, and only by a fixed list of names."""
from __future__ import annotations

import pytest

from crossview.server.core.settings import Settings
from tests.server.conftest import serving


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """The app under uvicorn on a loopback port."""
    settings = Settings(data_dir=tmp_path_factory.mktemp("viewer-data"))
    with serving(settings) as api:
        yield api, settings


def test_viewer_files_come_from_the_installed_sdk_and_stay_offline(client):
    from importlib.metadata import version

    http, settings = client
    index = http.get("/viewer/")
    assert index.status_code == 200
    assert "re_viewer.js" in index.text and "wasm_bindgen" in index.text
    assert "fonts.googleapis.com" not in index.text and "fonts.gstatic.com" not in index.text
    wasm = http.get("/viewer/re_viewer_bg.wasm")
    assert wasm.status_code == 200 and wasm.headers["content-type"] == "application/wasm"
    assert wasm.content[:4] == b"\0asm"
    assert (settings.data_dir / "viewer" / version("rerun-sdk") / "re_viewer_bg.wasm").stat().st_size == len(wasm.content)
    assert http.get("/viewer/re_viewer.js").headers["content-type"].startswith("text/javascript")


@pytest.mark.parametrize("name", ["secrets.txt", "..%2F..%2Fcrossview.db", "index.html/../../crossview.db"])
def test_only_the_viewer_files_are_served(client, name):
    http, _ = client
    response = http.get(f"/viewer/{name}")
    assert response.status_code == 404


def test_the_ui_page_and_its_scripts(client):
    http, _ = client
    page = http.get("/")
    assert page.status_code == 200 and '<script type="module" src="/static/js/app.js">' in page.text
    assert http.get("/static/js/app.js").status_code == 200
    assert http.get("/static/missing.js").status_code == 404
