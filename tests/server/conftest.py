"""Server fixtures: an app on a temporary data directory, with or without the live flight."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from trackdesigner.server.api.app import create_app
from trackdesigner.server.api.settings import Settings


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return Settings(data_dir=tmp_path / "data", live=False)


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    """A TestClient inside the app's lifespan (store, worker pool; no live flight thread)."""
    with TestClient(create_app(settings)) as c:
        yield c


@pytest.fixture
def live_client(tmp_path: Path) -> Iterator[TestClient]:
    """The same with the live flight running (real time)."""
    with TestClient(create_app(Settings(data_dir=tmp_path / "live", live=True))) as c:
        yield c
