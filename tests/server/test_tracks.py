"""``/tracks``: CRUD, malformed input (named field, never a 5xx), import, trajectories, load and
persistence across an app restart."""

from __future__ import annotations

import copy
import json
import math
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from trackdesigner.io.files import load_track
from trackdesigner.io.formats.track_json import track_from_dict, track_to_dict
from trackdesigner.io.formats.trajectory_json import trajectory_from_dict
from trackdesigner.server.api.app import create_app
from trackdesigner.server.api.settings import Settings

DATA = Path(__file__).resolve().parents[1] / "data"
LOOP: dict[str, Any] = json.loads((DATA / "five-gate-loop.json").read_text())
JSON = {"content-type": "application/json"}


def body(**changes: Any) -> dict[str, Any]:
    doc = copy.deepcopy(LOOP)
    doc.update(changes)
    return doc


def with_gate(**gate: Any) -> dict[str, Any]:
    doc = body()
    doc["gates"][1] = {"position": [1.0, 2.0, 3.0], **gate}
    return doc


def gates(n: int) -> list[dict[str, Any]]:
    return [{"position": [float(i), 0.0, 1.0]} for i in range(n)]


def post(client: TestClient, doc: Any) -> str:
    r = client.post("/tracks", json=doc)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def assert_error(r: Any, status: int, loc: str, words: str = "") -> None:
    assert r.status_code == status, r.text[:500]
    detail = r.json()["detail"]
    assert any(loc in d["loc"] for d in detail), detail
    assert all(d["msg"] for d in detail)
    assert words.lower() in json.dumps(detail).lower(), detail


# --- CRUD --------------------------------------------------------------------------------------

def test_create_get_list_replace_delete(client: TestClient) -> None:
    r = client.post("/tracks", json=LOOP)
    assert r.status_code == 201
    doc = r.json()
    ident = doc.pop("id")
    assert r.headers["location"] == f"/tracks/{ident}"
    assert doc == track_to_dict(track_from_dict(LOOP))  # as track_to_dict writes it
    assert client.get(f"/tracks/{ident}").json() == {"id": ident, **doc}
    assert client.get("/tracks").json() == [{"id": ident, "name": "five-gate-loop",
                                             "gate_count": 5}]
    r = client.put(f"/tracks/{ident}", json=body(name="renamed", gates=gates(3), laps=1))
    assert r.status_code == 200 and r.json()["id"] == ident and r.json()["name"] == "renamed"
    assert client.get("/tracks").json() == [{"id": ident, "name": "renamed", "gate_count": 3}]
    r = client.delete(f"/tracks/{ident}")
    assert r.status_code == 204 and r.content == b""
    assert_error(client.get(f"/tracks/{ident}"), 404, "id", "no track")
    assert client.get("/tracks").json() == []


def test_the_listing_is_sorted_by_name_then_id(client: TestClient) -> None:
    ids = [post(client, body(name=name)) for name in ("b", "a", "c", "a")]
    listed = client.get("/tracks").json()
    assert [t["name"] for t in listed] == ["a", "a", "b", "c"]
    assert [t["id"] for t in listed[:2]] == sorted([ids[1], ids[3]])


def test_start_pose_and_quaternion_gates_round_trip(client: TestClient) -> None:
    doc = body(start={"position": [0, 0, 0.5], "yaw_deg": 45},
               gates=[{"name": "q", "position": [3, 0, 1], "quaternion": [2, 0, 0, 0]},
                      {"position": [6, 1, 1], "yaw_deg": 30, "width": 2, "height": 0.5}])
    out = client.get(f"/tracks/{post(client, doc)}").json()
    assert out["start"] == {"position": [0.0, 0.0, 0.5], "yaw_deg": pytest.approx(45.0)}
    assert out["gates"][0]["yaw_deg"] == 0.0 and "name" not in out["gates"][1]
    assert out["gates"][1]["width"] == 2.0 and out["gates"][1]["yaw_deg"] == pytest.approx(30)


@pytest.mark.parametrize("bad", ["0", "A" * 32, "g" * 32, "0" * 31, "0" * 33, "..%2F..%2Fetc",
                                 "%2e%2e", "0" * 32 + ".json", "x" * 5000])
