"""``/tracks``: the stored tracks (CRUD, import from FlightGoggles/lsy files) and trajectories.

Route functions are plain ``def``: FastAPI runs them in its thread pool, so validation of big
documents, the fsync of a write and the planner never block the event loop.
"""

from __future__ import annotations

from typing import Annotated, Any, BinaryIO

from fastapi import APIRouter, File, Path, Response, UploadFile, status

from trackdesigner.server.api import convert
from trackdesigner.server.api.deps import StoreDep
from trackdesigner.server.api.schemas import (
    ERROR_RESPONSES,
    ID_DESCRIPTION,
    TrackIn,
    TrackPublic,
    TrackSummary,
    TrajectoryRequest,
    TrajectoryResponse,
)

router = APIRouter(prefix="/tracks", tags=["tracks"])

TrackId = Annotated[str, Path(description=ID_DESCRIPTION)]
_Responses = dict[int | str, dict[str, Any]]  # FastAPI's type of ``responses``
_ERRORS_BODY: _Responses = {422: ERROR_RESPONSES[422], 413: ERROR_RESPONSES[413]}
_ERRORS_ID: _Responses = {404: ERROR_RESPONSES[404], 422: ERROR_RESPONSES[422]}
_ERRORS_ALL = ERROR_RESPONSES


def _read_capped(field: str, stream: BinaryIO) -> str:
    """At most MAX_UPLOAD_BYTES (+1 to detect more) of an upload, as text."""
    return convert.upload_text(field, stream.read(convert.MAX_UPLOAD_BYTES + 1))


@router.post("", status_code=status.HTTP_201_CREATED, response_model=TrackPublic,
             response_model_exclude_none=True, responses=_ERRORS_BODY)
def create_track(body: TrackIn, store: StoreDep, response: Response) -> dict[str, Any]:
    """Store a new track (a trackdesigner/track@1 document); answers it with its new ``id``."""
    track = convert.track_from_body(body)
    ident = store.create(track)
    response.headers["Location"] = f"/tracks/{ident}"
    return convert.track_document(ident, track)


@router.get("", response_model=list[TrackSummary])
def list_tracks(store: StoreDep) -> list[dict[str, Any]]:
    """Every stored track's ``id``, ``name`` and ``gate_count``, sorted by name then id."""
    return store.list()


@router.post("/import", status_code=status.HTTP_201_CREATED, response_model=TrackPublic,
             response_model_exclude_none=True, responses=_ERRORS_BODY)
def import_track(
    store: StoreDep,
    response: Response,
    file: Annotated[UploadFile, File(description="FlightGoggles challenge (.yaml/.yml), "
                                                 "lsy_drone_racing level (.toml) or track@1 "
                                                 "(.json); the suffix of its name decides")],
    gates: Annotated[UploadFile | None, File(description="FlightGoggles gate library (e.g. "
                                                         "nominal_gate_locations.yaml); "
                                                         "required with a .yaml challenge")]
    = None,
) -> dict[str, Any]:
    """Import a track from an uploaded file (only the uploaded bytes are read) and store it."""
    text = _read_capped("file", file.file)
    library = _read_capped("gates", gates.file) if gates is not None else None
    track = convert.track_from_upload(file.filename, text, library)
    ident = store.create(track)
    response.headers["Location"] = f"/tracks/{ident}"
    return convert.track_document(ident, track)


@router.get("/{id}", response_model=TrackPublic, response_model_exclude_none=True,
            responses=_ERRORS_ID)
def get_track(id: TrackId, store: StoreDep) -> dict[str, Any]:
    """The stored track (with ``warnings``, if it has any)."""
    return convert.track_document(id, store.get(id))


@router.put("/{id}", response_model=TrackPublic, response_model_exclude_none=True,
            responses=_ERRORS_ALL)
def replace_track(id: TrackId, body: TrackIn, store: StoreDep) -> dict[str, Any]:
    """Replace the stored track (same id)."""
    store.get(id)  # 404 before the (possibly long) validation of the body
    track = convert.track_from_body(body)
    store.put(id, track)
    return convert.track_document(id, track)


@router.delete("/{id}", status_code=status.HTTP_204_NO_CONTENT, response_model=None,
               response_class=Response, responses=_ERRORS_ID)
def delete_track(id: TrackId, store: StoreDep) -> Response:
    """Delete the stored track."""
    store.delete(id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post("/{id}/trajectory", response_model=TrajectoryResponse, responses=_ERRORS_ALL)
def plan_trajectory(id: TrackId, body: TrajectoryRequest, store: StoreDep) -> dict[str, Any]:
    """Plan the minimum-derivative trajectory through the stored track and check it against
    the vehicle's limits. A track the planner cannot solve answers 422 with its reason."""
    track = store.get(id)
    result, solve_ms = convert.plan(track, body)
    return convert.trajectory_response(id, track, body, result, solve_ms)
