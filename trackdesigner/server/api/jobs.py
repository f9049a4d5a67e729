"""Simulations in a bounded worker pool (the flight itself is set up by
:mod:`trackdesigner.app.flight`, as for the CLI and the live flight).

``SimulationJobs(workers, queue)`` owns ``workers`` threads; at most ``queue`` jobs wait for
one (more raise :class:`~.errors.Busy`, 429). Submitting only appends to the queue, so it never
blocks the API. Jobs and their results live in memory: the last ``keep`` finished jobs, and of
their flight logs (about 13 MB for a 40 s flight) only as many as fit in ``log_budget_bytes``;
the oldest are evicted first.

The queue, the threads, the failures and the eviction are :class:`JobPool`'s, which the
sweeps' pool (:mod:`.sweep_jobs`) shares; :class:`SimulationJobs` adds the flight logs.

A job plans the trajectory and flies it (:func:`simulation_task`, through
:meth:`Simulation.run`); a planner or option error fails the job with the reason, it never
escapes as a 5xx.
"""

from __future__ import annotations

import io
import itertools
import logging
import re
import threading
import time
import uuid
from collections import OrderedDict, deque
from collections.abc import Callable, Iterator
from dataclasses import KW_ONLY, dataclass, field
from typing import Any, ClassVar, Generic, TypeVar

import numpy as np

from trackdesigner.app.flight import FlightSpec, new_simulation, plan_flight
from trackdesigner.app.summary import flight_summary
from trackdesigner.app.warmup import warm_up
from trackdesigner.core.errors import TrackDesignerError
from trackdesigner.core.track.model import Track
from trackdesigner.io.flightlog import flight_table
from trackdesigner.io.formats import finite_json
from trackdesigner.server.api.errors import Busy, NotFound

log = logging.getLogger(__name__)

JOB_ID = re.compile(r"^[0-9a-f]{32}$")
KEEP_FINISHED = 100
LOG_BUDGET_BYTES = 256 * 1024 * 1024
CSV_CHUNK_ROWS = 4096
CSV_FORMAT = "%.7g"  # as flightlog.write_flight_csv

QUEUED, RUNNING, DONE, FAILED = "queued", "running", "done", "failed"


# --- jobs --------------------------------------------------------------------------------

class Cancelled(Exception):
    """The pool shut down while the job ran."""


@dataclass(frozen=True, eq=False)
class FlightLog:
    """The CSV log of a flight: column names and the (M, C) table."""

    names: tuple[str, ...]
    table: np.ndarray

    @property
    def nbytes(self) -> int:
        return int(self.table.nbytes)

    def iter_csv(self, chunk_rows: int = CSV_CHUNK_ROWS) -> Iterator[str]:
        """The CSV text in pieces, identical to ``simulate --out``'s flight.csv."""
        yield ",".join(self.names) + "\n"
        for lo in range(0, self.table.shape[0], chunk_rows):
            buf = io.StringIO()
            np.savetxt(buf, self.table[lo:lo + chunk_rows], delimiter=",", fmt=CSV_FORMAT)
            yield buf.getvalue()


@dataclass(frozen=True, eq=False)
class JobOutput:
    metrics: dict[str, Any]
    log: FlightLog | None


@dataclass
class JobContext:
    """Handed to a running task: ``stop`` is set at shutdown; ``progress(fraction)``."""

    stop: threading.Event
    progress: Callable[[float], None]


Task = Callable[[JobContext], JobOutput]
T = TypeVar("T")  # a pool's task


@dataclass(frozen=True)
class JobView:
    """A consistent copy of a job's state for the routes."""

    id: str
    track_id: str | None
    status: str
    progress: float
    metrics: dict[str, Any] | None
    error: str | None
    log: FlightLog | None
    log_evicted: bool
    created_s: float
    finished_s: float | None


_SUBMISSION_ORDER = itertools.count()


