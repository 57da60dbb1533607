"""The MAVLink source against the simulated flight controller over a real pseudo-terminal.

These run in real time (the serial path is the real one: termios, select, a 115200-baud byte
budget), so each is a few seconds at most: fast heartbeats (10 Hz) and short timeouts.
"""

from __future__ import annotations

import contextlib
import logging
import random
import socket
import time
from collections.abc import Iterator
from typing import Any

from companion_core.sim import SimulatedVehicle
from companion_core.sim.model import HOME
from companion_core.telemetry.base import LinkState
from companion_core.telemetry.mavlink import MavlinkSource, stream_plan
from companion_core.telemetry.mavlink.profiles import NOT_REQUESTED
from companion_core.telemetry.mavlink.streams import MAV_CMD_REQUEST_MESSAGE

wait_until = SimulatedVehicle.wait_until
DECOYS = ["gcs", "gimbal", "radio", "vehicle2"]


@contextlib.contextmanager
def session(
    sim_options: dict[str, Any] | None = None, **source_options: Any
) -> Iterator[tuple[SimulatedVehicle, MavlinkSource]]:
    sim = SimulatedVehicle(heartbeat_hz=10.0, **(sim_options or {}))
    sim.start()
    options = {"connection": sim.device, "heartbeat_timeout": 0.5, "reconnect_min": 0.1,
               "reconnect_max": 0.2, **source_options}
    source = MavlinkSource(options)
    source.start()
    try:
        yield sim, source
    finally:
        source.stop()
        sim.stop()


def requested(frame: str = "rover", extra: dict[str, float] | None = None) -> dict[str, float]:
    """Message -> interval in µs the source must ask for."""
    return {name: round(1e6 / rate) for name, rate in stream_plan(frame, extra).items()
            if rate > 0 and name not in NOT_REQUESTED}


def answered(source: MavlinkSource) -> bool:
    return "pending" not in source.stream_states().values()


def row(source: MavlinkSource, group: str) -> dict[str, Any]:
    fields = [c.field for c in source.columns() if c.group == group]
    return dict(zip(fields, source.snapshot()[group].values, strict=True))


def test_lock_streams_identity_and_messages_to_the_gcs(caplog) -> None:
    caplog.set_level(logging.WARNING, logger="companion.telemetry.mavlink")
    extra = {"ATTITUDE": 10.0}
    with session(
        {"components": DECOYS, "unsupported": ["AHRS"]},
        messages=extra, status_text_interval=0.5,
        named_values={"enabled": True, "channels": {"tmp117.temperature": "T_air"},
                      "rate_hz": 2.0},
    ) as (sim, source):
        assert wait_until(lambda: answered(source), 3.0)
        status = source.status()
        assert status.state is LinkState.CONNECTED and status.armed is False
        assert (status.vehicle["system_id"], status.vehicle["component_id"]) == (1, 1)
        assert status.vehicle["vehicle_type"] == "GROUND_ROVER"
        assert status.vehicle["autopilot"] == "ARDUPILOTMEGA"
        assert wait_until(lambda: "firmware_version" in source.status().vehicle, 1.0)
        assert source.status().vehicle["firmware_version"] == "4.5.7"

        # every profile message (and SYSTEM_TIME) requested once, at its rate, HEARTBEAT never
        asked = {r.message: r.interval_us for r in sim.interval_requests}
        assert asked == requested("rover", extra)
        assert len(sim.interval_requests) == len(asked)
        states = source.stream_states()
        assert states["AHRS"] == "unsupported" and states["HEARTBEAT"] == "not requested"
        assert {s for n, s in states.items() if n not in ("AHRS", "HEARTBEAT")} == {"accepted"}
        ahrs_reports = [r for r in caplog.records if r.getMessage().startswith("AHRS:")]
        assert len(ahrs_reports) == 1

        # streamed, from the vehicle only (the gimbal's ATTITUDE, the second vehicle's position
        # and the decoys' heartbeats never enter the table)
        expected = {f"{n}[0]" if n in ("RAW_IMU", "BATTERY_STATUS") else n
                    for n in set(asked) - {"AHRS"} | {"HEARTBEAT"}}
        assert wait_until(lambda: set(source.snapshot()) == expected, 2.0)
        first = row(source, "GLOBAL_POSITION_INT")
        assert abs(first["lat"] / 1e7 - HOME[0]) < 0.01
        assert abs(row(source, "ATTITUDE")["roll"]) < 0.5
        assert row(source, "HEARTBEAT")["type"] == 10
        received = source.snapshot()["GLOBAL_POSITION_INT"].received
        assert time.monotonic() - received < 0.5
        assert wait_until(
            lambda: row(source, "GLOBAL_POSITION_INT")["time_boot_ms"] > first["time_boot_ms"],
            1.0)
        assert source.counters()["messages"] > source.counters()["vehicle_messages"]

        # we are an onboard computer: our heartbeat, STATUSTEXTs, NAMED_VALUE_FLOATs
        ours = [m for m in sim.messages("HEARTBEAT") if m.get_srcComponent() == 191]
        assert ours and {(m.get_srcSystem(), m.type, m.autopilot) for m in ours} == {(1, 18, 8)}
        source.set_status_line("Companion: logging 00001")
        source.send_status_text("disk 80 % full", 4)

        def texts() -> set[tuple[int, str]]:
            return {(m.severity, m.text) for m in sim.messages("STATUSTEXT")
                    if (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)}

        assert wait_until(lambda: {(5, "Companion: logging 00001"), (4, "disk 80 % full")}
                          <= texts(), 1.5)
        for _ in range(10):
            source.send_named_values({"tmp117.temperature": 21.5, "scd4x.co2": 400.0})
        assert wait_until(lambda: len(sim.messages("NAMED_VALUE_FLOAT")) >= 1, 1.0)
        time.sleep(0.2)
        named = sim.messages("NAMED_VALUE_FLOAT")
        assert [(m.name, m.value) for m in named] == [("T_air", 21.5)]  # rate limited
        time.sleep(0.35)
        source.send_named_values({"tmp117.temperature": 22.0})
        assert wait_until(lambda: len(sim.messages("NAMED_VALUE_FLOAT")) == 2, 1.0)


