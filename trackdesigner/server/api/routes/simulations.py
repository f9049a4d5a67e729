"""Simulations in the worker pool: ``POST /tracks/{id}/simulations`` queues one (202),
``GET /simulations/{id}`` reports it, ``GET /simulations/{id}/log.csv`` serves its flight log.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse, StreamingResponse

from trackdesigner.server.api.deps import JobsDep, StoreDep
from trackdesigner.server.api.jobs import DONE, FAILED, JobView, simulation_task
from trackdesigner.server.api.sim_schemas import (
    SimulationCreated,
    SimulationRequest,
    SimulationStatus,
    SimulationSummary,
)

router = APIRouter(tags=["simulations"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"description": "unknown track or simulation id"},
    422: {"description": "invalid request"},
}


@router.post("/tracks/{id}/simulations", status_code=202,
             response_model=SimulationCreated,
             responses={**_ERRORS, 429: {"description": "too many simulations waiting"}})
def create_simulation(id: str, body: SimulationRequest, store: StoreDep, jobs: JobsDep,
                      response: Response) -> dict[str, Any]:
    """Plan and fly the stored track in the background; poll ``GET /simulations/{id}``.

    A planning failure fails the job (``status: failed`` with the reason), not this request.
    """
    track = store.get(id)
    job_id = jobs.submit(simulation_task(track, body.to_spec()), track_id=id)
    response.headers["Location"] = f"/simulations/{job_id}"
    return {"id": job_id, "status": "queued", "track_id": id}


@router.get("/simulations", response_model=list[SimulationSummary])
def list_simulations(jobs: JobsDep) -> list[dict[str, Any]]:
    """The kept simulations, newest first."""
    return [{"id": j.id, "track_id": j.track_id, "status": j.status, "progress": j.progress}
            for j in jobs.list()]


def _status(job: JobView) -> dict[str, Any]:
    return {"id": job.id, "track_id": job.track_id, "status": job.status,
            "progress": job.progress, "metrics": job.metrics, "error": job.error,
            "log_available": job.log is not None}


@router.get("/simulations/{id}", response_model=SimulationStatus, responses=_ERRORS)
def get_simulation(id: str, jobs: JobsDep) -> dict[str, Any]:
    """``status`` (queued, running, done, failed), ``metrics`` (the ``simulate --json``
    object, when done) and ``error`` (when failed)."""
    return _status(jobs.get(id))


def _conflict(msg: str, status: int = 409, kind: str = "not_ready") -> JSONResponse:
    return JSONResponse({"detail": [{"loc": "id", "msg": msg, "type": kind}]},
                        status_code=status)


@router.get("/simulations/{id}/log.csv", response_class=StreamingResponse,
            responses={**_ERRORS, 200: {"content": {"text/csv": {}},
                                        "description": "the flight log (simulate --out's "
                                                       "flight.csv)"},
                       409: {"description": "the simulation is not done"}})
def get_simulation_log(id: str, jobs: JobsDep) -> Response:
    """The flight log as CSV, the columns of ``trackdesigner simulate --out``'s flight.csv."""
    job = jobs.get(id)
    if job.status == FAILED:
        return _conflict(f"simulation {job.id} failed, so it has no log: {job.error}")
    if job.status != DONE:
        return _conflict(f"simulation {job.id} is {job.status}; its log is available when it "
                         "is done")
    if job.log is None:
        return _conflict(f"the log of simulation {job.id} is no longer kept (only the most "
                         "recent logs are); run the simulation again", 404, "evicted")
    return StreamingResponse(job.log.iter_csv(), media_type="text/csv",
                             headers={"Content-Disposition":
                                      f'attachment; filename="flight-{job.id}.csv"'})
