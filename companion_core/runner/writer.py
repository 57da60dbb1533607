"""The writer: the only code that touches the sink, fed by the row loop through a queue.

A slow SD card can stall ``write(2)`` or ``fsync(2)`` for seconds; the row loop must keep its
deadlines through that, so it only appends to a bounded queue (``submit`` never blocks) and
this thread does the I/O. When the queue is full, rows are dropped and counted rather than
delaying the next tick; session ends are never dropped.

It also owns the disk-trouble episode: when a file cannot start (budget short) or the disk
fills while writing, the file is closed cleanly, the problem is logged and sent as STATUSTEXT
once, and a new file is tried every ``retry_interval`` seconds of row time until it works.

Wake-ups: a row is not handed over at once unless the sink wants it (its ``sync_due()`` says
when its next write will sync the file): the thread is woken by the row that makes the sink
sync (once per ``log.fsync_interval`` at the defaults, a batch of rows each time), by the first
row of a session (its file opens at once), by an end, and once rows have been held for half the
sink's ``fsync_interval`` (``HOLD_SHARE``; ``MAX_HOLD`` s at most). What a power cut can cost is
unchanged (``fsync_interval``); a crash of the process itself (kill -9) loses the rows held:
half an interval, so less than a power cut even when the thread is woken late.

Secondary sinks (``log.sinks`` after the first) each get a writer of their own, a *follower*
of the primary's: it is handed each row and each end only after the primary's sink carried
it out, through its own bounded queue, so it can read the row from the primary's file and can
never hold the primary up.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import threading
from typing import Any

from companion_core.sinks.base import (
    DiskBudgetError,
    DiskFullError,
    Row,
    Session,
    Sink,
    SinkError,
    SinkFile,
    StatusNotifier,
)

log = logging.getLogger("companion.writer")

MAV_SEVERITY_ERROR = 3
MAV_SEVERITY_NOTICE = 5
MAX_HOLD = 1.0
"""Longest time (s of row time) a row waits in the queue before the thread is woken for it."""
HOLD_SHARE = 0.5
"""Rows wait at most this share of the sink's ``fsync_interval`` (its attribute, when it has
one): what a kill -9 loses stays well inside what the interval promises for a power cut."""


@dataclasses.dataclass(frozen=True)
class _Write:
    session: Session
    row: Row


@dataclasses.dataclass(frozen=True)
class _End:
    session: Session
    reason: str
    metadata: dict[str, Any]


class Writer:
    """Runs sink calls in order, in a thread (``threaded``) or inline (deterministic tests).

    ``max_pending`` bounds the rows waiting in the queue.
    """

    def __init__(
        self,
        sink: Sink,
        *,
        threaded: bool = True,
        retry_interval: float = 10.0,
        max_pending: int = 256,
        notify: StatusNotifier | None = None,
        primary: bool = True,
    ) -> None:
        self.sink = sink
        self.primary = primary
        self.followers: list[Writer] = []  # secondary sinks' writers, fed after this one
        if notify is not None:
            sink.notify = notify  # the sink's own news (the budget) reaches the ground station
        self.threaded = threaded
        self.retry_interval = retry_interval
        self.max_pending = max_pending
        self.notify: StatusNotifier = notify or (lambda text, severity: None)
        self._queue: collections.deque[_Write | _End] = collections.deque()
        self._pending = 0
        self._ready = False  # the thread has something to do now (else rows are held)
        self._wake_at = -math.inf  # row time from which a queued row wakes the thread
        self._held_since: float | None = None  # row time of the oldest row held
        self._hold = self._hold_limit()  # how long (row time) rows may be held
        self._queued_session: Session | None = None
        self.wakes = 0  # times the thread was woken with work
        self._cond = threading.Condition()
        self._stopping = False
        self._thread: threading.Thread | None = None
        # Read by the row loop and the status view (plain attributes, replaced atomically).
        self.file: SinkFile | None = None
        self.files: list[str] = []  # every file started in this run, in order
        self.dropped_queue = 0  # rows dropped because the writer was behind
        self.dropped_disk = 0  # rows not written because of disk trouble
        self.trouble: str | None = None  # the current disk problem, if any
        self.disk_full = False  # the problem is a full disk (else another write error)
        self._open: Session | None = None
        self._file_of: dict[int, str] = {}  # session number -> its latest file name
        self._retry_at: float | None = None
        self._episode_drops = 0
        self._queue_full_logged = False

    # --- the row loop's side --------------------------------------------------------------------

    def write(self, session: Session, row: Row) -> bool:
        """Queue a row; False (and counted) when the writer is too far behind. Never blocks."""
        if not self.threaded:
            self._handle(_Write(session, row))
            return True
        with self._cond:
            if self._pending >= self.max_pending:
                self.dropped_queue += 1
                if not self._queue_full_logged:
                    log.warning("%s: %d rows waiting, dropping rows until it catches up",
                                "the disk is too slow" if self.primary
                                else f"the {self.sink.name} sink is behind", self._pending)
                    self._queue_full_logged = True
                return False
            self._queue.append(_Write(session, row))
            self._pending += 1
            if self._held_since is None:
                self._held_since = row.monotonic
            if (row.monotonic >= self._wake_at or session is not self._queued_session
                    or row.monotonic - self._held_since >= self._hold
                    or self._pending >= self.max_pending // 2):
                self._ready = True
                self._cond.notify()
            self._queued_session = session
        return True

    def end(self, session: Session, reason: str, metadata: dict[str, Any]) -> None:
        """Close the session's file (if it has one) with ``reason``; never dropped."""
        command = _End(session, reason, metadata)
        if not self.threaded:
            self._handle(command)
            return
        with self._cond:
            self._queue.append(command)
            self._ready = True
            self._cond.notify()

    # --- thread -----------------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is None:
            getattr(self.sink, "start", lambda: None)()  # a duck-typed sink may lack it
        if self.threaded and self._thread is None:
            name = ("companion-writer" if self.primary
                    else f"companion-sink-{getattr(self.sink, 'name', 'extra')}")
            self._thread = threading.Thread(target=self._run, name=name, daemon=True)
            self._thread.start()
        elif not self.threaded:
            self._thread = threading.current_thread()  # started: sink.start() only once

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._ready and not self._stopping:
                    self._cond.wait()
                if not self._queue and self._stopping:
                    return
                batch = list(self._queue)
                self._queue.clear()
                self._pending = 0
                self._ready = False
                self._held_since = None
                self._queue_full_logged = False
                self.wakes += 1
            for command in batch:
                try:
                    self._handle(command)
                except Exception:  # a sink bug must not kill the writer: the next file may work
                    log.exception("sink error")
                    self._open = None
                    self.file = None
            due = self._sync_due()
            with self._cond:
                self._wake_at = due

    def _hold_limit(self) -> float:
        interval = getattr(self.sink, "fsync_interval", None)  # a duck-typed sink may lack it
        if not isinstance(interval, int | float) or interval <= 0:
            return MAX_HOLD
        return min(MAX_HOLD, interval * HOLD_SHARE)

    def _sync_due(self) -> float:
        """Row time from which a row is handed over at once: when the sink's next write syncs
        (``-inf``, every row, for a sink that does not say or has no file open)."""
        sync_due = getattr(self.sink, "sync_due", None)  # a duck-typed sink may lack it
        due = sync_due() if sync_due is not None and self._open is not None else None
        return -math.inf if due is None else due

    def stop(self, timeout: float = 1.5) -> bool:
        """Drain the queue, close the file, shut the sink down and stop it; False if the disk
        did not finish within ``timeout``."""
        finished = self._drain(timeout)
        for follower in self.followers:
            follower.stop(timeout)
        if self._thread is not None:
            try:
                getattr(self.sink, "stop", lambda timeout: None)(timeout)
            except Exception:
                log.exception("stopping the %s sink failed", self.sink.name)
        return finished

    def _drain(self, timeout: float) -> bool:
        if self.threaded and self._thread is not None:
            with self._cond:
                self._stopping = True
                self._cond.notify()
            self._thread.join(timeout)
            if self._thread.is_alive():
                if self.primary:
                    log.error("the disk did not finish writing within %.1f s; the last file "
                              "will be repaired at the next start", timeout)
                else:
                    log.warning("the %s sink did not finish within %.1f s", self.sink.name,
                                timeout)
                return False
        self._close_open("stopped", {})
        shutdown = getattr(self.sink, "shutdown", None)  # a duck-typed sink may lack it
        try:
            if shutdown is not None:
                shutdown()
        except SinkError as exc:
            log.error("finishing the log failed: %s", exc)
        return True

    def _forward(self, command: _Write | _End) -> None:
        """Hand what this writer's sink has done to the followers (never blocks)."""
        for follower in self.followers:
            if isinstance(command, _Write):
                follower.write(command.session, command.row)
            else:
                follower.end(command.session, command.reason, command.metadata)

    # --- the work -------------------------------------------------------------------------------

    def _handle(self, command: _Write | _End) -> None:
        if isinstance(command, _End):
            if self._open is command.session:
                self._close_open(command.reason, command.metadata)
                self._forward(command)
            return
        session, row = command.session, command.row
        if self._open is not session:
            self._close_open("superseded", {})
            if self._start(session, row):
                self._forward(command)
            return
        try:
            self.sink.write(row)
        except SinkError as exc:
            self._open = None
            self.file = None
            self._trouble(exc, row)
            return
        before, self.file = self.file, self.sink.current
        if self.file is not None and before is not None and self.file.path != before.path:
            # the sink continued the session in a new file (the disk budget)
            self._file_of[session.number] = self.file.path.name
            self.files.append(self.file.path.name)
            log.info("%s continues in %s (disk budget)", before.path.name, self.file.path.name)
        self._forward(command)

    def _start(self, session: Session, row: Row) -> bool:
        """Open a file for ``session`` with ``row``; whether it worked."""
        if self._retry_at is not None and row.monotonic < self._retry_at:
            self.dropped_disk += 1
            self._episode_drops += 1
            return False
        previous = self._file_of.get(session.number)
        continues = session.metadata.get("continues_session")
        if previous is None and isinstance(continues, int):
            previous = self._file_of.get(continues)
        if previous:
            session.metadata["continues"] = previous
        try:
            opened = self.sink.open(session, row)
        except SinkError as exc:
            self._trouble(exc, row)
            return False
        self._open = session
        self.file = opened
        self._file_of[session.number] = opened.path.name
        self.files.append(opened.path.name)
        if self.trouble is not None:
            log.info("logging resumed in %s; %d rows could not be written while it was "
                     "stopped", opened.path.name, self._episode_drops)
            self.notify("Companion: logging resumed", MAV_SEVERITY_NOTICE)
        elif self.primary:
            log.info("logging to %s (%s)", opened.path, session.reason)
        self.trouble = None
        self._retry_at = None
        self._episode_drops = 0
        return True

    def _trouble(self, error: SinkError, row: Row) -> None:
        self.dropped_disk += 1
        self._episode_drops += 1
        self._retry_at = row.monotonic + self.retry_interval
        if self.trouble is None:
            what = "not logging" if self.primary else f"the {self.sink.name} sink stopped"
            log.error("%s: %s; retrying every %.0f s", what, error, self.retry_interval)
            self.disk_full = isinstance(error, DiskBudgetError | DiskFullError)
            what = "disk full" if self.disk_full else "log write error"
            if self.primary:
                self.notify(f"Companion: {what}, logging stopped", MAV_SEVERITY_ERROR)
        self.trouble = str(error)

    def _close_open(self, reason: str, metadata: dict[str, Any]) -> None:
        if self._open is None:
            return
        self._open = None
        try:
            self.sink.close(reason, metadata)
        except SinkError as exc:
            log.error("closing the log failed: %s", exc)
        if self.file is not None and self.primary:
            log.info("closed %s: %d rows (%s)", self.file.path.name, self.file.rows, reason)
        self.file = None
