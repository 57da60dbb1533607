"""The flights of the log directory for the page: listed, summarized, charted, downloaded.

Everything is :mod:`companion_core.logs` (``describe``, ``summarize``, ``read_series``,
``export_log``); this module adds what a server needs on top of it:

* **confinement**: a flight is named by its file stem (``00007_20261213-103000``), matched
  against the directory's own listing, never joined into a path from the request. A log
  whose CSV or sidecar is a symlink, or not a regular file, is left out of everything (a
  symlink could point anywhere on the file system). Downloads are opened with
  ``O_NOFOLLOW`` and the open file checked again, so a file swapped after the listing is not
  followed either;
* **caches**: facts, summaries and chart data are kept per file identity (inode, size,
  modification time): a finished log is read once, the one being written again when it grew;
* **gap counts** for the list are computed by one background thread, newest log first, so
  listing a directory of long flights answers at once and fills in.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import re
import stat
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from companion_core.logs.catalog import describe
from companion_core.logs.model import LogError, LogInfo
from companion_core.logs.stats import Summary, summarize
from companion_core.sinks.files import LogFile, list_logs
from companion_core.sinks.lock import Holder, holder

log = logging.getLogger("companion.web")

STEM = re.compile(r"^(?P<prefix>sim-)?(?P<stem>\d{5,}_\d{8}-\d{6})$")
SIM_PREFIX = "sim-"
"""Flights of the ``sim`` subdirectory, where `companion log --sim` writes, are named
``sim-<stem>``: their indexes start at 1 as well."""
MAX_POINTS = 4000
"""Points per chart line: a longer log is reduced to the minimum and maximum of each of
MAX_POINTS / 2 slices, so spikes stay visible."""
SUMMARIES_KEPT = 16
SERIES_KEPT = 4
CHUNK = 256 * 1024

FileKey = tuple[int, int, int] | None  # inode, size, mtime_ns
FlightKey = tuple[FileKey, FileKey]  # the CSV's, the sidecar's
T = TypeVar("T")


def _key(path: Path) -> FileKey:
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return None
    return (info.st_ino, info.st_size, info.st_mtime_ns)


def _is_plain_file(path: Path, *, required: bool) -> bool:
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return not required
    except OSError:
        return False
    return stat.S_ISREG(info.st_mode)


class LRU(OrderedDict[Any, Any]):
    def __init__(self, size: int) -> None:
        super().__init__()
        self.size = size

    def put(self, key: Any, value: Any) -> None:
        self[key] = value
        self.move_to_end(key)
        while len(self) > self.size:
            self.popitem(last=False)


@dataclasses.dataclass(frozen=True)
class Flight:
    """One log of the directory (or of its ``sim`` subdirectory) that may be served."""

    logfile: LogFile
    prefix: str = ""

    @property
    def name(self) -> str:
        return self.prefix + self.logfile.path.stem

    @property
    def stem(self) -> str:
        return self.logfile.path.stem

    @property
    def csv(self) -> Path:
        return self.logfile.path

    @property
    def sidecar(self) -> Path:
        return self.logfile.sidecar

    def key(self) -> FlightKey:
        return _key(self.csv), _key(self.sidecar)


def gap_counts(summary: Summary) -> dict[str, int]:
    return {"link_lost": len(summary.link_lost), "sensor_faults": len(summary.sensor_faults),
            "stale": len(summary.stale), "missing_rows": len(summary.missing_rows)}


def public_log(info: LogInfo, name: str) -> dict[str, Any]:
    """``LogInfo.to_json()`` for a page: the flight's name, file names instead of paths."""
    entry = info.to_json()
    entry["name"] = name
    entry["path"] = info.path.name
    if entry.get("sidecar"):
        entry["sidecar"] = info.sidecar_path.name
    if "simulated" not in entry:  # a LogInfo of before `simulated`: the sidecar says
        simulated = (info.sidecar or {}).get("simulated")
        entry["simulated"] = simulated if isinstance(simulated, bool) else None
    return entry


