"""The live flight: ``GET /live``, ``PUT /live`` (switch track and controller) and the
``/live/stream`` websocket (the latest state at ``settings.live_rate_hz``).
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

import anyio
from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from ..deps import LiveDep
from ..sim_schemas import LiveRequest, LiveStatus

router = APIRouter(prefix="/live", tags=["live"])


@router.get("", response_model=LiveStatus)
def get_live(live: LiveDep) -> dict[str, Any]:
    """The live flight: track, controller, speed, whether it runs, and the latest state."""
    return live.status()


@router.put("", response_model=LiveStatus,
            responses={404: {"description": "unknown track id"},
                       422: {"description": "invalid request, or planning failed (the live "
                                              "flight keeps its track)"}})
def put_live(body: LiveRequest, live: LiveDep) -> dict[str, Any]:
    """Fly another track (``track_id`` null: the built-in one) or controller, from the start."""
    return live.switch(body.track_id, body.to_spec())


async def _send_latest(websocket: WebSocket, live: Any) -> None:
    """The latest snapshot every 1/rate seconds (never waiting on the live thread)."""
    loop = asyncio.get_running_loop()
    period = 1.0 / live.rate_hz
    due = loop.time()
    while True:
        snap = live.latest()
        if snap is not None:
            await websocket.send_text(snap.text)
        due += period
        delay = due - loop.time()
        if delay < -period:  # fell behind (a slow client): resume the cadence from now
            due, delay = loop.time(), 0.0
        await asyncio.sleep(max(0.0, delay))


async def _until_closed(websocket: WebSocket) -> None:
    """Read (and ignore) client messages until the client goes away."""
    while True:
        message = await websocket.receive()
        if message["type"] == "websocket.disconnect":
            return


@router.websocket("/stream")
async def stream(websocket: WebSocket) -> None:
    """JSON messages ``{"t", "position", "velocity", "attitude_wxyz", "reference_position",
    "predicted", "reference_horizon", "gates_passed", "lap", "crashed", ...}``."""
    live = websocket.app.state.live
    await websocket.accept()
    live.subscribe()
    try:
        async with anyio.create_task_group() as tg:
            async def send() -> None:
                with contextlib.suppress(WebSocketDisconnect, OSError, RuntimeError):
                    await _send_latest(websocket, live)
                tg.cancel_scope.cancel()  # the client is gone

            tg.start_soon(send)
            with contextlib.suppress(WebSocketDisconnect, RuntimeError):
                await _until_closed(websocket)
            tg.cancel_scope.cancel()
    finally:
        live.unsubscribe()
