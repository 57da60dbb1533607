"""One worker per I2C bus: transfers on a bus are serialized, buses run in parallel.

A worker owns its bus object and the sensor slots on it. Each slot is stepped at its own due
time; when auto-detection is on, the free candidate addresses are scanned at start and then
every ``rescan_interval`` seconds so a chip plugged in later is found (hot-plug), by the rules of
:mod:`companion_core.bus.scan` (kernel-owned and foreign devices are never written to, and not
probed again in the run). Rescans follow ``rescan``: ``disarmed`` (the default) scans only
while the vehicle is disarmed (the runner sets :attr:`BusWorker.armed`), ``always`` also in
flight, ``never`` only at start. A bus that cannot be opened (``/dev/i2c-3`` missing) is
retried with backoff; its message, which names the fix, is logged once.

A driver that waits for its chip (an SCD4x needs 500 ms to stop measuring, 1 s to power up) does
not hold the bus meanwhile: the drivers see the bus through :class:`WorkerBus`, whose clock's
``sleep`` serves the other sensors of the bus that fall due during the wait
(:meth:`BusWorker.wait`). Transfers stay serialized, since everything runs on the worker's
thread, and a faulty chip's long waits cannot starve a 10 Hz sensor on the same bus.

Wake-ups: with a :class:`~companion_core.schedule.RowSchedule`, a slot whose period is a
whole number of row periods is read ``BUS_LEAD`` before the nearest row deadline, so the
sensors of a bus fall due together and are served in one wake-up of the thread, just before
the row that writes their values. Those due together are stepped shortest wait first (each
slot's last waits are remembered): a wait serves the next one, so the longest conversion is
waited for innermost and covers the others, one sleep for all. Between steps the
thread sleeps until the next due time, however far away (``stop`` ends the sleep at once).
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Callable, Iterable
from typing import Any

from companion_core.bus.scan import ScanMemory, scan_bus
from companion_core.clock import Clock
from companion_core.errors import CompanionError
from companion_core.runner.health import Backoff, Health
from companion_core.runner.sensors import SensorSlot
from companion_core.schedule import BUS_LEAD, RowSchedule
from companion_core.sensor import DeviceInfo, Sensor
from companion_core.stopflag import StopSignal

log = logging.getLogger("companion.bus")

BusOpener = Callable[[int], Any]
SlotFactory = Callable[[type[Sensor], int, int, DeviceInfo], SensorSlot]


RESCAN_MODES = ("disarmed", "always", "never")
MAX_SLEEP = 5.0
"""Longest single sleep of an idle worker (s); the stop event ends any sleep at once."""


def probe(
    bus: Any, sensors: Iterable[type[Sensor]], taken: Iterable[int] = (),
    memory: ScanMemory | None = None,
) -> list[tuple[type[Sensor], int, DeviceInfo]]:
    """Positively identify chips at the candidate addresses of ``sensors``, skipping ``taken``,
    by the scan rules of :func:`companion_core.bus.scan.scan_bus`."""
    return [(f.sensor, f.address, f.info) for f in scan_bus(bus, sensors, taken=taken,
                                                               memory=memory)]


class WaitClock:
    """The clock of a worker's bus as its drivers see it (``clock_of(bus)`` returns it): the
    worker's time, and waits that serve the bus's other due sensors (:meth:`BusWorker.wait`)."""

    def __init__(self, worker: BusWorker) -> None:
        self._worker = worker

    def monotonic(self) -> float:
        return self._worker.clock.monotonic()

    def sleep(self, seconds: float) -> None:
        self._worker.wait(seconds)

    def __repr__(self) -> str:
        return f"WaitClock(bus {self._worker.number})"


class WorkerBus:
    """The bus object a worker's drivers get: every attribute and transfer is the real bus's
    (``i2c_rdwr``, ``number``, ...); only ``clock`` is the worker's :class:`WaitClock`."""

    def __init__(self, bus: Any, clock: WaitClock) -> None:
        self.raw = bus
        self.clock = clock

    def __getattr__(self, name: str) -> Any:
        return getattr(self.raw, name)

    def __repr__(self) -> str:
        return f"WorkerBus({self.raw!r})"


