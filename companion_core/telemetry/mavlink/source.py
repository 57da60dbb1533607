"""The MAVLink telemetry source: one receive thread, a latest-value table, the GCS courtesies.

Data path: link bytes (read in batches) -> ``MAVLink.parse_buffer`` of the dialect module ->
for each message from the locked autopilot (or a component configured for it) whose type is
configured, the decoded message object and its monotonic receive time are stored under its
group: the message name, or ``NAME[instance]`` for a message with an instance field (a second
battery is ``BATTERY_STATUS[1]``). Nothing else is done per message: converting to the column
tuple (with "unknown" values blanked and float32 values shortened) happens in ``snapshot()``,
once per new message per group, and is cached, so a 100 Hz snapshot of a 10 Hz stream converts
each message once and a 5 Hz snapshot of a 50 Hz stream converts one message in ten.

The same thread sends our HEARTBEAT (1 Hz), a request for the autopilot's HEARTBEAT while none
is locked onto (so the first row need not wait for its next 1 Hz beat), the periodic
STATUSTEXT, the SET_MESSAGE_INTERVAL requests (one at a time, each waiting for its
COMMAND_ACK) and whatever other threads queued with ``send_status_text``/``send_named_values``.
``snapshot()`` and ``status()`` only read memory; they never wait on the link. ``feed()``
folds bytes in without a thread, on any time base (``companion convert``, tests).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import threading
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

from companion_core.clock import SYSTEM_CLOCK, Clock
from companion_core.readings import Column
from companion_core.schedule import LINK_LEAD, RowSchedule
from companion_core.stopflag import StopFlag
from companion_core.telemetry.base import (
    Latest,
    LinkState,
    LinkStatus,
    TelemetrySource,
    TimeReference,
)
from companion_core.telemetry.mavlink.columns import (
    Extractor,
    dialect_module,
    field_type,
    group_name,
    instance_field,
    instance_key,
    message_class,
    message_columns,
    value_extractor,
)
from companion_core.telemetry.mavlink.link import (
    Link,
    LinkClosed,
    LinkError,
    ReplayFinished,
    TlogLink,
    open_link,
    parse_connection,
    wait_for_device,
)
from companion_core.telemetry.mavlink.named_values import NamedValueForwarder
from companion_core.telemetry.mavlink.options import MAX_INSTANCES, MavlinkOptions
from companion_core.telemetry.mavlink.profiles import NOT_REQUESTED, stream_plan
from companion_core.telemetry.mavlink.sentinels import message_sentinels
from companion_core.telemetry.mavlink.streams import MAV_CMD_REQUEST_MESSAGE, StreamRequests
from companion_core.telemetry.mavlink.timesync import AutopilotClock
from companion_core.telemetry.mavlink.tracker import MAV_COMP_ID_AUTOPILOT1, LinkTracker

log = logging.getLogger("companion.telemetry.mavlink")

MAV_SEVERITY_NOTICE = 5
STATUSTEXT_LENGTH = 50
HEARTBEAT_PERIOD = 1.0
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4

BATCH_WAIT = 0.05
"""After a small read, wait this long (s) so the next read takes a batch: a 115200-baud link
then costs one read per 50 ms instead of one per packet (the dominant CPU cost of a live link;
at 20 ms the rover profile cost 0.4-0.5 % of a core more, see docs/performance.md). Once the
link is settled and a row loop runs, reads follow the rows instead (``follow_rows``): one per
row, ``LINK_LEAD`` before it."""
BUSY_READ = 3072
"""A read of at least this many bytes (three quarters of a tty's 4 KiB line-discipline buffer,
the most one read of a serial port returns) means more may be waiting: then read again after
BUSY_WAIT."""
PILE_UP = 16384
"""Bytes allowed to arrive between two reads, at the measured byte rate, before a read comes
early. Nothing is lost beyond it: what a read has not taken waits in the kernel's tty flip
buffers (64 KiB before Linux 5.x, 640 KiB since: 0.7-7 s of a saturated 921600-baud UART), and
the UART's hardware FIFO is drained by its interrupt, not by our reads. So a fast link is read
once or twice per row, as a slow one is, instead of every few milliseconds."""
BUSY_WAIT = 0.01
MAX_WAIT = 0.1
"""Longest wait (s) for data, so timers, queued sends and ``stop()`` are served promptly."""
REBOOT_BACKSTEP_MS = 500
"""A message's ``time_boot_ms`` falling back by more than this means the autopilot rebooted."""
WATCHDOG_PERIOD = 1.0
OUTBOX_SIZE = 256
NO_FRAME_BYTES = 256
NO_FRAME_SECONDS = 1.5
"""This many bytes over at least this many seconds without one valid frame: the port is not
speaking MAVLink at our baud rate (reported, with the fix, in ``status().problem``)."""
MEASURE_WINDOW = 5.0
MEASURE_COUNT = 50
"""A group's interval is measured over this many seconds or messages of arrivals."""

_MSG_HEARTBEAT = 0
_MSG_SYSTEM_TIME = 2
_MSG_COMMAND_ACK = 77
_MSG_AUTOPILOT_VERSION = 148
_MSG_BAD_DATA = -1
_MSG_UNKNOWN = -2

_FIRMWARE_TYPES = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}
_UNSIGNED_WIDTHS = {"uint8_t": 1, "uint16_t": 2, "uint32_t": 4}
"""Instance fields read from the raw payload (every one the definitions have is unsigned)."""

