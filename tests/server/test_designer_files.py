"""The designer's "Files" panel on a real viser server (port 0) with a fake browser client:
every import kind from the samples in tests/data (FlightGoggles in both orders), every bad
upload named, downloads byte-identical to what the CLI writes, and the server store roundtrip."""

from __future__ import annotations

import re
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import viser
from viser import GuiEvent, UploadedFile

from trackdesigner.core.errors import InvalidTrackError, PlanningError, TrackDesignerError
from trackdesigner.core.planning.minsnap import PlannerOptions
from trackdesigner.core.planning.pipeline import TimingSpec, plan_trajectory
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.core.track.model import Track
from trackdesigner.io.files import save_track, save_trajectory
from trackdesigner.io.formats.crazyflie_csv import trajectory_to_crazyflie_csv
from trackdesigner.io.formats.flightgoggles import track_from_flightgoggles
from trackdesigner.io.formats.lsy import track_from_lsy_toml
from trackdesigner.io.formats.track_json import track_from_json_text, track_to_json_text
from trackdesigner.io.formats.trajectory_json import trajectory_to_json_text
from trackdesigner.io.reader import MAX_UPLOAD_BYTES
from trackdesigner.server.api.store import TrackStore
from trackdesigner.server.designer.files import NO_STORE_HINT, FilesPanel
from trackdesigner.server.designer.transfers import (
    FlightGogglesPair,
    GateLibrary,
    NeedsGateLibrary,
    PendingChallenge,
    download_name,
    exports,
    import_upload,
)

DATA = Path(__file__).resolve().parents[1] / "data"


def sample(name: str) -> bytes:
    """A sample's bytes, from tests/data (see its SOURCES.md; a missing file fails)."""
    return (DATA / name).read_bytes()


CHALLENGE, LIBRARY = "challenge_hard.yaml", "nominal_gate_locations.yaml"


def fg_reference() -> Track:
    return track_from_flightgoggles(sample(CHALLENGE).decode(), sample(LIBRARY).decode())


# --- fakes ---------------------------------------------------------------------------------

class FakeClient:
    """Duck-types the two ClientHandle methods the panel uses; records the calls."""

    def __init__(self, client_id: int = 7) -> None:
        self.client_id = client_id
        self.downloads: list[tuple[str, bytes, dict[str, Any]]] = []
        self.notifications: list[tuple[str, str, dict[str, Any]]] = []

    def send_file_download(self, filename: str, content: bytes, **kw: Any) -> None:
        self.downloads.append((filename, content, kw))

    def add_notification(self, title: str, body: str, **kw: Any) -> None:
        self.notifications.append((title, body, kw))


@dataclass
class Design:
    """The designer's side of the panel: the design, a store, the notifications."""

    track: Track
    trajectory: Trajectory
    store: TrackStore | None = None
    fail_with: Exception | None = None  # raised by open_track
    opened: list[tuple[Track, str | None]] = field(default_factory=list)
    notes: list[tuple[Any, str, str, bool]] = field(default_factory=list)

    def current(self) -> tuple[Track, Trajectory]:
        return self.track, self.trajectory

    def open_track(self, track: Track, ident: str | None) -> None:
        if self.fail_with is not None:
            raise self.fail_with
        self.opened.append((track, ident))
        self.track = track

    def notify(self, client: Any, title: str, message: str, is_error: bool) -> None:
        self.notes.append((client, title, message, is_error))
        if client is not None:
            client.add_notification(title, message, auto_close_seconds=6.0,
                                    color="red" if is_error else None)

    @property
    def errors(self) -> list[tuple[str, str]]:
        return [(t, m) for _, t, m, e in self.notes if e]

    def panel(self, server: viser.ViserServer) -> FilesPanel:
        return FilesPanel(server.gui, current=self.current, open_track=self.open_track,
                          store=lambda: self.store, notify=self.notify, order=5.0)


@pytest.fixture
def server() -> Iterator[viser.ViserServer]:
    srv = viser.ViserServer(port=0, verbose=False)
    try:
        yield srv
    finally:
        srv.stop()


@pytest.fixture(scope="module")
def loop() -> tuple[Track, Trajectory]:
    track = track_from_json_text(sample("five-gate-loop.json").decode())
    return track, plan_trajectory(track, timing=TimingSpec(8.0)).trajectory


@pytest.fixture
def design(loop: tuple[Track, Trajectory], tmp_path: Path) -> Design:
    return Design(*loop, store=TrackStore(tmp_path / "tracks"))


