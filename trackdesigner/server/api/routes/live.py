"""The live flight: ``GET /live``, ``PUT /live`` (switch track and controller), its clock
(``POST /live/pause``, ``/live/resume``, ``/live/reset``, ``PATCH /live`` with ``time_scale``,
``paused``) and the ``/live/stream`` websocket (the latest state at ``settings.live_rate_hz``).

The websocket has a router of its own (:data:`stream_router`): it checks the token itself
(``?token=`` or the header; closes with 1008 without it) and caps its subscribers at
``settings.max_stream_clients`` (closes with 1013 beyond).
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

import anyio
from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from trackdesigner.server.api.auth import stream_token_problem
from trackdesigner.server.api.deps import LiveDep
from trackdesigner.server.api.sim_schemas import LiveControls, LiveRequest, LiveStatus

router = APIRouter(prefix="/live", tags=["live"])
stream_router = APIRouter(prefix="/live", tags=["live"])

POLICY_VIOLATION = 1008  # WebSocket close codes (RFC 6455, IANA)
TRY_AGAIN_LATER = 1013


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


@router.patch("", response_model=LiveStatus,
              responses={422: {"description": "invalid request (time_scale out of range, not a "
                                              "number; paused not a boolean)"}})
def patch_live(body: LiveControls, live: LiveDep) -> dict[str, Any]:
    """Set the live flight's time scale (simulated / wall time) and/or pause or resume it."""
    if body.time_scale is not None:
        live.set_time_scale(body.time_scale)
    if body.paused is not None:
        if body.paused:
            live.pause()
        else:
            live.resume()
    return live.status()


@router.post("/pause", response_model=LiveStatus)
def pause_live(live: LiveDep) -> dict[str, Any]:
    """Freeze the live flight (the stream keeps sending the frozen state, ``"paused": true``)."""
    live.pause()
    return live.status()


@router.post("/resume", response_model=LiveStatus)
def resume_live(live: LiveDep) -> dict[str, Any]:
    """Continue the paused live flight from where it stopped (no jump)."""
    live.resume()
    return live.status()


@router.post("/reset", response_model=LiveStatus)
def reset_live(live: LiveDep) -> dict[str, Any]:
    """Fly the live flight again from the start (same track and controller; ``flight`` + 1)."""
    live.reset()
    return live.status()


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


@stream_router.websocket("/stream")
async def stream(websocket: WebSocket) -> None:
    """JSON messages ``{"t", "position", "velocity", "attitude_wxyz", "reference_position",
    "predicted", "reference_horizon", "gates_passed", "lap", "crashed", ..., "paused",
    "time_scale", "speed_mps", "position_error_m", "thrust_n"}``. With a token: ``?token=``
    or ``Authorization: Bearer``, else closed with 1008; beyond ``max_stream_clients``
    subscribers, closed with 1013."""
    state = websocket.app.state
    await websocket.accept()  # first, so that the client sees the close code and reason
    problem = stream_token_problem(websocket, state.settings.token)
    if problem is not None:
        await _close(websocket, POLICY_VIOLATION, problem)
        return
    slots = state.stream_slots
    if not slots.acquire():
        await _close(websocket, TRY_AGAIN_LATER,
                     f"too many stream clients (at most {slots.limit}): try again later")
        return
    try:
        await _serve_stream(websocket, state.live)
    finally:
        slots.release()


async def _close(websocket: WebSocket, code: int, reason: str) -> None:
    with contextlib.suppress(WebSocketDisconnect, OSError, RuntimeError):
        await websocket.close(code=code, reason=reason)


async def _serve_stream(websocket: WebSocket, live: Any) -> None:
    """Send the latest state until the client goes away."""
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