COUNTER_NAMES = (
    "bytes",  # bytes received
    "messages",  # every packet parsed, from any system
    "vehicle_messages",  # packets from the locked autopilot
    "bad_bytes",  # bytes discarded: garbage between packets and failed packets
    "crc_errors",  # packets that failed their checksum or framing
    "unknown_messages",  # valid packets of a message id the dialect lacks
    "heartbeats",  # autopilot heartbeats
    "link_opens",  # successful link opens
    "reconnects",  # opens after the first one
    "open_failures",  # failed open attempts
    "reboots",  # autopilot reboots detected (time_boot_ms went backwards)
    "request_rounds",  # full rounds of stream requests
    "commands_sent",  # COMMAND_LONGs sent (including retries)
    "packets_sent",
    "packets_dropped",  # outgoing packets dropped (link congested, no peer, queue full)
    "wakeups",  # iterations of the receive loop (a busy-waiting loop would count thousands)
    "instances_dropped",  # messages of an instance beyond the ones given columns
)


def no_frame_hint(baud: int, serial: bool) -> str:
    """What to say when bytes arrive but no MAVLink frame parses."""
    if serial:
        return ("bytes arrive but no MAVLink frame parses: check SERIALn_BAUD on the autopilot "
                f"(it must match mavlink.baud = {baud}) and SERIALn_PROTOCOL=2 (MAVLink 2)")
    return ("bytes arrive but no MAVLink frame parses: the sender is not speaking MAVLink "
            "(check what sends to this port)")


@dataclasses.dataclass
class _Group:
    """One column group: a message, or one instance of it (``instance`` is its key text)."""

    key: str
    message: str
    instance: str | None
    columns: list[Column]
    extractor: Extractor
    requested: float | None  # the requested interval, s


@dataclasses.dataclass
class _Instances:
    """A message with an instance field: instance value -> group key."""

    message: str
    field: str
    keys: dict[Any, str]
    warned: bool = False


def firmware_version(flight_sw_version: int) -> tuple[str, str]:
    """``(major.minor.patch, type)`` from AUTOPILOT_VERSION.flight_sw_version, whose bytes are
    major, minor, patch and FIRMWARE_VERSION_TYPE (0 dev, 64 alpha, 128 beta, 192 rc,
    255 official)."""
    major = (flight_sw_version >> 24) & 0xFF
    minor = (flight_sw_version >> 16) & 0xFF
    patch = (flight_sw_version >> 8) & 0xFF
    kind = flight_sw_version & 0xFF
    return f"{major}.{minor}.{patch}", _FIRMWARE_TYPES.get(kind, f"type {kind}")


def _custom_version(raw: Any) -> str:
    """ArduPilot and PX4 put the first 8 characters of the git hash in ``flight_custom_version``."""
    data = bytes(raw) if isinstance(raw, list | tuple | bytes | bytearray) else b""
    data = data.rstrip(b"\x00")
    if data and all(32 < b < 127 for b in data):
        return data.decode("ascii")
    return data.hex()


class _Writer:
    """The ``file`` pymavlink's MAVLink object writes packed packets to: the current link."""

    def __init__(self, source: MavlinkSource) -> None:
        self._source = source

    def write(self, data: bytes) -> None:
        self._source._write(data)


