"""The CSV sink on its own: format, names, durability, repair, budget, full disk."""

from __future__ import annotations

import csv
import errno
import json
import math
import os
import re
import stat
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from companion_core.readings import Column
from companion_core.sinks import csv as csv_module
from companion_core.sinks.base import DiskBudgetError, DiskFullError, Row, Session, SinkError
from companion_core.sinks.csv import CsvSink, format_cell, utc_text
from companion_core.sinks.files import FileOps

T0 = datetime(2026, 12, 13, 10, 30, 12, 345000, tzinfo=UTC)
COLUMNS = [
    Column(group="tmp117", field="temperature", unit="degC", type="float", source="tmp117"),
    Column(group="ccs811", field="eco2", unit="ppm", type="int", source="ccs811"),
    Column(group="GPS_RAW_INT", field="fix_ok", unit="", type="bool", source="mavlink"),
    Column(group="STATUSTEXT", field="text", unit="", type="str", source="mavlink"),
]


class Settings:
    """The fields of the ``log`` section the sink reads."""

    def __init__(self, directory: Path, **fields: object) -> None:
        self.directory = directory
        self.delimiter = ";"
        self.fsync_interval = 1.0
        self.min_free = 0
        self.max_total = None
        self.max_files = None
        self.__dict__.update(fields)


class CountingOps(FileOps):
    def __init__(self) -> None:
        self.writes: list[bytes] = []
        self.fsyncs = 0
        self.finishes = 0
        self.free: int | None = None
        self.fail: int | None = None  # errno to raise on the next write

    def write(self, fd: int, data: bytes) -> int:
        if self.fail is not None:
            raise OSError(self.fail, os.strerror(self.fail))
        self.writes.append(data)
        return super().write(fd, data)

    def fsync(self, fd: int) -> None:
        self.fsyncs += 1
        super().fsync(fd)

    def finish(self, fd: int) -> None:
        self.finishes += 1
        super().finish(fd)

    def disk_free(self, path: Path) -> int:
        return super().disk_free(path) if self.free is None else self.free


def row(seconds: float, *values: object, state: str = "armed") -> Row:
    return Row(1000.0 + seconds, T0 + timedelta(seconds=seconds), state,
               values or (21.5, 412, True, "ok"))


def session(number: int = 1) -> Session:
    return Session(number, COLUMNS, {"sensors": [{"chip": "TMP117"}]}, "armed")


@pytest.fixture
def ops() -> CountingOps:
    return CountingOps()


@pytest.fixture
def sink(tmp_path: Path, ops: CountingOps) -> CsvSink:
    return CsvSink(Settings(tmp_path / "logs"), ops=ops)


def lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def logs_in(directory: Path) -> list[Path]:
    """What a user sees in the directory: the hidden lock and index files left out."""
    return sorted(p for p in directory.iterdir() if not p.name.startswith("."))


def crash(sink: CsvSink) -> None:
    """What a kill -9 does to a writer: its descriptors closed, nothing flushed or finished."""
    if sink._fd is not None:
        os.close(sink._fd)
        sink._fd = None
    sink.lock.release()


def test_name_header_and_rows(sink: CsvSink) -> None:
    opened = sink.open(session(), row(0.0))
    sink.write(row(0.2, 21.5078125, None, False, "low; battery"))
    sink.write(row(0.4, float("nan"), 400, None, 'say "hi"'))
    sink.close("disarmed")
    assert opened.path.name == "00001_20261213-103012.csv"
    assert lines(opened.path) == [
        "time (s);utc;state;tmp117.temperature (degC);ccs811.eco2 (ppm);GPS_RAW_INT.fix_ok;"
        "STATUSTEXT.text",
        "0.000;2026-12-13T10:30:12.345Z;armed;21.5;412;true;ok",
        '0.200;2026-12-13T10:30:12.545Z;armed;21.5078125;;false;"low; battery"',
        '0.400;2026-12-13T10:30:12.745Z;armed;;400;;"say ""hi"""',
    ]
    # the csv module (RFC 4180, as pandas) reads the quoted cells back intact
    with opened.path.open(newline="") as handle:
        parsed = list(csv.reader(handle, delimiter=";"))
    assert parsed[2][-1] == "low; battery" and parsed[3][-1] == 'say "hi"'


