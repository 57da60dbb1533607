"""The simulator's MAVLink side, driven with raw pymavlink over its pseudo-terminal."""

from __future__ import annotations

import time

from typer.testing import CliRunner

from companion_core.cli import app
from companion_core.sim import SimulatedVehicle
from companion_core.telemetry.mavlink.columns import dialect_module
from companion_core.telemetry.mavlink.link import SerialLink

DIALECT = dialect_module("ardupilotmega")
SET_INTERVAL, REQUEST_MESSAGE = 511, 512


class Client:
    """A bare MAVLink peer on the simulator's serial device."""

    def __init__(self, device: str) -> None:
        self.link = SerialLink(device, 115200)
        self.mav = DIALECT.MAVLink(None, 255, 190)
        self.parser = DIALECT.MAVLink(None)
        self.parser.robust_parsing = True
        self.bytes = 0

    def command(self, command: int, p1: float, p2: float = 0.0) -> None:
        msg = self.mav.command_long_encode(1, 1, command, 0, p1, p2, 0, 0, 0, 0, 0)
        self.link.write(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256

    def read(self, seconds: float) -> list:
        out = []
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            if self.link.wait(left):
                data = self.link.read()
                self.bytes += len(data)
                out += [m for m in self.parser.parse_buffer(data) or [] if m.get_msgId() >= 0]
        return out


def test_interval_requests_acks_streams_and_version() -> None:
    with SimulatedVehicle(armed_schedule="armed", heartbeat_hz=5) as sim:
        client = Client(sim.device)
        try:
            client.command(SET_INTERVAL, 60000, 100_000)  # no such message id
            client.command(SET_INTERVAL, 74, 50_000)  # VFR_HUD at 20 Hz
            client.command(REQUEST_MESSAGE, 148)  # AUTOPILOT_VERSION
            got = client.read(0.6)
            acks = [(m.command, m.result, m.target_system, m.target_component)
                    for m in got if m.get_type() == "COMMAND_ACK"]
            assert acks == [(SET_INTERVAL, 3, 255, 190), (SET_INTERVAL, 0, 255, 190),
                            (REQUEST_MESSAGE, 0, 255, 190)]
            version = [m for m in got if m.get_type() == "AUTOPILOT_VERSION"]
            assert len(version) == 1 and version[0].flight_sw_version >> 24 == 4
            hud = [m for m in got if m.get_type() == "VFR_HUD"]
            assert 9 <= len(hud) <= 13  # 20 Hz for the ~0.55 s after the request
            assert hud[-1].groundspeed > hud[0].groundspeed  # armed: accelerating
            beats = [m for m in got if m.get_type() == "HEARTBEAT"]
            assert beats and all(m.base_mode & 128 for m in beats)
            assert {(m.get_srcSystem(), m.get_srcComponent()) for m in got} == {(1, 1)}
            client.command(SET_INTERVAL, 74, -1)  # stop it
            client.read(0.1)
            assert [m for m in client.read(0.3) if m.get_type() == "VFR_HUD"] == []
            assert [r.message for r in sim.interval_requests] == ["60000", "VFR_HUD", "VFR_HUD"]
        finally:
            client.link.close()


def test_the_pty_is_throttled_to_the_baud_rate() -> None:
    with SimulatedVehicle(baud=9600, heartbeat_hz=50) as sim:
        client = Client(sim.device)
        try:
            for msg_id in (24, 27, 33, 65, 147, 1):  # heavy streams at 50 Hz each
                client.command(SET_INTERVAL, msg_id, 20_000)
            client.read(0.3)
            client.bytes = 0
            client.read(1.0)
            assert 800 <= client.bytes <= 960 + 256  # 9600 baud = 960 B/s, plus one burst
        finally:
            client.link.close()


def test_cli_prints_where_to_connect(monkeypatch) -> None:
    def interrupt() -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr("companion_core.cli.sim_vehicle.wait_for_a_stop", interrupt)
    result = CliRunner().invoke(app, ["sim-vehicle", "--quiet", "--component", "gcs"])
    assert result.exit_code == 130, result.output  # runs until Ctrl-C, which exits 130
    assert "ttySIM0 at 115200 baud" in result.output
    assert 'connect with: connection = "/' in result.output
    bad = CliRunner().invoke(app, ["sim-vehicle", "--component", "drone"])
    assert bad.exit_code == 2 and "unknown extra component 'drone'" in bad.output