@pytest.fixture
def client() -> FakeClient:
    return FakeClient()


# --- import_upload -------------------------------------------------------------------------

def test_import_json_toml() -> None:
    assert import_upload("five-gate-loop.json", sample("five-gate-loop.json"), None) == \
        track_from_json_text(sample("five-gate-loop.json").decode())
    lsy = import_upload("C:\\levels\\level2.toml", sample("level2.toml"), None)
    assert lsy == track_from_lsy_toml(sample("level2.toml").decode(), name="level2")


def test_import_flightgoggles_library_then_challenge() -> None:
    lib = import_upload(LIBRARY, sample(LIBRARY), None)
    assert lib == GateLibrary(LIBRARY, sample(LIBRARY).decode())
    assert import_upload(CHALLENGE, sample(CHALLENGE), lib) == fg_reference()
    assert import_upload(CHALLENGE, sample(CHALLENGE), sample(LIBRARY)) == fg_reference()


def test_challenge_without_library_says_open_the_library_too() -> None:
    with pytest.raises(NeedsGateLibrary, match=r"needs its gate library \(e\.g\. "
                                                r"nominal_gate_locations\.yaml\): open the gate "
                                                r"library too") as e:
        import_upload(CHALLENGE, sample(CHALLENGE), None)
    assert isinstance(e.value, TrackDesignerError)
    assert e.value.challenge == PendingChallenge(CHALLENGE, sample(CHALLENGE).decode())


@pytest.mark.parametrize("order", [(LIBRARY, CHALLENGE), (CHALLENGE, LIBRARY)])
def test_flightgoggles_pair_either_order(order: tuple[str, str]) -> None:
    pair = FlightGogglesPair()
    first = pair.feed(order[0], sample(order[0]))
    assert isinstance(first, GateLibrary if order[0] == LIBRARY else PendingChallenge)
    assert pair.feed(order[1], sample(order[1])) == fg_reference()
    assert pair.pending is None and pair.library is not None
    # The library stays remembered: another challenge needs no second library upload.
    assert pair.feed("again.yml", sample(CHALLENGE)) == fg_reference()


def test_pending_challenge_survives_a_wrong_library_and_another_file_drops_it() -> None:
    pair = FlightGogglesPair()
    pair.feed(CHALLENGE, sample(CHALLENGE))
    wrong = b"Gate99:\n  nominal_location: [[0, 0, 0], [0, 1, 0], [0, 1, 1], [0, 0, 1]]\n"
    with pytest.raises(InvalidTrackError, match=r"gate_names\[0\].*'Gate2' is not in the gate "
                                                r"library.*still waits"):
        pair.feed("wrong.yaml", wrong)
    assert pair.pending is not None
    assert pair.feed(LIBRARY, sample(LIBRARY)) == fg_reference()
    pair.clear()
    pair.feed(CHALLENGE, sample(CHALLENGE))
    pair.feed("five-gate-loop.json", sample("five-gate-loop.json"))
    assert pair.pending is None


BAD_TRACK = b'{"name": "x", "gates": [{"position": [1, 2, "a"]}]}'
BAD_UPLOADS = [
    ("latin1.json", "caf\xe9".encode("latin-1"), r"latin1\.json: not UTF-8 text \(byte 3\)"),
    ("broken.json", b'{"name": ', r"broken\.json: not valid JSON: .*line 1"),
    ("dup.json", b'{"name": "a", "name": "b"}', r"name: duplicate key"),
    ("fields.json", BAD_TRACK, r"gates\[0\]\.position\[2\]: must be a number"),
    ("nogates.json", b'{"name": "x", "gates": []}', r"gates: "),
    ("broken.toml", b"[env.track\n", r"broken\.toml: TOML syntax error"),
    ("other.toml", b"a = 1\n", r"env\.track\.gates: missing"),
    ("broken.yaml", b"gate_names: [Gate1\n", r"broken\.yaml: YAML syntax error.*line"),
    ("list.yml", b"- 1\n- 2\n", r"list\.yml: must be a YAML mapping"),
    ("empty.yaml", b"", r"empty\.yaml: the file is empty"),
    ("config.yaml", b"rate: 100\n", r"config\.yaml: neither a FlightGoggles challenge .*nor a "
                                    r"gate library"),
    ("notes.txt", b"{}", r"notes\.txt: unsupported file name suffix '\.txt': accepted are "
                         r"\.json, \.yaml, \.yml, \.toml"),
    ("noext", b"{}", r"unsupported file name suffix '\(none\)'"),
    ("big.json", b" " * (MAX_UPLOAD_BYTES + 1), rf"big\.json: file is over the limit of "
                                                rf"{MAX_UPLOAD_BYTES} bytes"),
]


