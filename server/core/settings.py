"""The service's settings: environment variables with the ``CROSSVIEW_`` prefix (docs/service.md).

Read through :func:`get_settings`, cached, never a module-level global, so that tests and
``crossview serve`` can build an app from explicit settings instead.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

# Lost attempts (lapsed leases) a run may have before the sweeper abandons it (max_attempts below).
DEFAULT_MAX_ATTEMPTS = 3
MAX_ATTEMPTS_LIMIT = 100


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="CROSSVIEW_", extra="ignore")

    data_dir: Path = Field(default=Path("crossview-data"),
                           description="holds crossview.db (SQLite) and blobs/; created on start-up")
    database_url: str | None = Field(default=None,
                                     description="SQLAlchemy URL; default sqlite:///<data_dir>/crossview.db, "
                                                 "postgresql+psycopg://user@host/db for Postgres")
    host: str = "127.0.0.1"
    port: int = 8000
    # Access (server/services/access.py): tokens are required on a non-loopback host, with this
    # set, or once the database has required them; only otherwise is the server open.
    require_tokens: bool = Field(default=False, description="require a token even on loopback (remembered by the "
                                                            "database for every later start)")
    # Limits on what one request may carry (413 past max_upload_bytes; 422 past max_image_pixels).
    max_upload_bytes: int = Field(default=2 * 1024**3, gt=0)
    max_image_pixels: int = Field(default=40_000_000, gt=0, description="width x height of one image or mask")
    # What one request may make the server hold or store beyond its body (docs/security/memory.md).
    max_video_frames: int = Field(default=300, gt=0, description="frames one uploaded video may add")
    max_coco_parse_bytes: int = Field(default=1024**3, gt=0,
                                      description="memory parsing one COCO JSON file may take, estimated from "
                                                  "its objects, arrays and values before it is parsed")
    max_zip_bytes: int = Field(default=8 * 1024**3, gt=0, description="total uncompressed size of an uploaded zip")
    max_zip_entries: int = Field(default=200_000, gt=0, description="entries of an uploaded zip")
    max_zip_ratio: int = Field(default=100, gt=0, description="uncompressed / compressed size of one zip entry "
                                                              "over 1 MiB")
    thumbnail_px: int = Field(default=128, gt=0, description="longer side of listing thumbnails")
    sqlite_busy_timeout_ms: int = Field(default=30_000, ge=0)
    # Browser origins (docs/security/origins.md). A request's Host must be a loopback name or one of
    # allowed_hosts ("name" on any port, "name:port" on that port; "*" turns the check off); an
    # unsafe method sent by a page must come from the server's own origin or one of allowed_origins.
    allowed_hosts: list[str] = Field(default=[], description="Host names besides 127.0.0.1, localhost, [::1]")
    allowed_origins: list[str] = Field(default=[], description="page origins besides the server's own that "
                                                               "may write (e.g. a TLS proxy's https://...)")
    # Other origins allowed to read recordings (e.g. https://app.rerun.io; "*" for any). The bundled
    # viewer is served by this server (/viewer/), so its own origin always may; no other route sends CORS.
    recording_cors_origins: list[str] = []
    # Recording links (GET /api/runs/{run} -> recording_url) are signed with a key in the data folder
    # and valid this long: what the viewer and `rerun <url>` open without a token header.
    recording_link_seconds: int = Field(default=900, gt=0, le=7 * 24 * 3600)
    # Workers (docs/service.md, "Workers"): a run whose lease is not renewed for lease_seconds goes
    # back to the queue; the sweeper looks for lapsed leases every lease_sweep_seconds. Tests
    # shorten both.
    lease_seconds: float = Field(default=60.0, gt=0, description="a worker's lease on a run, renewed by heartbeats")
    lease_sweep_seconds: float = Field(default=5.0, gt=0, description="how often lapsed leases are requeued")
    # A lapsed lease is a lost attempt; a run that lost max_attempts attempts since it was queued or
    # retried is failed (abandoned) instead of requeued (server/core/run_states.py), 1 to 100.
    max_attempts: int = Field(default=DEFAULT_MAX_ATTEMPTS, ge=1, le=MAX_ATTEMPTS_LIMIT,
                              description="lapsed leases a run may have before it fails")
    # Blob files (server/store/blob_gc.py, docs/service.md "Backups"): one no committed row names
    # goes once it is older than blob_grace_seconds, which must exceed the longest time from an
    # upload's files to its commit (in any server process on the data folder); the collector runs
    # at start and every blob_gc_seconds, and the start also sweeps blobs/.tmp of older files.
    blob_grace_seconds: float = Field(default=3600.0, gt=0, description="a blob or temporary file younger "
                                      "than this is never removed")
    blob_gc_seconds: float = Field(default=900.0, gt=0, description="how often blobs nothing names are collected")
    # The live view (crossview serve --live): rerun's gRPC proxy on live_port, named to workers
    # in each claim so they tee their recordings to it. live_url overrides the URL they are told
    # (default: rerun+http://<the host the worker reached this server at>:<live_port>/proxy).
    live: bool = Field(default=False, description="run rerun's gRPC proxy and have workers stream to it")
    live_port: int = Field(default=9876, gt=0, lt=65536, description="the proxy's port")
    live_host: str | None = Field(default=None, description="the address the proxy binds (it has no token): "
                                                            "default 127.0.0.1 whatever the server's host")
    live_url: str | None = Field(default=None, description="the proxy's URL as workers and viewers reach it")
    live_memory_limit: str = Field(default="1GiB", description="what the proxy buffers for late viewers")

    @field_validator("allowed_hosts")
    @classmethod
    def _hosts(cls, value: list[str]) -> list[str]:
        from crossview.server.core.origins import check_allowed_host

        return [check_allowed_host(v) for v in value]

    @field_validator("allowed_origins", "recording_cors_origins")
    @classmethod
    def _origins(cls, value: list[str], info) -> list[str]:
        from crossview.server.core.origins import normal_origin

        star = info.field_name == "recording_cors_origins"
        return [v.strip() if star and v.strip() == "*" else normal_origin(v) for v in value]

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'crossview.db').resolve()}"

    @property
    def blob_dir(self) -> Path:
        return self.data_dir / "blobs"


@lru_cache
def get_settings() -> Settings:
    return Settings()
