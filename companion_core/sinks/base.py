"""The contract between the runner and a sink (the CSV writer is one).

The runner decides *when* there is a file (one per arming, see :mod:`companion_core.runner`);
a sink decides *how* rows are stored. Every call comes from one writer thread, so a sink never
needs locks, and may block on a slow disk without delaying the row loop.

A session is one file's worth of rows with fixed columns:

    sink.open(session, first_row)   # creates the file with its header and first row
    sink.write(row)                 # one complete row
    sink.close("disarmed", metadata)  # flushed, synced, marked finished
    sink.shutdown()                 # at the end of the run

``open`` is only ever called with the first row in hand, so no empty file is ever created.

A run has one *primary* sink (the first of ``log.sinks``: its files are the logs) and any
number of *secondary* sinks (the MQTT sink is one). Each secondary sink has its own writer
thread and queue, and is handed each call only after the primary has carried it out, so a
secondary that reads the primary's files finds the row there, and a slow secondary never
delays the primary or the row loop.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any, ClassVar

from companion_core.errors import CompanionError
from companion_core.readings import Column

# The three columns every row starts with, before the sensor and telemetry columns.
FIXED_COLUMNS: tuple[dict[str, str], ...] = (
    {"name": "time (s)", "unit": "s", "type": "float", "source": "companion",
     "description": "Seconds since the file's first row, on the monotonic clock"},
    {"name": "utc", "unit": "", "type": "str", "source": "companion",
     "description": "Wall-clock time of the row, ISO 8601 UTC with milliseconds"},
    {"name": "state", "unit": "", "type": "str", "source": "companion",
     "description": "armed, disarmed, link_lost, no_autopilot or connecting"},
)

StatusNotifier = Callable[[str, int], None]
"""Tell the ground station something: ``(text, MAV_SEVERITY)``."""


class SinkError(CompanionError):
    """A sink could not store rows; the current file (if any) has been closed cleanly."""


class DiskBudgetError(SinkError):
    """No file was started: the disk budget is short even after deleting old finished logs."""


class DiskFullError(SinkError):
    """The disk filled up while writing; the file was closed after its last complete row."""


@dataclasses.dataclass
class Session:
    """One file's worth of rows.

    ``columns`` are the sensor then telemetry columns (the fixed ones are implied);
    ``metadata`` goes to the sidecar (sensors, autopilot, clock, compensation, configuration);
    ``reason`` says why the file started; ``number`` counts sessions within this run.
    """

    number: int
    columns: list[Column]
    metadata: dict[str, Any]
    reason: str


@dataclasses.dataclass(frozen=True)
class Row:
    """One row: monotonic seconds and wall-clock time of the tick, the state, and the values
    in the session's column order (None = missing, stale or unknown, written as an empty cell)."""

    monotonic: float
    utc: datetime
    state: str
    values: tuple[Any, ...]


@dataclasses.dataclass(frozen=True)
class SinkFile:
    """What a sink is writing now: where, and how many rows so far."""

    path: Path
    rows: int


class Sink(abc.ABC):
    """Base of sinks registered with ``companion_register_sinks``.

    Constructed with the ``log`` section of the configuration, a logger-like ``notify``
    callable for STATUSTEXT and, for a sink that declares an ``Options`` model, ``options``:
    its ``[sinks.<name>]`` table validated by that model. All methods are called from one
    thread (the sink's writer).
    """

    name: ClassVar[str]
    Options: ClassVar[type[Any] | None] = None
    """A pydantic model of the sink's ``[sinks.<name>]`` options, or None: it takes none."""

    def __init__(self, settings: Any, *, notify: StatusNotifier | None = None,
                 options: Any = None) -> None:
        self.settings = settings
        self.notify: StatusNotifier = notify or (lambda text, severity: None)
        self.options = options
        self.peers: list[Sink] = []  # the run's other sinks, set by the runner (pinned files)

    def start(self) -> None:  # noqa: B027 (optional)
        """Called once when the service starts, before any ``open`` (start threads here)."""

    def stop(self, timeout: float = 1.0) -> None:  # noqa: B027 (optional)
        """Called once when the service stops, after the last ``close`` (within ``timeout``)."""

    def pinned(self) -> frozenset[str]:
        """Names of finished log files this sink still needs (e.g. not delivered yet).

        The disk budget should delete such files only after every other finished log (see
        ``pinned_files``); a sink must still cope with a pinned file vanishing. Thread-safe.
        """
        return frozenset()

    def recover(self) -> list[str]:
        """Repair what an unclean shutdown left behind; return one message per file repaired."""
        return []

    def cannot_write(self) -> str | None:
        """Why not a single row could be stored now, naming the setting to change (e.g. a disk
        budget larger than the disk); None when rows can be stored. Asked at start-up."""
        return None

    def shutdown(self) -> None:  # noqa: B027 (optional hook)
        """The run ends (after the last ``close``): finish anything pending, release what the
        sink holds (the CSV sink's directory lock)."""

    @abc.abstractmethod
    def open(self, session: Session, first: Row) -> SinkFile:
        """Start a file for ``session`` holding ``first``; raises DiskBudgetError/SinkError."""

    @abc.abstractmethod
    def write(self, row: Row) -> None:
        """Store one complete row; raises DiskFullError/SinkError after closing the file."""

    def sync_due(self) -> float | None:
        """Row time (``Row.monotonic``) from which the next ``write`` makes the file durable;
        rows before it may be handed over in one batch with that one. None (the default):
        every row is wanted at once."""
        return None

    @abc.abstractmethod
    def close(self, reason: str, metadata: dict[str, Any] | None = None) -> None:
        """Finish the current file (no-op without one); ``metadata`` updates the sidecar."""

    @property
    @abc.abstractmethod
    def current(self) -> SinkFile | None:
        """The file being written, or None."""


def pinned_files(sinks: list[Sink]) -> frozenset[str]:
    """The log names any of ``sinks`` still needs: what the disk budget should delete last."""
    names: set[str] = set()
    for sink in sinks:
        try:
            names |= sink.pinned()
        except Exception:  # a broken sink must not stop the budget
            continue
    return frozenset(names)
