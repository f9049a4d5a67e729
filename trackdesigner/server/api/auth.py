"""The API token: ``Authorization: Bearer TOKEN`` on every route but ``GET /health``.

With ``Settings.token`` set, :class:`TokenAuth` (a pure ASGI middleware, so a request without
the token is refused before its body is read) answers 401 to every HTTP request but the open
paths (``/health``, the index page ``/`` and the docs, which hold no data), and each router
carries :func:`token_dependency` (:class:`~fastapi.security.HTTPBearer`) so that OpenAPI
documents the scheme and ``/docs`` has its Authorize button. The ``/live/stream`` WebSocket
checks :func:`stream_token_problem` itself (``?token=`` or the header) and closes with 1008.
Tokens are compared in constant time and never logged.
"""

from __future__ import annotations

import secrets
from collections.abc import Awaitable, Callable
from typing import Annotated, Any

from fastapi import Depends, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.datastructures import Headers
from starlette.requests import HTTPConnection
from starlette.responses import JSONResponse

from trackdesigner.server.api.errors import Unauthorized, unauthorized_response

bearer = HTTPBearer(auto_error=False, scheme_name="token",
                    description="The server's token: the one `trackdesigner serve` printed "
                                "(in its `?token=` URL) or gave with `--token` / "
                                "`TRACKDESIGNER_TOKEN`.")

MISSING = ("this server needs its token: send the header 'Authorization: Bearer TOKEN' (the "
           "token in the URL `trackdesigner serve` printed, or its --token)")
NOT_BEARER = "the Authorization header must be 'Bearer TOKEN'"
WRONG = "wrong token in the Authorization header"


def token_matches(given: str, token: str) -> bool:
    """``given == token``, in time independent of where they differ."""
    return secrets.compare_digest(given.encode("utf-8", "replace"),
                                  token.encode("utf-8", "replace"))


def header_problem(authorization: str | None, token: str) -> str | None:
    """What is wrong with an ``Authorization`` header value (None: it carries the token)."""
    if not authorization or not authorization.strip():
        return MISSING
    scheme, _, given = authorization.strip().partition(" ")
    if scheme.lower() != "bearer" or not given.strip():
        return NOT_BEARER
    return None if token_matches(given.strip(), token) else WRONG


def _is_invalid(problem: str) -> bool:
    return problem != MISSING


def stream_token_problem(connection: HTTPConnection, token: str | None) -> str | None:
    """What is wrong with a WebSocket's credentials, ``?token=`` or the Authorization header,
    short enough for a close reason (None: none needed, or they carry the token)."""
    if token is None:
        return None
    given = connection.query_params.get("token")
    if given is not None:
        return None if token_matches(given, token) else "wrong token in ?token="
    problem = header_problem(connection.headers.get("authorization"), token)
    if problem == MISSING:
        return "token required: ?token=TOKEN or Authorization: Bearer TOKEN"
    return None if problem is None else "wrong token in the Authorization header"


def token_dependency(token: str) -> Any:
    """A router dependency requiring ``token`` (documented in OpenAPI as HTTP bearer)."""
    async def require_token(
        credentials: Annotated[HTTPAuthorizationCredentials | None, Security(bearer)],
    ) -> None:
        if credentials is None:
            raise Unauthorized(MISSING)
        if not token_matches(credentials.credentials, token):
            raise Unauthorized(WRONG, invalid_token=True)

    return Depends(require_token)


Scope = dict[str, Any]
ASGIApp = Callable[[Scope, Any, Any], Awaitable[None]]


class TokenAuth:
    """401 (``WWW-Authenticate: Bearer``) for an HTTP request without the token, except on
    ``open_paths`` and below ``open_prefixes`` (folders: ``/docs-assets`` opens
    ``/docs-assets/...``); WebSockets pass (their route checks the token and closes with
    1008)."""

    def __init__(self, app: ASGIApp, token: str, open_paths: frozenset[str],
                 open_prefixes: tuple[str, ...] = ()) -> None:
        self.app, self.token, self.open_paths = app, token, open_paths
        self.open_prefixes = tuple(p.rstrip("/") + "/" for p in open_prefixes)

    def _open(self, path: str) -> bool:
        return path in self.open_paths or path.startswith(self.open_prefixes)

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or self._open(str(scope.get("path", ""))):
            await self.app(scope, receive, send)
            return
        problem = header_problem(Headers(scope=scope).get("authorization"), self.token)
        if problem is None:
            await self.app(scope, receive, send)
            return
        response: JSONResponse = unauthorized_response(problem,
                                                       invalid_token=_is_invalid(problem))
        await response(scope, receive, send)
