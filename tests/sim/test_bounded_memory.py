"""The emulators and the simulator run for hours in `companion log --sim`: what they record
for tests must stop growing (the MPR emulator once kept every transfer, +20 MB an hour).

Every sized attribute of every emulated chip and of the simulated vehicle is measured after a
while and again after as long again; none may have grown past the record limit (a register
file has a fixed size; a record is a :class:`History`, cut to its newest entries)."""

from __future__ import annotations

from collections.abc import Sized
from typing import Any

import pytest

from companion_core.clock import SimClock
from companion_core.emulation import history
from companion_core.emulation.history import History
from companion_core.emulation.simulated import simulated_bus
from companion_core.registry import load_registry
from companion_core.sim.recording import profile_streams
from companion_core.sim.vehicle import SimulatedVehicle
from companion_core.telemetry.mavlink.columns import dialect_module

LIMIT = 16
MAV_CMD_SET_MESSAGE_INTERVAL = 511


def sizes(obj: Any) -> dict[str, int]:
    """``len()`` of every sized attribute of ``obj`` (text and bytes values aside, and deques
    with a ``maxlen``: bounded by construction)."""
    return {name: len(value) for name, value in vars(obj).items()
            if isinstance(value, Sized) and not isinstance(value, str | bytes | bytearray)
            and getattr(value, "maxlen", None) is None}


def grown(before: dict[str, int], after: dict[str, int]) -> dict[str, tuple[int, int]]:
    return {name: (before.get(name, 0), size) for name, size in after.items()
            if size > max(before.get(name, 0), LIMIT)}


def test_a_history_keeps_the_newest_entries() -> None:
    record = History(limit=8)
    for value in range(100):
        record.append(value)
    assert len(record) <= 8 and record[-1] == 99 and record == list(range(100 - len(record), 100))
    assert record.dropped == 100 - len(record)
    with pytest.raises(ValueError):
        History(limit=1)


def test_every_emulated_chip_stops_growing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(history, "HISTORY_LIMIT", LIMIT)
    registry = load_registry()
    clock = SimClock(0.0)
    bus = simulated_bus(registry, clock=clock, seed=1)  # the chips of `companion log --sim`
    clock.advance(2.0)  # powered up
    drivers = []
    for address, chip in bus.chips.items():
        cls = registry.sensor(chip.sensor)
        driver = cls(bus, address, cls.Options())
        driver.open()
        drivers.append((driver, chip))

    def run(seconds: float) -> None:
        end = clock.monotonic() + seconds
        while clock.monotonic() < end:
            for driver, _ in drivers:
                driver.read()
            clock.advance(1.0)

    run(60.0)
    before = {type(chip).__name__: sizes(chip) for _, chip in drivers}
    run(120.0)
    after = {type(chip).__name__: sizes(chip) for _, chip in drivers}
    assert len(drivers) >= 6
    problems = {name: grown(before[name], after[name]) for name in after}
    assert not any(problems.values()), f"records still growing: {problems}"


def test_the_simulated_vehicle_stops_growing(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(history, "HISTORY_LIMIT", LIMIT)
    clock = SimClock(0.0)
    sent: list[int] = [0]

    def count(packet: bytes, now: float) -> None:
        sent[0] += 1

    sim = SimulatedVehicle(transport="none", clock=clock, on_packet=count,
                           armed_schedule="disarmed:5,armed:20",
                           default_streams=profile_streams("rover"))
    gcs = dialect_module("ardupilotmega", 2).MAVLink(None, 255, 190)

    def run(until: float) -> None:
        # a ground station asking for a stream every second, as the service's watchdog may
        while clock.monotonic() < until:
            request = gcs.command_long_encode(1, 1, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                              30, 100_000, 0, 0, 0, 0, 0)
            request.pack(gcs)
            sim._handle(request, clock.monotonic())
            sim.run_until(clock.monotonic() + 1.0, 0.01)

    sim.start(wall=1.7e9)
    try:
        run(60.0)
        before = sizes(sim)
        run(180.0)
        after = sizes(sim)
    finally:
        sim.stop()
    assert sent[0] > 1000 and len(sim.interval_requests) > 0
    assert not grown(before, after), f"the simulator's state still grows: {grown(before, after)}"
