"""Sharing a server (issue 16): the API token on every route but /health, the stream's token
and subscriber cap, the designer kept on loopback, and the CLI's sharing options."""

from __future__ import annotations

import asyncio
import ipaddress
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from trackdesigner.server.api.app import create_app
from trackdesigner.server.api.settings import Settings
from trackdesigner.server.serve import Access, access_for, designer_host, is_loopback

from ..test_cli_inputs import usage_error
from .test_live import _serve

TOKEN = "s3cret-token_for.tests~1"
METHODS = ("get", "put", "post", "delete", "patch")
POLICY_VIOLATION, TRY_AGAIN_LATER = 1008, 1013


def bearer(token: str = TOKEN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def operations(app: FastAPI) -> list[tuple[str, str]]:
    """Every (METHOD, url) of the app's OpenAPI schema, path parameters filled with a dummy."""
    ops = []
    for path, item in app.openapi()["paths"].items():
        url = re.sub(r"\{[^}]+\}", "0" * 32, path)
        ops += [(method.upper(), url) for method in item if method in METHODS]
    return ops


@pytest.fixture
def token_app(tmp_path: Path) -> FastAPI:
    return create_app(Settings(data_dir=tmp_path / "data", live=False, token=TOKEN))


@pytest.fixture
def token_client(token_app: FastAPI) -> Iterator[TestClient]:
    with TestClient(token_app) as c:
        yield c


# --- the REST routes ---------------------------------------------------------------------------

def test_every_route_but_health_needs_the_token(token_app: FastAPI,
                                                token_client: TestClient) -> None:
    ops = operations(token_app)
    assert ("GET", "/health") in ops and ("POST", "/tracks") in ops and len(ops) >= 15, ops
    for method, url in ops:
        if (method, url) == ("GET", "/health"):
            continue
        for headers in ({}, bearer("wrong"), {"Authorization": TOKEN},
                        {"Authorization": f"Basic {TOKEN}"}):
            r = token_client.request(method, url, headers=headers)
            assert r.status_code == 401, (method, url, headers, r.status_code)
            assert r.headers["www-authenticate"].startswith("Bearer"), (method, url)
            (error,) = r.json()["detail"]
            assert error["loc"] == "Authorization" and error["type"] == "unauthorized"
            assert "Bearer" in error["msg"] or "wrong token" in error["msg"]
            assert TOKEN not in r.text
        r = token_client.request(method, url, headers=bearer())
        assert r.status_code != 401, (method, url, r.text)
    health = token_client.get("/health")
    assert health.status_code == 200 and health.json()["status"] == "ok"


def test_the_token_is_checked_before_the_body_is_read(token_client: TestClient) -> None:
    r = token_client.post("/tracks", content=b"{not json",
                          headers={"content-type": "application/json"})
    assert r.status_code == 401
    r = token_client.post("/tracks", content=b"{not json",
                          headers={"content-type": "application/json", **bearer()})
    assert r.status_code == 422
    wrong = token_client.get("/tracks", headers=bearer("wrong"))
    assert 'error="invalid_token"' in wrong.headers["www-authenticate"]
    assert "wrong token" in wrong.json()["detail"][0]["msg"]
    assert token_client.get("/tracks", headers={"Authorization": f"bearer  {TOKEN} "}
                            ).status_code == 200  # the scheme is case-insensitive


def test_a_stored_track_through_the_token(token_client: TestClient) -> None:
    from .test_simulations import SHORT_TRACK

    r = token_client.post("/tracks", json=SHORT_TRACK, headers=bearer())
    assert r.status_code == 201, r.text
    ident = r.json()["id"]
    assert token_client.get(f"/tracks/{ident}").status_code == 401
    assert token_client.get(f"/tracks/{ident}", headers=bearer()).json()["name"] == "short"


def test_openapi_documents_the_bearer_scheme(token_app: FastAPI,
                                             token_client: TestClient) -> None:
    schema = token_client.get("/openapi.json").json()  # the schema and the docs stay open
    assert token_client.get("/docs").status_code == 200
    (name, scheme), = schema["components"]["securitySchemes"].items()
    assert scheme["type"] == "http" and scheme["scheme"] == "bearer"
    for path, item in schema["paths"].items():
        for method, op in item.items():
            if method in METHODS:
                expected = None if path == "/health" else [{name: []}]
                assert op.get("security") == expected, (method, path)


def test_the_index_page_stays_open_and_sends_the_token(token_client: TestClient) -> None:
    page = token_client.get("/?token=" + TOKEN)
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert TOKEN not in page.text  # the page reads it in the browser, the server never echoes
    assert 'params.get("token")' in page.text and '"Bearer " + token' in page.text
    assert 'api("/tracks")' in page.text


def test_without_a_token_the_routes_stay_open(client: TestClient) -> None:
    app = client.app
    assert isinstance(app, FastAPI)
    for method, url in operations(app):
        assert client.request(method, url).status_code != 401, (method, url)
    assert "securitySchemes" not in app.openapi().get("components", {})


def test_the_token_is_not_in_the_settings_repr(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, token=TOKEN)
    assert TOKEN not in repr(settings) and TOKEN not in str(settings)
    assert TOKEN not in repr(Access(token=TOKEN, generated=True))


def test_cors_preflight_needs_no_token_and_a_401_carries_cors(tmp_path: Path) -> None:
    origin = "http://front.example:3000"
    app = create_app(Settings(data_dir=tmp_path, live=False, token=TOKEN, cors_origins=(origin,)))
    with TestClient(app) as c:
        pre = c.options("/tracks", headers={"Origin": origin,
                                            "Access-Control-Request-Method": "GET",
                                            "Access-Control-Request-Headers": "authorization"})
        assert pre.status_code == 200
        assert pre.headers["access-control-allow-origin"] == origin
        r = c.get("/tracks", headers={"Origin": origin})
        assert r.status_code == 401 and r.headers["access-control-allow-origin"] == origin
        ok = c.get("/tracks", headers={"Origin": origin, **bearer()})
        assert ok.status_code == 200 and ok.headers["access-control-allow-origin"] == origin
        other = c.get("/tracks", headers={"Origin": "http://evil.example", **bearer()})
        assert "access-control-allow-origin" not in other.headers


# --- the stream --------------------------------------------------------------------------------

def close_code(client: TestClient, url: str, headers: dict[str, str] | None = None) -> int:
    """The code the stream closes ``url`` with (before any message)."""
    with client.websocket_connect(url, headers=dict(headers or {})) as ws:
        with pytest.raises(WebSocketDisconnect) as info:
            ws.receive_json()
    return info.value.code


def test_the_stream_needs_the_token(token_client: TestClient) -> None:
    assert close_code(token_client, "/live/stream") == POLICY_VIOLATION
    assert close_code(token_client, "/live/stream?token=wrong") == POLICY_VIOLATION
    assert close_code(token_client, "/live/stream", bearer("wrong")) == POLICY_VIOLATION
    with token_client.websocket_connect(f"/live/stream?token={TOKEN}") as ws:
        assert "position" in ws.receive_json()
    with token_client.websocket_connect("/live/stream", headers=bearer()) as ws:
        assert "position" in ws.receive_json()


def test_the_stream_is_open_without_a_token(client: TestClient) -> None:
    with client.websocket_connect("/live/stream") as ws:
        assert "position" in ws.receive_json()


def test_the_stream_caps_its_subscribers(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path, live=False, token=TOKEN,
                              max_stream_clients=1))
    url = f"/live/stream?token={TOKEN}"
    with TestClient(app) as c:
        with c.websocket_connect(url) as first:
            first.receive_json()
            assert close_code(c, url) == TRY_AGAIN_LATER
            assert close_code(c, "/live/stream") == POLICY_VIOLATION  # the token comes first
            first.receive_json()  # the first is still served
        assert app.state.stream_slots.taken == 0
        with c.websocket_connect(url) as again:  # its slot is free again
            assert "position" in again.receive_json()
            assert close_code(c, url) == TRY_AGAIN_LATER
        assert app.state.stream_slots.taken == 0
        assert app.state.live.stats()["subscribers"] == 0