@pytest.mark.parametrize(("value", "text"), [
    (1.0, "1.0"), (0.0, "0.0"), (-0.5, "-0.5"), (101325.0, "101325.0"), (1e-05, "1e-05"),
    (123456789012.0, "1.23456789e+11"), (-40.125, "-40.125"), (float("inf"), ""),
    (float("nan"), ""), (None, ""), (7, "7"), (True, "true"), (False, "false"),
])
def test_cells(value: object, text: str) -> None:
    assert format_cell(value, ";") == text


def test_every_float_cell_reads_back_as_a_float() -> None:
    # an integral float must not look like an int, or pandas would type the column int64
    for value in (1.0, 25.0, -3.0, 1e20, 2.5e-7, 12345678.9):
        cell = format_cell(value, ";")
        assert re.search(r"[.e]", cell), cell
        assert math.isclose(float(cell), value, rel_tol=1e-9)


def test_utc_text_is_iso8601_with_milliseconds() -> None:
    assert utc_text(datetime(2026, 1, 2, 3, 4, 5, 678999, tzinfo=UTC)) == "2026-01-02T03:04:05.678Z"


def test_each_row_is_one_write_and_fsync_is_rate_limited(sink: CsvSink, ops: CountingOps,
                                                         monkeypatch) -> None:
    synced_dirs: list[Path] = []
    monkeypatch.setattr(csv_module, "fsync_directory", synced_dirs.append)
    sink.open(session(), row(0.0))
    assert synced_dirs == [sink.directory]  # the new entry is durable
    header_and_first = len(ops.writes)
    fsyncs_at_open = ops.fsyncs
    for k in range(1, 26):  # 5 s of rows at 5 Hz
        sink.write(row(k * 0.2))
    row_writes = ops.writes[header_and_first:]
    assert len(row_writes) == 25 and all(w.endswith(b"\n") and w.count(b"\n") == 1
                                         for w in row_writes)
    assert ops.fsyncs - fsyncs_at_open == 5  # one per second of rows, not one per row
    assert ops.finishes == 0
    sink.close("disarmed")
    # close makes the data and the read-only mode final (one fsync), then syncs the sidecar
    assert (ops.finishes, ops.fsyncs - fsyncs_at_open) == (1, 5 + 1)


def test_header_and_first_row_arrive_together(sink: CsvSink, ops: CountingOps) -> None:
    sink.open(session(), row(0.0))
    csv_writes = [w for w in ops.writes if w.startswith(b"time (s)")]
    assert len(csv_writes) == 1 and csv_writes[0].count(b"\n") == 2


def test_close_marks_finished(sink: CsvSink) -> None:
    opened = sink.open(session(), row(0.0))
    sink.write(row(0.2))
    sink.close("disarmed", {"autopilot": {"firmware_version": "4.5.7"}})
    for path in (opened.path, opened.path.with_suffix(".json")):
        assert stat.S_IMODE(path.stat().st_mode) == 0o444
    meta = json.loads(opened.path.with_suffix(".json").read_text())
    assert meta["finished"] is True and meta["rows"] == 2
    assert meta["ended"] == {"utc": "2026-12-13T10:30:12.545Z", "monotonic": 1000.2,
                             "reason": "disarmed"}
    assert meta["autopilot"] == {"firmware_version": "4.5.7"}
    assert meta["sensors"] == [{"chip": "TMP117"}]
    assert [c["name"] for c in meta["columns"]][3:] == [c.header for c in COLUMNS]
    assert sink.current is None


def test_the_sidecar_exists_while_the_file_is_written(sink: CsvSink) -> None:
    opened = sink.open(session(), row(0.0))
    meta = json.loads(opened.path.with_suffix(".json").read_text())
    assert meta["finished"] is False and meta["started"]["reason"] == "armed"
    assert stat.S_IMODE(opened.path.stat().st_mode) & stat.S_IWUSR