def test_malformed_and_unknown_ids_are_404(client: TestClient, bad: str) -> None:
    post(client, LOOP)
    store = client.app.state.store  # type: ignore[attr-defined]
    store._path = lambda ident: pytest.fail(f"filesystem reached with {ident!r}")
    for r in (client.get(f"/tracks/{bad}"), client.put(f"/tracks/{bad}", json=LOOP),
              client.delete(f"/tracks/{bad}"),
              client.post(f"/tracks/{bad}/trajectory", json={"speed": 5})):
        assert r.status_code == 404, (r.request.method, r.text)
    ident = "0" * 32  # well-formed, unknown
    for r in (client.get(f"/tracks/{ident}"), client.delete(f"/tracks/{ident}")):
        assert_error(r, 404, "id")


# --- malformed bodies: 4xx naming the field, never a 5xx ----------------------------------------

RAW_CASES = {
    "nan token": ('{"name": "x", "gates": [{"position": [NaN, 0, 0]}]}', "gates.0.position.0",
                  "finite"),
    "infinity token": ('{"name": "x", "gates": [{"position": [0, Infinity, 0]}]}',
                       "position.1", "finite"),
    "1e999": ('{"name": "x", "gates": [{"position": [0, 0, 1e999]}]}', "position.2", "finite"),
    "invalid json": ('{"name": "x", "gates": [', "", "json"),
    "trailing garbage": ('{"name": "x", "gates": []} x', "", "json"),
    "non-object array": ('[1, 2, 3]', "", "object"),
    "non-object string": ('"track"', "", "object"),
    "non-object null": ("null", "", ""),
    "huge integer": ('{"name": "x", "gates": [{"position": [' + "9" * 5000 + ', 0, 0]}]}',
                     "", ""),
}


@pytest.mark.parametrize("case", RAW_CASES, ids=list(RAW_CASES))
def test_raw_bodies_that_are_not_tracks(client: TestClient, case: str) -> None:
    text, loc, words = RAW_CASES[case]
    r = client.post("/tracks", content=text, headers=JSON)
    assert 400 <= r.status_code < 500, r.text
    if loc or words:
        assert_error(r, 422, loc, words)


BAD_DOCS = {
    "1e300 coordinate": (with_gate(position=[1e300, 0, 0]), "position", "100000"),
    "zero quaternion": (with_gate(quaternion=[0, 0, 0, 0]), "gates[1].quaternion", "zero"),
    "quaternion and yaw": (with_gate(quaternion=[1, 0, 0, 0], yaw_deg=3), "quaternion", "either"),
    "20,000-char name": (body(name="n" * 20_000), "name", "200"),
    "20,000-char gate name": (with_gate(name="n" * 20_000), "gates.1.name", "200"),
    "empty name": (body(name=""), "name", ""),
    "bool as number": (with_gate(position=[True, 0, 0]), "gates.1.position.0", "number"),
    "bool as laps": (body(laps=True), "laps", "integer"),
    "bool as size": (with_gate(width=False), "gates.1.width", "number"),
    "string as number": (with_gate(position=["1", 0, 0]), "gates.1.position.0", "number"),
    "string as angle": (with_gate(yaw_deg="90"), "gates.1.yaw_deg", "number"),
    "string as closed": (body(closed="true"), "closed", "boolean"),
    "2-vector": (with_gate(position=[1, 2]), "gates.1.position", "3"),
    "4-vector": (with_gate(position=[1, 2, 3, 4]), "gates.1.position", "3"),
    "3-quaternion": (with_gate(quaternion=[1, 0, 0]), "gates.1.quaternion", "4"),
    "position not an array": (with_gate(position={"x": 1}), "gates.1.position", "list"),
    "unknown top-level key": (body(colour="red"), "colour", "extra"),
    "unknown gate key": (with_gate(colour=1), "gates.1.colour", "extra"),
    "radius on a rectangle": (with_gate(radius=1), "gates[1].radius", "only a sphere"),
    "unknown start key": (body(start={"position": [0, 0, 0], "z": 1}), "start.z", "extra"),
    "missing gates": ({"name": "x"}, "gates", "required"),
    "missing position": (body(gates=[{"name": "g"}]), "gates.0.position", "required"),
    "no gates": (body(gates=[]), "gates", "at least 1"),
    "1,001 gates": (body(gates=gates(1001), laps=1), "gates", "1000"),
    "wrong format": (body(format="trackdesigner/track@2"), "format", "track@1"),
    "laps on an open track": (body(closed=False, laps=3), "laps", "closed"),
    "laps 0": (body(laps=0), "laps", "1"),
    "laps 2.5": (body(laps=2.5), "laps", "integer"),
    "negative width": (with_gate(width=-1), "gates.1.width", "greater than 0"),
    "gates an object": (body(gates={"0": {"position": [0, 0, 0]}}), "gates", "list"),
}


