"""A simulated MAVLink flight controller on a pseudo-terminal or UDP, for tests and demos.

    from companion_core.sim import SimulatedVehicle

    with SimulatedVehicle(frame="rover", armed_schedule="disarmed:5,armed:30") as sim:
        source = MavlinkSource({"connection": sim.connection})   # sim.device for the pty
        ...
        sim.reboot()            # time_boot_ms restarts, requested intervals are forgotten
        sim.drop_link(2.0)      # the serial device vanishes for 2 s, then comes back
        sim.inject_garbage(300) # random bytes between packets
        sim.corrupt_next(5)     # five packets with a flipped bit (heartbeats: the armed bit)
        sim.pause_heartbeats(8) # a radio holding back heartbeats while other messages flow
        sim.set_batteries(2)    # a second battery monitor appears (BATTERY_STATUS id 1)

What it does, like an ArduPilot autopilot (system 1, component 1 by default):

* HEARTBEAT at ``heartbeat_hz`` with the armed bit from the armed schedule.
* Answers MAV_CMD_SET_MESSAGE_INTERVAL with COMMAND_ACK: ACCEPTED, or UNSUPPORTED for a message
  id the dialect lacks or that is listed in ``unsupported``; then streams the message at the
  requested rate (param2 µs; -1 stops it, 0 restores the default). Answers
  MAV_CMD_REQUEST_MESSAGE (AUTOPILOT_VERSION, HEARTBEAT (held back too while heartbeats are
  paused) or any other message, once) and
  MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES. Other commands: UNSUPPORTED.
* Streams ``default_streams`` (SYSTEM_TIME at 1 Hz unless told otherwise) without being asked.
* Optional extra components (``components``), each deliberately reporting the *opposite* armed
  flag, to prove the companion listens to the autopilot only: ``gcs`` (system 255, component
  190, type GCS), ``gimbal`` (component 154 of the vehicle's system, type GIMBAL; also sends
  ATTITUDE with a constant 1 rad roll), ``radio`` (component 68, copies the vehicle's type and
  autopilot, as some telemetry radios do), ``vehicle2`` (system 2, component 1: a second
  vehicle, also streaming GLOBAL_POSITION_INT one degree north), ``companion`` (component 194
  of the vehicle's system, an onboard computer streaming DISTANCE_SENSOR at 5 Hz, as BlueOS or
  a ROS node does).
* ``batteries`` BATTERY_STATUS instances (ids 0, 1...): the main pack reports its voltage in
  cell 0 with the other cells UINT16_MAX and no temperature (INT16_MAX), as ArduPilot does
  without cell monitoring; a second one is a 2S avionics pack with cells and a temperature but
  no current sensor (current, consumption and remaining -1).
* SYSTEM_TIME carries GPS time (``time_unix_usec``) from ``gps_time_after`` seconds after boot
  (0 before; ``None``: never), the host's clock plus ``time_offset`` seconds.
* ``line_baud``: the autopilot's port speed when it differs from the reader's (``baud``): the
  reader then gets what a UART at the wrong speed decodes (see :mod:`companion_core.sim.uart`).
* Records what it receives (``received``, ``messages(type)``) and the interval requests
  (``interval_requests``), and can write every packet it sends to a ``.tlog`` (as sent by the
  vehicle: injected garbage and corrupted packets are not in it).

The pty side is throttled to the baud rate's byte budget (10 bits per byte), so the reader
sees the timing of a real UART; the reader opens ``device`` like a serial port. Real time:
one background thread, started by ``start()`` (or the context manager). With
``transport="none"`` and a :class:`~companion_core.clock.SimClock` it runs on simulated time,
driven by :meth:`run_until`, to record synthetic tlogs (:mod:`companion_core.sim.recording`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import logging
import os
import random
import select
import shutil
import socket
import tempfile
import threading
import time
import tty
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, Literal

from companion_core.clock import SYSTEM_CLOCK, Clock
from companion_core.emulation.history import History
from companion_core.sim.model import HOME, SimFrame, VehicleModel, build_message
from companion_core.sim.schedule import ArmedSchedule
from companion_core.sim.uart import resample
from companion_core.telemetry.mavlink.columns import dialect_module, message_classes
from companion_core.telemetry.mavlink.tlog import TlogWriter

log = logging.getLogger("companion.sim")

Transport = Literal["pty", "udp", "none"]
Component = Literal["gcs", "gimbal", "radio", "vehicle2", "companion"]

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_UNSUPPORTED = 3
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_GCS = 6
MAV_TYPE_GIMBAL = 26
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_DISTANCE_SENSOR_LASER = 0
MAV_SENSOR_ROTATION_PITCH_270 = 25  # pointing down
# MAV_PROTOCOL_CAPABILITY_: MAVLINK2, MISSION_INT, COMMAND_INT, PARAM_FLOAT, FTP
CAPABILITIES = 0x2000 | 0x4 | 0x8 | 0x2 | 0x20

TICK = 0.005
"""Longest sleep of the simulator loop (s): streams up to 100 Hz stay on time."""
TX_BUFFER_SECONDS = 1.0
"""Outgoing bytes beyond this much link time are dropped, as a UART FIFO would overflow."""
BURST_BYTES = 256
RECEIVED_LIMIT = 100_000
"""Received messages kept for inspection (the oldest are forgotten in long runs)."""
MAX_BATTERIES = 4


@dataclasses.dataclass(frozen=True)
class Received:
    """A message the simulator received: monotonic time and the decoded message."""

    time: float
    msg: Any

    @property
    def type(self) -> str:
        return str(self.msg.get_type())


@dataclasses.dataclass(frozen=True)
class IntervalRequest:
    """One MAV_CMD_SET_MESSAGE_INTERVAL: monotonic time, message (name, or id if unknown),
    interval in µs as sent (param2), and the MAV_RESULT answered."""

    time: float
    message: str
    interval_us: float
    result: int


@dataclasses.dataclass
class _Peer:
    system: int
    component: int
    mav_type: int
    autopilot: int
    mav: Any = None
    extra: tuple[str, float] | None = None  # (message, rate Hz) it streams


class SimulatedVehicle:
    """A MAVLink autopilot simulator served on a pty (``device``) or over UDP.

    Args:
        transport: ``"pty"`` (default; the reader opens ``device``) or ``"udp"`` (sends to
            ``udp``, (host, port), where the reader listens with ``udpin:``).
        frame: rover, plane or copter (HEARTBEAT type, speeds, battery).
        armed_schedule: an ArmedSchedule, its text form (``"disarmed:5,armed:20"``), or None
            for disarmed.
        components: extra components on the link (gcs, gimbal, radio, vehicle2).
        default_streams: message -> Hz sent without being requested (again after a reboot).
        unsupported: message names answered UNSUPPORTED to SET_MESSAGE_INTERVAL.
        baud: the pty's simulated baud rate (byte budget baud/10 per second).
        heartbeat_hz: heartbeat rate of every component.
        tlog: write every packet sent to this telemetry log.
        on_event: called with a one-line description of each notable event (CLI output).
        batteries: BATTERY_STATUS instances sent (1..4).
        gps_time_after: seconds after boot until SYSTEM_TIME carries GPS time (None: never).
        time_offset: the autopilot's GPS time minus the host's clock, s.
        line_baud: the autopilot port's baud rate, when it differs from ``baud``.
        clock: the monotonic clock (a SimClock with ``transport="none"`` to record offline).
        on_packet: called with every packet sent and the monotonic time (recordings).
    """

    def __init__(
        self,
        *,
        transport: Transport = "pty",
        udp: tuple[str, int] | None = None,
        frame: SimFrame = "rover",
        system_id: int = 1,
        component_id: int = 1,
        armed_schedule: ArmedSchedule | str | None = None,
        components: Iterable[Component] = (),
        default_streams: Mapping[str, float] | None = None,
        unsupported: Iterable[str] = (),
        baud: int = 115200,
        heartbeat_hz: float = 1.0,
        seed: int = 0,
        home: tuple[float, float, float] = HOME,
        dialect: str = "ardupilotmega",
        firmware: tuple[int, int, int] = (4, 5, 7),
        garbage_rate: float = 0.0,
        tlog: str | Path | None = None,
        on_event: Callable[[str], None] | None = None,
        batteries: int = 1,
        gps_time_after: float | None = 0.0,
        time_offset: float = 0.0,
        line_baud: int | None = None,
        clock: Clock = SYSTEM_CLOCK,
        on_packet: Callable[[bytes, float], None] | None = None,
    ) -> None:
        if transport not in ("pty", "udp", "none"):
            raise ValueError(f"transport must be 'pty', 'udp' or 'none', not {transport!r}")
        if not 1 <= batteries <= MAX_BATTERIES:
            raise ValueError(f"batteries must be 1..{MAX_BATTERIES}, not {batteries}")
        if line_baud is not None and line_baud <= 0:
            raise ValueError("line_baud must be positive")
        if transport == "udp" and udp is None:
            raise ValueError("transport 'udp' needs udp=(host, port) to send to")
        if not 1 <= system_id <= 255 or not 1 <= component_id <= 255:
            raise ValueError("system_id and component_id must be in 1..255")
        if heartbeat_hz <= 0 or baud <= 0:
            raise ValueError("heartbeat_hz and baud must be positive")
        self.transport = transport
        self._clock = clock
        self.batteries = batteries
        self.gps_time_after = gps_time_after
        self.time_offset = time_offset
        self.line_baud = line_baud
        self._on_packet = on_packet
        self._udp_target = udp
        self.system_id = system_id
        self.component_id = component_id
        self.baud = baud
        self.heartbeat_period = 1.0 / heartbeat_hz
        self.firmware = firmware
        self.garbage_rate = garbage_rate
        self._dialect = dialect_module(dialect, 2)
        self._classes = message_classes(self._dialect)
        self._ids = {cls.id: name for name, cls in self._classes.items()}
        for name in (*(default_streams or {}), *unsupported):
            if name not in self._classes:
                raise ValueError(f"{name!r} is not a message of the {dialect} dialect")
        self.default_streams = dict({"SYSTEM_TIME": 1.0} if default_streams is None
                                    else default_streams)
        self.unsupported = frozenset(unsupported)
        self.model = VehicleModel(frame, seed=seed, home=home)
        self._rng = random.Random(seed + 1)
        self._schedule = _schedule(armed_schedule)
        self._tlog_path = Path(tlog) if tlog is not None else None
        self._on_event = on_event
        self._lock = threading.RLock()
        self._peers = [self._make_peer(kind) for kind in components]
        self._mav = self._dialect.MAVLink(None, system_id, component_id)
        self._parser = self._dialect.MAVLink(None)
        self._parser.robust_parsing = True
        self._streams: dict[str, float] = {}  # name -> interval s
        self._due: dict[str, float] = {}
        self._txbuf = bytearray()
        self._tx_budget = float(BURST_BYTES)
        self._tx_last = 0.0
        self._corrupt = 0
        self._received: deque[Received] = deque(maxlen=RECEIVED_LIMIT)
        self._requests: History = History()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._master: int | None = None
        self._slave: int | None = None
        self._dir: Path | None = None
        self._sock: socket.socket | None = None
        self._udp_peer: Any = None
        self._tlog: TlogWriter | None = None
        self._boot_t0 = 0.0
        self._schedule_t0 = 0.0
        self._down_until = 0.0  # reboot: silent until then
        self._drop_until = 0.0
        self._dropped_vanished = False
        self._armed = False
        self._last_step = 0.0
        self._next_heartbeat = 0.0
        self._next_garbage = 0.0
        self._heartbeats_paused_until = 0.0
        self._wall0 = 0.0  # host clock (Unix s) at monotonic _mono0
        self._mono0 = 0.0
        self.restored_at: float | None = None
        """Monotonic time the link last came back after ``drop_link`` (tests measure reopening
        against it)."""
        self.counters = {"packets_sent": 0, "bytes_sent": 0, "packets_dropped": 0,
                         "bad_received": 0, "reboots": 0, "link_drops": 0, "corrupted": 0,
                         "corrupted_heartbeats": 0, "heartbeats_held": 0}

    # --- lifecycle -------------------------------------------------------------------------

    def start(self, *, wall: float | None = None) -> SimulatedVehicle:
        """Open the pty (or UDP socket) and start the simulator thread; returns self.
        ``wall``: the host's clock now (Unix s), default the real one (recordings set it)."""
        if self._thread is not None:
            raise RuntimeError("the simulated vehicle is already running")
        self._begin(wall)
        if self.transport == "pty":
            self._dir = Path(tempfile.mkdtemp(prefix="companion-sim-"))
            self._open_pty()
        elif self.transport == "udp":
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind(("0.0.0.0", 0))
            self._sock.setblocking(False)
        if self._tlog_path is not None:
            self._tlog = TlogWriter(self._tlog_path)
        if self.transport == "none":
            return self  # driven by run_until(), on its clock
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="simulated vehicle", daemon=True)
        self._thread.start()
        return self

    def _begin(self, wall: float | None = None) -> None:
        now = self._clock.monotonic()
        self._mono0, self._wall0 = now, time.time() if wall is None else wall
        self._boot_t0 = self._schedule_t0 = self._last_step = now
        self._next_heartbeat = self._next_garbage = now
        self._streams = {name: 1.0 / hz for name, hz in self.default_streams.items()}
        self._due = dict.fromkeys(self._streams, now)

    def run_until(self, until: float, step: float = TICK) -> None:
        """Run on the (simulated) clock until monotonic ``until``, ``step`` s at a time: the
        offline mode of ``transport="none"``. The clock must be a SimClock."""
        advance = getattr(self._clock, "advance", None)
        if self.transport != "none" or advance is None:
            raise RuntimeError("run_until() needs transport='none' and a SimClock")
        while self._clock.monotonic() < until - 1e-9:
            advance(min(step, until - self._clock.monotonic()))
            with self._lock:
                self._tick(self._clock.monotonic())

    def unix_us(self, now: float) -> int:
        """The autopilot's notion of UTC at monotonic ``now`` (µs): the host's clock plus
        ``time_offset``."""
        return int((self._wall0 + (now - self._mono0) + self.time_offset) * 1e6)

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the thread, close the pty or socket, finish the tlog."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        with self._lock:
            self._close_pty()
            if self._dir is not None:
                shutil.rmtree(self._dir, ignore_errors=True)
                self._dir = None
            if self._sock is not None:
                self._sock.close()
                self._sock = None
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None

    def __enter__(self) -> SimulatedVehicle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- where to connect ------------------------------------------------------------------

    @property
    def device(self) -> str:
        """The serial device path to open (a stable symlink to the current pty)."""
        if self.transport != "pty" or self._dir is None:
            raise RuntimeError("device exists only for a started pty simulator")
        return str(self._dir / "ttySIM0")

    @property
    def connection(self) -> str:
        """The connection string for MavlinkSource: the pty path, or ``udpin:HOST:PORT``."""
        if self.transport == "pty":
            return self.device
        host, port = self._udp_target  # type: ignore[misc]
        return f"udpin:{host}:{port}"

    @property
    def address(self) -> tuple[str, int]:
        """UDP: the simulator's own (host, port), where the companion's replies arrive."""
        if self._sock is None:
            raise RuntimeError("address exists only for a started UDP simulator")
        host, port = self._sock.getsockname()[:2]
        return host, port

    # --- scripting -------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        return self._armed

    def set_armed_schedule(self, schedule: ArmedSchedule | str | None) -> None:
        """Replace the armed schedule; it starts now."""
        with self._lock:
            self._schedule = _schedule(schedule)
            self._schedule_t0 = self._clock.monotonic()

    def pause_heartbeats(self, seconds: float) -> None:
        """Send no HEARTBEAT for ``seconds`` while every other message keeps flowing, as a
        telemetry radio sometimes holds them back."""
        with self._lock:
            self._heartbeats_paused_until = self._clock.monotonic() + seconds
        self._event(f"heartbeats held back for {seconds:g} s")

    def set_batteries(self, count: int) -> None:
        """Send BATTERY_STATUS for ``count`` batteries from now on (a monitor plugged in)."""
        if not 1 <= count <= MAX_BATTERIES:
            raise ValueError(f"batteries must be 1..{MAX_BATTERIES}, not {count}")
        with self._lock:
            self.batteries = count
        self._event(f"{count} batteries")

    def arm(self) -> None:
        self.set_armed_schedule(ArmedSchedule.constant(True))

    def disarm(self) -> None:
        self.set_armed_schedule(ArmedSchedule.constant(False))

    def reboot(self, downtime: float = 0.0) -> None:
        """Reboot: silent for ``downtime`` s, then time_boot_ms restarts from 0 and only the
        default streams run (the requested intervals are forgotten)."""
        with self._lock:
            now = self._clock.monotonic()
            self._down_until = now + downtime
            self._boot_t0 = now + downtime
            self._streams = {name: 1.0 / hz for name, hz in self.default_streams.items()}
            self._due = dict.fromkeys(self._streams, now + downtime)
            self._txbuf.clear()
            self.counters["reboots"] += 1
        self._event(f"rebooting ({downtime:g} s down)")

    def drop_link(self, duration: float, *, vanish: bool = True) -> None:
        """Lose the link for ``duration`` s. ``vanish`` (pty only): the device disappears, as
        an unplugged USB adapter does (bytes in flight are lost), and a new pty appears at the
        same path afterwards; otherwise the link goes silent both ways (a radio out of range)
        once the bytes already queued have gone out."""
        with self._lock:
            self._drop_until = self._clock.monotonic() + duration
            self._dropped_vanished = vanish and self.transport == "pty"
            if self._dropped_vanished:
                self._txbuf.clear()
                self._close_pty()
            self.counters["link_drops"] += 1
        self._event(f"link dropped for {duration:g} s" + (" (device gone)" if vanish else ""))

    def inject_garbage(self, count: int) -> None:
        """Queue ``count`` random bytes between packets."""
        with self._lock:
            self._txbuf += self._rng.randbytes(count)

    def inject(self, data: bytes) -> None:
        """Queue raw bytes as they are."""
        with self._lock:
            self._txbuf += data

    def corrupt_next(self, count: int) -> None:
        """Flip one bit in each of the next ``count`` packets: the armed bit of a HEARTBEAT,
        a random payload bit of anything else. Only the CRC can tell."""
        with self._lock:
            self._corrupt += count

    # --- what happened ---------------------------------------------------------------------

    @property
    def received(self) -> list[Received]:
        with self._lock:
            return list(self._received)

    def messages(self, type_: str) -> list[Any]:
        """Decoded messages of ``type_`` (e.g. STATUSTEXT) received so far."""
        with self._lock:
            return [r.msg for r in self._received if r.msg.get_type() == type_]

    @property
    def interval_requests(self) -> list[IntervalRequest]:
        with self._lock:
            return list(self._requests)

    def streams(self) -> dict[str, float]:
        """Message -> rate in Hz currently streamed."""
        with self._lock:
            return {name: 1.0 / interval for name, interval in self._streams.items()}

    @staticmethod
    def wait_until(predicate: Callable[[], bool], timeout: float, poll: float = 0.01) -> bool:
        """Poll ``predicate`` until true or ``timeout`` s pass; returns its last value."""
        deadline = time.monotonic() + timeout
        while True:
            if predicate():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll)

    # --- internals: transport --------------------------------------------------------------

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        # raw before anyone reads: a fresh pty echoes and maps CR/LF, which would corrupt
        # MAVLink in both directions
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        link = Path(self.device)
        with contextlib.suppress(FileNotFoundError):
            link.unlink()
        link.symlink_to(os.ttyname(slave))

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        if self._dir is not None:
            with contextlib.suppress(FileNotFoundError):
                (self._dir / "ttySIM0").unlink()

    def _input_fd(self) -> int | None:
        if self.transport == "pty":
            return self._master
        return self._sock.fileno() if self._sock is not None else None

    def _read_input(self) -> bytes:
        if self.transport == "pty":
            if self._master is None:
                return b""
            try:
                return os.read(self._master, 65536)
            except BlockingIOError:
                return b""
            except OSError as exc:
                if exc.errno == errno.EIO:  # no reader has the pty open
                    return b""
                raise
        chunks = []
        while self._sock is not None:
            try:
                data, peer = self._sock.recvfrom(65536)
            except (BlockingIOError, ConnectionRefusedError):
                break
            self._udp_peer = peer
            chunks.append(data)
        return b"".join(chunks)

    def _flush(self, now: float) -> None:
        if not self._txbuf:
            return
        if self.transport == "udp":
            data = bytes(self._txbuf)
            self._txbuf.clear()
            if self._sock is not None and self._udp_target is not None:
                with contextlib.suppress(OSError):
                    self._sock.sendto(data, self._udp_target)
            return
        if self._master is None:
            self._txbuf.clear()
            return
        rate = self.baud / 10.0
        self._tx_budget = min(BURST_BYTES, self._tx_budget + (now - self._tx_last) * rate)
        self._tx_last = now
        allowed = int(self._tx_budget)
        if allowed <= 0:
            return
        try:
            written = os.write(self._master, self._txbuf[:allowed])
        except BlockingIOError:
            written = 0  # the reader is not keeping up; the pty buffer is full
        except OSError:
            written = 0
        del self._txbuf[:written]
        self._tx_budget -= written

    def _queue(self, packet: bytes, name: str) -> None:
        if self.transport == "pty" and len(self._txbuf) > self.baud / 10.0 * TX_BUFFER_SECONDS:
            self.counters["packets_dropped"] += 1
            return
        if self._corrupt > 0:
            self._corrupt -= 1
            packet = self._corrupted(packet, name)
            self.counters["corrupted"] += 1
            if name == "HEARTBEAT":
                self.counters["corrupted_heartbeats"] += 1
        else:
            now = self._clock.monotonic()
            if self._tlog is not None:
                self._tlog.write(packet, self.unix_us(now) - int(self.time_offset * 1e6))
            if self._on_packet is not None:
                self._on_packet(packet, now)
        if self.line_baud is not None and self.line_baud != self.baud:
            packet = resample(packet, self.line_baud, self.baud)
        self._txbuf += packet
        self.counters["packets_sent"] += 1
        self.counters["bytes_sent"] += len(packet)

    def _corrupted(self, packet: bytes, name: str) -> bytes:
        data = bytearray(packet)
        header = 10 if data[0] == 0xFD else 6
        if name == "HEARTBEAT" and len(data) > header + 6:
            data[header + 6] ^= MAV_MODE_FLAG_SAFETY_ARMED  # base_mode: wire offset 6
        else:
            data[self._rng.randrange(header, len(data) - 2)] ^= 1 << self._rng.randrange(8)
        return bytes(data)

    def _send(self, mav: Any, msg: Any) -> None:
        packet = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        self._queue(packet, msg.get_type())

    # --- internals: behaviour --------------------------------------------------------------

    def _make_peer(self, kind: str) -> _Peer:
        vehicle_type = self.model.spec.mav_type
        peers = {
            "gcs": _Peer(255, 190, MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID),
            "gimbal": _Peer(self.system_id, 154, MAV_TYPE_GIMBAL, MAV_AUTOPILOT_INVALID,
                            extra=("ATTITUDE", 5.0)),
            "radio": _Peer(self.system_id, 68, vehicle_type, MAV_AUTOPILOT_ARDUPILOTMEGA),
            "vehicle2": _Peer(2 if self.system_id != 2 else 3, 1, vehicle_type,
                              MAV_AUTOPILOT_ARDUPILOTMEGA, extra=("GLOBAL_POSITION_INT", 5.0)),
            "companion": _Peer(self.system_id, 194, MAV_TYPE_ONBOARD_CONTROLLER,
                               MAV_AUTOPILOT_INVALID, extra=("DISTANCE_SENSOR", 5.0)),
        }
        if kind not in peers:
            raise ValueError(f"unknown extra component {kind!r}: use {', '.join(peers)}")
        peer = peers[kind]
        peer.mav = self._dialect.MAVLink(None, peer.system, peer.component)
        return peer

    def _event(self, text: str) -> None:
        log.info("%s", text)
        if self._on_event is not None:
            self._on_event(text)

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                fd = self._input_fd()
                if fd is not None:
                    try:
                        select.select([fd], [], [], TICK)
                    except (OSError, ValueError):
                        # drop_link() closed the pty meanwhile (from another thread): the
                        # tick below sees the new state; a dead thread would end the link
                        time.sleep(TICK)
                else:
                    time.sleep(TICK)
                with self._lock:
                    self._tick(self._clock.monotonic())
        except Exception:
            log.exception("the simulated vehicle failed")

    def _tick(self, now: float) -> None:
        if self._drop_until:
            if now < self._drop_until:
                if not self._dropped_vanished:
                    self._flush(now)
                return
            self._drop_until = 0.0
            if self._dropped_vanished:
                self._open_pty()
            self.restored_at = now
            self._event("link restored")
        data = self._read_input()
        rebooting = now < self._down_until
        if data and not rebooting:
            for msg in self._parser.parse_buffer(data) or []:
                self._handle(msg, now)
        dt = now - self._last_step
        self._last_step = now
        armed = self._schedule.armed_at(now - self._schedule_t0)
        if armed != self._armed:
            self._armed = armed
            self._event("armed" if armed else "disarmed")
        self.model.step(dt, armed)
        if rebooting:
            return
        boot_ms = max(0, int((now - self._boot_t0) * 1000))
        unix_us = self.unix_us(now)
        if now >= self._next_heartbeat:
            self._next_heartbeat = max(self._next_heartbeat + self.heartbeat_period, now - 1.0)
            if now < self._heartbeats_paused_until:
                self.counters["heartbeats_held"] += 1
            else:
                self._heartbeats(armed)
        for name, interval in list(self._streams.items()):
            due = self._due.get(name, now)
            if now >= due:
                self._due[name] = max(due + interval, now - interval)
                self._stream(name, boot_ms, unix_us, armed)
        for peer in self._peers:
            if peer.extra is not None:
                self._peer_stream(peer, now, boot_ms)
        if self.garbage_rate > 0 and now >= self._next_garbage:
            self._next_garbage = now + 0.1
            self._txbuf += self._rng.randbytes(max(1, round(self.garbage_rate * 0.1)))
        self._flush(now)

    def _heartbeats(self, armed: bool) -> None:
        self._heartbeat(armed)
        for peer in self._peers:
            decoy = 0 if armed else MAV_MODE_FLAG_SAFETY_ARMED  # the opposite of the vehicle
            self._send(peer.mav, peer.mav.heartbeat_encode(
                peer.mav_type, peer.autopilot, decoy | MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0,
                MAV_STATE_ACTIVE))

    def _heartbeat(self, armed: bool) -> None:
        """The autopilot's own HEARTBEAT, periodic or requested."""
        spec = self.model.spec
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
        if armed:
            base |= MAV_MODE_FLAG_SAFETY_ARMED | MAV_MODE_FLAG_AUTO_ENABLED
            base |= MAV_MODE_FLAG_GUIDED_ENABLED
        else:
            base |= MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        mode = spec.auto_mode if armed else 0
        state = MAV_STATE_ACTIVE if armed else MAV_STATE_STANDBY
        self._send(self._mav, self._mav.heartbeat_encode(
            spec.mav_type, MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode, state))

    def _stream(self, name: str, boot_ms: int, unix_us: int, armed: bool) -> None:
        if name == "SYSTEM_TIME" and (self.gps_time_after is None
                                      or boot_ms < self.gps_time_after * 1000):
            unix_us = 0  # no GPS time yet: MAVLink's "unknown"
        if name == "BATTERY_STATUS":
            for index in range(self.batteries):
                values = self.model.battery_status(index, armed)
                self._send(self._mav, build_message(self._dialect, name, values, boot_ms))
            return
        values = self.model.values(name, boot_ms, unix_us, armed)
        self._send(self._mav, build_message(self._dialect, name, values, boot_ms))

    def _peer_stream(self, peer: _Peer, now: float, boot_ms: int) -> None:
        assert peer.extra is not None
        name, rate = peer.extra
        key = f"peer{peer.system}.{peer.component}"
        due = self._due.get(key, now)
        if now < due:
            return
        self._due[key] = max(due + 1.0 / rate, now - 1.0)
        if name == "ATTITUDE":
            values: dict[str, Any] = {"roll": 1.0}
        elif name == "DISTANCE_SENSOR":
            height = self.model.height + 0.3  # the sensor sits 30 cm up the mast
            values = {"min_distance": 20, "max_distance": 4000,
                      "current_distance": round(height * 100), "type": MAV_DISTANCE_SENSOR_LASER,
                      "id": 0, "orientation": MAV_SENSOR_ROTATION_PITCH_270, "covariance": 255,
                      "signal_quality": 90}
        else:
            lat, lon, alt = self.model.position()
            values = {"lat": round((lat + 1.0) * 1e7), "lon": round(lon * 1e7),
                      "alt": round(alt * 1000)}
        self._send(peer.mav, build_message(self._dialect, name, values, boot_ms))

    def _handle(self, msg: Any, now: float) -> None:
        msg_id = msg.get_msgId()
        if msg_id < 0:
            self.counters["bad_received"] += 1
            return
        self._received.append(Received(now, msg))
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            self._event(f"STATUSTEXT from {msg.get_srcSystem()}/{msg.get_srcComponent()}: "
                        f"{_text(msg.text)}")
        elif kind == "NAMED_VALUE_FLOAT":
            self._event(f"NAMED_VALUE_FLOAT {_text(msg.name)} = {msg.value:g}")
        elif (kind in ("COMMAND_LONG", "COMMAND_INT")
              and msg.target_system in (0, self.system_id)
              and msg.target_component in (0, self.component_id)):
            self._command(msg, now)

    def _command(self, msg: Any, now: float) -> None:
        command = msg.command
        result = MAV_RESULT_UNSUPPORTED
        name: str | None = None
        if command == MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(msg.param1), float(msg.param2), now)
        elif command == MAV_CMD_REQUEST_MESSAGE:
            name = self._ids.get(int(msg.param1))
            if name is not None:
                result = MAV_RESULT_ACCEPTED
        elif command == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            name = "AUTOPILOT_VERSION"
            result = MAV_RESULT_ACCEPTED
        self._send(self._mav, self._mav.command_ack_encode(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        if result == MAV_RESULT_ACCEPTED and command != MAV_CMD_SET_MESSAGE_INTERVAL:
            boot_ms = max(0, int((now - self._boot_t0) * 1000))
            if name == "AUTOPILOT_VERSION":
                self._send(self._mav, self._version())
            elif name == "HEARTBEAT":
                if now < self._heartbeats_paused_until:  # the radio holds this one back too
                    self.counters["heartbeats_held"] += 1
                else:
                    self._heartbeat(self._armed)
            elif name is not None:
                self._stream(name, boot_ms, self.unix_us(now), self._armed)

    def _set_interval(self, msg_id: int, interval_us: float, now: float) -> int:
        name = self._ids.get(msg_id)
        if name is None or name in self.unsupported:
            result = MAV_RESULT_UNSUPPORTED
        else:
            result = MAV_RESULT_ACCEPTED
            if interval_us < 0:
                self._streams.pop(name, None)
            elif interval_us == 0:
                if name in self.default_streams:
                    self._streams[name] = 1.0 / self.default_streams[name]
                else:
                    self._streams.pop(name, None)
            else:
                self._streams[name] = interval_us / 1e6
                self._due[name] = now
        self._requests.append(IntervalRequest(now, name or str(msg_id), interval_us, result))
        rate = f"{1e6 / interval_us:g} Hz" if interval_us > 0 else f"{interval_us:g}"
        verdict = "accepted" if result == MAV_RESULT_ACCEPTED else "UNSUPPORTED"
        self._event(f"SET_MESSAGE_INTERVAL {name or msg_id} {rate}: {verdict}")
        return result

    def _version(self) -> Any:
        major, minor, patch = self.firmware
        official = 255  # FIRMWARE_VERSION_TYPE_OFFICIAL
        flight = (major << 24) | (minor << 16) | (patch << 8) | official
        git = list(b"5c1d2e3f")
        return build_message(self._dialect, "AUTOPILOT_VERSION", {
            "capabilities": CAPABILITIES, "flight_sw_version": flight, "board_version": 0x8C0001,
            "flight_custom_version": git, "vendor_id": 0x1209, "product_id": 0x5740,
            "uid": 0x0031002B3138510B,
        }, 0)


def _schedule(value: ArmedSchedule | str | None) -> ArmedSchedule:
    if value is None:
        return ArmedSchedule.constant(False)
    if isinstance(value, str):
        return ArmedSchedule.parse(value)
    return value


def _text(value: Any) -> str:
    if isinstance(value, bytes | bytearray):
        return value.decode("ascii", errors="replace").rstrip("\x00")
    return str(value)
