"""What a long step is doing, on stderr: a status line on a terminal, plain lines off one.

The planning (core, through the app layer's callbacks) reports each round of its longer
steps (:data:`~trackdesigner.core.planning.timing.Status`), the race line its fraction
(:data:`~trackdesigner.core.planning.race.Progress`), a sweep its finished runs, the
simulator's start-up the kernel it compiles. :class:`StatusLine` shows the latest message
with the time the step has taken, and a heartbeat thread shows it again every ``every_s``,
so no step is silent for longer than that, not even one that does not call back (a numba
compile, one long QP). A step quicker than ``first_s`` (1 s) shows nothing.
"""

from __future__ import annotations

import shutil
import sys
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import TextIO

TERMINAL_EVERY_S = 2.0  # a terminal's status line is redrawn this often
LINES_EVERY_S = 3.0  # off a terminal, at most one line this often (a wait over 5 s prints)
FIRST_S = 1.0  # the first showing: a step quicker than this shows nothing
TICK_S = 0.25  # the heartbeat's poll


class StatusLine:
    """The latest message of a step, shown every ``every_s`` (s) with the step's elapsed time.

    Call it with a message (a :data:`~trackdesigner.core.planning.timing.Status`); use
    :meth:`progress` as a race line's progress callback. ``tty``: redraw one line (``\\r``)
    and clear it at the end; else one line per showing. ``heartbeat=False`` starts no thread
    (then :meth:`tick` shows what is due; tests drive it with ``clock``). The first showing
    comes ``first_s`` after the start (sooner than the period: the step before may have
    been silent, e.g. the imports)."""

    def __init__(self, stream: TextIO | None = None, *, tty: bool | None = None,
                 every_s: float | None = None, clock: Callable[[], float] = time.monotonic,
                 heartbeat: bool = True, first: str = "", first_s: float = FIRST_S
                 ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(tty if tty is not None else self.stream.isatty())
        self.every_s = every_s if every_s is not None else (
            TERMINAL_EVERY_S if self.tty else LINES_EVERY_S)
        self.clock = clock
        self.message = first
        self.started = clock()
        self.last_shown = self.started - self.every_s + min(first_s, self.every_s)
        self.shown = 0  # lines (or redraws) written
        self._width = 0  # of the status line drawn (tty)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if heartbeat:
            self._thread = threading.Thread(target=self._beat, name="status-heartbeat",
                                            daemon=True)
            self._thread.start()

    def __call__(self, message: str) -> None:
        """The step's new message (shown now if a showing is due)."""
        with self._lock:
            self.message = message
        self.tick()

    def progress(self, fraction: float, message: str) -> None:
        """A race line's progress callback: the message with the percentage done."""
        self(f"race line {100 * fraction:3.0f} %: {message}")

    def tick(self) -> None:
        """Show the message if ``every_s`` passed since the last showing (or the start)."""
        with self._lock:
            now = self.clock()
            if now - self.last_shown < self.every_s or not self.message:
                return
            self.last_shown = now
            text = f"{self.message} ({now - self.started:.0f} s)"
            if self.tty:
                cols = max(20, shutil.get_terminal_size((100, 20)).columns - 1)
                text = text[:cols]
                pad = " " * max(0, self._width - len(text))
                self.stream.write("\r" + text + pad)
                self._width = len(text)
            else:
                self.stream.write(text + "\n")
            self.stream.flush()
            self.shown += 1

    def close(self) -> None:
        """Stop the heartbeat; on a terminal, clear the line."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        with self._lock:
            if self.tty and self._width:
                self.stream.write("\r" + " " * self._width + "\r")
                self.stream.flush()
                self._width = 0

    def _beat(self) -> None:
        while not self._stop.wait(TICK_S):
            try:
                self.tick()
            except (OSError, ValueError):  # the stream went away: stop showing
                return

    def __enter__(self) -> StatusLine:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class Silent:
    """A :class:`StatusLine` that shows nothing (``--json``)."""

    shown = 0

    def __call__(self, message: str) -> None:
        return None

    def progress(self, fraction: float, message: str) -> None:
        return None

    def close(self) -> None:
        return None

    def __enter__(self) -> Silent:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        return None


def status_line(show: bool, first: str = "") -> StatusLine | Silent:
    """A status line on stderr if ``show`` (else one that shows nothing)."""
    return StatusLine(first=first) if show else Silent()