async def _close_code(url: str, **kwargs: Any) -> int | None:
    """A real client's close code (None: it got a message)."""
    async with connect(url, open_timeout=10, **kwargs) as ws:
        try:
            await asyncio.wait_for(ws.recv(), 10)
        except ConnectionClosed as exc:
            return exc.rcvd.code if exc.rcvd is not None else -1
    return None


def test_a_real_client_sees_the_close_codes(tmp_path: Path) -> None:
    settings = Settings(data_dir=tmp_path, live=False, token=TOKEN, max_stream_clients=1)
    server, thread, port = _serve(settings)
    url = f"ws://127.0.0.1:{port}/live/stream"

    async def run() -> list[int | None]:
        codes = [await _close_code(url), await _close_code(url + "?token=x")]
        codes.append(await _close_code(url + f"?token={TOKEN}"))
        codes.append(await _close_code(url, additional_headers=bearer()))
        async with connect(url + f"?token={TOKEN}") as held:
            await held.recv()
            codes.append(await _close_code(url + f"?token={TOKEN}"))
        await asyncio.sleep(0.2)  # the server sees the disconnect
        codes.append(await _close_code(url + f"?token={TOKEN}"))
        return codes

    try:
        codes = asyncio.run(run())
    finally:
        server.should_exit = True
        thread.join(20)
    assert codes == [POLICY_VIOLATION, POLICY_VIOLATION, None, None, TRY_AGAIN_LATER, None]


