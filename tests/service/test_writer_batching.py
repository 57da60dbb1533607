"""The writer hands rows over in batches timed to the sink's syncs, and loses none of them."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from companion_core.runner.writer import Writer
from companion_core.sinks.base import Row, Session, SinkFile


class SyncingSink:
    """A sink syncing every ``fsync_interval`` s of row time, recording what it is handed."""

    name = "syncing"
    fsync_interval = 1.0

    def __init__(self) -> None:
        self.calls: list[tuple[str, float | str]] = []
        self._file: SinkFile | None = None
        self._last_sync = 0.0

    def recover(self) -> list[str]:
        return []

    def open(self, session: Session, first: Row) -> SinkFile:
        self._file = SinkFile(Path(f"{session.number}.csv"), 1)
        self._last_sync = first.monotonic
        self.calls.append(("open", first.monotonic))
        return self._file

    def write(self, row: Row) -> None:
        self.calls.append(("write", row.monotonic))
        if row.monotonic - self._last_sync >= self.fsync_interval:
            self._last_sync = row.monotonic

    def sync_due(self) -> float | None:
        return self._last_sync + self.fsync_interval if self._file is not None else None

    def close(self, reason: str, metadata: dict[str, Any] | None = None) -> None:
        self.calls.append(("close", reason))
        self._file = None

    @property
    def current(self) -> SinkFile | None:
        return self._file


def test_rows_between_syncs_wake_the_writer_rarely_and_are_all_written_in_order() -> None:
    sink = SyncingSink()
    writer = Writer(sink, threaded=True, max_pending=1000)  # type: ignore[arg-type]
    writer.start()
    session = Session(1, [], {}, "armed")
    utc = datetime.now(UTC)
    # 0.00 .. 0.40 s: inside half the fsync interval and before the next sync (1.0 s)
    times = [round(0.01 * k, 2) for k in range(41)] + [1.0]
    for t in times:
        assert writer.write(session, Row(t, utc, "armed", ()))
    writer.end(session, "disarmed", {})
    assert writer.stop(timeout=5.0)
    # the first row (a new file), at most one more in the moment before the thread knows the
    # next sync, the row of the sync, and the end: never one wake-up per row
    assert writer.wakes <= 4
    assert sink.calls == [("open", 0.0), *(("write", t) for t in times[1:]),
                          ("close", "disarmed")]
    assert writer.dropped_queue == 0


def test_rows_held_when_the_service_stops_are_written_before_the_file_closes() -> None:
    sink = SyncingSink()
    writer = Writer(sink, threaded=True)  # type: ignore[arg-type]
    writer.start()
    session = Session(1, [], {}, "armed")
    utc = datetime.now(UTC)
    for t in (0.0, 0.1, 0.2):  # the last two are held (no sync due, well inside the hold)
        writer.write(session, Row(t, utc, "armed", ()))
    assert writer.stop(timeout=5.0)
    assert sink.calls == [("open", 0.0), ("write", 0.1), ("write", 0.2), ("close", "stopped")]
