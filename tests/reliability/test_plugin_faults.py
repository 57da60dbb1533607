"""Misbehaving sensor plugins cannot take the service down.

A plugin registered next to the six real ones raises in ``identify``, in ``open`` or in
``read`` (any exception type, not only Companion's typed errors), or returns something that is
not what the contract says (``identify`` a non-DeviceInfo, ``read`` a dict or another sensor's
reading). The service keeps writing every row, the real sensors' columns stay complete, the
bad plugin's columns stay empty, and its bug is logged with a traceback once, not per attempt.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import pytest
from reliability_support import SIX_SENSORS, Rig, parse_log

from companion_core import DeviceInfo, Reading, Sensor, hookimpl, quantity
from companion_core.clock import SYSTEM_CLOCK
from companion_core.config import load_config
from companion_core.emulation import RegisterChip
from companion_core.emulation.simulated import simulated_bus
from companion_core.registry import Registry, load_registry
from companion_core.runner.core import Runner
from companion_core.runner.health import Health
from companion_core.sinks.csv import CsvSink

RATE = 10.0


class BadReading(Reading):
    value: float = quantity("V", "What a misbehaving plugin would measure")


class OtherReading(Reading):
    other: int = quantity("", "A field the plugin's columns do not have")


class AnyChip(RegisterChip):
    """Answers every register with 0x01, at whatever address it is attached."""

    sensor: ClassVar[str] = "bad"
    address: ClassVar[int] = 0x30

    def read_register(self, register: int, length: int) -> bytes:
        return b"\x01" * length


def bad_sensor(name: str, address: int, where: str, how: str) -> type[Sensor]:
    """A sensor class whose ``where`` (identify, open or read) misbehaves ``how``."""

    def misbehave() -> Any:
        if how == "raises":
            raise ZeroDivisionError(f"{name}: division by zero in {where}")
        if how == "raises_keyerror":
            raise KeyError(f"{name} {where}")
        if how == "returns_true":
            return True
        if how == "returns_dict":
            return {"value": 1.0}
        if how == "returns_other_reading":
            return OtherReading(other=1)
        raise AssertionError(how)

    class Bad(Sensor):
        chip: ClassVar[str] = name.upper()
        addresses: ClassVar[tuple[int, ...]] = (address,)
        identify_writes: ClassVar[bool] = False
        Reading = BadReading
        default_period: ClassVar[float] = 0.5

        @classmethod
        def identify(cls, bus: Any, address: int) -> DeviceInfo | None:
            if where == "identify":
                return misbehave()  # type: ignore[no-any-return]
            return cls.device_info(bus, address)

        def configure(self) -> None:
            if where == "open":
                misbehave()

        def read(self) -> BadReading | None:
            if where == "read":
                return misbehave()  # type: ignore[no-any-return]
            return BadReading(value=float(self.device.read_register(0, 1)[0]))

    Bad.name = name  # type: ignore[misc]
    Bad.__name__ = Bad.__qualname__ = f"Bad_{name}"
    return Bad


CASES = [
    ("identify", "raises"), ("identify", "returns_true"),
    ("open", "raises"), ("open", "raises_keyerror"), ("open", "returns_true"),
    ("read", "raises"), ("read", "raises_keyerror"), ("read", "returns_true"),
    ("read", "returns_dict"), ("read", "returns_other_reading"),
]


def registry_with(sensors: list[type[Sensor]]) -> Registry:
    registry = load_registry()

    class Plugin:
        @hookimpl
        def companion_register_sensors(self, register: Any) -> None:
            for sensor in sensors:
                register(sensor)

    record = registry.add_plugin(Plugin(), "misbehaving")
    assert record.status == "loaded", record.error
    return registry


@pytest.mark.parametrize("configured", [False, True], ids=["detected", "configured"])
@pytest.mark.parametrize(("where", "how"), CASES)
def test_a_misbehaving_plugin_among_six(make_rig: Callable[..., Rig], caplog, where: str,
                                        how: str, configured: bool) -> None:
    caplog.set_level(logging.INFO)
    if where == "open" and how == "returns_true":
        sensor = bad_sensor("bad", 0x30, "open", "returns_true")
        sensor.open = lambda self: True  # type: ignore[assignment, method-assign, return-value]
    else:
        sensor = bad_sensor("bad", 0x30, where, how)
    registry = registry_with([sensor])
    settings: dict[str, Any] = {"log.rate": RATE, "log.when": "always"}
    if configured:
        settings["sensors.devices"] = [{"plugin": "bad", "address": 0x30}]
    rig = make_rig(settings=settings, reg=registry)
    rig.bus.attach(AnyChip(), 0x30)
    rig.advance(30.0)  # a plugin bug must not escape: advance() would raise it here
    rig.runner.shutdown()

    log = parse_log(rig.files()[0])
    times = log.times()
    assert len(times) == 30 * RATE and all(
        abs((b - a) - 1 / RATE) < 1e-6 for a, b in itertools.pairwise(times))
    real = [i for i, h in enumerate(log.header) if h.split(".")[0] in SIX_SENSORS]
    assert all(r[i] for r in log.records if float(r[0]) >= 10.0 for i in real)
    bad_columns = [i for i, h in enumerate(log.header) if h.startswith("bad.")]
    if where == "identify" and not configured:
        assert not bad_columns  # never identified: never a slot, never a column
    else:
        assert bad_columns and all(not r[i] for r in log.records for i in bad_columns)
        slot = rig.slot("bad")
        assert slot.health in (Health.FAILING, Health.MISSING)
        assert slot.failures >= 5  # retried all along
        tracebacks = [r for r in caplog.records if r.exc_info and "bad (" in r.getMessage()]
        assert len(tracebacks) == 1, [r.getMessage() for r in tracebacks]  # a bug: reported once
    assert not [r for r in caplog.records
                if r.levelno >= logging.ERROR and "bad" not in r.getMessage()]
    assert [s.health for s in rig.runner.slots if s.cls.name != "bad"] == [Health.OK] * 6


def test_a_plugin_bug_does_not_stall_its_bus_in_real_time(tmp_path: Path) -> None:
    """Threads and the real clock: a plugin returning garbage from read() every 0.1 s shares
    the bus with the six real chips; the MPR next to it, read at 10 Hz, keeps its rate."""
    sensor = bad_sensor("bad", 0x30, "read", "returns_dict")
    registry = registry_with([sensor])
    settings = load_config(environ={}, overrides={
        "log.directory": str(tmp_path / "logs"), "log.min_free": 0, "log.rate": RATE,
        "log.when": "always", "sensors.retry_initial": 0.1, "sensors.retry_max": 0.1,
        "sensors.devices": [{"plugin": "mpr", "period": 0.1}],  # its default is 1 s
    }).settings
    bus = simulated_bus(registry, 1, SYSTEM_CLOCK, seed=5)
    bus.attach(AnyChip(), 0x30)
    time.sleep(1.1)  # the chips were just powered (the SCD4x needs 1 s)
    runner = Runner(settings, registry, opener=lambda number: bus,
                    sink=CsvSink(settings.log), clock=SYSTEM_CLOCK)
    done = threading.Event()
    thread = threading.Thread(target=lambda: (runner.run(duration=4.0), done.set()))
    thread.start()
    thread.join(timeout=15.0)
    assert done.is_set()
    mpr = next(s for s in runner.slots if s.cls.name == "mpr")
    bad = next(s for s in runner.slots if s.cls.name == "bad")
    assert bad.failures >= 10  # tried again and again, each time a bug
    assert mpr.reads >= 25  # ~40 at 10 Hz over 4 s; a stalled bus would give ~4
    log = parse_log(sorted((tmp_path / "logs").glob("*.csv"))[0])
    pressure = log.header.index("mpr.pressure (Pa)")
    assert all(r[pressure] for r in log.records if float(r[0]) >= 1.0)