class Flights:
    """The flights of ``directory``, read-only."""

    def __init__(self, directory: Path, *, background: bool = True) -> None:
        from companion_core.cli.log import SIM_SUBDIRECTORY

        self.directory = directory
        self.sources = [("", directory), (SIM_PREFIX, directory / SIM_SUBDIRECTORY)]
        self._lock = threading.Lock()
        self._infos: dict[str, tuple[Any, LogInfo | LogError]] = {}
        self._gaps: dict[str, tuple[Any, dict[str, int] | None]] = {}
        self._summaries = LRU(SUMMARIES_KEPT)
        self._series = LRU(SERIES_KEPT)
        self._refused: set[str] = set()
        self._background = background
        self._wanted = threading.Event()
        self._worker: threading.Thread | None = None

    # --- which files ---------------------------------------------------------------------------

    def flights(self, prefix: str | None = None) -> list[Flight]:
        """Every servable log (of the directory, then of ``sim/``; only those of ``prefix``
        when given), oldest index first; unsafe ones are logged once and left out."""
        flights = []
        for source, directory in self.sources:
            if prefix is not None and source != prefix:
                continue
            try:
                found = [] if directory.is_symlink() else list_logs(directory)
            except OSError:
                continue
            for logfile in found:
                if (_is_plain_file(logfile.path, required=True)
                        and _is_plain_file(logfile.sidecar, required=False)):
                    flights.append(Flight(logfile, source))
                elif logfile.path.name not in self._refused:
                    self._refused.add(logfile.path.name)
                    log.warning("%s is not served: it or its sidecar is a symlink or not a "
                                "regular file", logfile.path.name)
        return flights

    def find(self, name: str) -> Flight | None:
        """The flight named ``name`` exactly (``<stem>`` or ``sim-<stem>``), or None."""
        match = STEM.match(name)
        if match is None:
            return None
        return next((f for f in self.flights(match["prefix"] or "") if f.name == name), None)

    def name_for(self, directory: Any, file: Any) -> str | None:
        """The flight name of ``file`` written to ``directory`` (from a status), if served."""
        if not isinstance(directory, str) or not isinstance(file, str):
            return None
        for prefix, source in self.sources:
            if Path(directory) == source and file.endswith(".csv"):
                return prefix + file[:-len(".csv")]
        return None

    def signature(self) -> int | None:
        """Changes when a log appears, finishes (its sidecar is replaced) or is deleted, in
        either directory."""
        stamps = []
        for _, directory in self.sources:
            try:
                stamps.append(os.stat(directory).st_mtime_ns)
            except OSError:
                stamps.append(0)
        return hash(tuple(stamps)) if any(stamps) else None

    # --- facts and summaries -------------------------------------------------------------------

    def info(self, flight: Flight, writer: Holder | str | None = "ask") -> LogInfo:
        """The flight's ``describe()``; raises LogError. The running logger's lock says which
        file is live (``writer``: asked of the lock unless given): it is part of what is
        cached, as the files' identities are."""
        if isinstance(writer, str):
            writer = holder(flight.csv.parent)
        key = (flight.key(), writer)
        with self._lock:
            cached = self._infos.get(flight.name)
        if cached is not None and cached[0] == key:
            result = cached[1]
        else:
            try:
                result = describe(flight.logfile, writer)
            except LogError as exc:
                result = exc
            except OSError as exc:
                result = LogError(f"cannot read {flight.csv.name}: {exc.strerror or exc}")
            with self._lock:
                self._infos[flight.name] = (key, result)
        if isinstance(result, LogError):
            raise result
        return result

    def summary(self, flight: Flight) -> Summary:
        """The flight's ``summarize()``; raises LogError."""
        def build(key: FlightKey) -> Summary:
            summary = summarize(self.info(flight))
            with self._lock:
                self._gaps[flight.name] = (key, gap_counts(summary))
            return summary
        return self._cached(self._summaries, flight, build)

    def _cached(self, cache: LRU, flight: Flight, build: Callable[[FlightKey], T]) -> T:
        """``cache``'s value for the flight's files as they are now, else ``build(key)``'s."""
        key = flight.key()
        with self._lock:
            cached: T | None = cache.get((flight.name, key))
        if cached is None:
            cached = build(key)
            with self._lock:
                cache.put((flight.name, key), cached)
        return cached

    def listing(self) -> list[dict[str, Any]]:
        """The rows of the flights table, newest first; gap counts are None until known."""
        rows = []
        pending = False
        flights = list(reversed(self.flights()))
        if not self._background:
            for flight in flights:
                self._gaps_of(flight)
        # the logger's lock, asked once per directory: each look can make a starting logger
        # wait (sinks.lock.holder)
        writers = {directory: holder(directory) for _, directory in self.sources}
        for flight in flights:
            try:
                info = self.info(flight, writers.get(flight.csv.parent, "ask"))
            except LogError as exc:
                rows.append({"name": flight.name, "index": flight.logfile.index,
                             "simulated": flight.prefix == SIM_PREFIX,
                             "file": flight.csv.name, "status": "unreadable",
                             "error": str(exc), "gaps": None})
                continue
            entry = public_log(info, flight.name)
            entry["error"] = None
            with self._lock:
                gaps = self._gaps.get(flight.name)
            if info.finished and gaps is not None and gaps[0] == flight.key():
                entry["gaps"] = gaps[1]
            else:
                entry["gaps"] = None
                pending = pending or info.finished
            rows.append(entry)
        if pending:
            self._want_gaps()
        return rows

    def _want_gaps(self) -> None:
        if not self._background:
            return
        if self._worker is None or not self._worker.is_alive():
            self._worker = threading.Thread(target=self._gap_worker, name="flight-gaps",
                                            daemon=True)
            self._worker.start()
        self._wanted.set()

    def _gaps_of(self, flight: Flight) -> None:
        key = flight.key()
        with self._lock:
            known = self._gaps.get(flight.name)
        if known is not None and known[0] == key:
            return
        try:
            info = self.info(flight)
            if not info.finished:
                return
            self.summary(flight)
        except LogError:
            with self._lock:
                self._gaps[flight.name] = (key, None)

    def _gap_worker(self) -> None:
        while self._wanted.wait(60.0):
            self._wanted.clear()
            for flight in reversed(self.flights()):
                try:
                    self._gaps_of(flight)
                except Exception:  # one odd file must not stop the others' counts
                    log.exception("counting the gaps of %s failed", flight.name)

    # --- charts --------------------------------------------------------------------------------

    def series(self, flight: Flight) -> dict[str, Any]:
        """Chart data: time, every numeric sensor and telemetry column, and the spans to
        shade; reduced to :data:`MAX_POINTS` points per line. Raises LogError."""
        return self._cached(self._series, flight, lambda key: self._read_series(flight))

    def _read_series(self, flight: Flight) -> dict[str, Any]:
        from companion_core.logs.plot import read_series, select_columns
        from companion_core.logs.reader import infer_types

        info = infer_types(self.info(flight))
        # every numeric column: the page asks for a group's lines when it opens its chart
        columns = select_columns(info, ["*"]) if any(
            c.group is not None and c.numeric for c in info.columns) else []
        data = read_series(info, columns)
        times, values = reduce(list(data.times), {c.name: list(data.values[c.name])
                                                  for c in columns},
                               [g.after_row for g in data.missing_rows])
        result = {
            "name": flight.name, "rows": len(data.times), "points": len(times),
            "reduced": len(times) < len(data.times),
            "columns": [{"name": c.name, "group": c.group, "field": c.field, "unit": c.unit,
                         "kind": c.kind} for c in columns],
            "time": times, "values": values,
            "link_lost": [[s.start_s, s.end_s] for s in data.link_lost],
            "missing_rows": [[g.after_s, g.before_s] for g in data.missing_rows],
            "sensors": {s.group: s.text() for s in info.sensors},
        }
        return result

    # --- downloads -----------------------------------------------------------------------------

    def open_file(self, flight: Flight, which: str) -> OpenFile:
        """The flight's ``csv`` or ``sidecar``, open, with its size now, refusing a symlink
        swapped in after the listing; raises FileNotFoundError."""
        path = flight.csv if which == "csv" else flight.sidecar
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            os.close(fd)
            raise FileNotFoundError(path.name)
        return OpenFile(fd, info.st_size)

    def export_parquet(self, flight: Flight) -> Path:
        """A Parquet export in a private temporary directory (never the log directory); the
        caller deletes it. Raises LogError (MissingExtraError without pyarrow)."""
        from companion_core.logs.export import export_log

        info = self.info(flight)
        scratch = Path(tempfile.mkdtemp(prefix="companion-web-"))
        target = scratch / f"{flight.name}.parquet"
        try:
            export_log(info, "parquet", target)
        except BaseException:
            remove_scratch(target)
            raise
        return target


