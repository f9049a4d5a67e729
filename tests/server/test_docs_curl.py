"""Every ``curl`` command in README.md and docs/*.md works as written (issue 23): each is parsed
with shlex, its method, path, headers and body sent to the app through TestClient, and it must
answer 2xx. Placeholders: ``$TOKEN`` is the server's token (the app then has one), a path
segment ``ID`` is a track stored beforehand (the built-in track), the host is dropped."""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import pytest
from fastapi.testclient import TestClient

from trackdesigner.io.builtin import default_track
from trackdesigner.io.formats.track_json import track_to_dict
from trackdesigner.server.api.app import create_app
from trackdesigner.server.api.settings import Settings

ROOT = Path(__file__).resolve().parents[2]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
TOKEN = "doc-token-placeholder"


def curl_commands(text: str) -> list[str]:
    """The curl command lines of a Markdown text (a trailing backslash continues a line)."""
    out: list[str] = []
    lines = iter(text.splitlines())
    for line in lines:
        stripped = line.strip().removeprefix("$ ")
        if not re.match(r"curl\s", stripped):
            continue
        while stripped.endswith("\\"):
            stripped = stripped[:-1] + " " + next(lines, "").strip()
        out.append(stripped)
    return out


@dataclass
class Curl:
    """What curl would send: method, URL, headers and body."""

    method: str
    url: str
    headers: dict[str, str] = field(default_factory=dict)
    body: str | None = None


def parse_curl(command: str) -> Curl:
    """The request of a curl command (the options the docs use; anything else fails)."""
    args = shlex.split(command)
    assert args[0] == "curl"
    method, url, headers, body = None, None, {}, None
    it = iter(args[1:])
    for arg in it:
        if arg in ("-X", "--request"):
            method = next(it)
        elif arg in ("-H", "--header"):
            name, _, value = next(it).partition(":")
            headers[name.strip().lower()] = value.strip()
        elif arg in ("-d", "--data", "--data-raw", "--data-binary"):
            body = next(it)
        elif arg == "--json":
            body = next(it)
            headers.setdefault("content-type", "application/json")
            headers.setdefault("accept", "application/json")
        elif arg in ("-s", "--silent", "-S", "--show-error", "-f", "--fail", "-i"):
            pass
        elif arg.startswith("-"):
            pytest.fail(f"{command!r}: the test does not know curl's {arg}")
        else:
            assert url is None, f"{command!r}: two URLs"
            url = arg
    assert url is not None, f"{command!r}: no URL"
    if body is not None:
        headers.setdefault("content-type", "application/x-www-form-urlencoded")  # curl's -d
    return Curl(method or ("POST" if body is not None else "GET"), url, headers, body)


def path_of(url: str) -> str:
    """The path and query of a curl URL (which may lack its scheme)."""
    parts = urlsplit(url if "://" in url else "http://" + url)
    return parts.path + (f"?{parts.query}" if parts.query else "")


COMMANDS = [(doc.relative_to(ROOT).as_posix(), c)
            for doc in DOCS for c in curl_commands(doc.read_text())]


def test_the_docs_have_curl_commands_to_check() -> None:
    """The extraction finds the documented commands (else the test below checks nothing)."""
    docs = {d for d, _ in COMMANDS}
    assert {"README.md", "docs/race.md"} <= docs, COMMANDS
    assert any(parse_curl(c).body is not None for _, c in COMMANDS)


def test_curl_with_form_encoding_would_be_refused_naming_the_content_type(
        tmp_path: Path) -> None:
    """The check is real: the race.md command without its header gets the 422 it got before."""
    command = next(c for d, c in COMMANDS if d == "docs/race.md")
    bare = parse_curl(re.sub(r'-H "Content-Type: application/json"', "", command))
    assert bare.headers["content-type"] == "application/x-www-form-urlencoded"
    with TestClient(create_app(Settings(data_dir=tmp_path, live=False))) as client:
        ident = client.post("/tracks", json=track_to_dict(default_track())).json()["id"]
        r = client.request(bare.method, path_of(bare.url).replace("/ID/", f"/{ident}/"),
                           content=bare.body, headers=bare.headers)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == "Content-Type", r.text


@pytest.mark.parametrize(("doc", "command"), COMMANDS, ids=[f"{d}:{c[:60]}" for d, c in COMMANDS])
def test_a_documented_curl_command_answers_2xx(tmp_path: Path, doc: str, command: str) -> None:
    uses_token = "$TOKEN" in command
    request = parse_curl(command.replace("$TOKEN", TOKEN))
    settings = Settings(data_dir=tmp_path, live=False, token=TOKEN if uses_token else None)
    with TestClient(create_app(settings)) as client:
        auth = {"authorization": f"Bearer {TOKEN}"} if uses_token else {}
        r = client.post("/tracks", json=track_to_dict(default_track()), headers=auth)
        assert r.status_code == 201, r.text
        path = re.sub(r"/ID(?=/|$|\?)", "/" + r.json()["id"], path_of(request.url))
        r = client.request(request.method, path, headers=request.headers,
                           content=None if request.body is None else request.body.encode())
    assert 200 <= r.status_code < 300, f"{doc}: {command}\n{r.status_code} {r.text[:500]}"