class MavlinkSource(TelemetrySource):
    """Telemetry from a MAVLink autopilot (ArduPilot, PX4) over serial, UDP, TCP or a tlog.

    ``MavlinkSource(options)`` takes a :class:`MavlinkOptions` (or a dict of its fields);
    ``clock`` provides the monotonic time stamped on every latest value.
    """

    name = "mavlink"
    Options = MavlinkOptions

    def __init__(
        self,
        options: MavlinkOptions | Mapping[str, Any] | None = None,
        *,
        clock: Clock = SYSTEM_CLOCK,
    ) -> None:
        if isinstance(options, MavlinkOptions):
            self.options = options
        else:
            self.options = MavlinkOptions.model_validate(dict(options or {}))
        opts = self.options
        self._clock = clock
        self._endpoint = parse_connection(opts.connection)
        self._dialect = dialect_module(opts.dialect, 2)
        self._tx_dialect = dialect_module(opts.dialect, opts.mavlink_version)
        plan = stream_plan(opts.frame, opts.messages)
        self._plan = plan
        classes = {name: message_class(self._dialect, name) for name in plan}
        self._classes = classes
        self._order = {name: index for index, name in enumerate(plan)}
        self._extractors: dict[str, Extractor] = {
            name: value_extractor(cls, message_sentinels(self._dialect, name))
            for name, cls in classes.items()
        }
        self._groups: dict[str, _Group] = {}
        self._instances: dict[str, _Instances] = {}
        for name, cls in classes.items():
            field = instance_field(cls)
            if field is None:
                self._add_group(name, None)
                continue
            spec = _Instances(name, field, {})
            self._instances[name] = spec
            numeric = field_type(cls, field) != "char"
            for value in opts.instances.get(name, [0] if numeric else []):
                self._add_instance(spec, value)
        self._sort_groups()
        self._generation = 0
        # message id -> group key (or instance table), per component of the locked system; the
        # autopilot's own table is component 1's
        self._routes: dict[int, dict[int, str | _Instances]] = {}
        for name, cls in classes.items():
            for component in opts.components.get(name, [MAV_COMP_ID_AUTOPILOT1]):
                target: str | _Instances = self._instances.get(name) or name
                self._routes.setdefault(component, {})[cls.id] = target
        self._wanted = self._routes.get(MAV_COMP_ID_AUTOPILOT1, {})
        self._used_ids = frozenset(
            {msg_id for table in self._routes.values() for msg_id in table}
            | {_MSG_HEARTBEAT, _MSG_SYSTEM_TIME, _MSG_COMMAND_ACK, _MSG_AUTOPILOT_VERSION})
        # msg id -> (payload offset, width) of its instance field ((0, 0) without one), for the
        # messages of which only the latest matters (feed_packets); text instances excluded
        self._latest_only: dict[int, tuple[int, int]] = {}
        for cls in classes.values():
            if cls.id in (_MSG_HEARTBEAT, _MSG_COMMAND_ACK, _MSG_AUTOPILOT_VERSION):
                continue
            field = instance_field(cls)
            if field is None:
                self._latest_only[cls.id] = (0, 0)
                continue
            width = _UNSIGNED_WIDTHS.get(field_type(cls, field))
            if width is not None and cls.instance_offset >= 0:
                self._latest_only[cls.id] = (cls.instance_offset, width)
        self._boot_ms_ids = frozenset(
            cls.id for cls in classes.values() if "time_boot_ms" in cls.fieldnames
        )
        # keys change only by replacing the dicts (copy on write), so readers may iterate while
        # the receive thread assigns values
        self._latest: dict[str, tuple[Any, float] | None] = dict.fromkeys(self._groups)
        self._counts: dict[str, int] = dict.fromkeys(self._groups, 0)
        self._cache: dict[str, tuple[Any, Latest]] = {}
        self._marks: dict[str, tuple[float, int]] = {}
        self._measured: dict[str, float] = {}
        self._cache_lock = threading.Lock()
        self._tracker = LinkTracker(opts.heartbeat_timeout, opts.target_system)
        self._requests = StreamRequests(
            {name: (cls.id, plan[name]) for name, cls in classes.items()}
        )
        self._forwarder = NamedValueForwarder(opts.named_values.names(), opts.named_values.rate_hz)
        self._outbox: deque[tuple[str, Any, Any]] = deque()
        self._counters = dict.fromkeys(COUNTER_NAMES, 0)
        self._senders: dict[tuple[int, int], list[int]] = {}  # (sys, comp) -> frames, lost, seq
        self._vehicle: dict[str, Any] = {}
        self._boot_ms: dict[int, int] = {}
        self._autopilot_clock = AutopilotClock()
        self._recorded_offset: float | None = None
        self._status_line = "Companion: telemetry link up"
        self._status_severity = MAV_SEVERITY_NOTICE
        self._last_error: str | None = None
        self._link: Link | None = None
        self._link_fresh = False
        self._hello_until: float | None = None  # the answer to our HEARTBEAT request is due by
        self._thread: threading.Thread | None = None
        self._stop = StopFlag()
        self._replay_done = threading.Event()
        self._locked = threading.Event()  # set once an autopilot is locked onto
        self._wake: tuple[int, int] | None = None
        self._rows: RowSchedule | None = None  # the row loop's deadlines (follow_rows)
        self._feed_parser: Any = None
        self.opened_at: float | None = None
        """Monotonic time the link was last opened."""
        system = opts.source_system or opts.target_system or 1
        self._tx = self._tx_dialect.MAVLink(_Writer(self), system, opts.source_component)

    # --- groups ------------------------------------------------------------------------------

    def _add_group(self, message: str, instance: str | None) -> str:
        key = group_name(message, instance)
        rate = self._plan[message]
        asked = self.options.request_streams and rate > 0 and message not in NOT_REQUESTED
        requested = 1.0 / rate if asked else None
        self._groups[key] = _Group(
            key, message, instance, message_columns(self._classes[message], key),
            self._extractors[message], requested,
        )
        return key

    def _add_instance(self, spec: _Instances, value: Any) -> str:
        key = self._add_group(spec.message, instance_key(value))
        spec.keys[value] = key
        return key

    def _sort_groups(self) -> None:
        def order(group: _Group) -> tuple[int, int, Any]:
            instance = group.instance
            if instance is None:
                return self._order[group.message], 0, 0
            return (self._order[group.message], *((0, int(instance)) if instance.isdigit()
                                                  else (1, instance)))

        self._groups = {g.key: g for g in sorted(self._groups.values(), key=order)}

    def _discover(self, spec: _Instances, value: Any) -> str | None:
        """A new instance of ``spec``'s message arrived: give it a group, or None."""
        if not self.options.discover_instances or len(spec.keys) >= MAX_INSTANCES:
            self._counters["instances_dropped"] += 1
            if not spec.warned:
                spec.warned = True
                why = (f"more than {MAX_INSTANCES} instances" if self.options.discover_instances
                       else "mavlink.discover_instances is off")
                log.warning("%s[%s] is not logged: %s (list it in mavlink.instances)",
                            spec.message, instance_key(value), why)
            return None
        with self._cache_lock:
            key = self._add_instance(spec, value)
            self._sort_groups()
            self._latest = {k: self._latest.get(k) for k in self._groups}
            self._counts = {k: self._counts.get(k, 0) for k in self._groups}
            self._generation += 1
        log.info("%s appeared: it gets its own columns", key)
        return key

    # --- the TelemetrySource contract ------------------------------------------------------

    def columns(self) -> list[Column]:
        return [column for group in list(self._groups.values()) for column in group.columns]

    def column_generation(self) -> int:
        return self._generation

    def finished(self) -> bool:
        return self._replay_done.is_set()

    def time_reference(self) -> TimeReference | None:
        """The tlog's own time while replaying one, else the autopilot's GPS time (once its
        SYSTEM_TIME carried one), else None."""
        if self._recorded_offset is not None:
            return TimeReference(self._recorded_offset, "tlog")
        offset = self._autopilot_clock.offset
        return None if offset is None else TimeReference(offset, "autopilot")

    def link_quality(self) -> dict[str, Any]:
        counters = self._counters
        return {
            "bytes": counters["bytes"],
            "frames": counters["messages"],
            "crc_errors": counters["crc_errors"],
            "bad_bytes": counters["bad_bytes"],
            "unknown_messages": counters["unknown_messages"],
            "components": [
                {"system": system, "component": component, "frames": entry[0],
                 "lost": entry[1]}
                for (system, component), entry in sorted(list(self._senders.items()))
            ],
        }

    def start(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            raise RuntimeError("this MavlinkSource is already running; stop() it first")
        self._stop = StopFlag()  # one-way: a new one per start
        self._replay_done.clear()
        self._wake = os.pipe()
        os.set_blocking(self._wake[0], False)
        self._thread = threading.Thread(
            target=self._run, name=f"mavlink {self._endpoint.describe()}", daemon=True
        )
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._wake is not None:
            with contextlib.suppress(OSError):
                os.write(self._wake[1], b"x")
        thread = self._thread
        if thread is not None:
            thread.join(timeout)
            if thread.is_alive():
                log.warning("the MAVLink receive thread did not stop within %.1f s", timeout)
                return
        self._thread = None
        if self._wake is not None:
            for fd in self._wake:
                with contextlib.suppress(OSError):
                    os.close(fd)
            self._wake = None

    def status(self) -> LinkStatus:
        tracker = self._tracker
        state, armed, last = tracker.view(self._clock.monotonic())
        vehicle = dict(self._vehicle)
        return LinkStatus(state=state, armed=armed, last_heartbeat=last, vehicle=vehicle,
                          last_message=tracker.last_message, problem=self._last_error)

    def snapshot(self) -> dict[str, Latest]:
        out: dict[str, Latest] = {}
        with self._cache_lock:
            counts = self._counts
            for key, entry in self._latest.items():
                if entry is None:
                    continue
                msg, received = entry
                cached = self._cache.get(key)
                if cached is None or cached[0] is not msg:
                    group = self._groups[key]
                    count = counts.get(key, 0)
                    previous = cached[1].received if cached is not None else None
                    interval = self._interval(group, received, count, previous)
                    cached = (msg, Latest(group.extractor(msg), received, interval, count))
                    self._cache[key] = cached
                out[key] = cached[1]
        return out

    def _interval(
        self, group: _Group, received: float, count: int, previous: float | None
    ) -> float | None:
        """The group's expected interval: measured from its arrivals (over ``MEASURE_WINDOW``
        s or ``MEASURE_COUNT`` messages, a silence not counted), else the one requested."""
        key = group.key
        known = self._measured.get(key) or group.requested
        mark = self._marks.get(key)
        if mark is None or (previous is not None and known is not None
                            and received - previous > 5 * known):
            self._marks[key] = (received, count)  # the first message, or after a silence
        else:
            elapsed, arrived = received - mark[0], count - mark[1]
            if arrived > 0 and (elapsed >= MEASURE_WINDOW or arrived >= MEASURE_COUNT):
                self._measured[key] = elapsed / arrived
                self._marks[key] = (received, count)
        return self._measured.get(key) or group.requested

    def send_status_text(self, text: str, severity: int = MAV_SEVERITY_NOTICE) -> None:
        """Queue one STATUSTEXT (``severity`` 0 EMERGENCY .. 7 DEBUG); text beyond 50 bytes
        is cut. Thread-safe, returns at once."""
        self._enqueue("text", _status_bytes(text), _check_severity(severity))

    def send_named_values(self, values: Mapping[str, float | int | None]) -> None:
        """Queue NAMED_VALUE_FLOATs for the configured channels (``group.field`` keys), each
        name at most ``named_values.rate_hz`` times per second. Does nothing unless
        ``named_values.enabled``. Thread-safe, returns at once."""
        if not self.options.named_values.enabled:
            return
        for name, value in self._forwarder.select(values, self._clock.monotonic()):
            self._enqueue("named", name.encode("ascii"), value)

    # --- extras for the runner, the live view, probe and benchmarks ------------------------

    def set_status_line(self, text: str, severity: int = MAV_SEVERITY_NOTICE) -> None:
        """The text of the periodic STATUSTEXT (every ``status_text_interval`` s), e.g.
        ``"Companion: logging 00012"`` or ``"Companion: not logging (disarmed)"``."""
        _status_bytes(text)
        self._status_severity = _check_severity(severity)
        self._status_line = text

    def counters(self) -> dict[str, int]:
        """Counts since construction (see ``COUNTER_NAMES``); a copy."""
        return dict(self._counters)

    def stream_states(self) -> dict[str, str]:
        """Message name -> what the autopilot answered: pending, accepted, unsupported,
        denied, failed, no answer, or not requested."""
        return self._requests.states()

    @property
    def serial(self) -> bool:
        """True for a serial device (where a baud rate and SERIALn_* settings matter)."""
        return self._endpoint.kind == "serial"

    @property
    def last_error(self) -> str | None:
        """Why the link is down or useless, while it is (the serial device is missing; bytes
        arrive but no MAVLink frame parses)."""
        return self._last_error

    def wait_locked(self, timeout: float) -> bool:
        """Block up to ``timeout`` s until an autopilot is locked onto; True if it is."""
        return self._locked.wait(timeout)

    def wait_replay(self, timeout: float | None = None) -> bool:
        """Block until a tlog replay has been read to its end; True if it has."""
        return self._replay_done.wait(timeout)

    def feed(self, data: bytes, now: float) -> int:
        """Fold ``data`` (bytes as a link delivers them) in as received at monotonic ``now``,
        without the receive thread: for offline conversion and tests. Returns the number of
        valid frames."""
        parser = self._feed_parser
        if parser is None:
            parser = self._feed_parser = self._dialect.MAVLink(None)
            parser.robust_parsing = True
        self._counters["bytes"] += len(data)
        msgs = parser.parse_buffer(data)
        return self._dispatch(msgs, now) if msgs else 0

    def feed_packets(self, packets: Sequence[bytes], now: float) -> int:
        """Fold in whole packets (a tlog's records) received at monotonic ``now``.

        Only what can change the result is decoded: messages this source does not use are
        counted from their header alone (frames, per sender, sequence gaps), and of a used
        message only the last of each sender and instance in ``packets`` is decoded (only the
        latest value is kept; the others count as arrivals). HEARTBEAT, COMMAND_ACK and
        AUTOPILOT_VERSION are always decoded, and everything before the autopilot is locked
        onto. So a conversion runs at the speed of the parser or faster. Returns the number of
        frames."""
        used = self._used_ids
        # before the lock every message is decoded: whose they are is not known yet
        latest_only = self._latest_only if self._tracker.locked else {}
        known = self._dialect.mavlink_map
        count_sender = self._count_sender
        counters = self._counters
        wanted: list[bytes | None] = []
        last: dict[tuple[Any, ...], int] = {}
        superseded: dict[tuple[Any, ...], int] = {}
        skipped = size = 0
        for packet in packets:
            size += len(packet)
            magic = packet[0]
            if magic == 0xFD and len(packet) >= 12:
                msg_id = packet[7] | packet[8] << 8 | packet[9] << 16
                system, component, header = packet[5], packet[6], 10
                count_sender(system, component, packet[4])
            elif magic == 0xFE and len(packet) >= 8:
                msg_id, system, component, header = packet[5], packet[3], packet[4], 6
                count_sender(system, component, packet[2])
            else:
                wanted.append(packet)  # not a packet start: the parser says what it is
                continue
            if msg_id not in used:
                if msg_id in known:
                    skipped += 1
                else:
                    counters["unknown_messages"] += 1
                continue
            spec = latest_only.get(msg_id)
            if spec is not None:
                offset, width = spec
                if width:  # the instance, little endian: MAVLink 2 may have cut zero bytes
                    start, end = header + offset, header + packet[1]
                    key: tuple[Any, ...] = (msg_id, system, component,
                                            packet[start:min(start + width, end)].rstrip(b"\0"))
                else:
                    key = (msg_id, system, component)
                previous = last.get(key)
                if previous is not None:
                    wanted[previous] = None
                    superseded[key] = superseded.get(key, 0) + 1
                last[key] = len(wanted)
            wanted.append(packet)
        counters["bytes"] += size
        counters["messages"] += skipped
        parser = self._feed_parser
        if parser is None:
            parser = self._feed_parser = self._dialect.MAVLink(None)
            parser.robust_parsing = True
        data = b"".join([packet for packet in wanted if packet is not None])
        msgs = parser.parse_buffer(data) if data else None
        frames = skipped + (self._dispatch(msgs, now, track=False) if msgs else 0)
        for key, count in superseded.items():
            frames += count
            self._arrived(key, count)
        counters["messages"] += sum(superseded.values())
        return frames

    def _arrived(self, key: tuple[Any, ...], count: int) -> None:
        """``count`` more messages of ``key`` (msg id, system, component[, instance bytes])
        arrived than were decoded: they count as arrivals of their group."""
        tracker = self._tracker
        msg_id, system, component = key[:3]
        if system != tracker.system:
            return
        table = self._routes.get(component)
        target = table.get(msg_id) if table is not None else None
        if target is None:
            return
        if not isinstance(target, str):
            target = target.keys.get(int.from_bytes(key[3], "little"))
            if target is None:
                return
        counts = self._counts
        if target in counts:
            counts[target] += count
        if component == tracker.component:
            self._counters["vehicle_messages"] += count

    def recorded_time(self, utc: float, now: float) -> None:
        """A recording says it was ``utc`` (Unix seconds) at monotonic ``now``: the ``utc``
        column then follows the recording (see ``time_reference``)."""
        self._recorded_offset = utc - now

    # --- sending ---------------------------------------------------------------------------

    def _enqueue(self, kind: str, a: Any, b: Any) -> None:
        if len(self._outbox) >= OUTBOX_SIZE:
            self._counters["packets_dropped"] += 1
            return
        self._outbox.append((kind, a, b))
        # no wake-up needed: the receive thread drains the queue at least every MAX_WAIT s

    def _write(self, data: bytes) -> None:
        link = self._link
        if link is not None and link.writable and link.write(data):
            self._counters["packets_sent"] += 1
        else:
            self._counters["packets_dropped"] += 1

    def _send(self, msg: Any) -> None:
        self._tx.send(msg)

    def _drain_outbox(self) -> None:
        tx = self._tx
        while self._outbox:
            kind, a, b = self._outbox.popleft()
            if kind == "text":
                self._send(tx.statustext_encode(b, a))
            else:
                boot_ms = int(self._clock.monotonic() * 1000) & 0xFFFFFFFF
                self._send(tx.named_value_float_encode(boot_ms, a, b))

    def _send_heartbeat(self, now: float) -> None:
        self._send(self._tx.heartbeat_encode(
            MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE
        ))
        if not self._tracker.locked or self._tracker.state(now) is LinkState.LOST:
            self._ask_for_heartbeat(now)

    def _ask_for_heartbeat(self, now: float) -> None:
        """MAV_CMD_REQUEST_MESSAGE for HEARTBEAT, to every autopilot (or the configured system):
        the autopilot answers at once with the heartbeat that says whether it is armed, instead
        of up to a second later (ArduPilot maps HEARTBEAT in its REQUEST_MESSAGE table; one
        that does not answer costs nothing: its next heartbeat comes as before). Sent with our
        own heartbeat while no autopilot is locked onto or its link is lost."""
        target = self.options.target_system or 0
        self._send(self._tx.command_long_encode(
            target, MAV_COMP_ID_AUTOPILOT1, MAV_CMD_REQUEST_MESSAGE, 0,
            float(_MSG_HEARTBEAT), 0, 0, 0, 0, 0, 0,
        ))
        self._hello_until = now + self._requests.ack_timeout

    # --- the receive thread ----------------------------------------------------------------

    def _run(self) -> None:
        opts = self.options
        failures = 0
        opened_once = False
        while not self._stop.is_set():
            try:
                link = open_link(
                    self._endpoint, baud=opts.baud, replay=opts.replay, dialect=opts.dialect
                )
            except LinkError as exc:
                self._counters["open_failures"] += 1
                self._note_error(str(exc))
                if self._endpoint.kind == "tlog":
                    self._replay_done.set()  # a missing file will not appear by waiting
                    return
                delay = min(opts.reconnect_max, opts.reconnect_min * 2 ** min(failures, 16))
                failures += 1
                if self._pause(delay):
                    failures = 0
                continue
            self._counters["link_opens"] += 1
            self.opened_at = self._clock.monotonic()
            if opened_once:
                self._counters["reconnects"] += 1
            opened_once = True
            log.info("opened %s", link.description)
            self._link = link
            self._link_fresh = True
            self._boot_ms.clear()
            for sender in self._senders.values():
                sender[2] = -1  # a new link: its sequence numbers start afresh
            delivered = False
            try:
                delivered = self._serve(link)
            except ReplayFinished:
                log.info("%s", f"{link.description} finished")
                self._replay_done.set()
                self._link = None
                link.close()
                return
            except LinkClosed as exc:
                self._note_error(str(exc))
            except Exception:
                # a bug must not end telemetry for the rest of the flight: log, reopen
                log.exception("error in the MAVLink receive thread; reopening the link")
            finally:
                self._link = None
                link.close()
            if delivered:
                failures = 0
            elif not self._stop.is_set():
                # opened but dead at once (e.g. a pty with nobody behind it): back off too
                delay = min(opts.reconnect_max, opts.reconnect_min * 2 ** min(failures, 16))
                failures += 1
                if self._pause(delay):
                    failures = 0

    def _pause(self, delay: float) -> bool:
        """Wait ``delay`` s before reopening; a missing serial device that reappears ends the
        wait at once (True): an autopilot rebooting over USB is back within a second."""
        if self._endpoint.kind == "serial":
            return wait_for_device(self._endpoint.target, delay, self._stop)
        self._stop.wait(delay)
        return False

    def _note_error(self, message: str) -> None:
        if message != self._last_error:
            log.warning("%s", message)
        self._last_error = message

    def _serve(self, link: Link) -> bool:
        """Read and dispatch until the link ends or stop(); True if any valid frame arrived."""
        parser = self._dialect.MAVLink(None)
        parser.robust_parsing = True  # bad bytes come back as BAD_DATA instead of exceptions
        wake_fd = self._wake[0] if self._wake else None
        clock = self._clock
        counters = self._counters
        next_heartbeat = next_status = next_watchdog = clock.monotonic()
        delivered = False
        unparsed, silent_since = 0, clock.monotonic()  # bytes since the last valid frame
        no_frames = no_frame_hint(self.options.baud, self._endpoint.kind == "serial")
        replay = link if isinstance(link, TlogLink) else None
        last_read = clock.monotonic()
        while not self._stop.is_set():
            counters["wakeups"] += 1
            now = clock.monotonic()
            # in step with the rows, timers due before the next read are served now
            slack = self._row_slack()
            timeout = MAX_WAIT
            if link.writable:
                if now + slack >= next_heartbeat:
                    self._send_heartbeat(now)
                    next_heartbeat = max(next_heartbeat + HEARTBEAT_PERIOD, now + slack)
                if self.options.status_text and now + slack >= next_status:
                    if self._tracker.locked:
                        self._send(self._tx.statustext_encode(
                            self._status_severity, _status_bytes(self._status_line)
                        ))
                    next_status = now + self.options.status_text_interval
                self._drain_outbox()
                self._serve_requests(now)
                if now + slack >= next_watchdog:
                    self._watchdog(now)
                    next_watchdog = now + WATCHDOG_PERIOD
                timeout = min(MAX_WAIT, max(0.0, next_heartbeat - now))
            if not link.wait(timeout, wake_fd):
                continue
            if replay is not None:  # whole packets: fold them in as a conversion does
                packets = replay.read_packets()
                self._recorded_offset = replay.recorded_offset
                if packets:
                    delivered = self.feed_packets(packets, clock.monotonic()) > 0 or delivered
                if self._in_step():  # as a live link's reads: what is due, once per row
                    self._stop.wait(self._batch_wait(0, clock.monotonic(), 0.0))
                continue
            data = link.read()
            if not data:
                continue
            counters["bytes"] += len(data)
            msgs = parser.parse_buffer(data)
            now = clock.monotonic()
            valid = self._dispatch(msgs, now) if msgs else 0
            if valid:
                delivered = True
                unparsed, silent_since = 0, now
                if self._last_error is not None:
                    self._last_error = None
            else:
                unparsed += len(data)
                if (unparsed >= NO_FRAME_BYTES and now - silent_since >= NO_FRAME_SECONDS
                        and self._last_error != no_frames):
                    self._note_error(no_frames)
            if link.writable:
                self._stop.wait(self._batch_wait(len(data), now, now - last_read))
            last_read = now
        # the wake byte is left in the pipe: it is only ever written to end this loop
        return delivered

    def follow_rows(self, schedule: RowSchedule) -> None:
        """Read in step with the row loop's deadlines (see :meth:`_batch_wait`)."""
        self._rows = schedule

    def _in_step(self) -> bool:
        """Reads follow the rows once the link is settled: the autopilot locked onto and no
        stream request waiting for its answer (those are served every ``BATCH_WAIT``)."""
        rows = self._rows
        return (rows is not None and rows.started and self._tracker.locked
                and self._requests.idle)

    def _row_slack(self) -> float:
        """How early a timer (heartbeat, STATUSTEXT, watchdog) may be served: by half a row
        period when reads follow the rows, so it rides on a read instead of a wake-up."""
        return self._rows.period / 2 if self._rows is not None and self._in_step() else 0.0

    def _batch_wait(self, size: int, now: float, since: float) -> float:
        """Seconds to wait after a read of ``size`` bytes, ``since`` s after the one before.

        A busy link (a read of ``BUSY_READ`` or more) is read again after ``BUSY_WAIT``. In step
        with the rows, the next read is ``LINK_LEAD`` before the next row: one wake-up per row,
        values at most that old in it; but never so late that more than ``PILE_UP`` bytes would
        pile up at the measured byte rate. Otherwise (settling, or no row loop) ``BATCH_WAIT``.
        """
        if size >= BUSY_READ:
            return BUSY_WAIT
        if not self._in_step():
            return BATCH_WAIT
        assert self._rows is not None
        wait = self._rows.next_after(now + BUSY_WAIT, LINK_LEAD) - now
        if since > 0:
            wait = min(wait, PILE_UP / (size / since))
        return max(wait, BUSY_WAIT)

    def _count_sender(self, system: int, component: int, seq: int) -> None:
        """One frame from ``system``/``component`` with sequence number ``seq``: frames and
        frames lost (gaps in the sequence) per sender, for the sidecar's link quality."""
        sender = self._senders.get((system, component))
        if sender is None:
            self._senders[(system, component)] = [1, 0, seq]
            return
        sender[0] += 1
        if sender[2] >= 0:
            # a repeated packet (gap 255) is a duplicate, not 255 lost ones
            gap = (seq - sender[2] - 1) & 0xFF
            if gap != 0xFF:
                sender[1] += gap
        sender[2] = seq

    def _dispatch(self, msgs: list[Any], now: float, track: bool = True) -> int:
        """Fold decoded ``msgs`` in, received at ``now``; returns how many were valid.
        ``track``: count them per sender (not when the caller did from the headers)."""
        counters = self._counters
        tracker = self._tracker
        latest, counts = self._latest, self._counts
        wanted = self._wanted
        routes = self._routes
        boot_ms_ids = self._boot_ms_ids
        count_sender = self._count_sender
        system, component = tracker.system, tracker.component
        valid = vehicle = 0  # counted here, stored once per batch: this loop runs per message
        for msg in msgs:
            msg_id = msg.get_msgId()
            if msg_id < 0:
                self._bad(msg, msg_id)
                continue
            valid += 1
            header = msg._header  # pymavlink's MAVLink_header: one attribute read, not three calls
            src_system, src_component = header.srcSystem, header.srcComponent
            if track:
                count_sender(src_system, src_component, header.seq)
            if msg_id == _MSG_HEARTBEAT:
                self._heartbeat(msg, now)
                system, component = tracker.system, tracker.component
            elif (msg_id == _MSG_COMMAND_ACK and self._hello_until is not None
                  and self._answers_hello(msg, now)):
                continue
            if src_system != system:
                continue
            # the autopilot's own table, or that of a component configured for some messages
            own = src_component == component
            table = wanted if own else routes.get(src_component)
            target = table.get(msg_id) if table is not None else None
            if target is not None:
                key = target if target.__class__ is str else self._instance_of(target, msg)
                if key is not None:
                    if latest is not self._latest:  # an instance appeared: new tables
                        latest, counts = self._latest, self._counts
                    latest[key] = (msg, now)
                    counts[key] += 1
            if not own:
                continue
            vehicle += 1
            if msg_id in boot_ms_ids:
                if msg_id == _MSG_SYSTEM_TIME:
                    self._autopilot_clock.sample(msg.time_unix_usec, now)
                self._check_reboot(msg_id, msg.time_boot_ms, now)
            elif msg_id == _MSG_COMMAND_ACK:
                self._ack(msg, now)
            elif msg_id == _MSG_AUTOPILOT_VERSION:
                self._version(msg)
        counters["messages"] += valid
        if vehicle:
            counters["vehicle_messages"] += vehicle
            regained = tracker.on_traffic(now)
            if regained or self._link_fresh:
                self._link_fresh = False
                self._restart_requests(now, "the autopilot came back" if regained else "")
        return valid

    def _instance_of(self, spec: _Instances, msg: Any) -> str | None:
        value = getattr(msg, spec.field)
        key = spec.keys.get(value)
        return key if key is not None else self._discover(spec, value)

    def _bad(self, msg: Any, msg_id: int) -> None:
        counters = self._counters
        if msg_id == _MSG_UNKNOWN:
            counters["unknown_messages"] += 1
            return
        counters["bad_bytes"] += len(msg.data)
        if msg.reason != "Bad prefix":
            counters["crc_errors"] += 1

    def _heartbeat(self, msg: Any, now: float) -> None:
        result = self._tracker.on_heartbeat(msg, now)
        if not result.vehicle:
            return
        self._counters["heartbeats"] += 1
        if result.locked:
            tracker = self._tracker
            log.info("locked onto system %d component %d", tracker.system, tracker.component)
            self._locked.set()
            if self.options.source_system is None:
                self._tx.srcSystem = msg.get_srcSystem()
        vehicle = self._vehicle
        if (vehicle.get("type_id") != msg.type or vehicle.get("autopilot_id") != msg.autopilot
                or vehicle.get("custom_mode") != msg.custom_mode):
            self._vehicle = {
                **vehicle,
                "system_id": msg.get_srcSystem(),
                "component_id": msg.get_srcComponent(),
                "autopilot": self._enum_name("MAV_AUTOPILOT", msg.autopilot),
                "autopilot_id": msg.autopilot,
                "vehicle_type": self._enum_name("MAV_TYPE", msg.type),
                "type_id": msg.type,
                "custom_mode": msg.custom_mode,
                "mavlink_version": 2 if msg.get_msgbuf()[0] == 0xFD else 1,
            }
        if result.locked or result.regained or self._link_fresh:
            self._link_fresh = False
            self._restart_requests(now, "the autopilot came back" if result.regained else "")

    def _enum_name(self, enum: str, value: int) -> str:
        entry = self._dialect.enums.get(enum, {}).get(value)
        if entry is None:
            return str(value)
        return entry.name.removeprefix(enum + "_")

    def _restart_requests(self, now: float, why: str) -> None:
        self._boot_ms.clear()
        if not self.options.request_streams or not (self._link and self._link.writable):
            return
        if why:
            log.info("requesting streams again: %s", why)
        self._requests.restart(now)
        self._counters["request_rounds"] = self._requests.rounds

    def _serve_requests(self, now: float) -> None:
        requests = self._requests
        if requests.idle or not self._tracker.locked:
            return
        request = requests.due(now)
        if request is not None:
            self._counters["commands_sent"] = requests.commands_sent
            tracker = self._tracker
            self._send(self._tx.command_long_encode(
                tracker.system, tracker.component, request.command, request.attempts - 1,
                *request.params,
            ))
        for report in requests.take_reports():
            log.warning("%s", report)

    def _watchdog(self, now: float) -> None:
        timeout = self.options.stream_timeout
        if timeout <= 0 or not self._requests.idle or not self.options.request_streams:
            return
        if self._tracker.state(now) is not LinkState.CONNECTED:
            return
        seen: dict[str, float | None] = {}
        for key, entry in list(self._latest.items()):
            message = self._groups[key].message
            received = entry[1] if entry else None
            best = seen.get(message)
            if best is None or (received is not None and received > best):
                seen[message] = received
        silent = self._requests.silent(now, seen, timeout)
        if silent:
            log.info("requesting silent streams again: %s", ", ".join(silent))
            self._requests.resend(silent)

    def _answers_hello(self, msg: Any, now: float) -> bool:
        """True for the autopilot's COMMAND_ACK of our HEARTBEAT request (before or after the
        lock): it names only the command, which AUTOPILOT_VERSION's request shares, so the
        first such ack from an autopilot component within ``ack_timeout`` is the hello's."""
        if self._hello_until is not None and now > self._hello_until:
            self._hello_until = None
        if (self._hello_until is None or msg.command != MAV_CMD_REQUEST_MESSAGE
                or msg.get_srcComponent() != MAV_COMP_ID_AUTOPILOT1
                or msg.target_system not in (0, self._tx.srcSystem)):
            return False
        self._hello_until = None
        return True

    def _ack(self, msg: Any, now: float) -> None:
        ours = (msg.target_system in (0, self._tx.srcSystem)
                and msg.target_component in (0, self._tx.srcComponent))
        if ours:
            self._requests.on_ack(msg.command, msg.result, now)

    def _check_reboot(self, msg_id: int, boot_ms: int, now: float) -> None:
        previous = self._boot_ms.get(msg_id)
        self._boot_ms[msg_id] = boot_ms
        if previous is not None and boot_ms + REBOOT_BACKSTEP_MS < previous:
            self._counters["reboots"] += 1
            log.warning(
                "the autopilot rebooted (time_boot_ms fell from %d to %d)", previous, boot_ms
            )
            self._restart_requests(now, "the autopilot rebooted")
            self._boot_ms[msg_id] = boot_ms

    def _version(self, msg: Any) -> None:
        version, kind = firmware_version(msg.flight_sw_version)
        self._vehicle = {
            **self._vehicle,
            "firmware_version": version,
            "firmware_type": kind,
            "firmware_git": _custom_version(msg.flight_custom_version),
            "board_version": msg.board_version,
            "capabilities": msg.capabilities,
        }


def _check_severity(severity: int) -> int:
    if isinstance(severity, bool) or not isinstance(severity, int) or not 0 <= severity <= 7:
        raise ValueError(
            f"STATUSTEXT severity must be an int 0 (EMERGENCY) .. 7 (DEBUG), not {severity!r}"
        )
    return severity


def _status_bytes(text: str) -> bytes:
    if not isinstance(text, str):
        raise TypeError(f"STATUSTEXT text must be a str, not {type(text).__name__}")
    return text.encode("ascii", errors="replace")[:STATUSTEXT_LENGTH]
