"""The few real-time tests: threads, a slow sensor, a slow disk, signals, `companion log --sim`.

Everything else runs on simulated time; these prove what only real threads and processes can:
the row loop keeps its deadlines (on the grid t0 + k/rate, late ones skipped and counted) while a
sensor and the disk stall, SIGTERM closes the file cleanly, and the real command produces one
finished file per arming. They assert what the design promises, not wall-clock windows, so they
hold on a loaded machine.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import stat
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, ClassVar

from companion_core import DeviceInfo, Reading, Sensor, hookimpl, quantity
from companion_core.clock import SYSTEM_CLOCK
from companion_core.config import load_config
from companion_core.emulation import EmulatedBus, RegisterChip
from companion_core.readings import Column
from companion_core.registry import Registry
from companion_core.runner.core import Runner
from companion_core.runner.policy import RowState
from companion_core.runner.writer import Writer
from companion_core.sinks.base import Row, Session, SinkFile
from companion_core.sinks.csv import CsvSink
from companion_core.telemetry.base import Latest, LinkState, LinkStatus, TelemetrySource

COMPANION = str(Path(sys.executable).with_name("companion"))


class SlowReading(Reading):
    value: float = quantity("V", "A value that takes long to read")


class SlowChip(RegisterChip):
    sensor: ClassVar[str] = "slow"
    address: ClassVar[int] = 0x33

    def read_register(self, register: int, length: int) -> bytes:
        return b"\x01" * length


class SlowSensor(Sensor):
    """Each read holds its bus for 0.3 s, like a chip stretching the clock."""

    name: ClassVar[str] = "slow"
    chip: ClassVar[str] = "SLOW"
    addresses: ClassVar[tuple[int, ...]] = (0x33,)
    identify_writes: ClassVar[bool] = False
    Reading = SlowReading
    default_period: ClassVar[float] = 0.1

    @classmethod
    def identify(cls, bus: Any, address: int) -> DeviceInfo | None:
        return cls.device_info(bus, address)

    def configure(self) -> None:
        pass

    def read(self) -> SlowReading:
        self.clock.sleep(0.3)
        return SlowReading(value=float(self.device.read_register(0, 1)[0]))


class FastSensor(SlowSensor):
    """Reads at once, ten times a second."""

    name: ClassVar[str] = "fast"
    chip: ClassVar[str] = "FAST"

    def read(self) -> SlowReading:
        return SlowReading(value=float(self.device.read_register(0, 1)[0]))


class SlowPlugin:
    @hookimpl
    def companion_register_sensors(self, register: Any) -> None:
        register(SlowSensor)
        register(FastSensor)


class SlowDisk(CsvSink):
    """A CSV sink on an SD card that stalls 0.4 s on every row."""

    def write(self, row: Row) -> None:
        time.sleep(0.4)
        super().write(row)


def on_the_grid(ticks: list[Any], t0: float, period: float) -> list[int]:
    """The deadline number k of each tick (``t0 + k * period``), checking that every tick ran
    at or after a deadline of the grid: ``monotonic - late`` is the deadline it was due at."""
    ks = []
    for tick in ticks:
        k = (tick.monotonic - tick.late - t0) / period
        assert abs(k - round(k)) < 1e-6, (tick, k)  # exactly on the grid: no drift
        assert tick.late >= 0.0
        ks.append(round(k))
    return ks


def grid_start(runner: Runner, ticks: list[Any]) -> float:
    return ticks[0].monotonic - ticks[0].late  # deadline 0 is the first tick's


def assert_skips_counted(ks: list[int], missed: int, deadlines: int) -> None:
    """Each deadline without a tick, between ticks and after the last one, is counted in
    ``missed`` (which may also count deadlines a final skip jumped past the end)."""
    between = sum(b - a - 1 for a, b in itertools.pairwise(ks))
    after = deadlines - 1 - ks[-1]
    assert missed >= between + after and len(ks) + missed >= deadlines


def test_the_row_loop_keeps_its_deadlines_through_a_slow_sensor_and_disk(tmp_path) -> None:
    """Design: rows are due at t0 + k/rate; nothing in the loop waits for a bus or the disk,
    so a 0.3 s read and a 0.4 s write per row cost no tick. Asserted on the deadlines the loop
    reports, which hold on a loaded machine too (no wall-clock window)."""
    registry = Registry()
    registry.add_plugin(SlowPlugin(), "slow")
    settings = load_config(environ={}, overrides={
        "log.directory": str(tmp_path), "log.rate": 10.0, "log.min_free": 0,
        "i2c.buses": [1, 3], "sensors.auto_detect": False,
        "sensors.devices": [{"plugin": "fast", "bus": 1}, {"plugin": "slow", "bus": 3}],
    }).settings
    buses = {n: EmulatedBus(number=n, clock=SYSTEM_CLOCK) for n in (1, 3)}
    buses[1].attach(SlowChip())
    buses[3].attach(SlowChip())
    runner = Runner(settings, registry, opener=buses.__getitem__, sink=SlowDisk(settings.log),
                    clock=SYSTEM_CLOCK)
    ticks = []
    runner.on_tick.append(ticks.append)
    started = time.monotonic()
    reason = runner.run(duration=1.5)
    elapsed = time.monotonic() - started
    assert reason == "duration reached"
    ks = on_the_grid(ticks, grid_start(runner, ticks), 0.1)
    # every one of the 15 deadlines either ran once, in order, or was skipped and counted
    assert ks == sorted(set(ks)) and ks[0] == 0 and ks[-1] <= 14
    assert_skips_counted(ks, runner.missed_ticks, 15)
    # waiting for the 0.3 s read or the 0.4 s write would skip 3 of every 4 ticks; what a busy
    # machine costs is a few
    assert runner.missed_ticks <= 5, runner.missed_ticks
    assert elapsed < 1.5 + 2.0  # the shutdown did not wait for the disk beyond its budget
    assert runner.writer.dropped_queue == 0  # 4 rows written, the rest were still queued
    fast, slow = runner.slots
    # buses run in parallel: bus 3's 0.3 s transfers did not slow bus 1 down
    assert fast.reads > 2 * slow.reads and slow.reads <= 6


def test_a_late_tick_is_skipped_and_counted_never_bunched() -> None:
    """A loop held up for 0.35 s at 10 Hz does not run the missed rows in a burst: it skips
    them, counts them, and the next row is on the grid again."""
    registry = Registry()
    settings = load_config(environ={}, overrides={
        "log.rate": 10.0, "log.min_free": 0, "log.when": "always", "i2c.buses": [1],
        "sensors.auto_detect": False,
    }).settings
    runner = Runner(settings, registry, opener=lambda n: EmulatedBus(number=n, clock=SYSTEM_CLOCK),
                    sink=BlockedSink(), clock=SYSTEM_CLOCK)
    ticks: list[Any] = []

    def stall_once(tick: Any) -> None:
        ticks.append(tick)
        if len(ticks) == 3:
            time.sleep(0.35)  # the loop's own iteration takes that long once

    runner.on_tick.append(stall_once)
    runner.sink.release.set()  # type: ignore[attr-defined]
    runner.run(duration=1.2)
    ks = on_the_grid(ticks, grid_start(runner, ticks), 0.1)
    assert_skips_counted(ks, runner.missed_ticks, 12)
    # 0.35 s behind after deadline 2: deadlines 3 and 4 (late by more than a period) skipped,
    # the next runs late by less than one, on its own deadline
    assert ks[3] - ks[2] - 1 >= 2 and runner.missed_ticks >= 2
    assert all(b - a >= 1 for a, b in itertools.pairwise(ks))  # never two rows for a deadline


class BlockedSink:
    name = "blocked"

    def __init__(self) -> None:
        self.release = threading.Event()
        self.rows = 0
        self.closed: list[str] = []
        self._file: SinkFile | None = None

    def recover(self) -> list[str]:
        return []

    def open(self, session: Session, first: Row) -> SinkFile:
        self.release.wait(5.0)
        self._file = SinkFile(Path("blocked.csv"), 1)
        return self._file

    def write(self, row: Row) -> None:
        self.rows += 1

    def close(self, reason: str, metadata: dict[str, Any] | None = None) -> None:
        self.closed.append(reason)

    @property
    def current(self) -> SinkFile | None:
        return self._file


class AnsweringAutopilot(TelemetrySource):
    """An autopilot that answers ``delay`` s after the source starts, armed, on real time."""

    name = "answering"

    def __init__(self, delay: float) -> None:
        self.delay = delay
        self.locked = threading.Event()
        self.waits: list[float] = []

    def columns(self) -> list[Column]:
        return []

    def start(self) -> None:
        threading.Timer(self.delay, self.locked.set).start()

    def stop(self, timeout: float = 2.0) -> None:
        pass

    def status(self) -> LinkStatus:
        if not self.locked.is_set():
            return LinkStatus(LinkState.CONNECTING)
        return LinkStatus(LinkState.CONNECTED, True, time.monotonic(), {"system_id": 1})

    def snapshot(self) -> dict[str, Latest]:
        return {}

    def wait_locked(self, timeout: float) -> bool:
        self.waits.append(timeout)
        return self.locked.wait(timeout)


def answering_runner(grace: float, delay: float) -> tuple[Runner, AnsweringAutopilot,
                                                         list[Any]]:
    settings = load_config(environ={}, overrides={
        "log.rate": 2.0, "log.min_free": 0, "log.connect_grace": grace, "i2c.buses": [1],
        "sensors.auto_detect": False,
    }).settings
    source = AnsweringAutopilot(delay)
    runner = Runner(settings, Registry(),
                    opener=lambda n: EmulatedBus(number=n, clock=SYSTEM_CLOCK),
                    sink=BlockedSink(), source=source, clock=SYSTEM_CLOCK)
    runner.sink.release.set()  # type: ignore[attr-defined]
    ticks: list[Any] = []
    runner.on_tick.append(ticks.append)
    return runner, source, ticks


def test_the_rows_start_when_the_autopilot_answers_not_a_period_later() -> None:
    """The autopilot's armed state comes a moment after the link opens: the row loop's first
    row waits for it (up to one period) instead of being held and followed a period later."""
    runner, source, ticks = answering_runner(grace=30.0, delay=0.15)
    runner.run(duration=1.0)
    assert source.waits == [0.5]  # one row period at 2 Hz
    assert ticks and ticks[0].wrote and ticks[0].state == RowState.ARMED


def test_without_a_grace_for_the_autopilot_the_rows_start_at_once() -> None:
    runner, source, ticks = answering_runner(grace=0.0, delay=0.15)
    runner.run(duration=1.0)
    assert source.waits == []
    assert ticks[0].state == RowState.NO_AUTOPILOT and ticks[0].wrote  # logged from the start


def test_queueing_a_row_never_waits_for_a_stalled_disk() -> None:
    sink = BlockedSink()
    writer = Writer(sink, threaded=True, max_pending=50)  # type: ignore[arg-type]
    writer.start()
    session = Session(1, [], {}, "armed")
    now = datetime.now(UTC)
    worst = 0.0
    for k in range(500):
        before = time.perf_counter()
        writer.write(session, Row(float(k), now, "armed", ()))
        worst = max(worst, time.perf_counter() - before)
    writer.end(session, "disarmed", {})  # never dropped, even with the queue full
    assert worst < 0.01
    # at most 50 wait beside the batch the thread took before the disk stalled it: that batch
    # is one row, or up to 50 when the thread woke late on a loaded machine
    assert 500 - 2 * 50 <= writer.dropped_queue <= 500 - 50
    sink.release.set()
    assert writer.stop(timeout=2.0)
    assert 1 + sink.rows + writer.dropped_queue == 500  # the first row opened the file
    assert sink.closed == ["disarmed"]


def test_the_ground_station_is_never_told_not_logging_at_arming(make_rig) -> None:
    """The writer thread opens the file a moment after the arming tick (a slow card makes it
    seconds): the status line meanwhile says the service logs, never "not logging (armed)"."""
    rig = make_rig({1: []}, script=[(0.0, "armed")])
    sink = BlockedSink()
    runner = rig.runner
    runner.sink = sink  # type: ignore[assignment]
    runner.writer = Writer(sink, threaded=True)  # type: ignore[arg-type]
    runner.setup()
    runner.writer.start()
    try:
        runner.tick(rig.clock.monotonic())
        runner.tick(rig.clock.monotonic())
        assert rig.source.status_lines == ["Companion: logging"]  # the file is not open yet
        sink.release.set()
        deadline = time.monotonic() + 5.0
        while runner.writer.file is None and time.monotonic() < deadline:
            time.sleep(0.01)
        runner.tick(rig.clock.monotonic())
    finally:
        runner.shutdown()
    assert rig.source.status_lines == ["Companion: logging", "Companion: logging blocked"]


def run_companion(args: list[str], **kwargs: Any) -> subprocess.Popen[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("COMPANION_")}
    env["XDG_CONFIG_HOME"] = kwargs.pop("config_home")
    return subprocess.Popen([COMPANION, "log", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, **kwargs)


def test_sigterm_closes_the_file_cleanly_well_within_the_stop_timeout(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    process = run_companion(["--sim", "--when", "always", "--log-dir", str(logs)],
                            config_home=str(tmp_path))
    deadline = time.monotonic() + 15.0
    while time.monotonic() < deadline and not any(logs.glob("*.csv")):
        time.sleep(0.1)
    time.sleep(0.5)
    sent = time.monotonic()
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=10)
    took = time.monotonic() - sent
    assert process.returncode == 0, stderr
    # well inside the unit's TimeoutStopSec=20s (about 1 s on an idle machine; the bound leaves
    # room for a loaded one, and systemd never has to kill the logger)
    assert took < 10.0, f"took {took:.2f} s"
    (path,) = logs.glob("*.csv")
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["finished"] and meta["ended"]["reason"] == "stopped"
    assert meta["rows"] == len(path.read_text().splitlines()) - 1 > 0
    assert stat.S_IMODE(path.stat().st_mode) == 0o444
    assert "SIGTERM received: closing the log" in stderr


def test_companion_log_sim_writes_one_file_per_arming(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    process = run_companion(
        # the vehicle's 1 Hz heartbeat delays what the companion sees by up to 1 s: the
        # disarmed stretch must outlast the 1 s disarm grace by more than that
        ["--sim", "--duration", "9", "--rate", "10", "--log-dir", str(logs),
         "--sim-schedule", "disarmed:2.5,armed:2"], config_home=str(tmp_path))
    _, stderr = process.communicate(timeout=30)
    assert process.returncode == 0, stderr
    files = sorted(logs.glob("*.csv"))
    assert [f.name[:6] for f in files] == ["00001_", "00002_"], stderr
    for path in files:
        meta = json.loads(path.with_suffix(".json").read_text())
        assert meta["finished"] and meta["started"]["reason"] == "armed"
        assert meta["autopilot"]["vehicle_type"] == "GROUND_ROVER"
        lines = path.read_text().splitlines()
        header = lines[0].split(";")
        rows = [dict(zip(header, line.split(";"), strict=True)) for line in lines[1:]]
        assert 10 <= len(rows) <= 22  # about 2 s armed at 10 Hz
        assert {r["state"] for r in rows} == {"armed"}
        assert all(int(r["HEARTBEAT.base_mode"]) & 128 for r in rows if r["HEARTBEAT.base_mode"])
        times = [float(r["time (s)"]) for r in rows]
        # rows in order, never more than one per tick: the spacing is the row loop's, which
        # the in-process tests above check on its deadlines (here the machine may be loaded)
        assert all(b - a > 0.0 for a, b in itertools.pairwise(times))
        assert len(rows) <= (times[-1] - times[0]) * 10 + 1.5
        assert rows[-1]["tmp117.temperature (degC)"] != ""
        assert rows[-1]["VFR_HUD.groundspeed (m/s)"] != ""
        chips = {s["plugin"] for s in meta["sensors"]}
        assert {"tmp117", "shtc3", "bme280", "ccs811", "scd4x", "mpr"} <= chips
    assert "closed 00001_" in stderr and "(disarmed)" in stderr


def test_simulated_runs_have_their_own_directory_and_say_so(tmp_path: Path) -> None:
    """As root `companion log --sim` used to write into the real /var/lib/companion/logs, its
    sidecar naming /dev/serial0 and no sign of a simulation."""
    data = tmp_path / "data"
    env = {k: v for k, v in os.environ.items() if not k.startswith("COMPANION_")}
    env.update(XDG_CONFIG_HOME=str(tmp_path), XDG_DATA_HOME=str(data), HOME=str(tmp_path))
    if os.geteuid() == 0:  # root's default is /var/lib/companion/logs: point it here instead
        env["COMPANION_LOG__DIRECTORY"] = str(data / "companion" / "logs")
    result = subprocess.run([COMPANION, "log", "--sim", "--sim-schedule", "armed", "--duration",
                             "3"], capture_output=True, text=True, timeout=60, env=env)
    assert result.returncode == 0, result.stderr
    logs = data / "companion" / "logs"
    assert not list(logs.glob("*.csv"))  # nothing simulated among the vehicle's logs
    (path,) = (logs / "sim").glob("*.csv")
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["simulated"] is True
    connection = meta["configuration"]["mavlink"]["connection"]
    assert connection != "/dev/serial0" and "ttySIM" in connection
    assert f"simulated rover flight controller on {connection}" in result.stderr
    listing = subprocess.run([COMPANION, "logs", "list", "--dir", str(logs / "sim"), "--json"],
                             capture_output=True, text=True, timeout=60, env=env)
    (entry,) = json.loads(listing.stdout)["logs"]
    assert entry["simulated"] is True and "not a flight" in " ".join(entry["notes"])
    text = subprocess.run([COMPANION, "logs", "list", "--dir", str(logs / "sim")],
                          capture_output=True, text=True, timeout=60, env=env).stdout
    assert "SIMULATED: ARDUPILOTMEGA" in text, text
    main = subprocess.run([COMPANION, "logs", "list", "--dir", str(logs)],
                          capture_output=True, text=True, timeout=60, env=env).stdout
    assert f"no logs in {logs}" in main and f"1 simulated in {logs / 'sim'}" in main, main
