"""Randomised sweeps in a bounded pool (the sweep itself is
:func:`trackdesigner.app.sweep.run_sweep`, as for the CLI): a :class:`~.jobs.JobPool`, as
the simulations' is.

``SweepJobs(threads, queue, sweep_workers=...)`` owns ``threads`` threads (one sweep at a time
by default); at most ``queue`` sweeps wait for one (more raise :class:`~.errors.Busy`, 429).
Each sweep runs its runs with the process backend on ``sweep_workers`` processes (1: in the
pool's thread, one after the other). Jobs and their results live in memory: the last
``keep`` finished sweeps, oldest evicted first. A bad option (e.g. a mass range the vehicle
cannot fly) fails the job with the reason; shutting down cancels the waiting sweeps and stops
a running one after its current run.
"""

from __future__ import annotations

import logging
import threading
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from trackdesigner.app.sweep import SweepSpec, run_sweep
from trackdesigner.io.formats import finite_json
from trackdesigner.server.api.jobs import Cancelled, JobPool, JobRecord

log = logging.getLogger(__name__)

KEEP_FINISHED = 20  # a 1000-run sweep's records are about 2 MB
DEFAULT_QUEUE = 4


@dataclass(frozen=True, eq=False)
class SweepOutput:
    """A finished sweep: its summary and every run's record (JSON-ready)."""

    summary: dict[str, Any]
    runs: list[dict[str, Any]]


@dataclass
class SweepContext:
    """Handed to a running sweep: ``stop`` is set at shutdown; ``progress(done, total)``."""

    stop: threading.Event
    progress: Callable[[int, int], None]


SweepTask = Callable[[SweepContext], SweepOutput]


@dataclass(frozen=True)
class SweepView:
    """A consistent copy of a sweep job's state for the routes."""

    id: str
    track_id: str | None
    status: str
    done: int
    total: int
    summary: dict[str, Any] | None
    runs: list[dict[str, Any]] | None
    error: str | None
    created_s: float
    finished_s: float | None


@dataclass(eq=False)
class _Sweep(JobRecord[SweepTask]):
    total: int
    done: int = 0
    summary: dict[str, Any] | None = None
    runs: list[dict[str, Any]] | None = None


def sweep_task(spec: SweepSpec, workers: int = 1) -> SweepTask:
    """Run ``spec`` with the process backend on ``workers`` processes (1: in the calling
    thread); stopped between runs when the pool shuts down."""

    def task(ctx: SweepContext) -> SweepOutput:
        def progress(done: int, total: int) -> None:
            ctx.progress(done, total)
            if ctx.stop.is_set():
                raise Cancelled("cancelled: the server shut down")

        result = run_sweep(spec, workers=workers, backend="process", progress=progress)
        return SweepOutput(finite_json(result.summary), finite_json(list(result.runs)))

    return task


class SweepJobs(JobPool[_Sweep, SweepOutput, SweepView]):
    """A bounded pool of sweep threads with the sweeps' results in memory."""

    noun = "sweep"
    thread_prefix = "trackdesigner-sweep"
    _log = log

    def __init__(self, threads: int = 1, queue: int = DEFAULT_QUEUE, *, sweep_workers: int = 1,
                 keep: int = KEEP_FINISHED) -> None:
        if threads < 1 or queue < 0 or keep < 1 or sweep_workers < 1:
            raise ValueError("need threads >= 1, queue >= 0, keep >= 1, sweep_workers >= 1")
        self.threads, self.sweep_workers = threads, sweep_workers
        super().__init__(threads, queue, keep)

    def submit_spec(self, spec: SweepSpec, track_id: str | None = None) -> str:
        """Queue a sweep of ``spec`` on ``sweep_workers`` processes; its id (Busy when
        full)."""
        return self.submit(sweep_task(spec, self.sweep_workers), spec.runs, track_id)

    def submit(self, task: SweepTask, total: int, track_id: str | None = None) -> str:
        """Queue ``task`` (of ``total`` runs); its id. Busy when ``queue`` sweeps already
        wait."""
        return self._submit(_Sweep(uuid.uuid4().hex, track_id, task, int(total)))

    def _call(self, job: _Sweep, task: SweepTask) -> SweepOutput:
        def progress(done: int, total: int) -> None:
            with self._cond:
                job.done, job.total = int(done), int(total)

        return task(SweepContext(self._stop, progress))

    def _succeed(self, job: _Sweep, output: SweepOutput) -> None:
        job.done, job.summary, job.runs = job.total, output.summary, output.runs

    def _view(self, job: _Sweep) -> SweepView:
        return SweepView(job.id, job.track_id, job.status, job.done, job.total, job.summary,
                         job.runs, job.error, job.created_s, job.finished_s)
