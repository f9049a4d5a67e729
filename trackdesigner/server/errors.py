"""Every error the API answers with, mapped to a status code in one place."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from ..core.errors import InvalidTrackError, PlanningError, TrackDesignerError


class NotFound(Exception):
    """An unknown id (404)."""

    def __init__(self, what: str, ident: str) -> None:
        super().__init__(f"no {what} with id {ident!r}")
        self.what, self.ident = what, ident


class Busy(Exception):
    """The simulation queue is full (429)."""


class Conflict(Exception):
    """The request conflicts with the server's state (409)."""


def _detail(loc: str, msg: str, kind: str) -> dict:
    return {"detail": [{"loc": loc, "msg": msg, "type": kind}]}


def install_error_handlers(app: FastAPI) -> None:
    """Map domain and validation errors to 4xx bodies that name the field and the reason."""

    @app.exception_handler(RequestValidationError)
    async def validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        items = []
        for e in exc.errors():
            loc = ".".join(str(p) for p in e.get("loc", ()) if p != "body")
            items.append({"loc": loc, "msg": str(e.get("msg", "invalid")),
                          "type": str(e.get("type", "value_error"))})
        return JSONResponse({"detail": items}, status_code=422)

    @app.exception_handler(InvalidTrackError)
    async def invalid_track(_: Request, exc: InvalidTrackError) -> JSONResponse:
        return JSONResponse(_detail(exc.path, exc.reason, "invalid_track"), status_code=422)

    @app.exception_handler(PlanningError)
    async def planning(_: Request, exc: PlanningError) -> JSONResponse:
        return JSONResponse(_detail("trajectory", str(exc), "planning_failed"), status_code=422)

    @app.exception_handler(TrackDesignerError)
    async def domain(_: Request, exc: TrackDesignerError) -> JSONResponse:
        return JSONResponse(_detail("", str(exc), "invalid"), status_code=422)

    @app.exception_handler(NotFound)
    async def not_found(_: Request, exc: NotFound) -> JSONResponse:
        return JSONResponse(_detail("id", str(exc), "not_found"), status_code=404)

    @app.exception_handler(Busy)
    async def busy(_: Request, exc: Busy) -> JSONResponse:
        return JSONResponse(_detail("", str(exc), "busy"), status_code=429)

    @app.exception_handler(Conflict)
    async def conflict(_: Request, exc: Conflict) -> JSONResponse:
        return JSONResponse(_detail("", str(exc), "conflict"), status_code=409)
