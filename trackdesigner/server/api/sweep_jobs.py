"""Randomised sweeps in a bounded pool (the sweep itself is
:func:`trackdesigner.app.sweep.run_sweep`, as for the CLI), in the image of
:mod:`.jobs`'s simulation pool.

``SweepJobs(threads, queue, sweep_workers=...)`` owns ``threads`` threads (one sweep at a time
by default); at most ``queue`` sweeps wait for one (more raise :class:`~.errors.Busy`, 429).
Each sweep runs its runs with the process backend on ``sweep_workers`` processes (1: in the
pool's thread, one after the other). Jobs and their results live in memory: the last
``keep`` finished sweeps, oldest evicted first. A bad option (e.g. a mass range the vehicle
cannot fly) fails the job with the reason; shutting down cancels the waiting sweeps and stops
a running one after its current run.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
import uuid
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from trackdesigner.app.sweep import SweepSpec, run_sweep
from trackdesigner.core.errors import TrackDesignerError
from trackdesigner.io.formats import finite_json
from trackdesigner.server.api.errors import Busy, NotFound
from trackdesigner.server.api.jobs import DONE, FAILED, JOB_ID, QUEUED, RUNNING, Cancelled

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


_ORDER = itertools.count()


@dataclass(eq=False)
class _Sweep:
    id: str
    track_id: str | None
    task: SweepTask | None
    total: int
    created_s: float = field(default_factory=time.time)
    order: int = field(default_factory=lambda: next(_ORDER))
    status: str = QUEUED
    done: int = 0
    summary: dict[str, Any] | None = None
    runs: list[dict[str, Any]] | None = None
    error: str | None = None
    finished_s: float | None = None

    def view(self) -> SweepView:
        return SweepView(self.id, self.track_id, self.status, self.done, self.total,
                         self.summary, self.runs, self.error, self.created_s, self.finished_s)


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


class SweepJobs:
    """A bounded pool of sweep threads with the sweeps' results in memory."""

    def __init__(self, threads: int = 1, queue: int = DEFAULT_QUEUE, *, sweep_workers: int = 1,
                 keep: int = KEEP_FINISHED) -> None:
        if threads < 1 or queue < 0 or keep < 1 or sweep_workers < 1:
            raise ValueError("need threads >= 1, queue >= 0, keep >= 1, sweep_workers >= 1")
        self.threads, self.max_queue, self.keep = threads, queue, keep
        self.sweep_workers = sweep_workers
        self._cond = threading.Condition()
        self._waiting: deque[_Sweep] = deque()
        self._jobs: dict[str, _Sweep] = {}
        self._finished: OrderedDict[str, None] = OrderedDict()  # oldest first
        self._idle = 0
        self._closed = False
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._worker, name=f"trackdesigner-sweep-{i}",
                                          daemon=True) for i in range(threads)]
        for t in self._threads:
            t.start()

    # -- the API side (never blocks beyond the lock) --

    def submit_spec(self, spec: SweepSpec, track_id: str | None = None) -> str:
        """Queue a sweep of ``spec`` on ``sweep_workers`` processes; its id (Busy when
        full)."""
        return self.submit(sweep_task(spec, self.sweep_workers), spec.runs, track_id)

    def submit(self, task: SweepTask, total: int, track_id: str | None = None) -> str:
        """Queue ``task`` (of ``total`` runs); its id. Busy when ``queue`` sweeps already
        wait."""
        job = _Sweep(uuid.uuid4().hex, track_id, task, int(total))
        with self._cond:
            if self._closed:
                raise Busy("the server is shutting down")
            if len(self._waiting) >= self.max_queue + self._idle:
                raise Busy(f"{len(self._waiting)} sweeps are waiting (at most "
                           f"{self.max_queue}); try again later")
            self._jobs[job.id] = job
            self._waiting.append(job)
            self._cond.notify()
        return job.id

    def get(self, job_id: str) -> SweepView:
        """The sweep's state; NotFound for a malformed or unknown (or evicted) id."""
        if not isinstance(job_id, str) or not JOB_ID.match(job_id):
            raise NotFound("sweep", str(job_id)[:64])
        with self._cond:
            job = self._jobs.get(job_id)
            if job is None:
                raise NotFound("sweep", job_id)
            return job.view()

    def list(self) -> list[SweepView]:
        """All kept sweeps, newest first."""
        with self._cond:
            jobs = sorted(self._jobs.values(), key=lambda j: j.order, reverse=True)
            return [j.view() for j in jobs]

    def counts(self) -> dict[str, int]:
        with self._cond:
            out = {QUEUED: 0, RUNNING: 0, DONE: 0, FAILED: 0}
            for j in self._jobs.values():
                out[j.status] += 1
            return out

    def shutdown(self, timeout_s: float = 10.0) -> None:
        """Cancel waiting sweeps, stop running ones after their current run, join the
        threads."""
        with self._cond:
            self._closed = True
            self._stop.set()
            while self._waiting:
                self._finish(self._waiting.popleft(), None, "cancelled: the server shut down")
            self._cond.notify_all()
        deadline = time.monotonic() + timeout_s
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))

    # -- the worker side --

    def _worker(self) -> None:
        while True:
            with self._cond:
                self._idle += 1
                while not self._waiting and not self._closed:
                    self._cond.wait()
                self._idle -= 1
                if self._closed:
                    return
                job = self._waiting.popleft()
                job.status = RUNNING
                task, job.task = job.task, None
            self._run(job, task)

    def _run(self, job: _Sweep, task: SweepTask | None) -> None:
        def progress(done: int, total: int) -> None:
            with self._cond:
                job.done, job.total = int(done), int(total)

        output, error = None, None
        try:
            assert task is not None
            output = task(SweepContext(self._stop, progress))
        except Cancelled as exc:
            error = str(exc)
        except TrackDesignerError as exc:
            error = str(exc)
        except Exception as exc:  # a bug (or a broken process pool): the job fails
            log.exception("sweep %s failed", job.id)
            error = f"internal error: {type(exc).__name__}: {exc}"
        with self._cond:
            self._finish(job, output, error)

    def _finish(self, job: _Sweep, output: SweepOutput | None, error: str | None) -> None:
        """Record the outcome and evict old results (holding the lock)."""
        job.task = None
        job.finished_s = time.time()
        if output is not None and error is None:
            job.status, job.done = DONE, job.total
            job.summary, job.runs = output.summary, output.runs
        else:
            job.status, job.error = FAILED, error or "failed"
        self._finished[job.id] = None
        while len(self._finished) > self.keep:
            old, _ = self._finished.popitem(last=False)
            self._jobs.pop(old, None)