class BusWorker:
    """The worker of bus ``number``.

    ``opener`` opens the bus (``open_bus`` on Linux, an emulated bus in simulation);
    ``sensors`` returns the sensor classes to probe for when ``auto_detect`` is on;
    ``make_slot`` builds a slot for a chip found by probing; ``on_new_slot`` is told of each
    chip found after start (hot-plug). ``idle``, when set (``Runner.advance`` on a simulated
    clock), is called with a monotonic time during a driver's wait to run everything else that
    is due before it (row ticks, other buses), as their own threads would in real time.
    ``schedule``: the row loop's deadlines, to read sensors just before the rows (above).
    """

    def __init__(
        self,
        number: int,
        opener: BusOpener,
        *,
        clock: Clock,
        sensors: Callable[[], Iterable[type[Sensor]]],
        make_slot: SlotFactory,
        on_new_slot: Callable[[SensorSlot], None] = lambda slot: None,
        auto_detect: bool = True,
        rescan_interval: float = 10.0,
        rescan: str = "disarmed",
        backoff: Backoff | None = None,
        schedule: RowSchedule | None = None,
    ) -> None:
        if rescan not in RESCAN_MODES:
            raise ValueError(f"rescan must be one of {', '.join(RESCAN_MODES)}, not {rescan!r}")
        self.number = number
        self.opener = opener
        self.clock = clock
        self.sensors = sensors
        self.make_slot = make_slot
        self.on_new_slot = on_new_slot
        self.auto_detect = auto_detect
        self.rescan_interval = rescan_interval
        self.rescan = rescan
        self.armed = False
        """Set by the runner from the autopilot's heartbeat: rescans pause while armed."""
        self.memory = ScanMemory()
        self.scans = 0
        self.rescans_held = 0  # due rescans not run because the vehicle was armed
        self._held_logged = False
        self.backoff = backoff or Backoff(1.0, 30.0)
        self.schedule = schedule
        self.slots: list[SensorSlot] = []
        self.bus: Any = None
        self.bus_error = ""
        self.bus_next = 0.0
        self.next_scan = float("inf")
        self.steps = 0
        self.idle: Callable[[float], None] | None = None
        self.active = 0  # > 0 while a step of this worker runs (possibly inside a wait)
        self._busy: set[SensorSlot] = set()  # slots in the middle of a step
        self._stepping: list[SensorSlot] = []  # the slots being stepped, innermost last
        self._waited: dict[SensorSlot, float] = {}  # s of waits asked for by each slot
        self._thread: threading.Thread | None = None

    # --- the bus ------------------------------------------------------------------------------

    def ensure_bus(self, now: float) -> bool:
        """Open the bus if needed; False (logged once per outage) when it cannot be opened."""
        if self.bus is not None:
            return True
        if now < self.bus_next:
            return False
        try:
            bus = self.opener(self.number)
        except (CompanionError, OSError) as exc:
            delay = self.backoff.next()
            self.bus_next = now + delay
            if not self.bus_error:
                log.warning("I2C bus %d unavailable: %s; retrying with backoff", self.number, exc)
            self.bus_error = str(exc)
            for slot in self.slots:
                if slot.health == Health.STARTING:
                    slot.health = Health.MISSING
                slot.last_error = f"bus unavailable: {exc}"
            return False
        self.bus = WorkerBus(bus, WaitClock(self))
        if self.bus_error:
            log.info("I2C bus %d available again", self.number)
        self.bus_error = ""
        self.backoff.reset()
        if self.auto_detect:
            self.next_scan = now  # look for chips on a bus that just became available
        return True

    # --- detection ----------------------------------------------------------------------------

    def scan(self, now: float) -> list[SensorSlot]:
        """Scan the free addresses; add a slot for each chip found and return the new ones."""
        self.next_scan = now + self.rescan_interval if self.rescan != "never" else float("inf")
        if self.bus is None:
            return []
        self.scans += 1
        taken = {slot.address for slot in self.slots}
        new = []
        for cls, address, info in probe(self.bus, self.sensors(), taken, self.memory):
            slot = self.make_slot(cls, self.number, address, info)
            slot.next_due = now
            self.slots.append(slot)
            new.append(slot)
        return new

    # --- scheduling ---------------------------------------------------------------------------

    def next_due(self) -> float:
        """Monotonic time of this worker's next action."""
        if self.bus is None:
            return self.bus_next
        due = min((slot.next_due for slot in self.slots if slot not in self._busy),
                  default=float("inf"))
        return min(due, self.next_scan)

    def step(self, now: float) -> None:
        """Do everything due at ``now``: slots in due order, then a scan if due."""
        self.steps += 1
        self.active += 1
        try:
            if not self.ensure_bus(now):
                return
            for slot in sorted(self.slots, key=self._order):
                # a slot already served during another's wait is due later now
                if slot.next_due <= now and slot not in self._busy:
                    self._step_slot(slot)
            if self.auto_detect and self.next_scan <= now:
                if self._may_rescan():
                    for slot in self.scan(self.clock.monotonic()):
                        self.on_new_slot(slot)
                else:
                    self.next_scan = now + self.rescan_interval
        finally:
            self.active -= 1

    def _may_rescan(self) -> bool:
        """Rescans while disarmed only (``rescan = "disarmed"``): a hot-plug scan is what
        would send identification transfers in flight. Said once per armed period."""
        if self.rescan == "always" or not self.armed or self.scans == 0:
            # (a bus's first scan is its start-up scan, even when the bus appears in flight)
            if self._held_logged and not self.armed:
                log.info("bus %d: vehicle disarmed, hot-plug scans resume", self.number)
                self._held_logged = False
            return True
        self.rescans_held += 1
        if not self._held_logged:
            log.info("bus %d: vehicle armed, hot-plug scans paused until it is disarmed "
                     "(sensors.rescan = \"always\" scans in flight too)", self.number)
            self._held_logged = True
        return False

    def _order(self, slot: SensorSlot) -> tuple[float, float]:
        """Due first; of those due together, the shortest waits first (see the module)."""
        return slot.next_due, self._waited.get(slot, 0.0)

    def _step_slot(self, slot: SensorSlot) -> None:
        self._busy.add(slot)
        self._stepping.append(slot)
        self._waited[slot] = 0.0
        try:
            slot.step(self.bus, self.clock.monotonic(), self.clock.monotonic)
        finally:
            self._busy.discard(slot)
            self._stepping.pop()
        if self.schedule is not None:
            slot.next_due = self.schedule.align(slot.next_due, slot.period,
                                                self.clock.monotonic(), BUS_LEAD)

    def _next_idle_slot(self) -> SensorSlot | None:
        idle = [slot for slot in self.slots if slot not in self._busy]
        return min(idle, key=self._order, default=None)

    def wait(self, seconds: float) -> None:
        """A driver on this bus waits ``seconds`` for its chip: meanwhile, step the other slots
        that fall due (in due order; a wait may end late by what they take, never early)."""
        clock = self.clock
        if self._stepping:
            slot = self._stepping[-1]
            self._waited[slot] = self._waited.get(slot, 0.0) + max(seconds, 0.0)
        if self.active == 0 or self.bus is None:
            # outside a step (the start-up scan, closing the drivers): a plain wait
            clock.sleep(max(seconds, 0.0))
            return
        deadline = clock.monotonic() + max(seconds, 0.0)
        while True:
            now = clock.monotonic()
            if now >= deadline:
                return
            slot = self._next_idle_slot()
            if slot is not None and slot.next_due <= now:
                self._step_slot(slot)
                continue
            wake = deadline if slot is None else min(deadline, slot.next_due)
            if self.idle is not None:
                self.idle(wake)  # simulated time: the rest of the world runs up to ``wake``
                now = clock.monotonic()
            if wake > now:
                clock.sleep(wake - now)

    # --- threads ------------------------------------------------------------------------------

    def start(self, stop: StopSignal) -> None:
        self._thread = threading.Thread(
            target=self._run, args=(stop,), name=f"companion-bus-{self.number}", daemon=True
        )
        self._thread.start()

    def _run(self, stop: StopSignal) -> None:
        while not stop.is_set():
            now = self.clock.monotonic()
            due = self.next_due()
            if due > now:
                # one sleep until the next due time: nothing else changes the slots' due times
                stop.wait(min(due - now, MAX_SLEEP))
                continue
            try:
                self.step(now)
            except Exception:  # a bug must not silently stop a bus: log it and go on
                log.exception("bus %d worker error", self.number)
                stop.wait(1.0)

    def join(self, timeout: float) -> bool:
        """Wait for the thread; False if it is still stuck in a transfer after ``timeout``."""
        if self._thread is None:
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def close(self) -> None:
        """Close every driver and the bus (called after the thread has stopped)."""
        for slot in self.slots:
            slot.close()
        bus, self.bus = self.bus, None
        if bus is not None and hasattr(bus, "close"):
            with contextlib.suppress(OSError):
                bus.close()