@pytest.mark.parametrize("case", BAD_DOCS, ids=list(BAD_DOCS))
def test_invalid_track_documents_name_the_field(client: TestClient, case: str) -> None:
    doc, loc, words = BAD_DOCS[case]
    assert_error(client.post("/tracks", json=doc), 422, loc, words)
    ident = post(client, LOOP)
    assert_error(client.put(f"/tracks/{ident}", json=doc), 422, loc, words)
    assert client.get(f"/tracks/{ident}").json()["name"] == LOOP["name"]  # unchanged
    assert len(client.get("/tracks").json()) == 1


def test_200000_gates_is_over_the_body_limit(client: TestClient) -> None:
    big = json.dumps(body(gates=gates(200_000), laps=1)).encode()
    assert len(big) > 2 * 1024 * 1024
    r = client.post("/tracks", content=big, headers=JSON)
    assert_error(r, 413, "body", "limit")
    assert client.get("/tracks").json() == []


def test_1001_gates_under_the_limit_is_422(client: TestClient) -> None:
    text = json.dumps(body(gates=gates(1001), laps=1))
    assert len(text) < 2 * 1024 * 1024
    assert_error(client.post("/tracks", content=text, headers=JSON), 422, "gates", "1000")


@pytest.mark.parametrize("content_type", ["text/plain", "application/x-www-form-urlencoded",
                                          None])
def test_a_json_body_not_sent_as_json_is_422_saying_so(client: TestClient,
                                                        content_type: str | None) -> None:
    """curl's ``-d`` sends form encoding: the 422 names Content-Type and the fix, not
    pydantic's "Input should be a valid dictionary" (issue 23)."""
    headers = {} if content_type is None else {"content-type": content_type}
    ident = post(client, LOOP)
    for r in (client.post("/tracks", content=json.dumps(LOOP), headers=headers),
              client.put(f"/tracks/{ident}", content=json.dumps(LOOP), headers=headers),
              client.post(f"/tracks/{ident}/trajectory", content='{"speed": 5}',
                          headers=headers)):
        assert_error(r, 422, "Content-Type", "Content-Type: application/json")
        assert str(content_type or "no content-type").lower() in r.text.lower()
        assert "valid dictionary" not in r.text
    assert len(client.get("/tracks").json()) == 1
    # the upload route is multipart: its errors stay about its fields
    assert_error(upload(client, {"x": ("a.json", b"{}")}), 422, "file", "required")


# --- import ------------------------------------------------------------------------------------

def upload(client: TestClient, files: dict[str, tuple[str, bytes]]) -> Any:
    return client.post("/tracks/import", files=files)


def test_import_flightgoggles_with_its_gate_library(client: TestClient) -> None:
    files = {"file": ("challenge_hard.yaml", (DATA / "challenge_hard.yaml").read_bytes()),
             "gates": ("nominal_gate_locations.yaml",
                       (DATA / "nominal_gate_locations.yaml").read_bytes())}
    r = upload(client, files)
    assert r.status_code == 201, r.text
    doc = r.json()
    expected = track_to_dict(load_track(DATA / "challenge_hard.yaml"))
    assert {k: v for k, v in doc.items() if k != "id"} == expected
    assert client.get(f"/tracks/{doc['id']}").json() == doc


def test_import_lsy_toml_and_track_json(client: TestClient) -> None:
    r = upload(client, {"file": ("level2.toml", (DATA / "level2.toml").read_bytes())})
    assert r.status_code == 201, r.text
    expected = track_to_dict(load_track(DATA / "level2.toml"))
    assert r.json()["name"] == "level2" and r.json()["gates"] == expected["gates"]
    r = upload(client, {"file": ("loop.JSON", json.dumps(LOOP).encode())})
    assert r.status_code == 201 and r.json()["name"] == "five-gate-loop"
    assert len(client.get("/tracks").json()) == 2