# --- where the designer binds, and the token's default -----------------------------------------

def test_loopback_detection() -> None:
    for host in ("127.0.0.1", "127.0.0.2", "::1", "localhost"):
        assert is_loopback(host), host
    for host in ("0.0.0.0", "::", "no.such.host.invalid", "8.8.8.8"):
        assert not is_loopback(host), host


def test_the_designer_binds_loopback_unless_public() -> None:
    assert designer_host("0.0.0.0") == "127.0.0.1"
    assert designer_host("0.0.0.0", public=False) == "127.0.0.1"
    assert designer_host("::") == "127.0.0.1"
    assert designer_host("0.0.0.0", public=True) == "0.0.0.0"
    assert designer_host("127.0.0.1") == "127.0.0.1"
    assert designer_host("localhost") == "localhost"
    if address := lan_address():
        assert designer_host(address) == "127.0.0.1"
        assert designer_host(address, public=True) == address


def test_a_token_is_generated_off_loopback_only() -> None:
    assert access_for("127.0.0.1").token is None
    assert access_for("localhost").token is None
    given = access_for("127.0.0.1", "mine")
    assert given.token == "mine" and not given.generated
    made = access_for("0.0.0.0")
    assert made.generated and made.token and len(made.token) >= 32
    assert re.fullmatch(r"[A-Za-z0-9_-]+", made.token)
    assert access_for("0.0.0.0").token != made.token
    assert access_for("0.0.0.0", "mine") == Access(token="mine")


# --- serve on 0.0.0.0, end to end ----------------------------------------------------------------

