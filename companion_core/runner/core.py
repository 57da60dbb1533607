"""The runner: bus workers, the telemetry source, the row loop and the writer, composed.

Threads: one per I2C bus (:mod:`companion_core.runner.buses`), the telemetry source's own, the
writer's (:mod:`companion_core.runner.writer`) and the row loop (the caller's thread). The row
loop runs at ``log.rate`` on absolute monotonic deadlines (tick *k* is due at ``t0 + k/rate``,
so there is no drift; a tick that is late by more than a period is skipped and counted, never
bunched). It only reads latest values (a tuple per sensor, ``snapshot()`` of the source) and
appends to the writer's queue, so a slow sensor, disk or link cannot delay it.

Time is injectable: ``clock`` (monotonic) and ``wall`` (UTC). :meth:`Runner.advance` drives
every component in time order on a :class:`~companion_core.clock.SimClock` without threads,
which makes whole runs (arming, faults, disk trouble) deterministic in tests.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
from collections import deque
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from typing import Any

from companion_core import state as sensor_state
from companion_core.clock import SYSTEM_CLOCK, Clock, SimClock, SystemClock
from companion_core.readings import Column
from companion_core.registry import Registry
from companion_core.runner.buses import BusOpener, BusWorker
from companion_core.runner.compensation import Compensator
from companion_core.runner.health import Backoff, Health, retry_limit
from companion_core.runner.metadata import (
    clock_metadata,
    host_metadata,
    link_quality_delta,
    system_clock_synchronized,
)
from companion_core.runner.policy import Policy, RowState
from companion_core.runner.sensors import SensorSlot
from companion_core.runner.timebase import TimeKeeper
from companion_core.runner.writer import Writer
from companion_core.schedule import RowSchedule
from companion_core.sensor import DeviceInfo, Sensor, instance_group
from companion_core.sinks.base import Row, Session, Sink, SinkFile
from companion_core.state import StateDirectory, sensor_key
from companion_core.stopflag import StopFlag, StopSignal
from companion_core.telemetry.base import Latest, LinkState, LinkStatus, TelemetrySource

log = logging.getLogger("companion.runner")

STALE_PERIODS = 3.0
"""Default ``stale_after`` of a sensor, in sample periods."""

MAV_SEVERITY_ERROR = 3
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_NOTICE = 5

RATE_WINDOW = 5.0
"""Seconds over which message rates are measured for the status view."""
RATE_SAMPLE = 0.5

STALE_INTERVALS = 3.0
"""A telemetry value is written empty once older than this many of its message's intervals
(requested or measured), and never before ``log.telemetry_stale_after``."""

END_OF_LOG = "end of the telemetry log"
"""Why the run ended when the telemetry source (a tlog replay) has nothing more to deliver."""

MAX_HELD_ROWS = 20_000
"""At most this many rows of the wait for an autopilot are held in memory (the newest)."""


@dataclasses.dataclass(frozen=True)
class TickInfo:
    """What one row-loop iteration did; given to every ``on_tick`` hook.

    ``late`` is how many seconds after its deadline the tick ran.
    """

    monotonic: float
    state: RowState
    wrote: bool
    late: float
    file: SinkFile | None


TickHook = Callable[[TickInfo], None]


@dataclasses.dataclass(frozen=True)
class SensorStatus:
    group: str
    chip: str
    where: str
    health: str
    age: float | None
    values: list[tuple[Column, Any]]
    error: str
    counts: dict[str, Any] = dataclasses.field(default_factory=dict)  # FaultCounts, this run


@dataclasses.dataclass(frozen=True)
class RunnerStatus:
    """A snapshot for the live view and the one-line status."""

    state: str
    uptime: float
    file: SinkFile | None
    files: int
    rows_dropped: int
    missed_ticks: int
    trouble: str | None
    link: LinkStatus | None
    telemetry: list[tuple[str, float | None, float]]  # group, age (s), rate (Hz)
    sensors: list[SensorStatus]


def describe_vehicle(vehicle: dict[str, Any]) -> str:
    """``system 1, ARDUPILOTMEGA GROUND_ROVER, firmware 4.5.7`` from LinkStatus.vehicle."""
    parts = []
    if "system_id" in vehicle:
        parts.append(f"system {vehicle['system_id']}")
    kind = " ".join(str(vehicle[k]) for k in ("autopilot", "vehicle_type") if k in vehicle)
    if kind:
        parts.append(kind)
    if "firmware_version" in vehicle:
        parts.append(f"firmware {vehicle['firmware_version']}")
    return ", ".join(parts) or "no details yet"


class Runner:
    """The logging service for one configuration.

    ``settings`` is a :class:`companion_core.config.Settings`; ``registry`` provides the sensor
    classes; ``opener`` opens a bus by number; ``source`` is the autopilot link (None: no
    autopilot); ``sink`` stores the rows (the primary record) and each of ``extra_sinks``
    gets them after it, from a writer of its own. ``threaded=False`` runs sinks inline (for
    :meth:`advance`). ``clock_synchronized`` says whether the system clock (``wall``) is
    synchronized (default: the kernel's answer), which decides where ``utc`` comes from.
    """

    def __init__(
        self,
        settings: Any,
        registry: Registry,
        *,
        opener: BusOpener,
        sink: Sink,
        source: TelemetrySource | None = None,
        clock: Clock = SYSTEM_CLOCK,
        wall: Callable[[], datetime] | None = None,
        threaded: bool = True,
        clock_synchronized: Callable[[], bool | None] | None = None,
        extra_sinks: Sequence[Sink] = (),
        simulated: bool = False,
    ) -> None:
        self.settings = settings
        self.simulated = simulated  # `--sim`: every file's sidecar says so
        self.registry = registry
        self.opener = opener
        self.sink = sink
        self.source = source
        self.clock = clock
        self.wall = wall or (lambda: datetime.now(UTC))
        self.threaded = threaded
        self.on_tick: list[TickHook] = []
        self.schedule = RowSchedule(1.0 / settings.log.rate)
        """The row deadlines, which the bus workers and the source align their work to."""
        connect_grace = settings.log.connect_grace
        # the rows of the wait for an autopilot, written if none comes (the newest kept)
        self._held: deque[Row] = deque(
            maxlen=max(1, min(MAX_HELD_ROWS, int(connect_grace * settings.log.rate) + 2)))
        self.metadata_extra: dict[str, Any] = {}
        """Keys added to every sidecar of this run (``converted_from`` for a conversion)."""
        self.writer = Writer(
            sink, threaded=threaded, retry_interval=settings.log.retry_interval,
            max_pending=max(64, int(settings.log.rate * 30)) + (self._held.maxlen or 0),
            notify=self._notify,
        )
        self.sinks: list[Sink] = [sink, *extra_sinks]
        for extra in extra_sinks:
            self.writer.followers.append(Writer(
                extra, threaded=threaded, retry_interval=settings.log.retry_interval,
                max_pending=max(64, int(settings.log.rate * 30)), primary=False,
            ))
        for each in self.sinks:
            each.peers = [other for other in self.sinks if other is not each]
        self.workers: list[BusWorker] = []
        self.compensator = Compensator(
            self._all_slots, interval=settings.sensors.compensation_interval,
            enabled=settings.sensors.compensation,
        )
        self.stop_event: StopSignal = StopFlag()
        self._status_key: tuple[Any, ...] | None = None  # what the STATUSTEXT line was made of
        self.session: Session | None = None
        self.sessions = 0
        self.missed_ticks = 0
        self.started_at = 0.0
        self.state = RowState.CONNECTING
        self._added: list[SensorSlot] = []
        self._added_lock = threading.Lock()
        self._slots: list[SensorSlot] = []
        self._telemetry_groups: list[tuple[str, int]] = []
        self._telemetry_columns: list[Column] = []
        self._telemetry_generation = 0
        self._link_seen: LinkStatus | None = None
        self._no_autopilot_logged = False
        self._rates: dict[str, deque[tuple[float, int]]] = {}
        self._arrivals: dict[str, int] = {}
        self._rates_sampled: float | None = None
        self._last_received: dict[str, float] = {}
        self.timekeeper = TimeKeeper(
            self.wall, clock_synchronized or system_clock_synchronized, source)
        self._row_utc: datetime | None = None
        self._link_baseline: dict[str, Any] | None = None
        mavlink = getattr(settings, "mavlink", None)
        named = getattr(mavlink, "named_values", None)
        self._forward_named = source is not None and bool(getattr(named, "enabled", False))
        self._hook_errors: set[int] = set()
        self._setup_done = False
        self._continues: int | None = None
        self._status_text = ""
        self._k = 0
        self._t0 = 0.0
        self.policy = Policy(
            when=settings.log.when, disarm_grace=settings.log.disarm_grace,
            connect_grace=connect_grace, start=0.0, has_autopilot_link=source is not None,
        )
        state_root = settings.sensors.state_directory or sensor_state.default_state_directory()
        self.state_directory: StateDirectory | None = StateDirectory(state_root)
        """Where sensors keep what must survive a restart; None: nothing is persisted (--sim)."""
        self.cannot_write: str | None = None  # why not a single row could be stored, if so

    # --- setup --------------------------------------------------------------------------------

    def setup(self) -> None:
        """Repair old files, open the buses, find the sensors, fix the columns. Idempotent."""
        if self._setup_done:
            return
        self._setup_done = True
        for message in self.sink.recover():
            log.warning("%s", message)
        check = getattr(self.sink, "cannot_write", None)  # a duck-typed sink may lack it
        self.cannot_write = check() if check is not None else None
        if self.cannot_write:
            log.error("NOTHING WILL BE LOGGED: %s", self.cannot_write)
            self._notify("Companion: disk budget, NOTHING logged", MAV_SEVERITY_ERROR)
        now = self.clock.monotonic()
        self.started_at = now
        self.policy.start = now
        cfg = self.settings.sensors
        for number in self.settings.i2c.buses:
            self.workers.append(BusWorker(
                number, self.opener, clock=self.clock,
                sensors=lambda: self.registry.sensors.values(),
                make_slot=self._detected_slot, on_new_slot=self._hot_plugged,
                auto_detect=cfg.auto_detect, rescan_interval=cfg.rescan_interval,
                rescan=cfg.rescan, backoff=Backoff(cfg.retry_initial, cfg.retry_max),
                schedule=self.schedule,
            ))
        by_bus = {w.number: w for w in self.workers}
        for entry in cfg.devices:
            cls = self.registry.sensor(entry.plugin)
            bus = self.settings.i2c.buses[0] if entry.bus is None else entry.bus
            address = cls.addresses[0] if entry.address is None else entry.address
            slot = self._make_slot(
                cls, bus, address, options=cls.Options.model_validate(entry.options),
                period=entry.period, stale_after=entry.stale_after, explicit=True,
            )
            by_bus[bus].slots.append(slot)
        for worker in self.workers:
            if worker.ensure_bus(now) and cfg.auto_detect:
                worker.scan(now)
        for slot in self._all_slots():
            slot.next_due = now
            self.compensator.attach(slot)
        self._slots = self._all_slots()
        if self.source is not None:
            self._refresh_telemetry()
        found = ", ".join(s.label for s in self._slots) or "none"
        log.info("sensors: %s", found)
        if not self._slots:
            expected = cfg.auto_detect or cfg.devices
            (log.warning if expected else log.info)(
                "no sensors on buses %s: rows will hold only time, state and telemetry",
                self.settings.i2c.buses)

    def _all_slots(self) -> list[SensorSlot]:
        return [slot for worker in self.workers for slot in worker.slots]

    def _refresh_telemetry(self) -> list[str]:
        """Take the source's columns as they are now; returns the groups that are new."""
        assert self.source is not None
        before = {group for group, _ in self._telemetry_groups}
        self._telemetry_generation = self.source.column_generation()
        self._telemetry_columns = list(self.source.columns())
        groups: dict[str, int] = {}
        for column in self._telemetry_columns:
            groups[column.group] = groups.get(column.group, 0) + 1
        self._telemetry_groups = list(groups.items())
        return [group for group in groups if group not in before]

    def _telemetry_changed(self) -> bool:
        """True when the source has groups the current columns lack (a second battery)."""
        generation = self._telemetry_generation
        return bool(self._ask("column_generation", generation) != generation)

    def _ask(self, what: str, default: Any = None) -> Any:
        """``source.<what>()``, or ``default`` without a source or when it fails: the source
        must never stop the rows."""
        if self.source is None:
            return default
        try:
            return getattr(self.source, what)()
        except Exception:
            log.exception("telemetry source %s() failed", what)
            return default

    def _make_slot(
        self, cls: type[Sensor], bus: int, address: int, *, options: Any = None,
        period: float | None = None, stale_after: float | None = None, explicit: bool = False,
        info: DeviceInfo | None = None,
    ) -> SensorSlot:
        first = not any(s.cls is cls for s in self._all_slots())
        options = options if options is not None else cls.Options()
        if period is None:
            # a reading taken between two rows would never be written: by default a sensor is
            # read at most once per row (an MPR's 10 Hz becomes 5 Hz at the default rate)
            period = max(cls.period_for(options), self.schedule.period)
        cfg = self.settings.sensors
        return SensorSlot(
            cls, bus, address,
            group=instance_group(cls.name, bus, address, first=first),
            options=options,
            period=period,
            stale_after=stale_after if stale_after is not None else STALE_PERIODS * period,
            backoff=Backoff(cfg.retry_initial,
                            retry_limit(period, cfg.retry_initial, cfg.retry_max)),
            explicit=explicit, info=info, reinit_after=cfg.reinit_after,
            state_check_interval=cfg.state_check_interval,
            state=(self.state_directory.sensor(sensor_key(cls.name, bus, address))
                   if self.state_directory is not None else None),
        )

    def _detected_slot(
        self, cls: type[Sensor], bus: int, address: int, info: DeviceInfo
    ) -> SensorSlot:
        return self._make_slot(cls, bus, address, info=info)

    def _hot_plugged(self, slot: SensorSlot) -> None:
        """Called on a bus worker's thread when a chip appears after start."""
        self.compensator.attach(slot)
        log.info("%s appeared (hot-plug)", slot.label)
        with self._added_lock:
            self._added.append(slot)

    # --- columns and metadata -----------------------------------------------------------------

    @property
    def slots(self) -> list[SensorSlot]:
        """The sensors of the current column set, in column order."""
        return self._slots

    @property
    def columns(self) -> list[Column]:
        """Sensor columns, then telemetry columns, as in the file being written."""
        return [c for slot in self._slots for c in slot.columns] + self._telemetry_columns

    def _session_metadata(self, link: LinkStatus | None) -> dict[str, Any]:
        log_cfg = self.settings.log
        return {
            "sensors": [slot.describe() for slot in self._slots],
            "autopilot": self._autopilot(link),
            "telemetry_source": self.source.name if self.source is not None else None,
            "compensation": {
                "enabled": self.compensator.enabled,
                "interval_s": self.compensator.interval,
                "targets": self.compensator.describe(),
            },
            "clock": self._clock_metadata([]),
            "software": host_metadata(),
            "rate_hz": log_cfg.rate,
            "when": log_cfg.when,
            "simulated": self.simulated,
            "configuration": self.settings.model_dump(mode="json"),
            **self.metadata_extra,
        }

    def _closing_metadata(self, clock: dict[str, Any] | None = None) -> dict[str, Any]:
        link = self._link_status()
        meta = {
            "sensors": [slot.describe() for slot in self._slots],
            "autopilot": self._autopilot(link),
            "compensation": {
                "enabled": self.compensator.enabled,
                "interval_s": self.compensator.interval,
                "targets": self.compensator.describe(),
            },
            "rows_dropped": self.writer.dropped_queue + self.writer.dropped_disk,
        }
        if clock is not None:
            meta["clock"] = clock
        quality = self._link_quality()
        if quality is not None:
            meta["link_quality"] = link_quality_delta(quality, self._link_baseline)
        return meta

    def _clock_metadata(self, steps: list[dict[str, Any]]) -> dict[str, Any]:
        keeper = self.timekeeper
        utc = self._row_utc
        return clock_metadata(
            keeper.monotonic_label, synchronized=keeper.synced,
            utc_source=keeper.current, steps=steps,
            system_offset=keeper.offset_of_system(utc) if utc is not None else None,
        )

    def _link_quality(self) -> dict[str, Any] | None:
        quality: dict[str, Any] | None = self._ask("link_quality")
        return quality

    def _autopilot(self, link: LinkStatus | None) -> dict[str, Any] | None:
        if self.source is None:
            return None
        vehicle = self._link_seen.vehicle if self._link_seen is not None else {}
        return {"link": str(link.state) if link else None, **vehicle}

    # --- the row loop -------------------------------------------------------------------------

    def _link_status(self) -> LinkStatus | None:
        status: LinkStatus | None = self._ask("status")
        return status

    def _track_link(self, link: LinkStatus | None) -> None:
        """Log each link transition once; remember the vehicle details for the metadata."""
        if link is None:
            return
        before = self._link_seen
        if before is None or link.state != before.state:
            if link.state == LinkState.CONNECTED:
                log.info("autopilot connected: %s, %s", describe_vehicle(link.vehicle),
                         "armed" if link.armed else "disarmed")
            elif link.state == LinkState.LOST:
                log.warning("autopilot link lost: MAVLink cells stay empty until it returns")
        elif link.state == LinkState.CONNECTED and bool(before.armed) != bool(link.armed):
            log.info("autopilot %s", "armed" if link.armed else "disarmed")
        if link.vehicle or before is None:
            self._link_seen = link
        else:
            self._link_seen = dataclasses.replace(link, vehicle=before.vehicle)

    def _publish_armed(self, link: LinkStatus | None) -> None:
        """Tell the bus workers whether the vehicle is armed (hot-plug scans pause in flight).
        No autopilot link at all: a bench, never armed; connecting or lost: the last state."""
        if self.source is None:
            armed = False
        elif link is not None and link.state == LinkState.CONNECTED:
            armed = bool(link.armed)
        else:
            armed = any(worker.armed for worker in self.workers)
        for worker in self.workers:
            worker.armed = armed

    def tick(self, now: float, late: float = 0.0) -> TickInfo:
        """One row-loop iteration at monotonic ``now``."""
        link = self._link_status()
        self._track_link(link)
        utc = self._row_utc = self.timekeeper.utc(now)
        self._publish_armed(link)
        snapshot = self._snapshot()
        # the rules run on the tick's own schedule: a tick that ran late must not shorten a grace
        decision = self.policy.decide(now - late, link)
        if decision.state == RowState.NO_AUTOPILOT and not self._no_autopilot_logged:
            if self.source is not None:
                log.warning("no autopilot after %.1f s: logging as though armed, from the start "
                            "(%d rows of the wait kept)", self.policy.connect_grace,
                            len(self._held))
            self._no_autopilot_logged = True
        if decision.end and self.session is not None:
            self._end_session(decision.end)
        added = self._take_added()
        new, reason = decision.new, decision.reason
        if added:
            names = ", ".join(s.group for s in added)
            self._slots = self._all_slots()
            self._held.clear()  # other columns now
            if self.session is not None and decision.write and not new:
                previous = self.session
                self._end_session(f"columns changed: {names} appeared")
                new, reason = True, f"continued with new columns ({names})"
                self._continues = previous.number
        if self._telemetry_changed() and (decision.write or self.session is None):
            appeared = ", ".join(self._refresh_telemetry())
            if self.session is not None and not new and appeared:
                previous = self.session
                self._end_session(f"columns changed: {appeared} appeared")
                new, reason = True, f"continued with new columns ({appeared})"
                self._continues = previous.number
        if decision.hold:
            self._held.append(Row(now, utc, str(RowState.NO_AUTOPILOT),
                                  self._values(now, link, snapshot)))
        if decision.write:
            if new or self.session is None:
                self._new_session(reason or str(decision.state), link)
            assert self.session is not None
            if decision.state == RowState.NO_AUTOPILOT and new:
                for held in self._held:
                    self.writer.write(self.session, held)
            values = self._values(now, link, snapshot)
            row = Row(now, utc, str(decision.state), values)
            self.writer.write(self.session, row)
        if not decision.hold:
            self._held.clear()
        self.state = decision.state
        if self._forward_named:
            self._send_named_values(now)
        self._measure_rates(now, snapshot)
        self._update_status_text()
        info = TickInfo(now, decision.state, decision.write, late, self.writer.file)
        for index, hook in enumerate(list(self.on_tick)):
            try:
                hook(info)
            except Exception:
                if index not in self._hook_errors:  # a broken hook is reported once
                    log.exception("on_tick hook %r failed", hook)
                    self._hook_errors.add(index)
        return info

    def _update_status_text(self) -> None:
        """Keep the source's periodic STATUSTEXT (if it has one) saying what we do."""
        setter = getattr(self.source, "set_status_line", None)
        if setter is None:
            return
        file = self.writer.file
        # the line changes with these only: most ticks stop here, no text is built
        key = (self.writer.trouble, self.writer.disk_full, file, self.session is None,
               self.state)
        if key == self._status_key:
            return
        self._status_key = key
        if self.writer.trouble is not None:
            what = "disk full" if self.writer.disk_full else "write error"
            text, severity = f"Companion: NOT logging ({what})", MAV_SEVERITY_WARNING
        elif file is not None:
            text, severity = f"Companion: logging {file.path.stem}", MAV_SEVERITY_NOTICE
        elif self.session is not None:
            # the writer thread is opening the file: its name comes with the next tick
            text, severity = "Companion: logging", MAV_SEVERITY_NOTICE
        else:
            text, severity = f"Companion: not logging ({self.state})", MAV_SEVERITY_NOTICE
        if text != self._status_text:
            self._status_text = text
            try:
                setter(text, severity)
            except Exception:
                log.debug("set_status_line failed", exc_info=True)

    def _new_session(self, reason: str, link: LinkStatus | None) -> None:
        self.sessions += 1
        self.timekeeper.take_steps()  # steps between files belong to none
        self._link_baseline = self._link_quality()
        now = self.clock.monotonic()
        for slot in self._slots:
            slot.new_session(now)  # fault counts are per file
        metadata = self._session_metadata(link)
        if self._continues is not None:
            metadata["continues_session"] = self._continues
            self._continues = None
        self.session = Session(self.sessions, self.columns, metadata, reason)

    def _end_session(self, reason: str) -> None:
        session, self.session = self.session, None
        if session is not None:
            clock = {**session.metadata.get("clock", {}),
                     "steps": self.timekeeper.take_steps()}
            self.writer.end(session, reason, self._closing_metadata(clock))

    def _take_added(self) -> list[SensorSlot]:
        if not self._added:
            return []
        with self._added_lock:
            added, self._added = self._added, []
        return added

    def _snapshot(self) -> dict[str, Latest]:
        if not self._telemetry_groups:
            return {}
        snapshot: dict[str, Latest] = self._ask("snapshot", {})
        return snapshot

    def _values(
        self, now: float, link: LinkStatus | None, snapshot: dict[str, Latest]
    ) -> tuple[Any, ...]:
        values: list[Any] = []
        for slot in self._slots:
            values.extend(slot.values_at(now))
        lost = link is None or link.state == LinkState.LOST
        stale_after = self.settings.log.telemetry_stale_after
        for group, count in self._telemetry_groups:
            latest = snapshot.get(group)
            if latest is None or lost or len(latest.values) != count:
                values.extend([None] * count)
                continue
            limit = stale_after
            if latest.interval is not None and STALE_INTERVALS * latest.interval > limit:
                limit = STALE_INTERVALS * latest.interval
            if now - latest.received > limit:
                values.extend([None] * count)
            else:
                values.extend(latest.values)
        return tuple(values)

    def _send_named_values(self, now: float) -> None:
        """The sensors' latest numbers to the ground station (the source rate-limits)."""
        assert self.source is not None
        values: dict[str, float | int] = {}
        for slot in self._slots:
            for name, value in zip(slot.names, slot.values_at(now), strict=True):
                if isinstance(value, int | float) and not isinstance(value, bool):
                    values[name] = value
        if not values:
            return
        try:
            self.source.send_named_values(values)
        except Exception:  # the source must never stop the rows
            log.exception("sending named values failed")
            self._forward_named = False

    def _measure_rates(self, now: float, snapshot: dict[str, Latest]) -> None:
        """Arrivals per group over the last RATE_WINDOW s: the source's message counts (every
        message, also those between two rows; sampled every RATE_SAMPLE s), or, from a source
        that does not count, one arrival per new receive time (sampled every row)."""
        counting = any(latest.count for latest in snapshot.values())
        if counting and self._rates_sampled is not None and \
                now - self._rates_sampled < RATE_SAMPLE:
            return
        self._rates_sampled = now
        for group, latest in snapshot.items():
            if counting:
                arrivals = latest.count
            else:
                arrivals = self._arrivals.get(group, 0)
                if self._last_received.get(group) != latest.received:
                    self._last_received[group] = latest.received
                    arrivals += 1
            self._arrivals[group] = arrivals
            samples = self._rates.setdefault(group, deque())
            samples.append((now, arrivals))
            while len(samples) > 2 and now - samples[1][0] >= RATE_WINDOW:
                samples.popleft()

    def _rate(self, group: str) -> float:
        samples = self._rates.get(group)
        if not samples or len(samples) < 2:
            return 0.0
        (t0, a0), (t1, a1) = samples[0], samples[-1]
        return (a1 - a0) / (t1 - t0) if t1 > t0 else 0.0

    # --- running ------------------------------------------------------------------------------

    def start(self) -> None:
        """Start the source, the bus workers and the writer (threaded mode)."""
        self.setup()
        self.writer.start()
        for follower in self.writer.followers:
            follower.start()
        if self.source is not None and self.threaded:
            follow = getattr(self.source, "follow_rows", None)  # a duck-typed source may lack it
            if follow is not None:
                follow(self.schedule)
            self.source.start()
        if self.threaded:
            for worker in self.workers:
                worker.start(self.stop_event)

    def run(self, duration: float | None = None, stop: StopSignal | None = None) -> str:
        """Run the row loop on the real clock until ``stop`` is set or ``duration`` seconds pass.

        Returns why it stopped. Rows are due at ``t0 + k/rate``: with a duration of 3 s at 5 Hz
        that is 15 ticks.
        """
        stop = stop or self.stop_event
        self.start()
        period = 1.0 / self.settings.log.rate
        self._await_autopilot(period)
        t0 = self.clock.monotonic()
        self.schedule.start(t0)
        k = 0
        reason = "stopped"
        behind_logged = False
        try:
            while True:
                deadline = t0 + k * period
                if duration is not None and deadline - t0 >= duration - 1e-9:
                    reason = "duration reached"
                    break
                wait = deadline - self.clock.monotonic()
                if wait > 0 and stop.wait(wait):
                    break
                if stop.is_set():
                    break
                now = self.clock.monotonic()
                self.tick(now, late=max(0.0, now - deadline))
                k += 1
                if self._source_finished():
                    reason = END_OF_LOG
                    break
                behind = self.clock.monotonic() - (t0 + k * period)
                if behind > period:
                    skipped = math.floor(behind / period)
                    k += skipped
                    self.missed_ticks += skipped
                    if not behind_logged:
                        log.warning("row loop %.2f s behind: skipped %d rows", behind, skipped)
                        behind_logged = True
        finally:
            self.shutdown(reason)
        return reason

    def _await_autopilot(self, period: float) -> None:
        """Start the rows when the autopilot answered, up to one row period after the start.

        The first row needs its armed state, which the source has a few milliseconds after
        opening the link (it asks for a heartbeat): a row made before that is only held, and
        the first written one would come a whole period later. Rows made during the wait would
        have been held too, so the wait loses nothing; without a grace for the autopilot
        (``connect_grace = 0``: rows at once) there is no wait.
        """
        wait = getattr(self.source, "wait_locked", None)  # a duck-typed source may lack it
        if wait is None or self.policy.connect_grace <= 0 or not isinstance(self.clock,
                                                                             SystemClock):
            return  # (on simulated time nothing would answer during a real wait)
        try:
            wait(period)
        except Exception:  # the source must never stop the rows
            log.debug("waiting for the autopilot failed", exc_info=True)

    def _source_finished(self) -> bool:
        return bool(self._ask("finished", False))

    def advance(self, seconds: float) -> None:
        """Run for ``seconds`` of simulated time, every component in time order, no threads.

        Needs ``threaded=False`` and a SimClock shared with the emulated buses. Call it again to
        continue the same run (inject faults in between); call :meth:`shutdown` at the end.
        """
        if self.threaded or not isinstance(self.clock, SimClock):
            raise RuntimeError("advance() needs threaded=False and a SimClock")
        if not self._setup_done:
            self.start()
            self._t0 = self.clock.monotonic()
            self.schedule.start(self._t0)
            self._k = 0
            for worker in self.workers:
                # a driver waiting for its chip lets the row loop and the other buses run, as
                # their own threads do in real time
                worker.idle = self._run_due
        end = self.clock.monotonic() + seconds
        self._run_due(end)
        now = self.clock.monotonic()
        if end > now:
            self.clock.advance(end - now)

    def _run_due(self, until: float) -> None:
        """Run the row ticks and the bus steps due before ``until``, in time order, advancing
        the simulated clock to each; workers in the middle of a step are left alone."""
        assert isinstance(self.clock, SimClock)
        period = 1.0 / self.settings.log.rate
        while True:
            row_due = self._t0 + self._k * period
            idle = [w for w in self.workers if not w.active]
            worker = min(idle, key=lambda w: w.next_due(), default=None)
            worker_due = worker.next_due() if worker is not None else math.inf
            due = min(row_due, worker_due)
            if due >= until - 1e-9:
                return
            now = self.clock.monotonic()
            if due > now:
                self.clock.advance(due - now)
            if row_due <= worker_due:
                now = self.clock.monotonic()
                self.tick(now, late=max(0.0, now - row_due))
                self._k += 1
                while self._t0 + self._k * period < self.clock.monotonic() - period:
                    self._k += 1
                    self.missed_ticks += 1
            else:
                assert worker is not None
                worker.step(self.clock.monotonic())

    def shutdown(self, reason: str = "stopped") -> None:
        """Close the file cleanly and stop everything, within about 2 s."""
        self._end_session(reason)
        self.policy.restart_session()
        self.stop_event.set()
        self.writer.stop(timeout=1.2)
        if self.source is not None and self.threaded:
            try:
                self.source.stop(timeout=0.4)
            except Exception:
                log.exception("stopping the telemetry source failed")
        for worker in self.workers:
            if worker.join(0.1):
                worker.close()

    # --- status -------------------------------------------------------------------------------

    def _notify(self, text: str, severity: int) -> None:
        if self.source is None:
            return
        try:
            self.source.send_status_text(text, severity)
        except Exception:
            log.debug("STATUSTEXT not sent", exc_info=True)

    def status(self) -> RunnerStatus:
        """A snapshot for display; safe to call from any thread."""
        now = self.clock.monotonic()
        sensors = []
        for slot in self._slots:
            latest = slot.latest
            values = list(zip(slot.columns, slot.values_at(now), strict=True))
            sensors.append(SensorStatus(
                slot.group, slot.info.chip if slot.info else slot.cls.chip, slot.where,
                str(slot.health), None if latest is None else now - latest[1], values,
                slot.last_error if slot.health != Health.OK else "", slot.counts.as_dict(),
            ))
        link = self._link_status()
        telemetry = []
        if self.source is not None:
            snapshot = self._snapshot()
            for group, _ in self._telemetry_groups:
                latest = snapshot.get(group)
                telemetry.append((group, None if latest is None else now - latest.received,
                                  self._rate(group)))
        return RunnerStatus(
            state=str(self.state), uptime=now - self.started_at, file=self.writer.file,
            files=len(self.writer.files),
            rows_dropped=self.writer.dropped_queue + self.writer.dropped_disk,
            missed_ticks=self.missed_ticks, trouble=self.writer.trouble, link=link,
            telemetry=telemetry, sensors=sensors,
        )
