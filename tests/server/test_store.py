"""The track store: persistence, start-up scan, id hygiene, thread safety, crash safety."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from trackdesigner.core.track.model import Gate, Track
from trackdesigner.io.formats.track_json import track_from_json_text, track_to_dict
from trackdesigner.server.api.errors import NotFound
from trackdesigner.server.api.store import TrackStore, is_track_id


def make_track(name: str = "t", n: int = 2) -> Track:
    return Track(name=name, gates=tuple(Gate(position=(5.0 * i, 0.0, 1.0)) for i in range(n)))


@pytest.fixture
def store(tmp_path: Path) -> TrackStore:
    return TrackStore(tmp_path / "tracks")


def test_create_get_document_put_delete(store: TrackStore) -> None:
    track = make_track("one", 3)
    ident = store.create(track)
    assert is_track_id(ident) and ident in store and len(store) == 1
    assert store.get(ident) == track
    doc = store.document(ident)
    assert doc == {"id": ident, **track_to_dict(track)}
    doc["name"] = "changed"  # a fresh dict: the store is not affected
    assert store.document(ident)["name"] == "one"
    store.put(ident, make_track("two", 4))
    assert store.get(ident).name == "two" and len(store.get(ident).gates) == 4
    store.delete(ident)
    assert ident not in store and store.list() == []
    assert list(store.directory.iterdir()) == []
    with pytest.raises(NotFound):
        store.get(ident)
    with pytest.raises(NotFound):
        store.delete(ident)
    with pytest.raises(NotFound):
        store.put(ident, track)


def test_files_are_track_json_named_by_id(store: TrackStore) -> None:
    ident = store.create(make_track("file", 2))
    files = list(store.directory.iterdir())
    assert [f.name for f in files] == [f"{ident}.json"]
    assert track_from_json_text(files[0].read_text()) == make_track("file", 2)
    assert "id" not in json.loads(files[0].read_text())  # the file name is the id


def test_list_is_sorted_by_name_then_id(store: TrackStore) -> None:
    ids = {name: [store.create(make_track(name, n)) for n in (2, 3)] for name in ("b", "a", "c")}
    listed = store.list()
    assert [t["name"] for t in listed] == ["a", "a", "b", "b", "c", "c"]
    for name in ids:
        same = [t["id"] for t in listed if t["name"] == name]
        assert same == sorted(ids[name])
    assert set(listed[0]) == {"id", "name", "gate_count"}
    assert {t["gate_count"] for t in listed} == {2, 3}


@pytest.mark.parametrize("bad", ["", "0", "A" * 32, "g" * 32, "0" * 31, "0" * 33, "../" * 11,
                                 "0" * 32 + "/x", "0" * 32 + ".json", "/etc/passwd",
                                 "..", "0" * 32 + "\n", 12345, None])
def test_malformed_ids_are_not_found_without_touching_the_filesystem(
        store: TrackStore, bad: object, monkeypatch: pytest.MonkeyPatch) -> None:
    store.create(make_track())

    def no_path(ident: str) -> Path:
        raise AssertionError(f"the filesystem was reached with {ident!r}")

    monkeypatch.setattr(store, "_path", no_path)
    for call in (store.get, store.document, store.delete,
                 lambda i: store.put(i, make_track())):
        with pytest.raises(NotFound):
            call(bad)  # type: ignore[arg-type]
    assert bad not in store


def test_tracks_survive_a_new_store_on_the_same_directory(tmp_path: Path) -> None:
    first = TrackStore(tmp_path)
    ids = [first.create(make_track(f"t{i}", i + 1)) for i in range(5)]
    first.put(ids[0], make_track("renamed", 7))
    first.delete(ids[1])
    second = TrackStore(tmp_path)
    assert sorted(t["id"] for t in second.list()) == sorted(ids[:1] + ids[2:])
    assert second.get(ids[0]).name == "renamed" and len(second.get(ids[0]).gates) == 7
    assert second.skipped == []


def test_start_up_skips_garbage_and_removes_temp_leftovers(tmp_path: Path) -> None:
    good = TrackStore(tmp_path).create(make_track("good"))
    leftover = tmp_path / f".{'a' * 32}.json.k3j4h5.tmp"
    leftover.write_text('{"name": "half-writ')  # a write that never reached its rename
    (tmp_path / "garbage.json").write_text("not json at all")
    (tmp_path / f"{'b' * 32}.json").write_text('{"name": "x", "gates": []}')  # invalid track
    (tmp_path / f"{'c' * 32}.json").write_bytes(b"\xff\xfe\x00garbage")  # not UTF-8
    (tmp_path / f"{'d' * 32}.json").mkdir()  # a directory with a track's name
    (tmp_path / "notes.txt").write_text("hello")
    store = TrackStore(tmp_path)
    assert [t["id"] for t in store.list()] == [good]
    assert store.removed_temp_files == [leftover.name] and not leftover.exists()
    skipped = dict(store.skipped)
    assert set(skipped) == {"garbage.json", f"{'b' * 32}.json", f"{'c' * 32}.json",
                            f"{'d' * 32}.json", "notes.txt"}
    assert "gates" in skipped[f"{'b' * 32}.json"]
    # The skipped files are left alone (an operator may want them), and a new track works.
    assert (tmp_path / "garbage.json").exists()
    assert store.get(store.create(make_track("new"))).name == "new"


def test_concurrent_creates_are_all_kept_with_distinct_ids(store: TrackStore) -> None:
    with ThreadPoolExecutor(max_workers=32) as pool:
        ids = list(pool.map(lambda i: store.create(make_track(f"c{i:03d}", 1 + i % 5)),
                            range(100)))
    assert len(set(ids)) == 100
    assert sorted(t["id"] for t in store.list()) == sorted(ids)
    assert len(list(store.directory.glob("*.json"))) == 100
    assert sorted(t["id"] for t in TrackStore(store.directory).list()) == sorted(ids)


def test_concurrent_mixed_operations_keep_index_and_files_in_step(store: TrackStore) -> None:
    ids = [store.create(make_track(f"m{i}")) for i in range(40)]

    def work(i: int) -> None:
        ident = ids[i % 40]
        try:
            if i % 3 == 0:
                store.delete(ident)
            elif i % 3 == 1:
                store.put(ident, make_track(f"p{i}", 3))
            else:
                store.create(make_track(f"n{i}"))
        except NotFound:
            pass  # deleted by another thread first
        store.list()

    with ThreadPoolExecutor(max_workers=16) as pool:
        list(pool.map(work, range(200)))
    on_disk = sorted(p.stem for p in store.directory.glob("*.json"))
    assert on_disk == sorted(t["id"] for t in store.list())
    reopened = TrackStore(store.directory)
    assert reopened.skipped == [] and len(reopened) == len(store)
    for t in reopened.list():
        assert reopened.get(t["id"]) == store.get(t["id"])


# Writes and replaces big tracks until killed; fsync is slowed down (a slow disk) so that the
# kill usually lands between writing a temporary file and renaming it.
WRITER = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    from trackdesigner.core.track.model import Gate, Track
    from trackdesigner.server.api.store import TrackStore

    _fsync = os.fsync
    os.fsync = lambda fd: (time.sleep(0.01), _fsync(fd))[1]
    store = TrackStore(Path(sys.argv[1]))
    gates = tuple(Gate(position=(float(i), 0.0, 1.0)) for i in range(1000))
    ident = store.create(Track(name="big", gates=gates))
    print("ready", flush=True)
    i = 0
    while True:
        store.put(ident, Track(name=f"big{i}", gates=gates))
        store.create(Track(name=f"new{i}", gates=gates[: 1 + i % 999]))
        i += 1
""")


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_kill_minus_9_during_writes_never_leaves_a_torn_track(tmp_path: Path) -> None:
    for delay in (0.05, 0.1, 0.2, 0.3, 0.4):
        directory = tmp_path / f"kill{delay}"
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(directory)],
                                stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
            time.sleep(delay)
        finally:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        store = TrackStore(directory)
        assert store.skipped == [], store.skipped
        assert len(store) >= 1
        assert not list(directory.glob("*.tmp"))
        assert all(len(store.get(t["id"]).gates) >= 1 for t in store.list())
