"""The contract between a telemetry source and the runner.

A source runs in its own thread after ``start()`` and keeps, for every message (group) it was
configured for, the latest values with the monotonic time they were received. The runner never
waits on it: ``snapshot()`` and ``status()`` return at once.

Optional parts a source may offer (the defaults say "not offered"): groups that appear while it
runs (``column_generation`` changes, ``columns()`` then lists them), the end of a recording
(``finished``), a UTC time reference (``time_reference``), link-quality counters
(``link_quality``) and reading in step with the rows (``follow_rows``). The runner decides
what to do with them: a new file, the end of the run, the ``utc`` column, the sidecar.
"""

from __future__ import annotations

import abc
import dataclasses
import enum
from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import BaseModel, ConfigDict

from companion_core.readings import Column

if TYPE_CHECKING:
    from companion_core.schedule import RowSchedule


class LinkState(enum.StrEnum):
    CONNECTING = "connecting"  # no autopilot seen yet
    CONNECTED = "connected"  # the autopilot's messages arriving
    LOST = "lost"  # had an autopilot, none of its messages within the timeout


@dataclasses.dataclass(frozen=True)
class LinkStatus:
    """The link as the runner sees it.

    armed: the autopilot's MAV_MODE_FLAG_SAFETY_ARMED from its last heartbeat, held while any
        of its messages arrive; None while no autopilot is connected.
    last_heartbeat: monotonic seconds of the last autopilot heartbeat, None if never.
    vehicle: what is known of the vehicle (system id, autopilot, type, firmware), for metadata.
    last_message: monotonic seconds of the autopilot's last message of any kind, None if never.
    problem: why nothing usable arrives, while that is so (a missing device, a wrong baud rate).
    """

    state: LinkState
    armed: bool | None = None
    last_heartbeat: float | None = None
    vehicle: dict[str, Any] = dataclasses.field(default_factory=dict)
    last_message: float | None = None
    problem: str | None = None


@dataclasses.dataclass(frozen=True)
class Latest:
    """The latest values of one group, in the order of that group's columns, and when received.

    ``interval``: seconds the group is expected between messages (requested or measured), None
    if unknown; the runner blanks a value only once it is older than a few intervals (with
    ``log.telemetry_stale_after`` as the floor). ``count``: messages of the group received so
    far, from which rates are measured.
    """

    values: tuple[Any, ...]
    received: float
    interval: float | None = None
    count: int = 0


@dataclasses.dataclass(frozen=True)
class TimeReference:
    """UTC from the telemetry: ``utc = monotonic + offset`` (seconds since the Unix epoch).

    ``source``: ``autopilot`` (its GPS time, SYSTEM_TIME) or ``tlog`` (the time stamps of a
    telemetry log being replayed).
    """

    offset: float
    source: str


class TelemetryOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TelemetrySource(abc.ABC):
    """Base of telemetry sources, registered with ``companion_register_telemetry``.

    ``Options`` is the pydantic model of the source's configuration section.
    """

    name: ClassVar[str]
    Options: ClassVar[type[TelemetryOptions]] = TelemetryOptions

    @abc.abstractmethod
    def columns(self) -> list[Column]:
        """Every column the source can fill, fixed before ``start()``, grouped per message."""

    @abc.abstractmethod
    def start(self) -> None:
        """Start the background thread; returns at once."""

    @abc.abstractmethod
    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread and close the connection within ``timeout`` seconds."""

    @abc.abstractmethod
    def status(self) -> LinkStatus:
        """The current link state; never blocks."""

    @abc.abstractmethod
    def snapshot(self) -> dict[str, Latest]:
        """Group -> latest values; groups with no message yet are absent. Never blocks."""

    def set_status_line(self, text: str, severity: int = 5) -> None:  # noqa: B027
        """The line the source repeats to the ground station (e.g. "Companion: logging 00012");
        severity is a MAVLink MAV_SEVERITY (5 = NOTICE). Default: nothing."""

    def send_status_text(self, text: str, severity: int) -> None:  # noqa: B027
        """Tell the ground station something (MAVLink STATUSTEXT); default: nothing."""

    def send_named_values(self, values: dict[str, float]) -> None:  # noqa: B027
        """Forward sensor values to the ground station (NAMED_VALUE_FLOAT); default: nothing."""

    def follow_rows(self, schedule: RowSchedule) -> None:  # noqa: B027
        """The row loop's deadlines (given before ``start()``), for a source that reads in
        batches to read just before each row rather than more often; default: ignored."""

    def column_generation(self) -> int:
        """Changes whenever ``columns()`` changed (a group appeared); default: never."""
        return 0

    def finished(self) -> bool:
        """True once the source has nothing more to deliver (a replay reached its end)."""
        return False

    def time_reference(self) -> TimeReference | None:
        """A UTC time base of the telemetry's own, None if it has none (the default)."""
        return None

    def link_quality(self) -> dict[str, Any] | None:
        """Counters since start: ``bytes``, ``frames``, ``crc_errors``... and per sender
        (``components``); None if the source keeps none (the default)."""
        return None
