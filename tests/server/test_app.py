"""The app shell: health, the index page, OpenAPI, the body limit, and `serve --headless`."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
from fastapi.testclient import TestClient


def test_health_and_index(client: TestClient) -> None:
    r = client.get("/health")
    assert r.status_code == 200 and r.json()["status"] == "ok"
    page = client.get("/")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    assert 'href="/docs"' in page.text and "headless" in page.text
    assert "api(\"/tracks\")" in page.text and "Authorization" in page.text


def test_openapi_lists_the_routes(client: TestClient) -> None:
    paths = client.get("/openapi.json").json()["paths"]
    for route in ("/health", "/tracks", "/tracks/{id}", "/tracks/import",
                  "/tracks/{id}/trajectory", "/tracks/{id}/simulations", "/simulations/{id}",
                  "/simulations/{id}/log.csv", "/live"):
        assert route in paths, route


def test_bodies_over_the_limit_get_413(client: TestClient) -> None:
    big = b'{"name": "' + b"x" * (2 * 1024 * 1024 + 10) + b'"}'
    r = client.post("/tracks", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "limit" in r.json()["detail"][0]["msg"]


def test_unknown_routes_are_404(client: TestClient) -> None:
    assert client.get("/nope").status_code == 404


def test_serve_headless_prints_the_bound_port_and_stops_on_ctrl_c(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "trackdesigner.cli", "serve", "--headless", "--api-port", "0",
         "--data-dir", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        match = re.search(r"http://127\.0\.0\.1:(\d+)/", line)
        assert match, line
        port = int(match.group(1))
        assert port != 0
        deadline = time.monotonic() + 30
        while True:
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/health", timeout=2)
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline, "server did not answer"
                time.sleep(0.2)
        assert r.status_code == 200
        live = httpx.get(f"http://127.0.0.1:{port}/live", timeout=5).json()
        assert live["running"] is True
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=20) == 0
        err = proc.stderr.read() if proc.stderr else ""
        assert "Traceback" not in err, err
    finally:
        if proc.poll() is None:
            proc.kill()


def test_serve_runs_the_designer_and_the_api_in_one_process(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "trackdesigner.cli", "serve", "--port", "0", "--api-port", "0",
         "--data-dir", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        ports: dict[str, int] = {}
        deadline = time.monotonic() + 60
        while len(ports) < 2:
            assert time.monotonic() < deadline, ports
            line = proc.stdout.readline() if proc.stdout else ""
            for key, pattern in (("designer", r"3D designer +http://127\.0\.0\.1:(\d+)/"),
                                 ("api", r"trackdesigner API +http://127\.0\.0\.1:(\d+)/")):
                if m := re.search(pattern, line):
                    ports[key] = int(m.group(1))
        api = f"http://127.0.0.1:{ports['api']}"
        while True:
            try:
                live = httpx.get(f"{api}/live", timeout=2).json()
                break
            except httpx.TransportError:
                assert time.monotonic() < deadline, "the API did not answer"
                time.sleep(0.2)
        assert live["running"] is True and live["track_name"] == "Lakeside 15"
        # The designer's page is served, linked from the API's index, and owns the flight.
        assert "<html" in httpx.get(f"http://127.0.0.1:{ports['designer']}/", timeout=5).text
        assert f"127.0.0.1:{ports['designer']}" in httpx.get(f"{api}/", timeout=5).text
        assert httpx.put(f"{api}/live", json={"track_id": None}, timeout=30).status_code == 200
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
