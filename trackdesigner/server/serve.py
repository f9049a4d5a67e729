"""``trackdesigner serve``: bind the sockets, print the URLs really bound, run until Ctrl-C."""

from __future__ import annotations

import contextlib
import io
import socket
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from trackdesigner.app.warmup import notice_if_compiling
from trackdesigner.core.track.model import Track
from trackdesigner.server.api.settings import Settings


def bind(host: str, port: int) -> socket.socket:
    """A listening TCP socket on (host, port); port 0 picks a free one."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(128)
    sock.setblocking(False)
    return sock


def url(host: str, port: int) -> str:
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/"


def serve_headless(host: str, api_port: int, data_dir: Path | None) -> int:
    """Run the REST API and the live flight (no 3D UI) until interrupted."""
    notice_if_compiling(stream=sys.stdout)
    return _serve(host, api_port, data_dir, None)


def serve_designer(track: Track | None, host: str, port: int, api_port: int,
                   data_dir: Path | None) -> int:
    """Run the 3D designer and the REST API in one process until interrupted; ``/live`` is
    the designer's flight."""
    from trackdesigner.server.api.store import TrackStore
    from trackdesigner.server.designer import Designer

    notice_if_compiling(stream=sys.stdout)
    store = TrackStore(_settings(data_dir).data_dir / "tracks")  # one store, the API's too
    designer = Designer(track, host=host, port=port, store=store)
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner: we print our own
            bound = designer.start()
    except OSError as exc:
        print(f"error: cannot start the designer on {host}:{port}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    try:
        if bound != port and port != 0:
            print(f"port {port} was taken: the designer uses {bound}", flush=True)
        print(f"3D designer         {url(host, bound)}", flush=True)
        return _serve(host, api_port, data_dir, designer)
    finally:
        with contextlib.redirect_stdout(io.StringIO()):  # "(viser) Server stopped"
            designer.stop()


def _settings(data_dir: Path | None) -> Settings:
    return Settings(data_dir=data_dir) if data_dir is not None else Settings()


def _serve(host: str, api_port: int, data_dir: Path | None, designer: Any) -> int:
    import uvicorn

    from trackdesigner.server.api.app import create_app

    settings = _settings(data_dir)
    if designer is not None:
        settings = replace(settings, designer_url=url(host, designer.port))
    try:
        sock = bind(host, api_port)
    except OSError as exc:
        print(f"error: cannot listen on {host}:{api_port}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    port = sock.getsockname()[1]
    app = create_app(settings, live_session=designer.flight if designer is not None else None,
                     store=designer.store if designer is not None else None)
    print(f"trackdesigner API   {url(host, port)}  (docs {url(host, port)}docs)", flush=True)
    print(f"tracks stored in    {settings.data_dir / 'tracks'}", flush=True)
    print("live flight stream  " + url(host, port).replace("http", "ws") + "live/stream",
          flush=True)
    config = uvicorn.Config(app, log_level="warning", lifespan="on", ws="websockets-sansio")
    try:
        uvicorn.Server(config).run(sockets=[sock])
    except KeyboardInterrupt:
        pass  # uvicorn re-raises Ctrl-C after its graceful shutdown
    print("stopped", flush=True)
    return 0