def test_import_reads_the_uploaded_bytes_only(client: TestClient) -> None:
    """A file name that is the path of a real file is a label, never opened."""
    one_gate = "[env.track]\n[[env.track.gates]]\npos = [1.0, 2.0, 1.0]\nrpy = [0.0, 0.0, 0.0]\n"
    r = upload(client, {"file": (str(DATA / "level2.toml"), one_gate.encode())})
    assert r.status_code == 201 and len(r.json()["gates"]) == 1
    assert r.json()["name"] == "level2"
    r = upload(client, {"file": ("../../../etc/passwd.toml", one_gate.encode())})
    assert r.status_code == 201 and r.json()["name"] == "passwd"


def test_import_errors_name_the_field(client: TestClient) -> None:
    challenge = (DATA / "challenge_hard.yaml").read_bytes()
    library = (DATA / "nominal_gate_locations.yaml").read_bytes()
    assert_error(upload(client, {"file": ("c.yaml", challenge)}), 422, "gates", "gate library")
    assert_error(upload(client, {"file": ("c.txt", challenge)}), 422, "file", ".txt")
    assert_error(upload(client, {"file": ("noext", challenge)}), 422, "file", "(none)")
    assert_error(client.post("/tracks/import", data={"x": "1"}), 422, "file", "required")
    assert_error(upload(client, {"file": ("c.toml", b"\xff\xfe")}), 422, "file", "utf-8")
    assert_error(upload(client, {"file": ("c.toml", b"[env.track\n")}), 422, "file", "toml")
    assert_error(upload(client, {"file": ("c.yaml", b"a: [1,"), "gates": ("g.yaml", library)}),
                 422, "file", "yaml")
    assert_error(upload(client, {"file": ("c.yaml", challenge), "gates": ("g.yaml", b"{")}),
                 422, "gates", "yaml")
    assert_error(upload(client, {"file": ("c.yaml", challenge), "gates": ("g.yaml", b"{}")}),
                 422, "gate_names[0]", "not in the gate library")
    assert_error(upload(client, {"file": ("c.yaml", b"!!python/object:os.system {}"),
                                 "gates": ("g.yaml", library)}), 422, "file", "yaml")
    assert_error(upload(client, {"file": ("c.toml", (DATA / "level2.toml").read_bytes()),
                                 "gates": ("g.yaml", library)}), 422, "gates", "only")
    assert_error(upload(client, {"file": ("c.json", b'{"name": "x", "gates": [], }')}),
                 422, "file", "json")
    assert client.get("/tracks").json() == []


# --- trajectories ------------------------------------------------------------------------------

def test_plan_at_constant_speed(client: TestClient) -> None:
    ident = post(client, LOOP)
    r = client.post(f"/tracks/{ident}/trajectory", json={"speed": 6.0})
    assert r.status_code == 200, r.text
    out = r.json()
    traj = trajectory_from_dict(out["trajectory"])
    assert out["lap_time_s"] == pytest.approx(traj.gate_times_s[-1])  # the lap: to the last
    assert out["flight_time_s"] == pytest.approx(traj.duration_s)  # passage, then the brake
    # 15 passages of a closed loop without a start: 15 segments from the effective start, and
    # the braking to a hover after the last passage
    assert out["segments"] == traj.n_segments == 16 and out["passages"] == 15
    assert out["solve_ms"] > 0 and isinstance(out["feasible"], bool)
    assert isinstance(out["violations"], list) and out["track_id"] == ident
    assert out["vehicle"] == "racer" and out["timing"] is None
    for key in ("max_speed_mps", "max_accel_mps2", "path_length_m", "mean_speed_mps", "cost",
                "method", "stretch", "start_position", "gates", "track"):
        assert key in out


def test_plan_with_time_optimisation_and_options(client: TestClient) -> None:
    ident = post(client, LOOP)
    r = client.post(f"/tracks/{ident}/trajectory",
                    json={"optimize_time": True, "lap_time": 30.0, "degree": 7,
                          "minimize": "jerk", "within_opening": True})
    assert r.status_code == 200, r.text
    assert r.json()["lap_time_s"] == pytest.approx(30.0, rel=1e-3)
    assert r.json()["trajectory"]["degree"] == 7 and r.json()["timing"]["converged"] in (
        True, False)
    r = client.post(f"/tracks/{ident}/trajectory",
                    json={"optimize_time": True, "alpha": 1000.0, "degree": 3})
    assert r.status_code == 200, r.text
    r = client.post(f"/tracks/{ident}/trajectory",
                    json={"speed": 20.0, "vehicle": "crazyflie", "feasible": True})
    assert r.status_code == 200 and r.json()["feasible"] is True
    assert r.json()["stretch"] > 1.0 and r.json()["violations"] == []


