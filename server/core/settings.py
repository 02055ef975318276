"""The service's settings: environment variables with the ``CROSSVIEW_`` prefix (docs/service.md).

Read through :func:`get_settings`, cached, never a module-level global, so that tests and
``crossview serve`` can build an app from explicit settings instead.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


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
    thumbnail_px: int = Field(default=128, gt=0, description="longer side of listing thumbnails")
    sqlite_busy_timeout_ms: int = Field(default=30_000, ge=0)
    # Origins allowed to read recordings (rerun's web viewer); every other route sends no CORS header.
    recording_cors_origins: list[str] = ["*"]
    # Workers (docs/service.md, "Workers"): a run whose lease is not renewed for lease_seconds goes
    # back to the queue; the sweeper looks for lapsed leases every lease_sweep_seconds. Tests
    # shorten both.
    lease_seconds: float = Field(default=60.0, gt=0, description="a worker's lease on a run, renewed by heartbeats")
    lease_sweep_seconds: float = Field(default=5.0, gt=0, description="how often lapsed leases are requeued")
    # The live view (crossview serve --live): rerun's gRPC proxy on live_port, named to workers
    # in each claim so they tee their recordings to it. live_url overrides the URL they are told
    # (default: rerun+http://<the host the worker reached this server at>:<live_port>/proxy).
    live: bool = Field(default=False, description="run rerun's gRPC proxy and have workers stream to it")
    live_port: int = Field(default=9876, gt=0, lt=65536, description="the proxy's port")
    live_url: str | None = Field(default=None, description="the proxy's URL as workers and viewers reach it")
    live_memory_limit: str = Field(default="1GiB", description="what the proxy buffers for late viewers")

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
