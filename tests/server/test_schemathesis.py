"""Schemathesis over the app's OpenAPI schema: no generated request gets a 5xx.

The requests reach the app in-process (``from_asgi``); Schemathesis's ASGI client runs the app's
lifespan (store, worker pool) before the first request. About half of the examples of the
``/tracks/{id}...`` operations (but DELETE) use the id of a stored track, so that the planner
and the replace route see generated input too, not only the 404 path.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Iterator
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error

from trackdesigner.server.api.app import create_app
from trackdesigner.server.api.settings import Settings

DATA = Path(__file__).resolve().parents[1] / "data"
# Our routes and /health (the simulation and live routes are tested by their own suites).
OWN_PATHS = r"^/(health|tracks(/import|/\{id\}(/trajectory)?)?)$"
RACE_TIMEOUT_S = 120.0  # a race line's preview on the five-gate loop takes about a second


@pytest.fixture(scope="module")
def api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[schemathesis.schemas.BaseSchema]:
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("schemathesis"), live=False))
    yield schemathesis.openapi.from_asgi("/openapi.json", app)
    # The ASGI client keeps the lifespan running until the process exits; end it here.
    from schemathesis.python import asgi

    asgi.shutdown_lifespans()


@pytest.fixture(scope="module")
def seeded(api: schemathesis.schemas.BaseSchema) -> dict[str, str]:
    """Two stored tracks, created through the API (which also starts the lifespan): one for
    PUT to overwrite with generated tracks, one that stays the five-gate loop."""
    from schemathesis.python import asgi

    body = json.loads((DATA / "five-gate-loop.json").read_text())
    ids = {}
    with asgi.get_client(api.app) as client:
        for key in ("PUT", "other"):
            r = client.post("http://testserver/tracks", json=body)
            assert r.status_code == 201, r.text
            ids[key] = r.json()["id"]
    return ids


def test_no_server_errors(api: schemathesis.schemas.BaseSchema, seeded: dict[str, str]) -> None:
    """Each of our operations, 30 generated requests each. Hypothesis drives each operation's
    strategy directly (not schemathesis's pytest plugin, whose collection hook breaks with
    pytest >= 9.2), so the test runs on every pytest the extras resolve."""
    operations = [result.ok() for result in api.include(path_regex=OWN_PATHS)
                  .get_all_operations()]
    assert len(operations) >= 8, [op.label for op in operations]  # the routes are all there
    for operation in operations:

        @given(case=operation.as_strategy())
        @settings(max_examples=30, deadline=None, database=None,
                  suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
        def check(case: schemathesis.Case) -> None:
            params = case.path_parameters
            method = case.method.upper()
            # Deterministic per generated case (so Hypothesis can replay and shrink a failure).
            if params and isinstance(params.get("id"), str) and method != "DELETE" \
                    and zlib.crc32(f"{params['id']}{case.body!r}".encode()) % 2 == 0:
                params["id"] = seeded["PUT" if method == "PUT" else "other"]
            kwargs = {}
            if isinstance(case.body, dict) and case.body.get("timing") == "race":
                # The race line takes seconds: its quick preview, on the five-gate loop when
                # a stored track is asked for (a generated one may have a hundred passages).
                case.body["pieces"] = 1
                if params and params.get("id") == seeded["PUT"]:
                    params["id"] = seeded["other"]
                kwargs["timeout"] = RACE_TIMEOUT_S
            case.call_and_validate(checks=[not_a_server_error], **kwargs)

        try:
            check()
        except Exception as exc:
            exc.add_note(f"operation {operation.label}")
            raise
