"""The FastAPI app: ``create_app(settings)``; ``crossview serve`` runs it under uvicorn."""
from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI

from crossview.server.core.settings import Settings, get_settings


def create_app(settings: Settings | None = None) -> FastAPI:
    """The app for ``settings`` (default: from the environment). Its start-up migrates the
    database to head and opens the stores; it answers only after that."""
    from crossview.server.api.middleware import RecordingCors, UploadLimit
    from crossview.server.api.origins import BrowserGuard
    from crossview.server.api.routes import blobs, checks, frames, health, masks, rigs
    from crossview.server.api.routes import comparisons, runs
    from crossview.server.api.routes import spec as spec_routes
    from crossview.server.api.routes import worker as worker_routes
    from crossview.server.api.routes import workers as workers_routes
    from crossview.server.api.routes import web
    from crossview.server.services import access
    from crossview.server.services.container import Services
    from crossview.server.services.sweeper import BlobSweeper, LeaseSweeper
    from crossview.server.store.blob_gc import BlobCollector

    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        services = Services.open(settings)
        services.access = access.decide(settings, services.tokens)  # fixed now, for the app's life
        services.start_background()
        app.state.services = services
        collector = BlobCollector(services.db, services.blobs, settings.blob_grace_seconds)
        collector.sweep_temporary()  # before the first request: what is that old was left by a stop
        sweepers = [LeaseSweeper(services.runs, settings.lease_sweep_seconds, settings.max_attempts).start(),
                    BlobSweeper(collector, settings.blob_gc_seconds).start()]
        try:
            yield
        finally:
            for sweeper in sweepers:
                sweeper.close()
            services.close()

    app = FastAPI(title="crossview", version="0.1.0", lifespan=lifespan,
                  description="The lab's store and REST API for rigs, frames, masks, comparisons and runs "
                              "(docs/service.md).")
    for module in (health, rigs, frames, masks, checks, blobs, comparisons, runs, worker_routes, workers_routes,
                   spec_routes):
        app.include_router(module.router)
    from crossview.server.api import errors

    errors.install(app)  # domain errors (NotFound, Conflict, Invalid, TooLarge) to their status codes
    web.mount(app)  # the browser UI and the rerun web viewer (web/, server/api/routes/web.py)
    # Metric series of recently read runs, so a plot that polls reads only new points (server/store/metrics.py).
    from crossview.server.store.metrics import MetricCache

    app.state.metric_cache = MetricCache()
    app.add_middleware(RecordingCors, settings=settings)
    app.add_middleware(UploadLimit, max_bytes=settings.max_upload_bytes)
    # Outermost: the Host and Origin rules answer before anything reads the request (docs/security/origins.md).
    app.add_middleware(BrowserGuard, settings=settings)
    _serve_links(app)
    return app


def _serve_links(app: FastAPI) -> None:
    """``/openapi.json`` with the links between operations (server/api/links.py) added once to
    FastAPI's generated, cached schema."""
    from crossview.server.api.links import add_links

    generate = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            add_links(generate())  # generate() caches its result in app.openapi_schema
        return app.openapi_schema

    app.openapi = openapi
