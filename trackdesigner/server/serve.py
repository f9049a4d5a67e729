"""``trackdesigner serve``: bind the sockets, print the URLs really bound, run until Ctrl-C.

Sharing a server: off loopback the API needs a token (generated when none is given, and
printed once, in the API's URL); the 3D designer, which has no authentication, binds loopback
unless ``public_designer`` (then a warning says so and how to tunnel instead).
"""

from __future__ import annotations

import contextlib
import io
import ipaddress
import secrets
import socket
import sys
from dataclasses import dataclass, field, replace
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


LOOPBACK = "127.0.0.1"


def is_loopback(host: str) -> bool:
    """Whether every address ``host`` resolves to is a loopback one (127.0.0.0/8, ::1);
    ``0.0.0.0`` and ``::`` (every interface) are not, nor is a name that does not resolve."""
    try:
        infos = socket.getaddrinfo(host, 0, type=socket.SOCK_STREAM)
        addresses = {ipaddress.ip_address(str(info[4][0]).split("%")[0]) for info in infos}
    except (OSError, UnicodeError, ValueError):
        return False
    return bool(addresses) and all(a.is_loopback for a in addresses)


def designer_host(host: str, public: bool = False) -> str:
    """Where the 3D designer binds: ``host`` when it is loopback or ``public``, else loopback
    (the designer has no authentication; tunnel to it instead)."""
    return host if public or is_loopback(host) else LOOPBACK


@dataclass(frozen=True)
class Access:
    """Who may use the server: the API's token (None: open), whether it was generated (then
    the banner prints it), the CORS origins, and whether the designer binds a public host."""

    token: str | None = field(default=None, repr=False)
    generated: bool = False
    cors_origins: tuple[str, ...] = ()
    public_designer: bool = False


def access_for(host: str, token: str | None = None, cors_origins: tuple[str, ...] = (),
               public_designer: bool = False) -> Access:
    """The access of a server on ``host``: ``token`` if given; else, off loopback, a new
    random one (as Jupyter does); on loopback, none (the API stays open to this machine)."""
    generated = token is None and not is_loopback(host)
    if generated:
        token = secrets.token_urlsafe(24)
    return Access(token=token, generated=generated, cors_origins=tuple(cors_origins),
                  public_designer=public_designer)


def serve_headless(host: str, api_port: int, data_dir: Path | None,
                   access: Access | None = None) -> int:
    """Run the REST API and the live flight (no 3D UI) until interrupted. ``access``: by
    default :func:`access_for` ``(host)``."""
    notice_if_compiling(stream=sys.stdout)
    return _serve(host, api_port, data_dir, None, access or access_for(host))