def test_the_autopilot_heartbeat_is_asked_for_not_awaited() -> None:
    """The armed state comes with the autopilot's HEARTBEAT, sent only every second (here every
    10 s): on opening the link the source asks for one, and locks at once."""
    sim = SimulatedVehicle(heartbeat_hz=0.1, armed_schedule="armed")
    sim.start()
    source = MavlinkSource({"connection": sim.device, "heartbeat_timeout": 30.0})
    try:
        assert wait_until(lambda: sim.counters["packets_sent"] > 0, 2.0)
        time.sleep(0.3)  # the periodic heartbeat has gone: the next one is 10 s away
        source.start()
        assert wait_until(lambda: source.status().armed is True, 5.0)
        asks = [m for m in sim.messages("COMMAND_LONG")
                if m.command == MAV_CMD_REQUEST_MESSAGE and m.param1 == 0]
        assert asks and (asks[0].target_system, asks[0].target_component) == (0, 1)
        # the ack of that request (same command as AUTOPILOT_VERSION's) answers nothing else:
        # the version is asked for once and known
        assert wait_until(lambda: "firmware_version" in source.status().vehicle, 3.0)
        versions = [m for m in sim.messages("COMMAND_LONG")
                    if m.command == MAV_CMD_REQUEST_MESSAGE and m.param1 == 148]
        assert len(versions) == 1
        assert len(asks) == 1  # locked: no more asking
    finally:
        source.stop()
        sim.stop()


def test_a_held_back_heartbeat_is_not_conjured_by_asking() -> None:
    """A radio holding heartbeats back holds the requested one too: no lock until one passes."""
    sim = SimulatedVehicle(heartbeat_hz=0.1, armed_schedule="armed")
    sim.start()
    source = MavlinkSource({"connection": sim.device, "heartbeat_timeout": 30.0})
    try:
        time.sleep(0.3)
        sim.pause_heartbeats(60.0)
        source.start()
        assert wait_until(lambda: sim.counters["heartbeats_held"] >= 1, 3.0)
        assert source.status().state is LinkState.CONNECTING and not source.status().armed
    finally:
        source.stop()
        sim.stop()


def test_arm_and_disarm_follow_the_autopilot_only() -> None:
    schedule = "disarmed:0.6,armed:0.8,disarmed"
    with session({"armed_schedule": schedule, "components": DECOYS}) as (_sim, source):
        seen: list[bool] = []
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            armed = source.status().armed
            if armed is not None and (not seen or seen[-1] is not armed):
                seen.append(armed)
            time.sleep(0.005)
        # every decoy heartbeat claimed the opposite, ten times a second
        assert seen == [False, True, False]
        assert source.status().vehicle["system_id"] == 1
        assert source.counters()["heartbeats"] >= 15