def lan_address() -> str | None:
    """This machine's non-loopback IPv4 address, if it has one (a UDP connect sends nothing)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(("10.255.255.255", 1))
            address = str(probe.getsockname()[0])
        except OSError:
            return None
    ip = ipaddress.ip_address(address)
    return None if ip.is_loopback or ip.is_unspecified else address


def _pump(stream: Any, lines: queue.Queue[str], seen: list[str]) -> None:
    for line in stream:
        seen.append(line)
        lines.put(line)


def test_serve_on_all_interfaces_keeps_the_designer_on_loopback(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "trackdesigner.cli", "serve", "--host", "0.0.0.0", "--port", "0",
         "--api-port", "0", "--data-dir", str(tmp_path)], stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True,
        env={**{k: v for k, v in os.environ.items() if k != "TRACKDESIGNER_TOKEN"},
             "PYTHONUNBUFFERED": "1"})
    assert proc.stdout is not None and proc.stderr is not None
    lines: queue.Queue[str] = queue.Queue()
    out: list[str] = []
    err: list[str] = []
    pumps = [threading.Thread(target=_pump, args=(proc.stdout, lines, out), daemon=True),
             threading.Thread(target=_pump, args=(proc.stderr, queue.Queue(), err), daemon=True)]
    for t in pumps:
        t.start()
    try:
        found: dict[str, re.Match[str]] = {}
        deadline = time.monotonic() + 90
        while len(found) < 2:
            assert time.monotonic() < deadline and proc.poll() is None, (out, err)
            try:
                line = lines.get(timeout=0.5)
            except queue.Empty:
                continue
            for key, pattern in (
                    ("designer", r"3D designer +http://(\S+):(\d+)/.*ssh -L"),
                    ("api", r"trackdesigner API +http://0\.0\.0\.0:(\d+)/\?token=(\S+)")):
                if m := re.search(pattern, line):
                    found[key] = m
        assert found["designer"].group(1) == "127.0.0.1"
        designer_port = int(found["designer"].group(2))
        api_port, token = int(found["api"].group(1)), found["api"].group(2)
        api = f"http://127.0.0.1:{api_port}"
        while True:
            try:
                health = httpx.get(f"{api}/health", timeout=2)
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline, "the API did not answer"
                time.sleep(0.2)
        assert health.status_code == 200
        refused = httpx.get(f"{api}/tracks", timeout=5)
        assert refused.status_code == 401 and "Bearer" in refused.headers["www-authenticate"]
        assert httpx.get(f"{api}/tracks", headers=bearer(token), timeout=5).status_code == 200
        assert httpx.get(f"{api}/live", headers=bearer(token), timeout=5).status_code == 200
        assert "<html" in httpx.get(f"http://127.0.0.1:{designer_port}/", timeout=5).text
        if address := lan_address():  # the designer is not on the public address, the API is
            with pytest.raises(ConnectionRefusedError), \
                    socket.create_connection((address, designer_port), timeout=5):
                pass
            assert httpx.get(f"http://{address}:{api_port}/health",
                             timeout=5).status_code == 200
        banner = len(out)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
        for t in pumps:
            t.join(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "".join(out) + "".join(err)
    assert text.count(token) == 1, text
    assert token not in "".join(out[banner:]) and token not in "".join(err)
    assert "Traceback" not in text and "stopped" in "".join(out[banner:])
    assert "Authorization: Bearer TOKEN" in text and "warning" not in text


# --- the command line --------------------------------------------------------------------------

@pytest.mark.parametrize("origin", ["example.com", "ftp://example.com", "http://example.com/",
                                    "http://example.com/app", "http://x:99999", "*",
                                    "http://user@example.com", "http://exa mple.com"])
def test_a_bad_cors_origin_is_a_usage_error(capsys: pytest.CaptureFixture[str],
                                            origin: str) -> None:
    err = usage_error(capsys, ["serve", "--headless", "--cors-origin", origin])
    assert "--cors-origin" in err and ("http(s)://host[:port]" in err or "port" in err)


def test_cors_origins_are_normalised() -> None:
    from trackdesigner.cli.options import cors_origin

    assert cors_origin("http://localhost:3000") == "http://localhost:3000"
    assert cors_origin("HTTPS://Lab.Example:443") == "https://lab.example"
    assert cors_origin("http://[::1]:8080") == "http://[::1]:8080"


def test_bad_tokens_and_combinations_are_usage_errors(capsys: pytest.CaptureFixture[str],
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    assert "--token" in usage_error(capsys, ["serve", "--headless", "--token", ""])
    err = usage_error(capsys, ["serve", "--headless", "--token", "has space"])
    assert "--token" in err and "has space" not in err  # never echoed
    err = usage_error(capsys, ["serve", "--headless", "--public-designer"])
    assert "--public-designer" in err and "--headless" in err
    monkeypatch.setenv("TRACKDESIGNER_TOKEN", "bad token")
    err = usage_error(capsys, ["serve", "--headless"])
    assert "TRACKDESIGNER_TOKEN" in err and "bad token" not in err
