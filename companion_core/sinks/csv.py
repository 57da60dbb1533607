"""The CSV sink: one semicolon-separated file per session, with a JSON sidecar.

    time (s);utc;state;tmp117.temperature (degC);VFR_HUD.groundspeed (m/s)
    0.000;2026-12-13T10:30:12.000Z;armed;21.5078125;0.0
    0.200;2026-12-13T10:30:12.200Z;armed;;0.12

Decimals are always ``.``; a float cell always has a ``.`` or an exponent so pandas keeps the
column float; an empty cell is a missing, stale or unknown value. ``pandas.read_csv(path, sep=";")``
reads it with the right dtypes.

Durability: every row is one ``write(2)`` of a complete line straight to the kernel (no user
buffer), data is synced at most every ``fsync_interval`` seconds of row time and on close, and
the directory is synced after a file is created, so a power cut costs at most the last interval
and never leaves a half row that is not repaired at the next start. A closed file is made
read-only and its sidecar says ``"finished": true``; nothing is declared final (by a close or
by the repair at start-up) before its data, size and mode are synced, and the sidecar's rename
and the directory after it.

One writer per directory: the sink holds the directory's lock (:mod:`.lock`) from its first
repair or file until :meth:`CsvSink.shutdown`.

Disk budget: checked before a file starts and again every ``Budget.check_bytes`` written. The
oldest finished logs are deleted while less than ``Budget.reserve`` is left, never the open
file. A log that grows past an eighth of what the budget allows all logs is continued in a new
file, so when the card is full and no older log is left, the oldest eighth of the flight gives
way to the newest data (said once, to the log and the ground station).
"""

from __future__ import annotations

import contextlib
import csv
import errno
import io
import logging
import math
import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, BinaryIO, ClassVar

from companion_core.readings import Column
from companion_core.sinks.base import (
    FIXED_COLUMNS,
    DiskBudgetError,
    DiskFullError,
    Row,
    Session,
    Sink,
    SinkError,
    SinkFile,
    StatusNotifier,
    pinned_files,
)
from companion_core.sinks.files import (
    DISK_FULL_ERRNOS,
    READ_ONLY,
    WRITABLE,
    Budget,
    FileOps,
    LogFile,
    fsync_directory,
    list_logs,
    next_index,
    orphan_sidecars,
    store_index,
    write_all,
    write_json_atomic,
)
from companion_core.sinks.lock import DirectoryLock

log = logging.getLogger("companion.sink.csv")

SIDECAR_FORMAT = "companion-csv"
SIDECAR_VERSION = 1
CREATE_ATTEMPTS = 10
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_ERROR = 3
SEGMENTS = 8
"""A log longer than 1/SEGMENTS of what the budget allows all logs continues in a new file."""
ROTATED = "continued in a new file (disk budget)"
DURABILITY_TRACE_ENV = "COMPANION_DURABILITY_TRACE"
"""Test hook, off unless this environment variable names a file: each time a log's data is
known to be on the disk (its fsync returned), the sink appends ``<log name> <bytes>`` to that
file. The reliability suite cuts a copy of a killed run's log to the last such length to see
what a power cut would have left (docs/reliability.md)."""


def utc_text(moment: datetime) -> str:
    """ISO 8601 UTC with milliseconds and a ``Z``: ``2026-12-13T10:30:12.345Z``."""
    utc = moment if moment.tzinfo is UTC else moment.astimezone(UTC)
    # fields formatted directly: strftime was a fifth of the cost of a whole row
    return (f"{utc.year:04d}-{utc.month:02d}-{utc.day:02d}T{utc.hour:02d}:{utc.minute:02d}:"
            f"{utc.second:02d}.{utc.microsecond // 1000:03d}Z")


def _float_text(value: float) -> str:
    if not math.isfinite(value):
        return ""
    text = format(value, ".10g")
    return text if "." in text or "e" in text else text + ".0"