def test_link_drop_lost_reconnect_and_streams_requested_again() -> None:
    with session() as (sim, source):
        assert wait_until(lambda: answered(source), 3.0)
        first_round = [r.message for r in sim.interval_requests]
        sim.drop_link(1.0)  # the serial device vanishes, as an unplugged USB adapter
        assert wait_until(lambda: source.status().state is LinkState.LOST, 1.0)
        assert source.status().armed is None
        assert wait_until(lambda: source.counters()["open_failures"] > 0, 1.0)
        assert "does not exist" in (source.last_error or "")
        assert wait_until(lambda: source.status().state is LinkState.CONNECTED, 2.0)
        assert source.counters()["reconnects"] == 1
        assert wait_until(lambda: len(sim.interval_requests) == 2 * len(first_round), 2.0)
        assert [r.message for r in sim.interval_requests[len(first_round):]] == first_round
        reopened = time.monotonic()
        assert wait_until(
            lambda: source.snapshot()["GLOBAL_POSITION_INT"].received > reopened, 1.0)


def test_autopilot_reboot_is_detected_and_streams_requested_again() -> None:
    with session({"default_streams": {"SYSTEM_TIME": 10.0}},
                 messages={"SYSTEM_TIME": 10.0}) as (sim, source):
        assert wait_until(lambda: answered(source), 3.0)
        assert wait_until(lambda: row(source, "SYSTEM_TIME")["time_boot_ms"] > 2500, 4.0)
        uptime_before = row(source, "SYSTEM_TIME")["time_boot_ms"]
        before = len(sim.interval_requests)
        sim.reboot(downtime=0.2)  # shorter than the heartbeat timeout: never "lost"
        assert wait_until(lambda: source.counters()["reboots"] == 1, 1.5)
        assert wait_until(lambda: len(sim.interval_requests) == 2 * before, 1.5)
        assert set(sim.streams()) == set(requested("rover", {"SYSTEM_TIME": 10.0}))
        # the table holds the rebooted autopilot's clock, which restarted from zero
        assert row(source, "SYSTEM_TIME")["time_boot_ms"] < uptime_before
        assert source.counters()["reconnects"] == 0


def test_garbage_and_corrupted_packets_are_counted_and_never_flip_armed() -> None:
    with session({"armed_schedule": "armed"}, heartbeat_timeout=1.5) as (sim, source):
        assert wait_until(lambda: source.status().armed is True and answered(source), 3.0)
        seen: set[tuple[LinkState, bool | None]] = set()

        def watch(seconds: float) -> None:
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                status = source.status()
                seen.add((status.state, status.armed))
                time.sleep(0.005)

        sim.corrupt_next(40)  # heartbeats among them get their armed bit cleared
        watch(1.0)
        assert sim.counters["corrupted_heartbeats"] > 0
        assert source.counters()["crc_errors"] == 40
        before = source.counters()
        noise = bytes(b for b in random.Random(5).randbytes(4000) if b not in (0xFD, 0xFE))
        sim.inject(noise[:3000])  # line noise between packets, no packet-start bytes
        watch(0.6)
        after = source.counters()
        assert after["bad_bytes"] - before["bad_bytes"] == 3000
        assert after["crc_errors"] == before["crc_errors"]
        # false packet starts swallow the packets behind them until the parser resyncs
        sim.inject(b"\xfd" * 20 + b"\xfe" * 20)
        watch(0.6)
        final = source.counters()
        rejected = ("crc_errors", "unknown_messages")
        assert sum(final[k] - after[k] for k in rejected) > 0
        assert final["heartbeats"] > after["heartbeats"]  # still parsing after the noise
        assert seen == {(LinkState.CONNECTED, True)}


def test_a_tlog_replays_into_the_same_latest_value_table(tmp_path) -> None:
    tlog = tmp_path / "sim.tlog"
    with session({"tlog": tlog, "components": ["gcs", "vehicle2"]}) as (sim, source):
        assert wait_until(lambda: len(source.snapshot()) == len(requested()) + 1, 3.0)
        time.sleep(0.3)
        sim.drop_link(30.0, vanish=False)  # the vehicle falls silent: nothing more is sent
        time.sleep(0.3)  # what is in flight arrives
        live = source.snapshot()
    replay = MavlinkSource({"connection": str(tlog), "replay": "fast"})
    replay.start()
    try:
        assert replay.wait_replay(5.0)
        replayed = replay.snapshot()
    finally:
        replay.stop()
    assert set(replayed) == set(live)
    for group, latest in live.items():
        assert replayed[group].values == latest.values, group


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def test_udp_and_mavlink_1() -> None:
    port = free_udp_port()
    sim = SimulatedVehicle(transport="udp", udp=("127.0.0.1", port), heartbeat_hz=10.0)
    sim.start()
    source = MavlinkSource({"connection": sim.connection, "mavlink_version": 1,
                            "heartbeat_timeout": 0.5})
    source.start()
    try:
        assert wait_until(lambda: answered(source), 3.0)
        assert source.status().state is LinkState.CONNECTED
        ours = [m for m in sim.received if m.msg.get_srcComponent() == 191]
        assert ours and {r.msg.get_msgbuf()[0] for r in ours} == {0xFE}  # MAVLink 1 framing
        assert wait_until(lambda: "VFR_HUD" in source.snapshot(), 1.0)
    finally:
        source.stop()
        sim.stop()


