"""Randomised sweeps in their pool: ``POST /tracks/{id}/sweeps`` queues one (202),
``GET /sweeps/{id}`` reports its progress and, when done, its summary and every run;
``GET /sweeps`` lists the kept ones. The pool is ``app.state.sweeps``
(:class:`~trackdesigner.server.api.sweep_jobs.SweepJobs`)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any

from fastapi import APIRouter, Depends, Request, Response

from trackdesigner.server.api.deps import StoreDep
from trackdesigner.server.api.sweep_schemas import (
    SweepCreated,
    SweepRequest,
    SweepStatus,
    SweepSummary,
)

if TYPE_CHECKING:
    from trackdesigner.server.api.sweep_jobs import SweepJobs, SweepView

router = APIRouter(tags=["sweeps"])


def _sweeps(request: Request) -> SweepJobs:
    return request.app.state.sweeps  # starlette's state is untyped (Any)


SweepsDep = Annotated["SweepJobs", Depends(_sweeps)]

_ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"description": "unknown track or sweep id"},
    422: {"description": "invalid request"},
}


@router.post("/tracks/{id}/sweeps", status_code=202, response_model=SweepCreated,
             responses={**_ERRORS, 429: {"description": "too many sweeps waiting"}})
def create_sweep(id: str, body: SweepRequest, store: StoreDep, sweeps: SweepsDep,
                 response: Response) -> dict[str, Any]:
    """Fly the stored track ``runs`` times, each run with its own perturbed gates, mass, wind
    direction and seeds (drawn from ``seed`` and its index); poll ``GET /sweeps/{id}``.

    A run the planner refuses is a run with outcome ``plan_failed``, not a failed sweep; a
    mass range the vehicle cannot fly is refused here (422)."""
    track = store.get(id)
    spec = body.to_sweep_spec(track)
    spec.check()  # InvalidOptionError: 422 naming the option
    job_id = sweeps.submit_spec(spec, track_id=id)
    response.headers["Location"] = f"/sweeps/{job_id}"
    return {"id": job_id, "status": "queued", "track_id": id}


def _progress(job: SweepView) -> dict[str, int]:
    return {"done": job.done, "total": job.total}


@router.get("/sweeps", response_model=list[SweepSummary])
def list_sweeps(sweeps: SweepsDep) -> list[dict[str, Any]]:
    """The kept sweeps, newest first."""
    return [{"id": j.id, "track_id": j.track_id, "status": j.status, "progress": _progress(j)}
            for j in sweeps.list()]


@router.get("/sweeps/{id}", response_model=SweepStatus, responses=_ERRORS)
def get_sweep(id: str, sweeps: SweepsDep) -> dict[str, Any]:
    """``status`` (queued, running, done, failed), ``progress`` (runs done of total),
    ``summary`` and ``runs`` (when done), ``error`` (when failed)."""
    job = sweeps.get(id)
    return {"id": job.id, "track_id": job.track_id, "status": job.status,
            "progress": _progress(job), "summary": job.summary, "runs": job.runs,
            "error": job.error}
