"""The FastAPI app: ``create_app(settings)``; ``crossview serve`` runs it under uvicorn."""
from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI

from server.settings import Settings, get_settings


def create_app(settings: Settings | None = None) -> FastAPI:
    """The app for ``settings`` (default: from the environment). Its start-up migrates the
    database to head and opens the stores; it answers only after that."""
    from server.routes import health
    from server.services import Services

    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        app.state.services = Services.open(settings)
        try:
            yield
        finally:
            app.state.services.close()

    app = FastAPI(title="crossview", version="0.1.0", lifespan=lifespan,
                  description="The lab's store and REST API for rigs, frames, masks, comparisons and runs "
                              "(docs/service.md).")
    app.include_router(health.router)
    return app
