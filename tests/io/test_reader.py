"""The one track reader: each format through each entry point (a file path, the REST import, the
designer's upload) gives the same track for the same bytes; suffix case, a BOM, the size limits,
bad UTF-8, the gate library's rules and where errors point are the same everywhere."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.exceptions import RequestValidationError
from fastapi.testclient import TestClient

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.track.model import Track
from trackdesigner.io.files import MAX_FILE_BYTES, load_track
from trackdesigner.io.formats import finite_json
from trackdesigner.io.formats.track_json import track_to_dict
from trackdesigner.io.reader import (
    DEFAULT_GATE_LIBRARY,
    MAX_UPLOAD_BYTES,
    TRACK_SUFFIXES,
    TrackFileError,
    decode_text,
    flightgoggles_half,
    read_track_text,
    track_format,
)
from trackdesigner.server.api import convert
from trackdesigner.server.api.app import create_app
from trackdesigner.server.api.settings import Settings
from trackdesigner.server.designer.transfers import (
    FlightGogglesPair,
    GateLibrary,
    NeedsGateLibrary,
    import_upload,
)

DATA = Path(__file__).resolve().parents[1] / "data"
CHALLENGE, LIBRARY = "challenge_hard.yaml", DEFAULT_GATE_LIBRARY
BOM = b"\xef\xbb\xbf"


def data(name: str) -> bytes:
    return (DATA / name).read_bytes()


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    with TestClient(create_app(Settings(data_dir=tmp_path / "store", live=False))) as c:
        yield c


# --- the three entry points, on the same bytes -------------------------------------------------

def via_file(tmp_path: Path, name: str, content: bytes, library: bytes | None) -> Track:
    folder = tmp_path / "files"
    folder.mkdir(exist_ok=True)
    (folder / name).write_bytes(content)
    if library is not None:
        (folder / LIBRARY).write_bytes(library)
    return load_track(folder / name)


def via_rest(client: TestClient, name: str, content: bytes, library: bytes | None) -> Any:
    files = {"file": (name, content)}
    if library is not None:
        files["gates"] = (LIBRARY, library)
    return client.post("/tracks/import", files=files)


def via_designer(name: str, content: bytes, library: bytes | None) -> Track:
    pair = FlightGogglesPair()
    if library is not None:
        assert isinstance(pair.feed(LIBRARY, library), GateLibrary)
    track = pair.feed(name, content)
    assert isinstance(track, Track)
    return track


def same_everywhere(tmp_path: Path, client: TestClient, name: str, content: bytes,
                    library: bytes | None = None) -> Track:
    """The track of ``content`` named ``name``: the same by the reader, a file, REST and the
    designer."""
    track = read_track_text(content, name, gate_library_text=library)
    assert via_file(tmp_path, name, content, library) == track
    assert via_designer(name, content, library) == track
    r = via_rest(client, name, content, library)
    assert r.status_code == 201, r.text
    assert {k: v for k, v in r.json().items() if k != "id"} == track_to_dict(track)
    return track


FORMATS = [("five-gate-loop.json", None), ("level2.toml", None), (CHALLENGE, LIBRARY)]


@pytest.mark.parametrize(("name", "library"), FORMATS, ids=[f[0] for f in FORMATS])
def test_each_format_gives_the_same_track_through_each_entry_point(
        tmp_path: Path, client: TestClient, name: str, library: str | None) -> None:
    track = same_everywhere(tmp_path, client, name, data(name),
                            data(library) if library else None)
    assert track == load_track(DATA / name)


@pytest.mark.parametrize(("name", "library"), [("Loop.JSON", None), ("LEVEL2.Toml", None),
                                                ("Challenge.YML", LIBRARY)])
def test_suffixes_in_any_case(tmp_path: Path, client: TestClient, name: str,
                              library: str | None) -> None:
    source = {".json": "five-gate-loop.json", ".toml": "level2.toml", ".yml": CHALLENGE}
    content = data(source[Path(name).suffix.lower()])
    track = same_everywhere(tmp_path, client, name, content, data(library) if library else None)
    if name.endswith(".Toml"):
        assert track.name == "LEVEL2"  # the stem, as written


@pytest.mark.parametrize(("name", "library"), FORMATS, ids=[f[0] for f in FORMATS])
def test_a_bom_is_dropped_everywhere(tmp_path: Path, client: TestClient, name: str,
                                     library: str | None) -> None:
    lib = BOM + data(library) if library else None
    assert same_everywhere(tmp_path, client, name, BOM + data(name), lib) == \
        load_track(DATA / name)
    assert decode_text(BOM + b"x", "f") == decode_text("\ufeffx", "f") == "x"


def test_the_one_suffix_list() -> None:
    assert TRACK_SUFFIXES == (".json", ".yaml", ".yml", ".toml")
    assert [track_format(f"t{s.upper()}") for s in TRACK_SUFFIXES] == \
        ["track@1", "flightgoggles", "flightgoggles", "lsy"]


# --- bad files, named the same way everywhere --------------------------------------------------

def test_unsupported_suffix_everywhere(tmp_path: Path, client: TestClient) -> None:
    words = "unsupported file name suffix '.txt': accepted are .json, .yaml, .yml, .toml"
    with pytest.raises(TrackFileError, match=words) as info:
        read_track_text(b"{}", "dir/t.txt")
    assert (info.value.path, info.value.kind) == ("t.txt", "suffix")
    with pytest.raises(InvalidTrackError, match=words):
        via_file(tmp_path, "t.txt", b"{}", None)
    with pytest.raises(InvalidTrackError, match=words):
        import_upload("t.txt", b"{}")
    r = via_rest(client, "t.txt", b"{}", None)
    assert r.status_code == 422
    assert r.json()["detail"] == [{"loc": "file", "msg": words, "type": "value_error"}]


def test_bad_utf8_names_the_file_everywhere(tmp_path: Path, client: TestClient) -> None:
    bad = b'{"name": "caf\xe9"}'
    with pytest.raises(TrackFileError, match=r"^bad\.json: not UTF-8 text \(byte 13\)$"):
        read_track_text(bad, "bad.json")
    with pytest.raises(InvalidTrackError, match=r"bad\.json: not UTF-8 text \(byte 13\)"):
        via_file(tmp_path, "bad.json", bad, None)
    with pytest.raises(InvalidTrackError, match=r"^bad\.json: not UTF-8 text \(byte 13\)$"):
        import_upload("bad.json", bad)
    r = via_rest(client, "bad.json", bad, None)
    assert r.json()["detail"] == [{"loc": "file", "msg": "not UTF-8 text (byte 13)",
                                   "type": "value_error"}]
    r = via_rest(client, CHALLENGE, data(CHALLENGE), b"\xff")
    assert r.json()["detail"][0]["loc"] == "gates"


def test_too_large_everywhere(tmp_path: Path, client: TestClient) -> None:
    with pytest.raises(TrackFileError, match=r"t\.json: file is over the limit of 10 bytes"
                       ) as info:
        read_track_text(b" " * 11, "t.json", max_bytes=10)
    assert info.value.kind == "too_large"
    big = tmp_path / "big.json"
    with big.open("wb") as fh:
        fh.truncate(MAX_FILE_BYTES + 1)
    with pytest.raises(InvalidTrackError, match=rf"file is {MAX_FILE_BYTES + 1} bytes, over the "
                                                rf"limit of {MAX_FILE_BYTES} bytes"):
        load_track(big)
    upload = b" " * (MAX_UPLOAD_BYTES + 1)
    with pytest.raises(InvalidTrackError, match=rf"over the limit of {MAX_UPLOAD_BYTES} bytes"):
        import_upload("big.json", upload)
    with pytest.raises(RequestValidationError) as rest:  # the REST route's reading
        convert.upload_text("file", upload)
    assert rest.value.errors() == [{"loc": ("body", "file"), "type": "too_large",
                                    "msg": f"file is over the limit of {MAX_UPLOAD_BYTES} bytes"}]
    # (a whole request that large is refused before the route: the app's body limit)
    assert via_rest(client, "big.json", upload, None).status_code in (413, 422)


def test_a_challenge_without_its_library_names_the_library(tmp_path: Path,
                                                           client: TestClient) -> None:
    with pytest.raises(TrackFileError, match=r"needs its gate library \(e\.g\. "
                                             r"nominal_gate_locations\.yaml\)") as info:
        read_track_text(data(CHALLENGE), CHALLENGE)
    assert (info.value.path, info.value.kind) == (LIBRARY, "missing")
    with pytest.raises(InvalidTrackError, match=r"files/nominal_gate_locations\.yaml: no such "
                                                r"file"):
        via_file(tmp_path, CHALLENGE, data(CHALLENGE), None)
    with pytest.raises(NeedsGateLibrary, match=r"nominal_gate_locations\.yaml"):
        import_upload(CHALLENGE, data(CHALLENGE))
    [detail] = via_rest(client, CHALLENGE, data(CHALLENGE), None).json()["detail"]
    assert detail["loc"] == "gates" and detail["type"] == "missing"
    assert LIBRARY in detail["msg"] and "as the field 'gates'" in detail["msg"]


def test_a_gate_library_for_another_format_is_refused(tmp_path: Path,
                                                      client: TestClient) -> None:
    with pytest.raises(TrackFileError, match=r"only for a FlightGoggles") as info:
        read_track_text(data("level2.toml"), "level2.toml", gate_library_text=data(LIBRARY))
    assert (info.value.path, info.value.kind) == (LIBRARY, "needless")
    (tmp_path / "level2.toml").write_bytes(data("level2.toml"))
    with pytest.raises(InvalidTrackError, match=r"only for a FlightGoggles"):
        load_track(tmp_path / "level2.toml", gate_library=DATA / LIBRARY)
    r = via_rest(client, "level2.toml", data("level2.toml"), data(LIBRARY))
    assert r.json()["detail"][0]["loc"] == "gates"
    # The designer remembers a library for later challenges: other files ignore it.
    assert import_upload("level2.toml", data("level2.toml"), data(LIBRARY)) == \
        load_track(DATA / "level2.toml")


def test_whole_document_errors_name_the_file_inner_ones_keep_their_path(
        tmp_path: Path, client: TestClient) -> None:
    with pytest.raises(InvalidTrackError, match=r"^t\.json: not valid JSON") as info:
        read_track_text(b'{"name": ', "t.json")
    assert info.value.path == "t.json"
    with pytest.raises(InvalidTrackError) as info:
        via_file(tmp_path, "t.json", b'{"name": ', None)
    assert info.value.path == str(tmp_path / "files" / "t.json")
    assert via_rest(client, "t.json", b'{"name": ', None).json()["detail"][0]["loc"] == "file"
    with pytest.raises(InvalidTrackError, match=r"^lib\.yaml: YAML syntax error"):
        read_track_text(data(CHALLENGE), CHALLENGE, gate_library_text=b"a: [",
                        gate_library_label="lib.yaml")
    bad = b'{"name": "x", "gates": [{"position": [1, 2, "a"]}]}'
    with pytest.raises(InvalidTrackError) as info:
        read_track_text(bad, "t.json")
    assert info.value.path == "gates[0].position[2]"
    assert info.value.__notes__ == ["while reading the track file t.json"]


def test_long_upload_names_keep_their_suffix_and_stem() -> None:
    name = "x" * 150 + ".toml"
    track = import_upload(name, data("level2.toml"))
    assert isinstance(track, Track) and track.name == "x" * 150
    with pytest.raises(InvalidTrackError) as info:
        import_upload("y" * 150 + ".toml", b"[env.track\n")
    assert info.value.path == "y" * 100  # labels are shortened, the name is not


# --- FlightGoggles, one file at a time ---------------------------------------------------------

@pytest.mark.parametrize("order", [(LIBRARY, CHALLENGE), (CHALLENGE, LIBRARY)])
def test_the_designer_takes_the_gate_library_in_either_order(order: tuple[str, str]) -> None:
    pair = FlightGogglesPair()
    pair.feed(order[0], data(order[0]))
    assert pair.feed(order[1], data(order[1])) == load_track(DATA / CHALLENGE) == \
        read_track_text(data(CHALLENGE), CHALLENGE, gate_library_text=data(LIBRARY))


def test_flightgoggles_half() -> None:
    assert flightgoggles_half(data(LIBRARY), LIBRARY)[0] == "gate library"
    role, text = flightgoggles_half(BOM + data(CHALLENGE), CHALLENGE)
    assert role == "challenge" and text == data(CHALLENGE).decode()
    for content, words in [(b"", "the file is empty"), (b"- 1\n", "must be a YAML mapping"),
                           (b"rate: 1\n", "neither a FlightGoggles challenge"),
                           (b"a: [", "YAML syntax error")]:
        with pytest.raises(InvalidTrackError, match=rf"^c\.yaml: {words}"):
            flightgoggles_half(content, "c.yaml")
    with pytest.raises(TrackFileError, match="not a FlightGoggles file"):
        flightgoggles_half(b"{}", "c.json")


# --- NaN -> None -------------------------------------------------------------------------------

@pytest.mark.parametrize(("value", "expected"), [
    (math.nan, None), (math.inf, None), (-math.inf, None), (1.5, 1.5), (3, 3), ("nan", "nan"),
    ({"a": [1.0, math.nan, (math.inf, 2.0)], "b": {"c": -math.inf}},
     {"a": [1.0, None, [None, 2.0]], "b": {"c": None}}),
])
def test_finite_json(value: Any, expected: Any) -> None:
    assert finite_json(value) == expected


def test_finite_json_leaves_other_values_alone() -> None:
    marker: Callable[[], None] = lambda: None  # noqa: E731
    assert finite_json(marker) is marker and finite_json(None) is None
    assert finite_json(True) is True


# --- the content, not only the suffix (issue 23) -------------------------------------------

@pytest.mark.parametrize("name", ["loop.yaml", "loop.YML", "loop.toml"])
def test_a_json_track_under_another_suffix_is_read_as_json_everywhere(
        tmp_path: Path, client: TestClient, name: str) -> None:
    """JSON is YAML too, but not a FlightGoggles challenge: no gate library is looked for."""
    track = same_everywhere(tmp_path, client, name, data("five-gate-loop.json"))
    assert track == read_track_text(data("five-gate-loop.json"), "five-gate-loop.json")
    with pytest.raises(TrackFileError, match=r"only for a FlightGoggles .yaml challenge, and "
                                             r"loop.yaml holds a trackdesigner track \(JSON\)"):
        read_track_text(data("five-gate-loop.json"), "loop.yaml", gate_library_text=b"x: 1")


@pytest.mark.parametrize(("source", "name", "words"), [
    ("level2.toml", "level2.json", "holds an lsy_drone_racing level (TOML), not a trackdesigner "
                                   "track (JSON) as its suffix says; rename it to .toml"),
    (CHALLENGE, "hard.json", "holds a FlightGoggles challenge (YAML), not a trackdesigner track "
                             "(JSON) as its suffix says; rename it to .yaml"),
])
def test_another_format_under_the_json_suffix_is_named_with_the_rename(
        tmp_path: Path, client: TestClient, source: str, name: str, words: str) -> None:
    with pytest.raises(TrackFileError) as info:
        read_track_text(data(source), name)
    assert (info.value.path, info.value.reason, info.value.kind) == (name, words, "suffix")
    with pytest.raises(InvalidTrackError, match=re.escape(words)):
        via_file(tmp_path, name, data(source), None)
    [detail] = via_rest(client, name, data(source), None).json()["detail"]
    assert detail["loc"] == "file" and words in detail["msg"]


def test_a_missing_default_gate_library_says_why_it_is_looked_for(tmp_path: Path) -> None:
    (tmp_path / "c.yaml").write_bytes(b"gates: [")
    with pytest.raises(InvalidTrackError) as info:
        load_track(tmp_path / "c.yaml")
    assert info.value.path == str(tmp_path / LIBRARY)
    assert info.value.reason == (
        f"no such file: {tmp_path / 'c.yaml'} is read as a FlightGoggles challenge (by its "
        f"suffix), which needs its gate library, by default {LIBRARY} beside it; give another "
        f"with --gate-library FILE")


def test_an_lsy_gate_above_its_safety_limits_names_the_files_keys() -> None:
    text = data("level2.toml").decode() + ("\n[env.track.safety_limits]\n"
                                           "pos_limit_low = [-3.0, -3.0, -0.1]\n"
                                           "pos_limit_high = [3.0, 3.0, 1.0]\n")
    with pytest.raises(InvalidTrackError) as info:
        read_track_text(text, "level2.toml")
    assert info.value.path == "env.track.gates[1].pos[2]"
    assert ("above the arena's ceiling (env.track.safety_limits.pos_limit_high[2] = 1.00 m)"
            in info.value.reason)
    assert info.value.__notes__ == ["while reading the track file level2.toml"]