def serve_designer(track: Track | None, host: str, port: int, api_port: int,
                   data_dir: Path | None, access: Access | None = None) -> int:
    """Run the 3D designer and the REST API in one process until interrupted; ``/live`` is
    the designer's flight. The designer binds :func:`designer_host`."""
    from trackdesigner.server.api.store import TrackStore
    from trackdesigner.server.designer import Designer

    access = access or access_for(host)
    notice_if_compiling(stream=sys.stdout)
    store = TrackStore(_settings(data_dir).data_dir / "tracks")  # one store, the API's too
    where = designer_host(host, access.public_designer)
    designer = Designer(track, host=where, port=port, store=store)
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner: we print our own
            bound = designer.start()
    except OSError as exc:
        print(f"error: cannot start the designer on {where}:{port}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    try:
        if bound != port and port != 0:
            print(f"port {port} was taken: the designer uses {bound}", flush=True)
        _print_designer(host, where, bound)
        return _serve(host, api_port, data_dir, designer, access)
    finally:
        from trackdesigner.server.api.live import SHUTDOWN_JOIN_S

        with contextlib.redirect_stdout(io.StringIO()):  # "(viser) Server stopped"
            designer.stop(SHUTDOWN_JOIN_S)


LEFT_RUNNING = ("trackdesigner-live",)  # threads a shutdown does not wait for (a compile)


def exit_promptly(code: int) -> int:
    """``code``, after a clean shutdown; if a live flight's thread is still compiling the
    simulator (nothing interrupts numba; the shutdown waited ``SHUTDOWN_JOIN_S`` for it),
    the process ends here at once (``os._exit``, the streams flushed): the interpreter's
    finalization would wait for the compile (seconds). numba writes each cache file whole
    (a temporary file, then a rename), so no half-written kernel is left."""
    import os
    import threading

    if any(t.is_alive() and t.name in LEFT_RUNNING for t in threading.enumerate()):
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(code)
    return code


def _tunnel(host: str, port: int) -> str:
    """The SSH command that forwards ``port`` of this machine (``host``) to the user's."""
    machine = socket.gethostname() if host in ("0.0.0.0", "::", "") else host
    return f"ssh -L {port}:localhost:{port} user@{machine}"


def _print_designer(host: str, where: str, port: int) -> None:
    line = f"3D designer         {url(where, port)}"
    if where != host and not is_loopback(host):
        line += (f"  (loopback only; from another machine: {_tunnel(host, port)}, then "
                 f"http://localhost:{port}/)")
    print(line, flush=True)
    if not is_loopback(where):
        print(f"warning: --public-designer: the 3D designer on {url(where, port)} has NO "
              f"authentication (the API token does not cover it): anyone who reaches port "
              f"{port} can edit and fly the track and read and write the stored tracks. "
              f"Prefer the default (loopback only) and an SSH tunnel: {_tunnel(host, port)}",
              file=sys.stderr, flush=True)


def _settings(data_dir: Path | None) -> Settings:
    return Settings(data_dir=data_dir) if data_dir is not None else Settings()


def _print_api(host: str, port: int, access: Access) -> None:
    """The API's lines of the banner; a generated token is printed here, once, and never
    again (a given one is not echoed)."""
    base = url(host, port)
    shown = f"{base}?token={access.token}" if access.generated else base
    print(f"trackdesigner API   {shown}  (docs {base}docs)", flush=True)
    if access.token is not None:
        origin = "generated for this run, in the URL above" if access.generated else \
            "the one given (--token or TRACKDESIGNER_TOKEN)"
        print(f"API token           {origin}: send 'Authorization: Bearer TOKEN' on every "
              f"route but /health", flush=True)


def _serve(host: str, api_port: int, data_dir: Path | None, designer: Any,
           access: Access) -> int:
    import uvicorn

    from trackdesigner.server.api.app import create_app

    settings = replace(_settings(data_dir), token=access.token,
                       cors_origins=access.cors_origins)
    if designer is not None:
        settings = replace(settings, designer_url=url(designer.host, designer.port))
    try:
        sock = bind(host, api_port)
    except OSError as exc:
        print(f"error: cannot listen on {host}:{api_port}: {exc.strerror or exc}",
              file=sys.stderr)
        return 2
    port = sock.getsockname()[1]
    app = create_app(settings, live_session=designer.flight if designer is not None else None,
                     store=designer.store if designer is not None else None)
    _print_api(host, port, access)
    print(f"tracks stored in    {settings.data_dir / 'tracks'}", flush=True)
    print("live flight stream  " + url(host, port).replace("http", "ws") + "live/stream"
          + ("  (with ?token=TOKEN)" if access.token is not None else ""), flush=True)
    if settings.cors_origins:
        print(f"CORS allowed for    {', '.join(settings.cors_origins)}", flush=True)
    # No access log: URLs may carry ?token= (the stream's), and nothing prints the token again.
    config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="on",
                            ws="websockets-sansio")
    try:
        uvicorn.Server(config).run(sockets=[sock])
    except KeyboardInterrupt:
        pass  # uvicorn re-raises Ctrl-C after its graceful shutdown
    print("stopped", flush=True)
    return 0