def test_plan_for_the_crazyflie_presets(client: TestClient) -> None:
    """The REST plan takes the cf21B_500 and cf2x presets by name and names them back;
    an unknown name is refused listing them."""
    ident = post(client, LOOP)
    for name in ("cf21B_500", "cf2x"):
        r = client.post(f"/tracks/{ident}/trajectory",
                        json={"speed": 2.0, "vehicle": name, "feasible": True})
        assert r.status_code == 200, r.text
        assert r.json()["vehicle"] == name and r.json()["feasible"] is True
    r = client.post(f"/tracks/{ident}/trajectory", json={"speed": 2.0, "vehicle": "cf21b"})
    assert r.status_code == 422 and "cf21B_500" in r.text


BAD_PLANS = {
    "speed and optimize": ({"speed": 5, "optimize_time": True, "alpha": 1}, "speed", "not both"),
    "alpha without optimize": ({"alpha": 1.0}, "alpha", "optimize_time"),
    "lap_time without optimize": ({"speed": 5, "lap_time": 9.0}, "lap_time", "optimize_time"),
    "optimize without knob": ({"optimize_time": True}, "lap_time", "alpha or lap_time"),
    "alpha and lap_time": ({"optimize_time": True, "alpha": 1, "lap_time": 9}, "lap_time",
                           "not both"),
    "unreachable lap_time": ({"optimize_time": True, "lap_time": 1e5}, "lap_time", "16000"),
    "speed string": ({"speed": "8"}, "speed", "number"),
    "speed bool": ({"speed": True}, "speed", "number"),
    "speed zero": ({"speed": 0}, "speed", "greater than 0"),
    "speed 1e999": ({"speed": math.inf}, "speed", ""),
    "optimize_time string": ({"optimize_time": "yes", "alpha": 1}, "optimize_time", "boolean"),
    "degree 4": ({"speed": 5, "degree": 4}, "degree", "3, 5, 7 or 9"),
    "snap with degree 3": ({"speed": 5, "degree": 3, "minimize": "snap"}, "minimize", "degree 3"),
    "continuity too high": ({"speed": 5, "continuity": "snap"}, "continuity", "at most"),
    "unknown minimize": ({"speed": 5, "minimize": "crackle"}, "minimize", ""),
    "vehicle file path": ({"speed": 5, "vehicle": "/etc/passwd.json"}, "vehicle", "unknown"),
    "unknown key": ({"speed": 5, "colour": 1}, "colour", "extra"),
    "not an object": ([5], "", "object"),
}


@pytest.mark.parametrize("case", BAD_PLANS, ids=list(BAD_PLANS))
def test_invalid_plan_requests_name_the_field(client: TestClient, case: str) -> None:
    ident = post(client, LOOP)
    doc, loc, words = BAD_PLANS[case]
    text = json.dumps(doc).replace("Infinity", "1e999")
    assert_error(client.post(f"/tracks/{ident}/trajectory", content=text, headers=JSON), 422,
                 loc, words)


def test_an_unsolvable_track_is_422_and_the_server_keeps_running(client: TestClient) -> None:
    far = body(closed=False, laps=1, gates=[{"position": [0, 0, 0]}, {"position": [9e4, 0, 0]}])
    ident = post(client, far)
    assert_error(client.post(f"/tracks/{ident}/trajectory", json={"speed": 1.0}), 422,
                 "trajectory", "durations must be")
    twins = post(client, body(closed=False, laps=1, gates=[{"position": [0, 0, 1]},
                                                           {"position": [0, 0, 1]}]))
    assert_error(client.post(f"/tracks/{twins}/trajectory", json={"speed": 5.0}), 422,
                 "trajectory", "coincide")
    assert client.get("/health").status_code == 200
    ok = client.post(f"/tracks/{post(client, LOOP)}/trajectory", json={"speed": 5.0})
    assert ok.status_code == 200


