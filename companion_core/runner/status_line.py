"""The status line of a service without a terminal: one log line every ``status_interval``
seconds (the live view is :mod:`companion_core.runner.view`, rich, for a terminal only)."""

from __future__ import annotations

import logging

from companion_core.runner.core import Runner, RunnerStatus, TickInfo

log = logging.getLogger("companion.status")


def status_line(status: RunnerStatus) -> str:
    """One line: state, file and rows, sensors' health, link."""
    where = (f"{status.file.path.name} {status.file.rows} rows" if status.file
             else "no file open")
    healthy = sum(1 for s in status.sensors if s.health == "ok")
    bad = [f"{s.group} {s.health}" for s in status.sensors if s.health != "ok"]
    sensors = f"sensors {healthy}/{len(status.sensors)} ok"
    if bad:
        sensors += f" ({', '.join(bad)})"
    link = "no autopilot link" if status.link is None else f"link {status.link.state}"
    if status.link is not None and status.link.problem:
        link += f" ({status.link.problem})"
    parts = [status.state, where, sensors, link, f"{status.files} files this run"]
    if status.rows_dropped:
        parts.append(f"{status.rows_dropped} rows dropped")
    if status.trouble:
        parts.append(f"NOT LOGGING: {status.trouble}")
    return " | ".join(parts)


class StatusLogger:
    """An ``on_tick`` hook logging :func:`status_line` every ``interval`` seconds."""

    def __init__(self, runner: Runner, interval: float) -> None:
        self.runner = runner
        self.interval = interval
        self._next: float | None = None

    def __call__(self, tick: TickInfo) -> None:
        if self._next is None:
            self._next = tick.monotonic + self.interval
            return
        if tick.monotonic >= self._next:
            self._next += self.interval * max(1, int((tick.monotonic - self._next) // self.interval)
                                              + 1)
            log.info("%s", status_line(self.runner.status()))
