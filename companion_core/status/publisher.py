"""The status publisher: an ``on_tick`` hook of the runner that keeps ``status.json`` current.

The hook itself only counts the ticks: a small thread of its own wakes once per interval (half
a row period off the row deadlines), builds the document from :meth:`Runner.status` and writes
the file, so the row loop never waits for it. It publishes only when the row loop ticked since
the last document, so a hung loop stops updating the file and readers see it go stale (as the
systemd watchdog would).

A second `companion log` of the same user would write the same file: the first holds an
``flock`` on ``status.lock`` beside it, and the second publishes nothing (and says so once)
until the first is gone. A directory that cannot be written is reported once and retried at
every interval; logging goes on either way.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import functools
import json
import logging
import math
import os
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from companion_core.clock import SYSTEM_CLOCK
from companion_core.readings import Column
from companion_core.runner.core import Runner, RunnerStatus, SensorStatus, TickInfo
from companion_core.sinks.files import list_logs
from companion_core.status.channel import (
    FORMAT,
    LOCK_NAME,
    SCHEMA,
    boot_id,
    prepare_directory,
    status_file,
    write_atomic,
)
from companion_core.stopflag import StopFlag

log = logging.getLogger("companion.status")

INTERVAL_S = 1.0
"""Seconds between two status documents; 0 or less turns publishing off."""
USAGE_INTERVAL_S = 10.0
"""Seconds between two sums of the logs' sizes (a directory listing): disk use moves slowly."""

_SENSOR_FIELDS = {f.name for f in dataclasses.fields(SensorStatus)} | {"counts"}


@functools.lru_cache(maxsize=16)
def _extra_fields(kind: type) -> tuple[str, ...]:
    """Fields a later SensorStatus (a subclass) carries beyond those the document names."""
    return tuple(f.name for f in dataclasses.fields(kind) if f.name not in _SENSOR_FIELDS)


_PLAIN_TYPES = (bool, int, str, type(None))


def _plain(value: Any) -> Any:
    """A JSON-safe scalar: non-finite floats become None, other objects their text."""
    if value.__class__ in _PLAIN_TYPES:
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, bool | int | str):
        return value
    return str(value)


@functools.lru_cache(maxsize=1024)
def _column_entry(column: Column) -> tuple[tuple[str, Any], ...]:
    """The constant part of one value's entry: a column's name, field, unit and type."""
    return (("name", column.header), ("field", column.field), ("unit", column.unit),
            ("type", column.type))


def _round(value: float | None, digits: int = 3) -> float | None:
    return None if value is None else round(value, digits)


def sensor_document(sensor: SensorStatus) -> dict[str, Any]:
    """One sensor: identity, health, age, values with units, and any counters it reports."""
    entry: dict[str, Any] = {
        "group": sensor.group, "chip": sensor.chip, "where": sensor.where,
        "health": sensor.health, "age_s": _round(sensor.age), "error": sensor.error or None,
        "values": [{**dict(_column_entry(column)), "value": _plain(value)}
                   for column, value in sensor.values],
    }
    # The fault counters (glitches, outages, ...), and any scalar a later SensorStatus carries.
    counts = sensor.counts
    extra = dict(counts) if isinstance(counts, dict) else {}
    for name in _extra_fields(type(sensor)):
        extra[name] = getattr(sensor, name)
    entry["counts"] = {k: _plain(v) for k, v in extra.items()
                       if isinstance(v, bool | int | float | str) or v is None}
    return entry


def status_document(
    status: RunnerStatus, runner: Runner, *, simulated: bool, disk: dict[str, Any],
    running: bool = True, reason: str | None = None, interval: float = INTERVAL_S,
) -> dict[str, Any]:
    """The status document (schema 1, ``docs/web.md``) of one :class:`RunnerStatus`."""
    settings = runner.settings.log
    file = status.file
    link: dict[str, Any] | None = None
    if status.link is not None:
        error = getattr(runner.source, "last_error", None)
        link = {
            "state": str(status.link.state), "armed": status.link.armed,
            "vehicle": {k: _plain(v) for k, v in (status.link.vehicle or {}).items()},
            "error": error if isinstance(error, str) else None,
            "messages": [{"group": group, "age_s": _round(age), "rate_hz": round(rate, 2)}
                         for group, age, rate in status.telemetry],
        }
    return {
        "format": FORMAT, "schema": SCHEMA, "running": running, "reason": reason,
        "pid": os.getpid(), "boot_id": boot_id(), "monotonic": time.monotonic(),
        "utc": datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z"),
        "interval_s": interval, "simulated": simulated,
        "state": status.state if running else "stopped", "uptime_s": round(status.uptime, 1),
        "log": {
            "directory": str(settings.directory),
            "file": file.path.name if file is not None else None,
            "rows": file.rows if file is not None else None,
            "last_file": runner.writer.files[-1] if runner.writer.files else None,
            "files_this_run": status.files, "rows_dropped": status.rows_dropped,
            "missed_ticks": status.missed_ticks, "trouble": status.trouble,
            "rate_hz": settings.rate, "when": settings.when,
        },
        "disk": disk,
        "sensors": [sensor_document(s) for s in status.sensors],
        "link": link,
    }