def format_cell(value: Any, delimiter: str) -> str:
    """One CSV cell. None and non-finite floats are empty; floats always show they are floats."""
    # exact-type fast paths first: this runs for every cell of every row
    kind = type(value)
    if kind is float:
        return _float_text(value)
    if value is None:
        return ""
    if kind is int:
        return str(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return _float_text(value)
    if isinstance(value, int):
        return str(value)
    return quote(str(value), delimiter)


def quote(text: str, delimiter: str) -> str:
    """RFC 4180 quoting, only when the text needs it."""
    if any(c in text for c in (delimiter, '"', "\n", "\r")):
        return '"' + text.replace('"', '""') + '"'
    return text


MAX_ROW_BYTES = 1 << 20
"""No row is a megabyte long: a longer "line" in a log being repaired is garbage."""


def _cells(text: str, delimiter: str) -> list[str] | None:
    """The cells of one CSV record (without its line end), or None if it does not parse."""
    if '"' not in text:
        return text.split(delimiter)
    try:
        records = list(csv.reader(io.StringIO(text, newline=""), delimiter=delimiter,
                                  strict=True))
    except csv.Error:
        return None
    return records[0] if len(records) == 1 else None


def _row_cells(record: bytes, delimiter: str) -> list[str] | None:
    """The cells of a complete record read back from a log, None if it is damaged: a NUL byte
    (a page that never reached the disk), invalid UTF-8, or an unbalanced quote."""
    if b"\x00" in record:
        return None
    try:
        text = record.decode("utf-8")
    except UnicodeDecodeError:
        return None
    return _cells(text.removesuffix("\n").removesuffix("\r"), delimiter)


def scan_rows(
    handle: BinaryIO, delimiter: str
) -> tuple[bytes | None, int, int, bytes | None, bool]:
    """Read a log from the start and find where its intact rows end.

    Returns ``(header, keep, rows, last, damaged)``: the header line (None if it is not
    complete), the byte offset after the last intact row, how many rows are intact, the last
    intact row, and whether scanning stopped at a damaged complete record (rather than at the
    end of the file or a torn last line). A row is intact when it ends with a newline, parses,
    has the header's number of cells and a number in its time cell; everything from the first
    row that is not is what a crash or power cut left unfinished. Reads one line at a time, so
    memory does not grow with the file.
    """
    header = handle.readline(MAX_ROW_BYTES)
    names = _row_cells(header, delimiter) if header.endswith(b"\n") else None
    if names is None:
        return None, 0, 0, None, False
    keep, rows, last = len(header), 0, None
    while True:
        record = handle.readline(MAX_ROW_BYTES)
        # a quoted cell holding a line break continues on the next line
        while (record.endswith(b"\n") and record.count(b'"') % 2
               and len(record) < MAX_ROW_BYTES):
            more = handle.readline(MAX_ROW_BYTES)
            if not more:
                break
            record += more
        if not record.endswith(b"\n"):
            return header, keep, rows, last, False  # the end, or a torn last line
        cells = _row_cells(record, delimiter)
        if cells is None or len(cells) != len(names) or not _is_number(cells[0]):
            return header, keep, rows, last, True
        keep += len(record)
        rows += 1
        last = record


def _read_only_mount(directory: Path) -> bool:
    try:
        return bool(os.statvfs(directory).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def column_entry(column: Column) -> dict[str, str]:
    return {
        "name": column.header, "group": column.group, "field": column.field,
        "unit": column.unit, "type": column.type, "source": column.source,
        "description": column.description,
    }


class CsvSink(Sink):
    """Writes sessions as ``NNNNN_YYYYmmdd-HHMMSS.csv`` + ``.json`` in ``settings.directory``.

    ``settings`` is the ``log`` section (directory, delimiter, fsync_interval, min_free,
    max_total, max_files). ``ops`` is the file-system layer (tests inject failures there).
    """

    name: ClassVar[str] = "csv"

    def __init__(
        self, settings: Any, *, notify: StatusNotifier | None = None, ops: FileOps | None = None
    ) -> None:
        super().__init__(settings, notify=notify)
        self.directory = Path(settings.directory)
        self.delimiter: str = settings.delimiter
        self.fsync_interval: float = settings.fsync_interval
        self.budget = Budget(
            min_free=int(settings.min_free),
            max_total=None if settings.max_total is None else int(settings.max_total),
            max_files=settings.max_files,
        )
        self.ops = ops or FileOps()
        self.lock = DirectoryLock(self.directory)
        self._fd: int | None = None
        self._path: Path | None = None
        self._session: Session | None = None
        self._sidecar: dict[str, Any] = {}
        self._rows = 0
        self._size = 0
        self._start = 0.0
        self._last_sync = 0.0
        self._last_row: Row | None = None
        self._unsynced = False
        self._pending: dict[Path, dict[str, Any]] = {}
        self._others = 0  # bytes of the other logs in the directory, for max_total
        self._since_check = 0  # bytes written since the budget was last checked
        self._check_every = self.budget.check_bytes
        self._chain: list[str] = []  # this session's files, when the budget continued it
        self._gave_up_said = False
        self._continuing: tuple[list[str], bool] | None = None
        self._trace_fd: int | None = None
        trace = os.environ.get(DURABILITY_TRACE_ENV)
        if trace:
            self._trace_fd = os.open(
                trace, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o600)

    def _durable(self, path: Path, size: int) -> None:
        """Record for the test hook that ``size`` bytes of ``path`` are durable."""
        if self._trace_fd is not None:
            with contextlib.suppress(OSError):  # one O_APPEND write: whole lines only
                os.write(self._trace_fd, f"{path.name} {size}\n".encode())

    # --- start-up -----------------------------------------------------------------------------

    def prepare(self) -> None:
        """Create the directory and take its lock; raises SinkError naming the fix when it
        cannot (DirectoryLockedError when another writer has it)."""
        if self.directory.exists() and not self.directory.is_dir():
            raise SinkError(
                f"the log directory {self.directory} is a file, not a directory: set "
                "log.directory (or --log-dir) to a directory (it is created if missing)"
            )
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SinkError(
                f"cannot create the log directory {self.directory}: {exc.strerror or exc}; "
                "set log.directory (or --log-dir) to a writable place"
            ) from None
        if not os.access(self.directory, os.W_OK | os.X_OK):
            if _read_only_mount(self.directory):
                raise SinkError(
                    f"the log directory {self.directory} is on a read-only file system (mounted "
                    "read-only, or remounted so by the kernel after disk errors: see `dmesg` and "
                    "check the card); remount it read-write or set log.directory (or --log-dir)"
                )
            raise SinkError(
                f"the log directory {self.directory} is not writable by this user; fix its "
                "permissions or set log.directory (or --log-dir)"
            )
        self.lock.acquire()

    def recover(self) -> list[str]:
        """Repair logs an unclean shutdown left unfinished; one message per file."""
        self.prepare()
        messages = []
        for stale in [*self.directory.glob(".*.json.tmp"),
                      *self.directory.glob(".companion.index.tmp")]:
            with contextlib.suppress(OSError):
                stale.unlink()
        orphans = orphan_sidecars(self.directory)
        for orphan in orphans:
            try:
                self.ops.unlink(orphan)
            except OSError as exc:
                messages.append(f"could not remove {orphan.name}: {exc.strerror or exc}")
                continue
            messages.append(f"removed {orphan.name}, the sidecar of a log already deleted (a "
                            "stop between the two deletions of the disk budget left it)")
        if orphans:
            fsync_directory(self.directory)
        for logfile in list_logs(self.directory):
            if logfile.finished:
                continue
            try:
                message = self._repair(logfile)
            except OSError as exc:
                message = (f"could not repair {logfile.path.name}: {exc.strerror or exc}; "
                           "it is left as it is")
            messages.append(message)
        return messages

    def _repair(self, logfile: LogFile) -> str:
        path = logfile.path
        os.chmod(path, WRITABLE)
        known = logfile.sidecar_data()
        delimiter = str((known or {}).get("delimiter", self.delimiter))
        with path.open("rb+") as handle:
            # streamed: a log of a long flight may be larger than a small Pi's memory
            size = os.fstat(handle.fileno()).st_size
            header, keep, rows, last, damaged = scan_rows(handle, delimiter)
            torn = size - keep
            if rows and header is not None and last is not None:
                if torn:
                    handle.truncate(keep)
                # The killed writer's last rows may still be only in the page cache: the data,
                # its new size and the read-only mode reach the disk before any sidecar says
                # "finished", or a power cut soon after this start leaves a zero-padded row and
                # a sidecar counting rows the file does not hold, never repaired again.
                os.fchmod(handle.fileno(), READ_ONLY)
                self.ops.finish(handle.fileno())
        if rows == 0 or header is None or last is None:
            self.ops.unlink(path)
            with contextlib.suppress(FileNotFoundError):
                self.ops.unlink(logfile.sidecar)
            fsync_directory(self.directory)
            return f"removed {path.name}, left without a single complete row by an unclean shutdown"
        sidecar = known or self._minimal_sidecar(path, header)
        ended_utc = self._utc_cell(last, delimiter)
        sidecar.update(
            finished=True,
            rows=rows,
            ended={"utc": ended_utc, "reason": "recovered after an unclean shutdown"},
            repaired={"at": utc_text(datetime.now(UTC)), "truncated_bytes": torn},
        )
        write_json_atomic(logfile.sidecar, sidecar, self.ops, READ_ONLY)
        fsync_directory(self.directory)  # the sidecar's rename, and the log's own entry
        self._durable(path, keep)
        if damaged:
            what = (f"cut {torn} bytes from the first damaged row on (zeroed or garbled "
                    "data the disk never finished writing)")
        else:
            what = f"truncated a torn last line ({torn} bytes)" if torn else "no torn line"
        return (f"repaired {path.name} after an unclean shutdown: {what}, {rows} rows kept, "
                "marked finished")

    def _minimal_sidecar(self, path: Path, header: bytes) -> dict[str, Any]:
        names = _row_cells(header, self.delimiter) or []
        return {
            "format": SIDECAR_FORMAT, "format_version": SIDECAR_VERSION, "file": path.name,
            "delimiter": self.delimiter, "columns": [{"name": n} for n in names],
            "note": "sidecar rebuilt from the header: the original was missing",
        }

    @staticmethod
    def _utc_cell(line: bytes, delimiter: str) -> str | None:
        cells = _cells(line.decode("utf-8", "replace"), delimiter)
        return cells[1] if cells is not None and len(cells) > 1 else None

    def cannot_write(self) -> str | None:
        """Why not a single row could be logged now, even after deleting every finished log,
        with the setting to change; None when a file can start."""
        try:
            return self.budget.impossible(self.directory, list_logs(self.directory), self.ops)
        except OSError:
            return None  # a failing card: the writer's episode says so when it matters

    def shutdown(self) -> None:
        """The run ends: finish the sidecars a full disk refused, release the directory."""
        self.close("stopped")
        self._flush_sidecars()
        self.lock.release()

    # --- budget -------------------------------------------------------------------------------

    def _deletable(self, logs: list[LogFile]) -> list[LogFile]:
        """The finished logs in the order the budget deletes them: oldest first, but the ones
        another sink still needs (an MQTT sink's undelivered logs, ``Sink.pinned``) last."""
        pinned = pinned_files(self.peers)
        finished = [f for f in logs if f.finished]
        return ([f for f in finished if f.path.name not in pinned]
                + [f for f in finished if f.path.name in pinned])

    def _delete(self, oldest: LogFile) -> None:
        """Delete a finished log: the CSV first (a stop in between leaves only its sidecar,
        which the next start removes), then its sidecar."""
        for path in (oldest.path, oldest.sidecar):
            with contextlib.suppress(FileNotFoundError):
                self.ops.unlink(path)

    def enforce_budget(self) -> list[str]:
        """Delete the oldest finished logs until a new file fits; return what was deleted.

        Raises DiskBudgetError when the budget is still short with nothing left to delete.
        """
        deleted = []
        logs = list_logs(self.directory)
        reasons = self.budget.shortfall(self.directory, logs, self.ops)
        if reasons and (impossible := self.budget.impossible(self.directory, logs, self.ops)):
            # deleting every finished log would not make room: keep them all
            raise DiskBudgetError(f"disk budget short: {'; '.join(reasons)}: {impossible}")
        while reasons := self.budget.shortfall(self.directory, logs, self.ops):
            oldest = next(iter(self._deletable(logs)), None)
            if oldest is None:
                raise DiskBudgetError(
                    "disk budget short: " + "; ".join(reasons)
                    + ": no finished log is left to delete"
                )
            size = oldest.size
            self._delete(oldest)
            logs.remove(oldest)
            deleted.append(oldest.path.name)
            self._deleted(oldest.path.name, size, "; ".join(reasons))
        if deleted:
            fsync_directory(self.directory)
        return deleted

    def _deleted(self, name: str, size: int, why: str) -> None:
        if name in self._chain:
            if not self._gave_up_said:
                log.warning("disk budget reached and no older log is left: deleting the oldest "
                            "part of this flight (%s, %.1f MB) to keep the newest data: %s",
                            name, size / 1e6, why)
                self.notify("Companion: disk full, oldest data of flight deleted",
                            MAV_SEVERITY_WARNING)
                self._gave_up_said = True
            else:
                log.info("deleted %s, the oldest part of this flight, to keep the newest data",
                         name)
            return
        log.info("deleted the oldest log %s (%.1f MB) to keep the disk budget: %s",
                 name, size / 1e6, why)

    def _check_budget(self, row: Row) -> bool:
        """Before ``row`` is written: make room before the limit, continue the log in a new
        file when it has grown past its share, and give up this flight's oldest part only when
        nothing older is left and that makes room. True when ``row`` went to a new file."""
        self._since_check = 0
        try:
            free = self.ops.disk_free(self.directory)
        except OSError:
            return False  # a failing card: the next write or sync says so
        room = self.budget.room(free, self._others + self._size)
        reserve = self.budget.reserve  # and no file shorter than it is continued or given up
        deleted = False
        if room < reserve:
            for oldest in self._deletable(list_logs(self.directory)):
                if room >= reserve:
                    break
                if oldest.path == self._path:
                    continue
                size = oldest.size
                try:
                    self._delete(oldest)
                except OSError as exc:
                    raise self._fail(self._error(exc, "making room on the disk")) from None
                deleted = True
                self._others -= size
                room += size
                self._deleted(oldest.path.name, size, f"{_kb(room - size)} left within the "
                              "disk budget (log.min_free, log.max_total)")
        if deleted:
            with contextlib.suppress(OSError):
                fsync_directory(self.directory)
        if room < reserve:
            if self._size >= reserve and room + self._size >= 2 * reserve:
                self._rotate(row)  # this file goes next, for the newest data
                return True
            raise self._fail(DiskBudgetError(
                f"disk budget reached while writing: {_kb(room)} left within log.min_free / "
                "log.max_total and no finished log is left to delete"), "disk budget")
        capacity = self._others + self._size + room
        if self._size >= max(reserve, capacity // SEGMENTS):
            self._rotate(row)
            return True
        return False

    def _rotate(self, row: Row) -> None:
        """Continue the session in a new file that starts with ``row``."""
        assert self._session is not None and self._path is not None
        session, previous = self._session, self._path.name
        self.close(ROTATED)
        self._continuing = (list(self._chain), self._gave_up_said)
        self.open(Session(session.number, session.columns,
                          {**session.metadata, "continues": previous}, session.reason), row)

    def _fail(self, error: SinkError, reason: str | None = None) -> SinkError:
        """Close the open file for ``error`` and return it, to be raised."""
        self.close(reason or ("disk full" if isinstance(error, DiskFullError) else "write error"))
        return error

    # --- sessions -----------------------------------------------------------------------------

    @property
    def current(self) -> SinkFile | None:
        return SinkFile(self._path, self._rows) if self._path is not None else None

    def open(self, session: Session, first: Row) -> SinkFile:
        if self._fd is not None:
            self.close("superseded by a new session")
        self.prepare()
        # a continuation keeps the files of its session: giving up their oldest is said once
        self._chain, self._gave_up_said = self._continuing or ([], False)
        self._continuing = None
        try:
            self.enforce_budget()
        except OSError as exc:  # a failing card: free space or a deletion failed
            raise self._error(exc, "making room for a new log") from None
        self._flush_sidecars()
        fd, path, index = self._create(first.utc)
        header = self.delimiter.join(
            [quote(c["name"], self.delimiter) for c in FIXED_COLUMNS]
            + [quote(c.header, self.delimiter) for c in session.columns]
        )
        self._fd, self._path, self._rows, self._size = fd, path, 0, 0
        self._session = session
        self._chain.append(path.name)
        self._start = first.monotonic
        self._sidecar = {
            "format": SIDECAR_FORMAT,
            "format_version": SIDECAR_VERSION,
            "file": path.name,
            "index": index,
            "finished": False,
            "delimiter": self.delimiter,
            "decimal": ".",
            "empty_cell": "missing, stale or unknown value",
            "columns": [*FIXED_COLUMNS, *(column_entry(c) for c in session.columns)],
            "started": {"utc": utc_text(first.utc), "monotonic": first.monotonic,
                        "reason": session.reason},
            "ended": None,
            "rows": None,
            **session.metadata,
        }
        self.lock.update(path.name)
        try:
            write_json_atomic(path.with_suffix(".json"), self._sidecar, self.ops, WRITABLE)
            data = (header + "\n" + self._line(first)).encode()
            write_all(self.ops, fd, data)
            self.ops.fsync(fd)
            fsync_directory(self.directory)
        except OSError as exc:
            self._discard()
            raise self._error(exc, "starting a log file") from None
        except Exception as exc:  # e.g. a path that cannot be encoded: never an empty file
            self._discard()
            raise SinkError(f"starting a log file in {self.directory} failed: {exc}") from None
        self._size = len(data)
        self._others = sum(log.size for log in list_logs(self.directory) if log.path != path)
        self._since_check = 0
        self._check_every = self.budget.check_bytes
        self._durable(path, self._size)
        self._rows = 1
        self._last_row = first
        self._last_sync = first.monotonic
        self._unsynced = False
        return SinkFile(path, 1)

    def _create(self, utc: datetime) -> tuple[int, Path, int]:
        """Create the next name exclusively (O_EXCL): two writers can never share a file. The
        index is recorded as used before the file exists, so it is never given twice."""
        stamp = utc.astimezone(UTC).strftime("%Y%m%d-%H%M%S")
        index = next_index(self.directory)
        for _ in range(CREATE_ATTEMPTS):
            path = self.directory / f"{index:05d}_{stamp}.csv"
            try:
                store_index(self.directory, index, self.ops)
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, WRITABLE)
            except FileExistsError:
                index += 1
                continue
            except OSError as exc:
                raise self._error(exc, f"creating {path.name}") from None
            return fd, path, index
        raise SinkError(f"could not create a new log in {self.directory}: "
                        f"{CREATE_ATTEMPTS} names in a row were taken")

    def _line(self, row: Row) -> str:
        cells = [f"{row.monotonic - self._start:.3f}", utc_text(row.utc),
                 quote(row.state, self.delimiter)]
        cells += [format_cell(v, self.delimiter) for v in row.values]
        return self.delimiter.join(cells) + "\n"

    def write(self, row: Row) -> None:
        if self._fd is None:
            raise SinkError("no log file is open")
        if self._since_check >= self._check_every and self._check_budget(row):
            return
        data = self._line(row).encode()
        try:
            write_all(self.ops, self._fd, data)
        except OSError as exc:
            self._rollback()
            error = self._error(exc, f"writing {self._path.name if self._path else 'the log'}")
            raise self._fail(error) from None
        self._size += len(data)
        self._rows += 1
        self._last_row = row
        self._unsynced = True
        self._since_check += len(data)
        if row.monotonic - self._last_sync >= self.fsync_interval:
            self._sync(row.monotonic)

    def sync_due(self) -> float | None:
        """The row time of the next fsync (``fsync_interval`` after the last one)."""
        return self._last_sync + self.fsync_interval if self._fd is not None else None

    def _sync(self, now: float) -> None:
        assert self._fd is not None
        try:
            self.ops.fsync(self._fd)
        except OSError as exc:
            error = self._error(exc, "syncing the log")
            raise self._fail(error, "disk full" if isinstance(error, DiskFullError)
                             else "sync error") from None
        self._last_sync = now
        self._unsynced = False
        if self._path is not None:
            self._durable(self._path, self._size)

    def _rollback(self) -> None:
        """Cut a partly written row off, so the file ends with a complete line."""
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            os.ftruncate(self._fd, self._size)

    def close(self, reason: str, metadata: dict[str, Any] | None = None) -> None:
        if self._fd is None:
            return
        fd, path = self._fd, self._path
        assert path is not None
        self._fd = None
        # data, size and the read-only mode are durable before the sidecar says finished
        with contextlib.suppress(OSError):
            os.fchmod(fd, READ_ONLY)
        try:
            self.ops.finish(fd)
            self._durable(path, self._size)
        except OSError as exc:
            log.warning("could not sync %s on close: %s", path.name, exc.strerror or exc)
        os.close(fd)
        last = self._last_row
        self._sidecar.update(metadata or {})
        self._sidecar.update(
            finished=True,
            rows=self._rows,
            ended={
                "utc": utc_text(last.utc) if last else None,
                "monotonic": last.monotonic if last else None,
                "reason": reason,
            },
        )
        self._path = None
        self._session = None
        self._last_row = None
        self._pending[path.with_suffix(".json")] = dict(self._sidecar)
        self._flush_sidecars()
        self.lock.update(None)

    def _flush_sidecars(self) -> None:
        """Write the finished sidecars a full disk refused (the CSVs are already complete)."""
        for sidecar, data in list(self._pending.items()):
            try:
                write_json_atomic(sidecar, data, self.ops, READ_ONLY)
                fsync_directory(self.directory)
            except OSError as exc:
                log.warning("could not finish the sidecar %s yet: %s; retried before the next "
                            "file and at the end of the run (or repaired at the next start)",
                            sidecar.name, exc.strerror or exc)
                return
            del self._pending[sidecar]

    def _discard(self) -> None:
        """Remove a file that could not get its first row: no empty files, ever."""
        fd, path = self._fd, self._path
        self._fd, self._path, self._session = None, None, None
        if fd is not None:
            os.close(fd)
        if path is not None:
            for victim in (path, path.with_suffix(".json")):
                with contextlib.suppress(OSError):
                    victim.unlink()
            with contextlib.suppress(OSError):
                fsync_directory(self.directory)
        self.lock.update(None)

    def _error(self, exc: OSError, doing: str) -> SinkError:
        reason = exc.strerror or os.strerror(exc.errno or errno.EIO)
        if exc.errno in DISK_FULL_ERRNOS:
            return DiskFullError(f"the disk is full ({reason}) while {doing} in {self.directory}")
        return SinkError(f"{doing} in {self.directory} failed: {reason}")


def _kb(count: int) -> str:
    return f"{count / 1e3:.1f} kB" if abs(count) < 1e6 else f"{count / 1e6:.1f} MB"