def test_names_are_created_exclusively_with_the_next_index(sink: CsvSink) -> None:
    sink.directory.mkdir(parents=True)
    (sink.directory / "00041_20260101-000000.json").write_text("{}")  # its CSV was deleted
    taken = sink.directory / "00042_20261213-103012.csv"
    real_open = os.open

    def racing_open(path: object, flags: int, mode: int = 0o777) -> int:
        # another writer creates the name between the listing and our O_EXCL create
        if str(path) == str(taken) and not taken.exists():
            taken.write_text("someone else's")
        return real_open(path, flags, mode)

    os_open = pytest.MonkeyPatch()
    os_open.setattr(csv_module.os, "open", racing_open)
    try:
        opened = sink.open(session(), row(0.0))
    finally:
        os_open.undo()
    assert opened.path.name == "00043_20261213-103012.csv"
    assert taken.read_text() == "someone else's"


def test_a_full_disk_on_the_first_row_leaves_no_file(sink: CsvSink, ops: CountingOps) -> None:
    ops.fail = errno.ENOSPC
    with pytest.raises(DiskFullError, match="disk is full"):
        sink.open(session(), row(0.0))
    assert logs_in(sink.directory) == []
    assert not list(sink.directory.glob("*.tmp"))


def test_a_full_disk_while_writing_keeps_complete_rows(sink: CsvSink, ops: CountingOps) -> None:
    opened = sink.open(session(), row(0.0))
    sink.write(row(0.2))
    ops.fail = errno.ENOSPC
    with pytest.raises(DiskFullError):
        sink.write(row(0.4))
    assert sink.current is None
    assert len(lines(opened.path)) == 3 and opened.path.read_bytes().endswith(b"\n")
    assert stat.S_IMODE(opened.path.stat().st_mode) == 0o444


def test_another_write_error_is_a_sink_error(sink: CsvSink, ops: CountingOps) -> None:
    sink.open(session(), row(0.0))
    ops.fail = errno.EIO
    with pytest.raises(SinkError, match="Input/output error") as raised:
        sink.write(row(0.2))
    assert not isinstance(raised.value, DiskFullError)