@pytest.mark.parametrize(("filename", "content", "message"), BAD_UPLOADS,
                         ids=[b[0] for b in BAD_UPLOADS])
def test_bad_upload_names_the_problem(filename: str, content: bytes, message: str) -> None:
    with pytest.raises(InvalidTrackError, match=message) as e:
        import_upload(filename, content, None)
    assert isinstance(e.value, TrackDesignerError) and isinstance(e.value, ValueError)
    assert not isinstance(e.value, NeedsGateLibrary)


def test_bad_challenge_and_library_name_their_file() -> None:
    lib = GateLibrary("lib.yaml", "Gate2: [")
    with pytest.raises(InvalidTrackError, match=r"lib\.yaml: YAML syntax error"):
        import_upload(CHALLENGE, sample(CHALLENGE), lib)
    with pytest.raises(InvalidTrackError, match=r"nominal_gate_locations\.yaml: not UTF-8"):
        import_upload(CHALLENGE, sample(CHALLENGE), b"\xff")
    bad_pose = sample(CHALLENGE).replace(b"init_pose: [0.3,", b"init_pose: [0.3, 1,")
    with pytest.raises(InvalidTrackError, match=r"flightgoggles_uav_dynamics\.init_pose"):
        import_upload(CHALLENGE, bad_pose, sample(LIBRARY))


# --- downloads -----------------------------------------------------------------------------

@pytest.mark.parametrize(("name", "suffix", "expected"), [
    ("Challenge Hard", ".json", "Challenge_Hard.json"),
    ("Lakeside 15", ".trajectory.json", "Lakeside_15.trajectory.json"),
    ("Zürich-Ring_2", ".csv", "Zurich-Ring_2.csv"),
    ("../../etc/passwd", ".json", "etc_passwd.json"),
    ("赛道", ".json", "track.json"),
    ("", ".json", "track.json"),
    ("  --x--  ", ".json", "x.json"),
    ("CON", ".json", "CON_.json"),
    ("a" * 300, ".csv", "a" * 100 + ".csv"),
])
def test_download_name(name: str, suffix: str, expected: str) -> None:
    assert download_name(name, suffix) == expected


def test_download_name_refuses_a_bad_suffix() -> None:
    with pytest.raises(ValueError, match="suffix"):
        download_name("x", "/../json")


def test_exports_equal_what_the_cli_writes(loop: tuple[Track, Trajectory],
                                           tmp_path: Path) -> None:
    track, traj = loop
    save_track(tmp_path / "t.json", track)  # `trackdesigner convert`
    save_trajectory(tmp_path / "traj.json", traj)  # `trackdesigner solve --out`
    save_trajectory(tmp_path / "t.csv", traj)
    assert exports(track, traj) == {
        "five-gate-loop.json": (tmp_path / "t.json").read_bytes(),
        "five-gate-loop.trajectory.json": (tmp_path / "traj.json").read_bytes(),
        "five-gate-loop.csv": (tmp_path / "t.csv").read_bytes()}


def test_panel_downloads_are_byte_identical(server: viser.ViserServer, design: Design,
                                            client: FakeClient) -> None:
    panel = design.panel(server)
    panel.download_track(client)
    panel.export_trajectory_json(client)
    panel.export_crazyflie_csv(client)
    assert [(n, c) for n, c, _ in client.downloads] == [
        ("five-gate-loop.json", track_to_json_text(design.track).encode()),
        ("five-gate-loop.trajectory.json", trajectory_to_json_text(design.trajectory).encode()),
        ("five-gate-loop.csv", trajectory_to_crazyflie_csv(design.trajectory).encode())]
    assert design.errors == []


def test_csv_of_degree_9_is_refused_with_a_notification(server: viser.ViserServer,
                                                        design: Design,
                                                        client: FakeClient) -> None:
    design.trajectory = plan_trajectory(design.track, PlannerOptions(degree=9),
                                        TimingSpec(8.0)).trajectory
    panel = design.panel(server)
    panel.export_crazyflie_csv(client)
    assert client.downloads == []
    assert design.errors and "degree at most 7" in design.errors[0][1]
    assert client.notifications[0][2]["color"] == "red"
    panel.export_trajectory_json(client)  # JSON holds any degree
    assert client.downloads[0][0] == "five-gate-loop.trajectory.json"


