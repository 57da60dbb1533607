"""What a log is made of: its columns and the facts about it, as typed structures.

The facts come from the sidecar (``NNNNN_YYYYmmdd-HHMMSS.json``) when there is one, else from
the CSV itself: the header gives the columns (``group.field (unit)``), the first and last rows
give the start, the end and the duration. :attr:`LogInfo.source` says which, and
:attr:`LogInfo.notes` why.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any, Literal

from companion_core.errors import CompanionError

TIME = "time (s)"
UTC = "utc"
STATE = "state"
FIXED_NAMES = (TIME, UTC, STATE)

LINK_LOST = "link_lost"
"""The ``state`` of a row written while the autopilot link was lost."""

Kind = Literal["fixed", "sensor", "telemetry"]
Status = Literal["finished", "repaired", "unfinished", "live"]

HEADER_PATTERN = re.compile(r"^(?P<group>[^.]+)\.(?P<field>.+?)(?: \((?P<unit>[^()]*)\))?$")
"""``tmp117.temperature (degC)``, ``HEARTBEAT.type`` (no unit: no parentheses)."""

FIXED_TYPES = {TIME: ("float", "s"), UTC: ("str", ""), STATE: ("str", "")}

NUMERIC_TYPES = frozenset({"float", "int", "bool"})


class LogError(CompanionError):
    """A log cannot be found or read; the message says which file and what to do."""


class LogUsageError(LogError):
    """The command line names something that is not there: a log index, a column pattern, an
    output that exists; the fix is a different argument."""


class MissingExtraError(LogError):
    """An optional dependency of one command is not installed; ``extra`` names the
    ``companion-core[...]`` extra that brings it."""

    def __init__(self, what: str, module: str, extra: str) -> None:
        self.module = module
        self.extra = extra
        super().__init__(f"{what} needs {module}, which is not installed in this environment: "
                         f"pip install 'companion-core[{extra}]'")


@dataclasses.dataclass(frozen=True)
class ColumnInfo:
    """One column of a log.

    ``type`` is ``float``, ``int``, ``bool`` or ``str``, or ``""`` while unknown (a sidecar
    rebuilt from the header has no types; :func:`companion_core.logs.reader.infer_types` fills
    them in from the values). ``kind`` tells the three fixed columns, sensor columns and
    telemetry (MAVLink message) columns apart.
    """

    name: str
    group: str | None
    field: str
    unit: str
    type: str
    kind: Kind
    source: str = ""
    description: str = ""

    @property
    def numeric(self) -> bool:
        return self.type in NUMERIC_TYPES

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "group": self.group, "field": self.field, "unit": self.unit,
                "type": self.type or None, "kind": self.kind, "source": self.source,
                "description": self.description}


def parse_header_name(name: str) -> tuple[str | None, str, str]:
    """``(group, field, unit)`` of a header cell: ``tmp117.temperature (degC)`` gives
    ``("tmp117", "temperature", "degC")``; a fixed column has no group."""
    if name in FIXED_TYPES:
        return None, name.split(" ")[0], FIXED_TYPES[name][1]
    match = HEADER_PATTERN.match(name)
    if match is None:
        return None, name, ""
    return match["group"], match["field"], match["unit"] or ""


def guess_kind(group: str | None, sensor_groups: set[str] | None) -> Kind:
    """Sensor or telemetry column. With a sidecar, its ``sensors`` list decides; without one,
    MAVLink message names are upper case (``VFR_HUD``, with an instance ``BATTERY_STATUS[1]`` or
    a text one ``NAMED_VALUE_FLOAT[t_air]``) and sensor plugin names are not."""
    if group is None:
        return "fixed"
    if sensor_groups is not None:
        return "sensor" if group in sensor_groups else "telemetry"
    message = group.split("[", 1)[0]  # the instance may be any text
    return "telemetry" if message and message.upper() == message else "sensor"


def build_columns(
    header: list[str], entries: list[dict[str, Any]] | None, sensor_groups: set[str] | None
) -> tuple[list[ColumnInfo], list[str]]:
    """Columns named by the CSV header, described by the sidecar's entries where they match.

    Returns the columns and notes about disagreements (the header is what the rows follow).
    """
    notes = []
    by_name = {e.get("name"): e for e in entries or [] if isinstance(e, dict)}
    if entries is not None and [e.get("name") for e in entries if isinstance(e, dict)] != header:
        notes.append("the sidecar's column list differs from the CSV header; the header is used")
    columns = []
    for name in header:
        entry = by_name.get(name, {})
        group, field, unit = parse_header_name(name)
        fixed = FIXED_TYPES.get(name)
        kind_type = fixed[0] if fixed else str(entry.get("type") or "")
        if kind_type not in NUMERIC_TYPES | {"str", ""}:
            kind_type = ""
        if fixed is None and isinstance(entry.get("group"), str):
            group = entry["group"]
        columns.append(ColumnInfo(
            name=name,
            group=group if fixed is None else None,
            field=str(entry.get("field") or field),
            unit=str(entry["unit"]) if isinstance(entry.get("unit"), str) else unit,
            type=kind_type,
            kind=guess_kind(group if fixed is None else None, sensor_groups),
            source=str(entry.get("source") or ""),
            description=str(entry.get("description") or ""),
        ))
    return columns, notes


def _count(count: float, one: str, many: str) -> str:
    return f"{count:g} {one if count == 1 else many}"


@dataclasses.dataclass(frozen=True)
class SensorInfo:
    """A sensor of the log, from the sidecar (only ``group`` is known without one)."""

    group: str
    plugin: str | None = None
    chip: str | None = None
    bus: int | None = None
    address: str | None = None
    serial: str | None = None
    health: str | None = None
    faults: dict[str, float] | None = None  # glitches, outages, outage_s, reinits, brownouts
    stale_after_s: float | None = None
    """Age at which the logger empties the sensor's cells (a first reading takes up to that);
    used to tell a start-up from a fault, not listed (it is in the sidecar)."""

    def to_json(self) -> dict[str, Any]:
        doc = dataclasses.asdict(self)
        del doc["stale_after_s"]
        return doc

    def faults_text(self) -> str | None:
        """``3 glitches ridden out, 1 outage (12.0 s), 1 re-initialisation``; None without
        fault counts (an older sidecar), ``none`` when nothing went wrong."""
        faults = self.faults
        if faults is None:
            return None
        parts = []
        if faults.get("glitches"):
            parts.append(_count(faults["glitches"], "glitch", "glitches") + " ridden out")
        if faults.get("outages"):
            parts.append(_count(faults["outages"], "outage", "outages")
                         + f" ({float(faults.get('outage_s', 0.0)):.1f} s)")
        if faults.get("brownouts"):
            parts.append(_count(faults["brownouts"], "lost configuration",
                                "lost configurations") + " (brown-out)")
        if faults.get("reinits"):
            parts.append(_count(faults["reinits"], "re-initialisation", "re-initialisations"))
        return ", ".join(parts) or "none"

    def text(self) -> str:
        where = f"bus {self.bus} {self.address}" if self.bus is not None else ""
        details = ", ".join(p for p in (self.chip, where, self.health) if p)
        return f"{self.group} ({details})" if details else self.group


@dataclasses.dataclass
class LogInfo:
    """One log: where it is, what it holds, and how it ended.

    Times: ``started_utc``/``ended_utc`` are the first and last rows' ``utc`` cells (ISO 8601),
    ``duration_s`` the seconds from the first row to the last on the monotonic clock. ``size``
    is the CSV's size in bytes, ``sidecar_size`` the sidecar's (None when missing). ``rows`` is
    None only when it cannot be known.
    """

    index: int
    path: Path
    delimiter: str
    columns: list[ColumnInfo]
    source: Literal["sidecar", "csv"]
    sidecar: dict[str, Any] | None
    sidecar_problem: str | None
    finished: bool
    repaired: dict[str, Any] | None
    started_utc: str | None
    ended_utc: str | None
    start_reason: str | None
    end_reason: str | None
    duration_s: float | None
    rows: int | None
    size: int
    sidecar_size: int | None
    rate_hz: float | None
    clock_source: str
    clock_synchronized: bool | None
    vehicle: dict[str, Any] | None
    vehicle_text: str
    sensors: list[SensorInfo]
    notes: list[str] = dataclasses.field(default_factory=list)
    simulated: bool = False  # written by `companion log --sim`: not a flight
    live: bool = False  # being written now by a running `companion log`

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def sidecar_path(self) -> Path:
        return self.path.with_suffix(".json")

    @property
    def status(self) -> Status:
        if self.live and not self.finished:
            return "live"
        if self.repaired is not None:
            return "repaired"
        return "finished" if self.finished else "unfinished"

    def column(self, name: str) -> ColumnInfo:
        for column in self.columns:
            if column.name == name:
                return column
        raise KeyError(name)

    def groups(self) -> dict[str, list[ColumnInfo]]:
        """Sensor and message groups in column order, each with its columns."""
        found: dict[str, list[ColumnInfo]] = {}
        for column in self.columns:
            if column.group is not None:
                found.setdefault(column.group, []).append(column)
        return found

    def to_json(self) -> dict[str, Any]:
        """The ``companion logs list --json`` entry (schema 1)."""
        return {
            "index": self.index,
            "file": self.name,
            "path": str(self.path),
            "source": self.source,
            "sidecar": str(self.sidecar_path) if self.sidecar_size is not None else None,
            "sidecar_problem": self.sidecar_problem,
            "status": self.status,
            "finished": self.finished,
            "live": self.live,
            "simulated": self.simulated,
            "repaired": self.repaired,
            "started_utc": self.started_utc,
            "ended_utc": self.ended_utc,
            "start_reason": self.start_reason,
            "end_reason": self.end_reason,
            "clock_source": self.clock_source,
            "clock_synchronized": self.clock_synchronized,
            "duration_s": self.duration_s,
            "rows": self.rows,
            "size_bytes": self.size,
            "sidecar_bytes": self.sidecar_size,
            "rate_hz": self.rate_hz,
            "vehicle": self.vehicle,
            "vehicle_text": self.vehicle_text,
            "sensors": [s.to_json() for s in self.sensors],
            "columns": len(self.columns),
            "notes": list(self.notes),
        }