def test_an_unwritable_directory_is_explained(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    sink = CsvSink(Settings(blocker / "logs"))
    with pytest.raises(SinkError, match=re.escape("log.directory")):
        sink.prepare()


# --- repair -----------------------------------------------------------------------------------


def test_repair_truncates_a_torn_line_and_finishes_the_file(sink: CsvSink) -> None:
    opened = sink.open(session(), row(0.0))
    sink.write(row(0.2))
    os.write(sink._fd, b"0.400;2026-12-13T10:30:1")  # the power went mid-row
    crash(sink)
    fresh = CsvSink(Settings(sink.directory))
    messages = fresh.recover()
    assert messages == [f"repaired {opened.path.name} after an unclean shutdown: truncated a "
                        "torn last line (24 bytes), 2 rows kept, marked finished"]
    assert len(lines(opened.path)) == 3 and opened.path.read_bytes().endswith(b"\n")
    meta = json.loads(opened.path.with_suffix(".json").read_text())
    assert meta["finished"] and meta["rows"] == 2
    assert meta["ended"]["utc"] == "2026-12-13T10:30:12.545Z"
    assert meta["sensors"] == [{"chip": "TMP117"}]  # the original sidecar is kept
    assert stat.S_IMODE(opened.path.stat().st_mode) == 0o444
    assert fresh.recover() == []  # nothing left to repair


def test_repair_removes_a_file_without_a_complete_row(tmp_path: Path) -> None:
    directory = tmp_path / "logs"
    directory.mkdir()
    (directory / "00003_20261213-103012.csv").write_bytes(b"time (s);utc;sta")
    (directory / "00003_20261213-103012.json").write_text('{"finished": false}')
    messages = CsvSink(Settings(directory)).recover()
    assert messages == ["removed 00003_20261213-103012.csv, left without a single complete row "
                        "by an unclean shutdown"]
    assert logs_in(directory) == []


def test_repair_rebuilds_a_missing_sidecar(tmp_path: Path) -> None:
    directory = tmp_path / "logs"
    directory.mkdir()
    path = directory / "00005_20261213-103012.csv"
    path.write_bytes(b"time (s);utc;state;a (V)\n0.000;2026-12-13T10:30:12.000Z;armed;1.0\n")
    CsvSink(Settings(directory)).recover()
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["finished"] and meta["rows"] == 1
    assert [c["name"] for c in meta["columns"]] == ["time (s)", "utc", "state", "a (V)"]


def test_repair_leaves_finished_files_alone(sink: CsvSink) -> None:
    opened = sink.open(session(), row(0.0))
    sink.close("disarmed")
    sink.shutdown()
    before = opened.path.read_bytes(), opened.path.with_suffix(".json").read_bytes()
    assert CsvSink(Settings(sink.directory)).recover() == []
    assert (opened.path.read_bytes(), opened.path.with_suffix(".json").read_bytes()) == before


# --- budget -----------------------------------------------------------------------------------


def finished(sink: CsvSink, number: int, seconds: float, rows: int = 3) -> Path:
    opened = sink.open(session(number), row(seconds))
    for k in range(1, rows):
        sink.write(row(seconds + 0.2 * k))
    sink.close("disarmed")
    return opened.path


def test_budget_deletes_oldest_finished_logs_only(tmp_path: Path, ops: CountingOps) -> None:
    sink = CsvSink(Settings(tmp_path / "logs", max_files=4), ops=ops)
    first, second, third = (finished(sink, n, 100.0 * n) for n in (1, 2, 3))
    # the oldest index, but writable (being written or not yet repaired): never deleted
    unfinished = sink.directory / "00000_20200101-000000.csv"
    unfinished.write_text("time (s)\n")
    fourth = sink.open(session(4), row(400.0)).path
    assert not first.exists() and not first.with_suffix(".json").exists()
    assert second.exists() and third.exists() and fourth.exists() and unfinished.exists()
    assert fourth.name.startswith("00004_")


class Pinning(CsvSink):
    """A peer sink that still needs some logs (as an MQTT sink needs its undelivered ones)."""

    def __init__(self, names: set[str]) -> None:
        self.names = names

    def pinned(self) -> frozenset[str]:
        return frozenset(self.names)


def test_budget_deletes_the_logs_another_sink_still_needs_last(tmp_path: Path,
                                                                ops: CountingOps) -> None:
    sink = CsvSink(Settings(tmp_path / "logs", max_files=2), ops=ops)
    first, second = (finished(sink, n, 100.0 * n) for n in (1, 2))
    peer = Pinning({first.name})
    sink.peers = [peer]
    third = sink.open(session(3), row(300.0)).path  # max_files: one must go, not the pinned one
    assert first.exists() and not second.exists() and third.exists()
    sink.close("disarmed")
    peer.names = {first.name, third.name}  # everything pinned: the oldest goes after all
    fourth = sink.open(session(4), row(400.0)).path
    assert not first.exists() and third.exists() and fourth.exists()


def test_budget_min_free_and_max_total(tmp_path: Path, ops: CountingOps) -> None:
    sink = CsvSink(Settings(tmp_path / "logs", max_total=None, min_free=10_000), ops=ops)
    paths = [finished(sink, n, 100.0 * n) for n in (1, 2, 3)]
    ops.free = 5_000
    short = re.escape("5.0 kB free, 10.0 kB must stay free")
    with pytest.raises(DiskBudgetError, match=short) as raised:
        sink.open(session(9), row(900.0))
    assert "the card is full" in str(raised.value)
    # deleting every old log would not have made room: none was deleted for nothing
    assert all(p.exists() for p in paths)
    sink = CsvSink(Settings(tmp_path / "logs2"), ops=ops)
    ops.free = None
    kept = [finished(sink, n, 100.0 * n) for n in (1, 2, 3)]
    one = sum(p.stat().st_size + p.with_suffix(".json").stat().st_size for p in kept[:1])
    total = sum(p.stat().st_size + p.with_suffix(".json").stat().st_size for p in kept)
    # room for a file (and its reserve, an eighth of so small a max_total) once the oldest is
    # gone, not before
    sink.budget.max_total = (total - one) * 8 // 7 + 8
    assert total + sink.budget.reserve > sink.budget.max_total
    sink.open(session(4), row(400.0))
    assert [p.exists() for p in kept] == [False, True, True]