# --- opening files through the panel -------------------------------------------------------

@pytest.mark.parametrize("name", ["five-gate-loop.json", "level2.toml"])
def test_panel_opens_a_file(server: viser.ViserServer, design: Design, client: FakeClient,
                            name: str) -> None:
    panel = design.panel(server)
    track = panel.upload(client, name, sample(name))
    assert isinstance(track, Track)
    assert design.opened == [(track, None)]
    assert design.errors == [] and design.notes[-1][1] == f"Opened {track.name}"


@pytest.mark.parametrize("order", [(LIBRARY, CHALLENGE), (CHALLENGE, LIBRARY)])
def test_panel_opens_flightgoggles_in_either_order(server: viser.ViserServer, design: Design,
                                                   client: FakeClient,
                                                   order: tuple[str, str]) -> None:
    panel = design.panel(server)
    assert not isinstance(panel.upload(client, order[0], sample(order[0])), Track)
    assert design.opened == [] and design.errors == []
    hint = design.notes[-1]
    if order[0] == CHALLENGE:
        assert hint[1] == f"{CHALLENGE} needs its gate library" and LIBRARY in hint[2]
    else:
        assert "challenge" in hint[2]
    assert panel.upload(client, order[1], sample(order[1])) == fg_reference()
    assert design.opened == [(fg_reference(), None)]


@pytest.mark.parametrize(("filename", "content", "message"), BAD_UPLOADS[:5] + BAD_UPLOADS[-3:],
                         ids=[b[0] for b in BAD_UPLOADS[:5] + BAD_UPLOADS[-3:]])
def test_panel_notifies_a_bad_upload(server: viser.ViserServer, design: Design,
                                     client: FakeClient, filename: str, content: bytes,
                                     message: str) -> None:
    panel = design.panel(server)
    panel.set_store_id("0" * 32)
    assert panel.upload(client, filename, content) is None
    assert design.opened == []
    [(title, text)] = design.errors
    assert title == f"Cannot open {filename}"
    assert re.search(message, f"{filename}: {text}")
    assert panel.store_id == "0" * 32  # a failed open forgets nothing


def test_open_track_failure_is_notified_and_changes_nothing(server: viser.ViserServer,
                                                            design: Design,
                                                            client: FakeClient) -> None:
    assert design.store is not None
    panel = design.panel(server)
    ident = panel.save_to_store(client)
    design.fail_with = PlanningError("the QP is infeasible")
    assert panel.upload(client, "five-gate-loop.json", sample("five-gate-loop.json")) is None
    assert panel.open_from_store(client, ident) is False
    assert panel.store_id == ident
    assert len(design.errors) == 2
    for title, text in design.errors:
        assert title.startswith("Cannot open") and "the QP is infeasible" in text
        assert "unchanged" in text


# --- the server store ----------------------------------------------------------------------

def test_store_roundtrip(server: viser.ViserServer, design: Design, client: FakeClient) -> None:
    store = design.store
    assert store is not None
    panel = design.panel(server)
    assert panel.store_id is None and panel.store_dropdown.options == ("(no stored tracks)",)
    assert panel.store_open_button.disabled and not panel.store_save_button.disabled
    assert "Not saved" in panel.store_status.content

    ident = panel.save_to_store(client)
    assert ident is not None and panel.store_id == ident
    assert store.get(ident) == design.track and len(store) == 1
    label = f"five-gate-loop — {ident[:8]}"
    assert panel.store_dropdown.options == (label,) and panel.store_dropdown.value == label
    assert not panel.store_open_button.disabled
    assert ident in panel.store_status.content

    design.track = track_from_json_text(track_to_json_text(design.track).replace(
        '"five-gate-loop"', '"renamed loop"'))
    assert panel.save_to_store(client) == ident  # a put: the same id
    assert len(store) == 1 and store.get(ident).name == "renamed loop"
    assert panel.store_dropdown.options == (f"renamed loop — {ident[:8]}",)

    other = store.create(track_from_json_text(sample("five-gate-loop.json").decode()))
    panel.refresh_store()
    assert panel.store_dropdown.options == (f"five-gate-loop — {other[:8]}",
                                            f"renamed loop — {ident[:8]}")
    assert panel.selected_id() == ident  # the selection is kept
    panel.store_dropdown.value = f"five-gate-loop — {other[:8]}"
    assert panel.open_from_store(client) is True
    assert design.opened[-1] == (store.get(other), other) and panel.store_id == other

    panel.upload(client, "level2.toml", sample("level2.toml"))
    assert panel.store_id is None  # opening a file forgets the id
    third = panel.save_to_store(client)
    assert third not in (ident, other) and len(store) == 3
    assert design.errors == []


