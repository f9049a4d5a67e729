"""Every error the API answers with, mapped to a status code in one place."""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Sequence
from typing import Any

from fastapi import FastAPI, Request, params
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from trackdesigner.core.errors import InvalidTrackError, PlanningError, TrackDesignerError


class ServerError(TrackDesignerError):
    """An error of the server's state rather than of the request's content (part of the one
    hierarchy rooted at :class:`TrackDesignerError`, so a caller may catch either)."""


class NotFound(ServerError, LookupError):
    """An unknown id (404)."""

    def __init__(self, what: str, ident: str) -> None:
        super().__init__(f"no {what} with id {ident!r}")
        self.what, self.ident = what, ident


class Busy(ServerError):
    """The simulation queue is full (429)."""


class Conflict(ServerError):
    """The request conflicts with the server's state (409)."""


class Unauthorized(ServerError):
    """The request lacks the server's token, or has a wrong one (401)."""

    def __init__(self, msg: str, *, invalid_token: bool = False) -> None:
        super().__init__(msg)
        self.invalid_token = invalid_token


def unauthorized_response(msg: str, *, invalid_token: bool = False) -> JSONResponse:
    """401 with ``WWW-Authenticate: Bearer`` (RFC 6750: ``error="invalid_token"`` when a
    token was sent but is not the server's) and the error at ``Authorization``."""
    challenge = 'Bearer error="invalid_token"' if invalid_token else "Bearer"
    return JSONResponse(_detail("Authorization", msg, "unauthorized"), status_code=401,
                        headers={"WWW-Authenticate": challenge})


def _detail(loc: str, msg: str, kind: str) -> dict:
    return {"detail": [{"loc": loc, "msg": msg, "type": kind}]}


def is_json_type(content_type: str | None) -> bool:
    """Whether a Content-Type header names JSON (``application/json`` or ``.../x+json``)."""
    media = (content_type or "").split(";", 1)[0].strip().lower()
    return media == "application/json" or media.endswith("+json")


def takes_json_body(request: Request) -> bool:
    """Whether the request's route reads a JSON body (not a form or an upload, nor no body)."""
    body = getattr(request.scope.get("route"), "body_field", None)
    return body is not None and not isinstance(body.field_info, params.Form)


def content_type_problem(content_type: str | None, errors: Sequence[Any]) -> str | None:
    """The message for a body refused because it was not sent as JSON (FastAPI then validates
    the raw bytes, and its own message, "Input should be a valid dictionary...", hides the
    cause), or None when the body was sent as JSON or no error is about the body."""
    if is_json_type(content_type):
        return None
    if not any(tuple(e.get("loc", ()))[:1] == ("body",) for e in errors):
        return None
    got = (f"this request's Content-Type is {content_type.split(';', 1)[0].strip()!r}"
           if content_type else "this request has no Content-Type")
    return (f"send the body as JSON with Content-Type: application/json ({got}; with curl: "
            "-H \"Content-Type: application/json\")")


def install_error_handlers(app: FastAPI) -> None:
    """Map domain and validation errors to 4xx bodies that name the field and the reason."""

    @app.exception_handler(RequestValidationError)
    async def validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        wrong_type = (content_type_problem(request.headers.get("content-type"), exc.errors())
                      if takes_json_body(request) else None)
        if wrong_type is not None:
            return JSONResponse(_detail("Content-Type", wrong_type, "content_type"),
                                status_code=422)
        items = []
        for e in exc.errors():
            loc = ".".join(str(p) for p in e.get("loc", ()) if p != "body")
            items.append({"loc": loc, "msg": str(e.get("msg", "invalid")),
                          "type": str(e.get("type", "value_error"))})
        return JSONResponse({"detail": items}, status_code=422)

    @app.exception_handler(InvalidTrackError)
    async def invalid_track(_: Request, exc: InvalidTrackError) -> JSONResponse:
        return JSONResponse(_detail(exc.path, exc.reason, "invalid_track"), status_code=422)

    @app.exception_handler(Unauthorized)
    async def unauthorized(_: Request, exc: Unauthorized) -> JSONResponse:
        return unauthorized_response(str(exc), invalid_token=exc.invalid_token)

    for exc_type, (loc, kind, status) in _PLAIN.items():
        app.add_exception_handler(exc_type, _plain_handler(loc, kind, status))


# The other errors: the message as it is, at this location, with this type and status code
# (Starlette picks the handler of the most specific class in the exception's MRO).
_PLAIN: dict[type[Exception], tuple[str, str, int]] = {
    PlanningError: ("trajectory", "planning_failed", 422),
    TrackDesignerError: ("", "invalid", 422),
    NotFound: ("id", "not_found", 404),
    Busy: ("", "busy", 429),
    Conflict: ("", "conflict", 409),
}


def _plain_handler(loc: str, kind: str, status: int
                   ) -> Callable[[Request, Exception], Awaitable[JSONResponse]]:
    """A handler answering ``status`` with the exception's message at ``loc``."""
    async def handler(_: Request, exc: Exception) -> JSONResponse:
        return JSONResponse(_detail(loc, str(exc), kind), status_code=status)
    return handler