def test_too_many_passages_to_plan_is_422(client: TestClient) -> None:
    ident = post(client, body(gates=gates(1000), closed=True, laps=11))
    assert_error(client.post(f"/tracks/{ident}/trajectory", json={"speed": 5.0}), 422,
                 "id", "at most 10000")
    ident = post(client, body(gates=gates(501), closed=True, laps=2))
    assert_error(client.post(f"/tracks/{ident}/trajectory",
                             json={"optimize_time": True, "alpha": 1.0}), 422,
                 "optimize_time", "at most 1000")


# --- load and persistence ----------------------------------------------------------------------

def test_100_concurrent_uploads_are_all_kept_and_listed(client: TestClient) -> None:
    def upload_one(i: int) -> str:
        return post(client, body(name=f"load-{i:03d}", gates=gates(1 + i % 7), laps=1))

    with ThreadPoolExecutor(max_workers=20) as pool:
        ids = list(pool.map(upload_one, range(100)))
    store = client.app.state.store  # type: ignore[attr-defined]
    with ThreadPoolExecutor(max_workers=10) as pool:  # the store directly, at the same time
        ids += list(pool.map(lambda i: store.create(track_from_dict(
            body(name=f"direct-{i:03d}", laps=1))), range(20)))
    assert len(set(ids)) == 120
    listed = client.get("/tracks").json()
    assert sorted(t["id"] for t in listed) == sorted(ids)
    assert [t["name"] for t in listed[20:]] == [f"load-{i:03d}" for i in range(100)]
    assert all(t["gate_count"] == 1 + int(t["name"][-3:]) % 7 for t in listed[20:])


def test_tracks_survive_an_app_restart(settings: Settings) -> None:
    with TestClient(create_app(settings)) as first:
        ids = [post(first, body(name=f"keep{i}")) for i in range(3)]
        first.delete(f"/tracks/{ids[2]}")
        first.put(f"/tracks/{ids[1]}", json=body(name="replaced"))
        before = [first.get(f"/tracks/{i}").json() for i in ids[:2]]
    directory = settings.data_dir / "tracks"
    (directory / f".{ids[0]}.json.abc123.tmp").write_text('{"name": "torn')
    (directory / "garbage.json").write_text("{{{{ not json")
    (directory / f"{'f' * 32}.json").write_text('{"name": "bad", "gates": [{}]}')
    with TestClient(create_app(settings)) as second:
        assert [second.get(f"/tracks/{i}").json() for i in ids[:2]] == before
        assert second.get(f"/tracks/{ids[2]}").status_code == 404
        assert sorted(t["id"] for t in second.get("/tracks").json()) == sorted(ids[:2])
        store = second.app.state.store  # type: ignore[attr-defined]
        assert {name for name, _ in store.skipped} == {"garbage.json", f"{'f' * 32}.json"}
        assert not list(directory.glob("*.tmp"))
        assert second.get(f"/tracks/{post(second, LOOP)}").status_code == 200


def test_sphere_waypoints_obstacles_and_the_arena_round_trip(client: TestClient) -> None:
    doc = {"name": "new keys",
           "gates": [{"position": [0, 0, 1], "shape": "sphere", "radius": 0.3},
                     {"position": [5, 0, 1], "border": 0.2}],
           "obstacles": [{"kind": "pole", "position": [2.5, 2, 3], "radius": 0.2},
                         {"kind": "box", "position": [2.5, -3, 1], "size": [1, 1, 1],
                          "yaw_deg": 10}],
           "arena": {"lower": [-5, -5, 0], "upper": [10, 5, 4]}}
    r = client.post("/tracks", json=doc)
    assert r.status_code == 201, r.text
    out = r.json()
    assert out["gates"][0] == {"position": [0.0, 0.0, 1.0], "shape": "sphere", "radius": 0.3}
    assert out["gates"][1]["border"] == 0.2 and "shape" not in out["gates"][1]
    assert [o["kind"] for o in out["obstacles"]] == ["pole", "box"]
    assert out["arena"] == {"lower": [-5.0, -5.0, 0.0], "upper": [10.0, 5.0, 4.0]}
    assert client.get(f"/tracks/{out['id']}").json() == out
    plan = client.post(f"/tracks/{out['id']}/trajectory", json={})
    assert plan.status_code == 200, plan.text