def test_save_after_the_stored_track_was_deleted_creates_it_anew(
        server: viser.ViserServer, design: Design, client: FakeClient) -> None:
    assert design.store is not None
    panel = design.panel(server)
    ident = panel.save_to_store(client)
    assert ident is not None
    design.store.delete(ident)
    new = panel.save_to_store(client)
    assert new is not None and new != ident and panel.store_id == new
    assert "deleted" in design.notes[-1][2]


def test_open_an_unknown_id_is_notified(server: viser.ViserServer, design: Design,
                                        client: FakeClient) -> None:
    panel = design.panel(server)
    assert panel.open_from_store(client, "f" * 32) is False
    assert panel.open_from_store(client, "../etc") is False
    assert panel.open_from_store(client) is False  # nothing selected: the store is empty
    assert design.opened == [] and len(design.errors) == 3
    assert "no track with id" in design.errors[0][1]
    assert "empty" in design.errors[2][1]


def test_no_store_disables_the_server_buttons(server: viser.ViserServer, design: Design,
                                              client: FakeClient) -> None:
    store, design.store = design.store, None
    panel = design.panel(server)
    for widget in (panel.store_save_button, panel.store_open_button, panel.store_dropdown):
        assert widget.disabled and widget.hint == NO_STORE_HINT
    assert panel.store_dropdown.options == ("(no track store)",)
    assert "not available" in panel.store_status.content
    assert panel.save_to_store(client) is None
    assert panel.open_from_store(client, "0" * 32) is False
    assert [m for _, m in design.errors] == [NO_STORE_HINT, NO_STORE_HINT]
    assert all(n[2]["color"] == "red" for n in client.notifications)
    # "Refresh list" stays clickable (to pick up a store attached later) and says why not.
    assert not panel.store_refresh_button.disabled
    fire(panel.store_refresh_button, client)
    assert design.errors[-1] == ("Cannot list the stored tracks", NO_STORE_HINT)
    # A store attached later: the next refresh enables the buttons.
    design.store = store
    panel.refresh_store()
    assert not panel.store_save_button.disabled and not panel.store_dropdown.disabled
    assert panel.save_to_store(client) is not None


def test_concurrent_first_saves_create_one_track(server: viser.ViserServer, design: Design,
                                                 client: FakeClient) -> None:
    assert design.store is not None
    panel = design.panel(server)
    barrier = threading.Barrier(8)
    ids: list[str | None] = []

    def save() -> None:
        barrier.wait()
        ids.append(panel.save_to_store(client))

    threads = [threading.Thread(target=save) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(ids)) == 1 and ids[0] is not None and len(design.store) == 1


# --- the viser callbacks -------------------------------------------------------------------

def fire(handle: Any, client: FakeClient) -> None:
    """What viser does on a click or a finished upload: run the handle's callbacks."""
    for cb in handle._impl.update_cb:
        cb(GuiEvent(client, client.client_id, handle))  # type: ignore[arg-type]


def test_callbacks_are_wired_and_nothing_escapes(server: viser.ViserServer, design: Design,
                                                 client: FakeClient) -> None:
    panel = design.panel(server)
    assert panel.open_button.mime_type == ".json,.yaml,.yml,.toml"  # the picker filter
    store_folder = panel.store_folder._impl
    assert store_folder.parent_container_id == panel.folder._impl.uuid
    assert panel.store_save_button._impl.parent_container_id == store_folder.uuid
    panel.open_button._impl.value = UploadedFile("level2.toml", sample("level2.toml"))
    fire(panel.open_button, client)
    assert design.opened[-1][0].name == "level2"
    fire(panel.save_button, client)
    fire(panel.export_json_button, client)
    fire(panel.export_csv_button, client)
    assert [d[0] for d in client.downloads] == ["level2.json", "level2.trajectory.json",
                                                "level2.csv"]
    fire(panel.store_save_button, client)
    assert panel.store_id is not None
    fire(panel.store_refresh_button, client)
    fire(panel.store_open_button, client)
    assert design.opened[-1][1] == panel.store_id
    assert design.errors == []

    def broken() -> tuple[Track, Trajectory]:
        raise RuntimeError("design lost")

    panel._current = broken
    fire(panel.save_button, client)  # a bug in the designer: notified, not raised
    assert design.errors == [("Internal error", "RuntimeError: design lost")]