@dataclass(eq=False)
class JobRecord(Generic[T]):
    """What every pool keeps of a job: its task (until it runs), status and times."""

    id: str
    track_id: str | None
    task: T | None
    _: KW_ONLY
    created_s: float = field(default_factory=time.time)
    order: int = field(default_factory=lambda: next(_SUBMISSION_ORDER))  # ties of created_s
    status: str = QUEUED
    error: str | None = None
    finished_s: float | None = None


@dataclass(eq=False)
class _Job(JobRecord[Task]):
    progress: float = 0.0
    metrics: dict[str, Any] | None = None
    log: FlightLog | None = None
    log_evicted: bool = False


def simulation_task(track: Track, spec: FlightSpec) -> Task:
    """Plan and fly ``track`` to the end; the metrics are ``simulate --json``'s."""

    def task(ctx: JobContext) -> JobOutput:
        def unless_stopped() -> None:
            if ctx.stop.is_set():
                raise Cancelled("cancelled: the server shut down")

        plan = plan_flight(track, spec)
        unless_stopped()
        start = warm_up(plan)  # the compile (first run) is not the flight's wall time
        sim = new_simulation(plan)
        result = sim.run(ctx.progress, before_step=unless_stopped)
        names, table = flight_table(result)
        metrics = flight_summary(result.metrics, track)
        metrics["startup_s"] = start.startup_s
        metrics["compile_s"] = start.compile_s
        return JobOutput(finite_json(metrics), FlightLog(tuple(names), table))

    return task


J = TypeVar("J", bound=JobRecord[Any])  # a pool's job record
R = TypeVar("R")  # what its tasks return
V = TypeVar("V")  # the routes' copy of a job