def test_lap_time_range_counts_the_segment_the_start_rule_adds(client: TestClient) -> None:
    """Three gates and no start pose: the planner flies from the effective start before gate 1,
    three segments, so 0.025 s (below 3 x 0.01 s) is out of reach, named as such."""
    doc = {"format": "trackdesigner/track@1", "name": "three",
           "gates": [{"position": [10.0 * k, 0.0, 2.0]} for k in (1, 2, 3)]}
    ident = post(client, doc)
    r = client.post(f"/tracks/{ident}/trajectory", json={"optimize_time": True,
                                                          "lap_time": 0.025, "hover": False})
    assert_error(r, 422, "lap_time", "3 segments")
    r = client.post(f"/tracks/{ident}/trajectory", json={"optimize_time": True,
                                                          "lap_time": 0.035})
    assert_error(r, 422, "lap_time", "4 segments")  # and the hover's braking segment


def test_plan_a_race_line(client: TestClient) -> None:
    """``timing: "race"``: the race line, faster than the within-limits plan, certified, with
    its optimisation record; its options are refused without it, naming the field."""
    ident = post(client, LOOP)
    limits = client.post(f"/tracks/{ident}/trajectory", json={"timing": "limits"})
    assert limits.status_code == 200, limits.text
    r = client.post(f"/tracks/{ident}/trajectory",
                    json={"timing": "race", "pieces": 1, "vehicle": "cpc"})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["race"]["pieces_per_segment"] == 1 and out["race"]["iterations"] > 0
    assert out["method"] == "race" and out["feasible"] is True
    lap = client.post(f"/tracks/{ident}/trajectory", json={"timing": "limits",
                                                            "vehicle": "cpc"}).json()
    assert out["lap_time_s"] < lap["lap_time_s"]
    traj = trajectory_from_dict(out["trajectory"])
    assert abs(traj.gate_times_s[-1] - out["lap_time_s"]) < 1e-9
    assert_error(client.post(f"/tracks/{ident}/trajectory", json={"pieces": 2}), 422,
                 "pieces", "race")
    assert_error(client.post(f"/tracks/{ident}/trajectory",
                             json={"timing": "race", "feasible": True}), 422, "feasible",
                 "race")
    assert_error(client.post(f"/tracks/{ident}/trajectory",
                             json={"timing": "race", "speed": 5.0}), 422, "speed", "race")
    assert_error(client.post(f"/tracks/{ident}/trajectory",
                             json={"timing": "race", "pieces": 9}), 422, "pieces")


# --- the ground --------------------------------------------------------------------------------

def test_a_gate_below_the_ground_is_refused_naming_it(client: TestClient) -> None:
    doc = body()
    doc["gates"][3]["position"][2] = -1.0
    r = client.post("/tracks", json=doc)
    assert_error(r, 422, "gates[3].position[2]", "below the ground")
    assert "Gate4" in r.text and "-1" in r.text
    ident = post(client, LOOP)
    assert_error(client.put(f"/tracks/{ident}", json=doc), 422, "gates[3].position[2]")
    text = json.dumps(doc).encode()
    assert_error(upload(client, {"file": ("low.json", text)}), 422, "gates[3].position[2]")
    assert len(client.get("/tracks").json()) == 1  # only LOOP was stored


def test_a_frame_in_the_ground_is_a_warning_in_the_track_and_the_trajectory(
        client: TestClient) -> None:
    doc = body()
    doc["gates"][2]["height"] = 6.0  # Gate3 at 3 m: its frame reaches 0.1 m into the ground
    warning = "the frame of Gate3 reaches 0.10 m into the ground"
    r = client.post("/tracks", json=doc)
    assert r.status_code == 201 and r.json()["warnings"] == [warning]
    ident = r.json()["id"]
    assert client.get(f"/tracks/{ident}").json()["warnings"] == [warning]
    r = client.post(f"/tracks/{ident}/trajectory", json={"speed": 4.0})
    assert r.status_code == 200 and r.json()["warnings"] == [warning]
    clear = post(client, LOOP)
    assert "warnings" not in client.get(f"/tracks/{clear}").json()  # only when there are some
    assert client.post(f"/tracks/{clear}/trajectory", json={"speed": 4.0}).json()[
        "warnings"] == []