class StatusPublisher:
    """Writes the runner's status to ``path`` every ``interval`` seconds of the row loop.

    ``threaded=False`` writes from :meth:`on_tick` itself (for runs driven by
    :meth:`Runner.advance`, which have no threads).
    """

    def __init__(self, runner: Runner, path: Path, *, interval: float = INTERVAL_S,
                 simulated: bool = False, threaded: bool = True) -> None:
        self.runner = runner
        self.path = path
        self.interval = interval
        self.simulated = simulated
        self.threaded = threaded
        self.published = 0
        self._due: float | None = None  # the next document's tick (threaded=False)
        self._ticks = 0  # row-loop ticks seen (threaded): the thread publishes while it grows
        self._stop = StopFlag()
        self._thread: threading.Thread | None = None
        self._lock_fd: int | None = None
        self._problem: str | None = None
        self._usage: tuple[float, int, int] | None = None  # when, bytes, files
        self._publish_lock = threading.Lock()

    @property
    def enabled(self) -> bool:
        return self.interval > 0

    # --- the hook ------------------------------------------------------------------------------

    def on_tick(self, tick: TickInfo) -> None:
        if not self.enabled:
            return
        if not self.threaded:
            if self._due is None or tick.monotonic >= self._due:
                self._due = tick.monotonic + self.interval
                self.publish()
            return
        self._ticks += 1
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="status-publisher",
                                            daemon=True)
            self._thread.start()

    def _run(self) -> None:
        """Publish every ``interval`` s, half a row period off the row deadlines (when the
        other threads are asleep, so this one never waits for the interpreter lock), and only
        while the row loop ticks: a hung loop stops the updates."""
        published = 0
        due = time.monotonic()
        while not self._stop.wait(max(0.0, due - time.monotonic())):
            if self._ticks != published:
                published = self._ticks
                self.publish()
            now = time.monotonic()
            due = max(due + self.interval, now + self.interval / 2)
            schedule = self.runner.schedule
            if schedule.started and self.runner.clock is SYSTEM_CLOCK:
                due = schedule.nearest(due, -schedule.period / 2)

    # --- writing -------------------------------------------------------------------------------

    def publish(self, *, running: bool = True, reason: str | None = None) -> bool:
        """Write one document now; False when it could not be (reported once per episode)."""
        with self._publish_lock:
            try:
                if not self._hold_lock():
                    return False
                document = status_document(
                    self.runner.status(), self.runner, simulated=self.simulated,
                    disk=self._disk(), running=running, reason=reason, interval=self.interval)
                payload = json.dumps(document, ensure_ascii=False, allow_nan=False,
                                     separators=(",", ":")).encode()
                write_atomic(self.path, payload)
            except OSError as exc:
                self._report(f"the status file {self.path} cannot be written "
                             f"({exc.strerror or exc}); `companion web` will show the service "
                             "as not running, logging goes on")
                return False
            except Exception:  # a status must never stop the service
                if self._problem != "internal":
                    log.exception("building the status document failed")
                    self._problem = "internal"
                return False
            if self._problem is not None:
                log.info("status published again to %s", self.path)
                self._problem = None
            self.published += 1
            return True

    def _report(self, problem: str) -> None:
        if self._problem != problem:
            log.warning("%s", problem)
            self._problem = problem

    def _hold_lock(self) -> bool:
        if self._lock_fd is not None:
            return True
        prepare_directory(self.path.parent)
        fd = os.open(self.path.parent / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            self._report(f"status not published: another `companion log` (pid {holder}) "
                         f"publishes to {self.path}")
            return False
        except BaseException:
            os.close(fd)
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._lock_fd = fd
        return True

    def _disk(self) -> dict[str, Any]:
        settings = self.runner.settings.log
        directory = Path(settings.directory)
        disk: dict[str, Any] = {
            "free_bytes": None, "total_bytes": None, "logs_bytes": None, "logs": None,
            "min_free_bytes": int(settings.min_free),
            "max_total_bytes": None if settings.max_total is None else int(settings.max_total),
            "max_files": settings.max_files,
        }
        with contextlib.suppress(OSError):
            st = os.statvfs(directory)
            disk["free_bytes"] = st.f_bavail * st.f_frsize
            disk["total_bytes"] = st.f_blocks * st.f_frsize
        now = time.monotonic()
        if self._usage is None or now - self._usage[0] >= USAGE_INTERVAL_S:
            with contextlib.suppress(OSError):
                logs = list_logs(directory)
                self._usage = (now, sum(f.size for f in logs), len(logs))
        if self._usage is not None:
            disk["logs_bytes"], disk["logs"] = self._usage[1], self._usage[2]
        return disk

    # --- the end -------------------------------------------------------------------------------

    def close(self, reason: str = "stopped") -> None:
        """Stop the thread, publish that the service stopped, and let go of the lock."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.enabled and self._lock_fd is not None:
            self.publish(running=False, reason=reason)
        if self._lock_fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._lock_fd)
            self._lock_fd = None


def attach_status_publisher(runner: Runner, *, simulated: bool = False,
                            path: Path | None = None) -> StatusPublisher:
    """A publisher for ``runner`` to the default status file, hooked into its row loop."""
    publisher = StatusPublisher(runner, path or status_file(), interval=INTERVAL_S,
                                simulated=simulated, threaded=runner.threaded)
    runner.on_tick.append(publisher.on_tick)
    return publisher