def remove_scratch(path: Path) -> None:
    with contextlib.suppress(OSError):
        path.unlink()
    with contextlib.suppress(OSError):
        path.parent.rmdir()


class OpenFile:
    """A descriptor to stream ``size`` bytes from; :meth:`close` may be called any number of
    times (by the stream's end, and by the response's background task, which also runs when
    the body is never read: a HEAD request, a client gone before the first byte)."""

    def __init__(self, fd: int, size: int) -> None:
        self.fd: int | None = fd
        self.size = size

    def close(self) -> None:
        fd, self.fd = self.fd, None
        if fd is not None:
            os.close(fd)

    def chunks(self) -> Iterator[bytes]:
        """Exactly ``size`` bytes (a file still growing is cut at the size it had when
        opened, so the length announced stays true), then close."""
        try:
            left = self.size
            while left > 0 and self.fd is not None:
                data = os.read(self.fd, min(CHUNK, left))
                if not data:
                    break
                left -= len(data)
                yield data
        finally:
            self.close()


# --- reducing chart lines ------------------------------------------------------------------------


def _finite(value: float) -> bool:
    return not math.isnan(value)


def reduce(times: list[float], values: dict[str, list[float]], breaks: list[int]
           ) -> tuple[list[float], dict[str, list[float | None]]]:
    """Times and NaN-holed columns as chart lines with None for gaps.

    Up to :data:`MAX_POINTS` rows are kept as they are, with a None point after each row
    ``breaks`` names (rows missing after it), so the line does not bridge the gap. Longer
    logs keep, per slice of rows, the slice's first and last time and each column's minimum
    and maximum in the order they occurred.
    """
    count = len(times)
    if count <= MAX_POINTS:
        after = set(breaks)
        out_t: list[float] = []
        out_v: dict[str, list[float | None]] = {name: [] for name in values}
        for index in range(count):
            out_t.append(times[index])
            for name, column in values.items():
                value = column[index]
                out_v[name].append(value if _finite(value) else None)
            if index in after and index + 1 < count:
                out_t.append((times[index] + times[index + 1]) / 2)
                for name in values:
                    out_v[name].append(None)
        return out_t, out_v
    slices = MAX_POINTS // 2
    edges = [k * count // slices for k in range(slices + 1)]
    out_t = []
    for k in range(slices):
        out_t += [times[edges[k]], times[edges[k + 1] - 1]]
    out_v = {}
    for name, column in values.items():
        line: list[float | None] = []
        for k in range(slices):
            part = [v for v in column[edges[k]:edges[k + 1]] if _finite(v)]
            if not part:
                line += [None, None]
                continue
            low, high = min(part), max(part)
            line += [low, high] if part.index(low) <= part.index(high) else [high, low]
        out_v[name] = line
    return out_t, out_v