def test_held_back_heartbeats_keep_the_link_and_the_armed_state() -> None:
    with session({"armed_schedule": "armed"}) as (sim, source):
        assert wait_until(lambda: source.status().armed is True, 3.0)
        sim.pause_heartbeats(2.0)  # four heartbeat timeouts; GLOBAL_POSITION_INT flows at 5 Hz
        seen = set()
        deadline = time.monotonic() + 1.8
        while time.monotonic() < deadline:
            status = source.status()
            seen.add((status.state, status.armed))
            time.sleep(0.01)
        assert sim.counters["heartbeats_held"] >= 15
        assert seen == {(LinkState.CONNECTED, True)}
        assert time.monotonic() - source.status().last_heartbeat > 1.0  # really none came


def test_a_vanished_serial_device_is_reopened_as_soon_as_it_is_back() -> None:
    # a backoff of 1, 2, 4 s would reopen 3.8 s after the device is back; it must be < 1 s
    with session(reconnect_min=1.0, reconnect_max=8.0) as (sim, source):
        assert wait_until(lambda: source.status().state is LinkState.CONNECTED, 3.0)
        sim.drop_link(3.2)  # an autopilot rebooting over USB: the device goes and comes back
        assert wait_until(lambda: sim.restored_at is not None, 5.0)
        assert wait_until(lambda: source.counters()["reconnects"] == 1, 3.0)
        assert source.opened_at is not None and sim.restored_at is not None
        assert source.opened_at - sim.restored_at < 1.0
        assert source.counters()["open_failures"] >= 2
        assert wait_until(lambda: source.status().state is LinkState.CONNECTED, 2.0)


def test_a_wrong_baud_rate_is_reported_as_such() -> None:
    # the autopilot's port runs at 57600 while we read at 115200: bytes, never a frame
    with session({"line_baud": 57600}) as (_sim, source):
        assert wait_until(lambda: source.status().problem is not None, 4.0)
        status = source.status()
        assert "bytes arrive but no MAVLink frame parses" in status.problem
        assert "SERIALn_BAUD" in status.problem and "SERIALn_PROTOCOL=2" in status.problem
        assert "115200" in status.problem
        assert status.state is LinkState.CONNECTING
        counters = source.counters()
        assert counters["bytes"] >= 256 and counters["messages"] == 0


def test_probe_says_bytes_arrive_but_no_frame_parses() -> None:
    from companion_core.probe_mavlink import probe_flight_controller, probe_options

    with SimulatedVehicle(line_baud=57600, heartbeat_hz=10.0) as sim:
        report = probe_flight_controller(probe_options({"connection": sim.device}), wait=2.5)
    assert not report.found and report.link_error
    assert report.error is not None and "SERIALn_BAUD" in report.error


def test_a_recorded_pace_replay_sleeps_between_batches_and_says_when_it_ended(tmp_path) -> None:
    from companion_core.sim.recording import DEFAULT_START, record_tlog

    tlog = record_tlog(tmp_path / "short.tlog", 2.0, armed_schedule="armed")
    source = MavlinkSource({"connection": str(tlog)})
    start = time.monotonic()
    source.start()
    try:
        assert not source.finished()
        assert source.wait_replay(10.0) and source.finished()
        elapsed = time.monotonic() - start
        wakeups = source.counters()["wakeups"]
        reference = source.time_reference()
    finally:
        source.stop()
    assert elapsed >= 1.9  # the recorded pace
    # a batch every 50 ms at most (busy-waiting for the next record made tens of thousands)
    assert wakeups <= 30 * elapsed
    assert reference is not None and reference.source == "tlog"
    recorded_end = DEFAULT_START.timestamp() + 2.0
    assert abs(time.monotonic() + reference.offset - recorded_end) < 1.0