class JobPool(Generic[J, R, V]):
    """A bounded pool of threads running queued jobs, their results in memory.

    A subclass names its jobs (``noun``, in the messages; ``thread_prefix``), checks its
    arguments, submits its records with :meth:`_submit` and says how a task runs
    (:meth:`_call`), what a done job keeps (:meth:`_succeed`) and a copy of one
    (:meth:`_view`); :meth:`_trim` may drop more of the kept results.
    """

    noun: ClassVar[str] = "job"
    thread_prefix: ClassVar[str] = "trackdesigner-job"
    _log: ClassVar[logging.Logger] = log  # where an unexpected failure is logged

    def __init__(self, threads: int, queue: int, keep: int) -> None:
        self.max_queue, self.keep = queue, keep
        self._cond = threading.Condition()
        self._waiting: deque[J] = deque()
        self._jobs: dict[str, J] = {}
        self._finished: OrderedDict[str, None] = OrderedDict()  # oldest first
        self._idle = 0
        self._closed = False
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._worker, name=f"{self.thread_prefix}-{i}",
                                          daemon=True) for i in range(threads)]
        for t in self._threads:
            t.start()

    # -- what a subclass says --

    def _call(self, job: J, task: Any) -> R:
        """Run ``task`` for ``job`` (outside the lock)."""
        raise NotImplementedError

    def _succeed(self, job: J, output: R) -> None:
        """Keep a done job's ``output`` (holding the lock)."""
        raise NotImplementedError

    def _view(self, job: J) -> V:
        """A copy of ``job`` for the routes (holding the lock)."""
        raise NotImplementedError

    def _trim(self) -> None:
        """Drop more of the kept results (holding the lock): by default nothing."""

    # -- the API side (never blocks beyond the lock) --

    def _submit(self, job: J) -> str:
        """Queue ``job``; its id. Busy when ``queue`` jobs already wait."""
        with self._cond:
            if self._closed:
                raise Busy("the server is shutting down")
            if len(self._waiting) >= self.max_queue + self._idle:
                raise Busy(f"{len(self._waiting)} {self.noun}s are waiting (at most "
                           f"{self.max_queue}); try again later")
            self._jobs[job.id] = job
            self._waiting.append(job)
            self._cond.notify()
        return job.id

    def get(self, job_id: str) -> V:
        """The job's state; NotFound for a malformed or unknown (or evicted) id."""
        if not isinstance(job_id, str) or not JOB_ID.match(job_id):
            raise NotFound(self.noun, str(job_id)[:64])
        with self._cond:
            job = self._jobs.get(job_id)
            if job is None:
                raise NotFound(self.noun, job_id)
            return self._view(job)

    def list(self) -> list[V]:
        """All kept jobs, newest first."""
        with self._cond:
            jobs = sorted(self._jobs.values(), key=lambda j: j.order, reverse=True)
            return [self._view(j) for j in jobs]

    def counts(self) -> dict[str, int]:
        with self._cond:
            out = {QUEUED: 0, RUNNING: 0, DONE: 0, FAILED: 0}
            for j in self._jobs.values():
                out[j.status] += 1
            return out

    def shutdown(self, timeout_s: float = 10.0) -> None:
        """Cancel waiting jobs, stop running ones when they next look at ``stop``, join the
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

    def _run(self, job: J, task: Any) -> None:
        output, error = None, None
        try:
            assert task is not None
            output = self._call(job, task)
        except Cancelled as exc:
            error = str(exc)
        except TrackDesignerError as exc:
            error = str(exc)
        except Exception as exc:  # a bug (or a broken process pool): the job fails
            self._log.exception("%s %s failed", self.noun, job.id)
            error = f"internal error: {type(exc).__name__}: {exc}"
        with self._cond:
            self._finish(job, output, error)

    def _finish(self, job: J, output: R | None, error: str | None) -> None:
        """Record the outcome and evict old results (holding the lock)."""
        job.task = None
        job.finished_s = time.time()
        if output is not None and error is None:
            job.status = DONE
            self._succeed(job, output)
        else:
            job.status, job.error = FAILED, error or "failed"
        self._finished[job.id] = None
        while len(self._finished) > self.keep:
            old, _ = self._finished.popitem(last=False)
            self._jobs.pop(old, None)
        self._trim()


class SimulationJobs(JobPool[_Job, JobOutput, JobView]):
    """A bounded pool of simulation threads with the jobs' results in memory."""

    noun = "simulation"
    thread_prefix = "trackdesigner-sim"

    def __init__(self, workers: int, queue: int, *, keep: int = KEEP_FINISHED,
                 log_budget_bytes: int = LOG_BUDGET_BYTES) -> None:
        if workers < 1 or queue < 0 or keep < 1 or log_budget_bytes < 0:
            raise ValueError("need workers >= 1, queue >= 0, keep >= 1, log budget >= 0")
        self.workers, self.log_budget_bytes = workers, log_budget_bytes
        super().__init__(workers, queue, keep)

    def submit(self, task: Task, track_id: str | None = None) -> str:
        """Queue ``task``; its id. Busy when ``queue`` jobs already wait."""
        return self._submit(_Job(uuid.uuid4().hex, track_id, task))

    def _call(self, job: _Job, task: Task) -> JobOutput:
        def progress(fraction: float) -> None:
            with self._cond:
                job.progress = min(1.0, max(0.0, float(fraction)))

        return task(JobContext(self._stop, progress))

    def _succeed(self, job: _Job, output: JobOutput) -> None:
        job.progress, job.metrics, job.log = 1.0, output.metrics, output.log

    def _view(self, job: _Job) -> JobView:
        return JobView(job.id, job.track_id, job.status, job.progress, job.metrics, job.error,
                       job.log, job.log_evicted, job.created_s, job.finished_s)

    def _trim(self) -> None:
        """The newest jobs keep their logs, as many as fit in ``log_budget_bytes``."""
        used = 0
        for jid in reversed(self._finished):
            j = self._jobs[jid]
            if j.log is None:
                continue
            if used + j.log.nbytes > self.log_budget_bytes:
                j.log, j.log_evicted = None, True
            else:
                used += j.log.nbytes
