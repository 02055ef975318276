"""FastAPI dependencies: the app's services and who is asking (bearer tokens)."""
from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from crossview.server.core.domain import TokenInfo
from crossview.server.services.container import Services

bearer_scheme = HTTPBearer(auto_error=False, description="a token from `crossview token create`")


def get_services(request: Request) -> Services:
    return request.app.state.services


ServicesDep = Annotated[Services, Depends(get_services)]

# Who asks without a token on a server whose access mode is open-on-loopback (server/services/
# access.py). It is no wildcard: it speaks only for the workers registered without a token
# (server/api/routes/worker.py), and those only for the runs they hold (the store's lease checks).
LOCAL = TokenInfo(id=0, name="local", role="local", created_at=None)  # type: ignore[arg-type]


def current_token(services: ServicesDep,
                  credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)]) -> TokenInfo:
    if credentials is not None:
        token = services.tokens.authenticate(credentials.credentials)
        if token is None:
            raise HTTPException(status.HTTP_401_UNAUTHORIZED, "unknown or revoked token",
                                headers={"WWW-Authenticate": "Bearer"})
        return token
    if services.access is not None and services.access.is_open():
        return LOCAL
    raise HTTPException(status.HTTP_401_UNAUTHORIZED, "missing bearer token (Authorization: Bearer <token>)",
                        headers={"WWW-Authenticate": "Bearer"})


def require_user(token: Annotated[TokenInfo, Depends(current_token)]) -> TokenInfo:
    if token.role == "worker":
        raise HTTPException(status.HTTP_403_FORBIDDEN, "a worker token reaches only the worker endpoints")
    return token


def require_worker(token: Annotated[TokenInfo, Depends(current_token)]) -> TokenInfo:
    if token.role == "user":
        raise HTTPException(status.HTTP_403_FORBIDDEN, "this endpoint is for workers; use a worker token")
    return token


UserDep = Annotated[TokenInfo, Depends(require_user)]
WorkerDep = Annotated[TokenInfo, Depends(require_worker)]
TokenDep = Annotated[TokenInfo, Depends(current_token)]
