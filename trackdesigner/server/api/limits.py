"""Limits that keep one client from starving the others: a pure ASGI middleware refusing
request bodies over a size limit with 413, and the cap on ``/live/stream`` subscribers."""

from __future__ import annotations

import json
from typing import Any

Scope = dict[str, Any]


class BodyTooLarge(Exception):
    pass


class BodySizeLimit:
    """413 for a declared ``Content-Length`` over the limit, or a body that grows past it."""

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared > self.max_bytes or declared < 0:
                    await self._refuse(send)
                    return
        seen = 0
        started = False

        async def limited_receive() -> dict:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise BodyTooLarge
            return message

        async def tracking_send(message: dict) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, tracking_send)
        except BodyTooLarge:
            if not started:
                await self._refuse(send)

    async def _refuse(self, send: Any) -> None:
        body = json.dumps({"detail": [{"loc": "body", "msg": f"request body over the limit "
                                       f"of {self.max_bytes} bytes", "type": "too_large"}]})
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json")]})
        await send({"type": "http.response.body", "body": body.encode()})


class StreamSlots:
    """At most ``limit`` holders at once (the ``/live/stream`` subscribers); used from the
    event loop only, so a plain counter is enough."""

    def __init__(self, limit: int) -> None:
        if limit < 1:
            raise ValueError(f"max_stream_clients must be at least 1, got {limit}")
        self.limit = limit
        self.taken = 0

    def acquire(self) -> bool:
        """Take a slot; False when all are taken."""
        if self.taken >= self.limit:
            return False
        self.taken += 1
        return True

    def release(self) -> None:
        """Give a slot back (once per successful :meth:`acquire`)."""
        self.taken = max(0, self.taken - 1)
