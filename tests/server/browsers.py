"""A browser without a browser: a websocket client that speaks viser's protocol in a thread
(connects, sends its camera, drains the frames), so tests reach a browser's own controls
(:class:`~trackdesigner.server.designer.browser.BrowserView`) and its gizmo variant."""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import viser

from trackdesigner.server.designer import Designer
from trackdesigner.server.designer.browser import BrowserView
from trackdesigner.server.designer.protocol import camera_message, frame_payload

from .browser_support import POLL_S, TIMEOUT_S


class Browser:
    """One connected client of ``designer``; use as a context manager."""

    def __init__(self, designer: Designer, timeout_s: float = TIMEOUT_S) -> None:
        self.designer = designer
        self.frames: list[bytes] = []  # decompressed msgpack of every frame received
        self._loop = asyncio.new_event_loop()
        self._ws: Any = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="test-browser")
        before = set(designer.server.get_clients())
        self._thread.start()
        assert self._ready.wait(timeout_s), "the websocket did not connect"
        deadline = time.monotonic() + timeout_s
        while True:
            new = set(designer.server.get_clients()) - before
            if new and designer.view(min(new)) is not None:
                self.client_id = min(new)
                break
            assert time.monotonic() < deadline, "the designer built no view for the browser"
            time.sleep(POLL_S)

    def _run(self) -> None:
        from websockets.asyncio.client import connect

        async def main() -> None:
            url = f"ws://127.0.0.1:{self.designer.port}"
            async with connect(url, subprotocols=[f"viser-v{viser.__version__}"],
                               max_size=None) as ws:
                self._ws = ws
                await ws.send(camera_message())
                self._ready.set()
                try:
                    async for raw in ws:
                        self.frames.append(frame_payload(raw) if isinstance(raw, bytes)
                                           else raw.encode())
                except Exception:
                    pass

        self._task = self._loop.create_task(main())
        try:
            self._loop.run_until_complete(self._task)
        except BaseException:  # cancelled by close(), or the connection failed
            self._ready.set()

    @property
    def view(self) -> BrowserView:
        view = self.designer.view(self.client_id)
        assert view is not None, "the browser's view is gone"
        return view

    @property
    def client(self) -> viser.ClientHandle:
        return self.designer.server.get_clients()[self.client_id]

    def send(self, message: bytes) -> None:
        """Send ``message`` (msgpack bytes) as this browser."""
        asyncio.run_coroutine_threadsafe(self._ws.send(message), self._loop).result(TIMEOUT_S)

    def close(self) -> None:
        """Leave: the connection closes (the designer forgets this browser)."""
        if self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._task.cancel)
        self._thread.join(TIMEOUT_S)
        assert not self._thread.is_alive(), "the browser did not close"

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
