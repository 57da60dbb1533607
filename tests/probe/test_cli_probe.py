"""`companion probe` as a user and a script run it: JSON schema, exit statuses, clear errors."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from companion_core.bus import linux
from companion_core.cli import app
from companion_core.clock import SimClock
from companion_core.emulation import ChipEmulator, EmulatedBus
from companion_core.probe_mavlink import FlightControllerReport
from companion_plugin_tmp117.emulator import TMP117Emulator

runner = CliRunner()

DEVICE_KEYS = {
    "bus": (int, type(None)), "address": str, "status": str, "probe": str,
    "chip": (str, type(None)), "sensor": (str, type(None)), "plugin": (str, type(None)),
    "distribution": (str, type(None)), "version": (str, type(None)),
    "serial": (str, type(None)), "revision": (int, type(None)), "variant": (str, type(None)),
    "details": dict, "kernel_driver": (str, type(None)), "claims": list, "hints": list,
    "error": (str, type(None)), "summary": str,
}
CLAIM_KEYS = {"sensor", "chip", "plugin", "distribution", "version", "outcome", "detail"}
STATUSES = {"identified", "not_identified", "unknown", "kernel_driver", "not_probed", "error"}


@pytest.fixture(autouse=True)
def no_config(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """No configuration file from the machine running the tests."""
    monkeypatch.delenv("COMPANION_CONFIG", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.setattr("companion_core.config.SYSTEM_CONFIG", tmp_path / "none.toml")


def fake_buses(monkeypatch: pytest.MonkeyPatch, buses: dict[int, EmulatedBus]) -> None:
    """open_bus returns these emulated buses; others are missing, as on the machine."""
    real = linux.open_bus

    def open_bus(number: int) -> Any:
        return buses[number] if number in buses else real(number)

    monkeypatch.setattr(linux, "open_bus", open_bus)


class Plain(ChipEmulator):
    pass


def test_sim_json_matches_the_documented_schema() -> None:
    result = runner.invoke(app, ["probe", "--sim", "--no-mavlink", "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert set(doc) == {"schema", "i2c", "flight_controller", "plugin_errors", "notes", "found",
                        "exit_status"}
    assert doc["notes"] == []
    assert doc["schema"] == 1 and doc["exit_status"] == 0 and doc["flight_controller"] is None
    (bus,) = doc["i2c"]
    assert set(bus) == {"bus", "path", "simulated", "scanned", "error", "devices"}
    assert bus["simulated"] is True and bus["scanned"] == ["0x08", "0x77"]
    assert doc["found"] == len(bus["devices"]) > 0
    for dev in bus["devices"]:
        assert set(dev) == set(DEVICE_KEYS)
        for key, kinds in DEVICE_KEYS.items():
            assert isinstance(dev[key], kinds), (key, dev[key])
        assert dev["status"] in STATUSES and dev["address"].startswith("0x")
        for claim in dev["claims"]:
            assert set(claim) == CLAIM_KEYS
    tmp117 = next(d for d in bus["devices"] if d["address"] == "0x48")
    assert tmp117["status"] == "identified" and tmp117["chip"] == "TMP117"
    assert tmp117["distribution"] == "companion-plugin-tmp117" and tmp117["serial"]


def test_table_on_a_terminal_lists_each_device(monkeypatch: pytest.MonkeyPatch) -> None:
    bus = EmulatedBus(number=5, clock=SimClock())
    bus.attach(TMP117Emulator(), 0x48)
    bus.attach(Plain(), 0x62)
    fake_buses(monkeypatch, {5: bus})
    result = runner.invoke(app, ["probe", "--bus", "5", "--no-mavlink"],
                           env={"COLUMNS": "160"})
    assert result.exit_code == 0, result.output
    assert "/dev/i2c-5" in result.stdout
    assert "TMP117 (plugin companion-plugin-tmp117" in result.stdout
    assert "0x62" in result.stdout


def test_nothing_found_exits_1(monkeypatch: pytest.MonkeyPatch) -> None:
    fake_buses(monkeypatch, {4: EmulatedBus(number=4)})
    result = runner.invoke(app, ["probe", "--bus", "4", "--no-mavlink", "--json"])
    assert result.exit_code == 1
    assert json.loads(result.stdout)["found"] == 0


def test_kernel_driver_shown_as_uu(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    node = tmp_path / "bus" / "i2c" / "devices" / "6-0068"
    (tmp_path / "bus" / "i2c" / "drivers" / "rtc-ds1307").mkdir(parents=True)
    node.mkdir(parents=True)
    os.symlink("../../drivers/rtc-ds1307", node / "driver")
    bus = EmulatedBus(number=6)
    bus.attach(Plain(), 0x68)
    fake_buses(monkeypatch, {6: bus})
    result = runner.invoke(app, ["probe", "--bus", "6", "--no-mavlink", "--sysfs-root",
                                 str(tmp_path)], env={"COLUMNS": "160"})
    assert result.exit_code == 0, result.output
    assert "UU 0x68" in result.stdout and "rtc-ds1307" in result.stdout


def test_missing_bus_exits_3_naming_the_fix(monkeypatch: pytest.MonkeyPatch,
                                           tmp_path: Path) -> None:
    monkeypatch.setattr(linux, "DEV_DIR", tmp_path)
    result = runner.invoke(app, ["probe", "--bus", "1", "--no-mavlink"])
    assert result.exit_code == 3
    assert "I2C bus 1 does not exist" in result.stderr and "dtparam=i2c_arm=on" in result.stderr
    assert "Traceback" not in result.output


def test_no_bus_at_all_exits_3(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(linux, "DEV_DIR", tmp_path)
    result = runner.invoke(app, ["probe", "--no-mavlink", "--json"])
    assert result.exit_code == 3
    (bus,) = json.loads(result.stdout)["i2c"]
    assert "no I2C bus is present" in bus["error"]


def found_autopilot(monkeypatch: pytest.MonkeyPatch) -> None:
    """The flight-controller probe reports an autopilot (tested on a real link elsewhere)."""
    report = FlightControllerReport("udpin:127.0.0.1:14550", True, 0.2, system_id=1,
                                    component_id=1, autopilot="ARDUPILOTMEGA")
    monkeypatch.setattr("companion_core.cli.probe._probe_fc", lambda *a, **k: report.as_dict())


def test_no_bus_beside_an_autopilot_check_is_a_note_not_an_error(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
) -> None:
    """Buses not asked for by name: a machine without I2C that found its autopilot exits 0."""
    monkeypatch.setattr(linux, "DEV_DIR", tmp_path)
    result = runner.invoke(app, ["probe", "--sim", "--no-i2c", "--json", "--measure", "0.3"])
    assert result.exit_code == 0, result.output  # --no-i2c: the autopilot alone was asked
    assert json.loads(result.stdout)["i2c"] == []
    # without --no-i2c the scan of "every bus present" finds none: a note, the autopilot found
    found_autopilot(monkeypatch)
    noted = runner.invoke(app, ["probe", "--connection", "udpin:127.0.0.1:14550", "--json"])
    doc = json.loads(noted.stdout)
    assert noted.exit_code == doc["exit_status"] == 0, noted.output
    assert doc["i2c"] == [] and doc["found"] == 1
    (note,) = doc["notes"]
    assert "no I2C bus is present" in note and "dtparam=i2c_arm=on" in note
    text = runner.invoke(app, ["probe", "--connection", "udpin:127.0.0.1:14550"])
    assert text.exit_code == 0 and "note: no I2C bus is present" in text.stderr
    assert "error:" not in text.stderr
    # a bus named on the command line is asked for: missing, it is an error whatever else
    named = runner.invoke(app, ["probe", "--bus", "1", "--connection", "udpin:127.0.0.1:14550"])
    assert named.exit_code == 3 and "I2C bus 1 does not exist" in named.stderr


def test_configured_buses_are_asked_for(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(linux, "DEV_DIR", tmp_path)
    found_autopilot(monkeypatch)
    config = tmp_path / "companion.toml"
    config.write_text('[mavlink]\nconnection = "/dev/ttyACM0"\n')
    only_fc = runner.invoke(app, ["probe", "--config", str(config), "--json"])
    assert only_fc.exit_code == 0, only_fc.output  # the file names no bus
    config.write_text('[mavlink]\nconnection = "/dev/ttyACM0"\n[i2c]\nbuses = [3]\n')
    with_bus = runner.invoke(app, ["probe", "--config", str(config), "--json"])
    assert with_bus.exit_code == 3
    assert [b["bus"] for b in json.loads(with_bus.stdout)["i2c"]] == [3]


def test_permission_denied_exits_3_naming_the_group(monkeypatch: pytest.MonkeyPatch,
                                                   tmp_path: Path) -> None:
    (tmp_path / "i2c-1").touch()
    monkeypatch.setattr(linux, "DEV_DIR", tmp_path)

    def denied(number: int) -> None:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(linux, "LinuxBus", denied)
    monkeypatch.setenv("USER", "pi")
    result = runner.invoke(app, ["probe", "--no-mavlink"])
    assert result.exit_code == 3
    assert "permission denied" in result.stderr and "usermod -aG i2c pi" in result.stderr


def test_a_bus_error_wins_over_devices_found_elsewhere(monkeypatch: pytest.MonkeyPatch,
                                                      tmp_path: Path) -> None:
    monkeypatch.setattr(linux, "DEV_DIR", tmp_path)
    bus = EmulatedBus(number=5)
    bus.attach(TMP117Emulator(), 0x48)
    fake_buses(monkeypatch, {5: bus})
    result = runner.invoke(app, ["probe", "--bus", "5", "--bus", "9", "--no-mavlink", "--json"])
    assert result.exit_code == 3
    doc = json.loads(result.stdout)
    assert doc["found"] == 1 and [b["bus"] for b in doc["i2c"]] == [5, 9]


@pytest.mark.parametrize(
    "args",
    [["--mavlink", "udpin:0.0.0.0:14550", "--no-mavlink"], ["--sim", "--bus", "1"],
     ["--bus", "-1"], ["--wait", "0"], ["--bus", "1", "--no-i2c"], ["--no-i2c", "--no-mavlink"]],
)
def test_usage_errors_exit_2(args: list[str]) -> None:
    result = runner.invoke(app, ["probe", *args])
    assert result.exit_code == 2, result.output
    (line,) = result.stderr.splitlines()  # one line, no box
    assert line.startswith("error: ")


def test_help_documents_the_exit_statuses() -> None:
    result = runner.invoke(app, ["probe", "--help"], env={"COLUMNS": "200"})
    text = " ".join(result.stdout.split())
    assert "0 something was found; 1 nothing was found; 2 usage" in text
    assert "3 a bus or the MAVLink link asked for could not be used" in text


def test_a_device_the_scan_rules_leave_alone_is_listed_with_the_reason_and_force_probes_it(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
) -> None:
    from companion_core.emulation.foreign import MCP4725

    bus = EmulatedBus(number=5, clock=SimClock())
    dac = bus.attach(MCP4725(dac=0x816), 0x62)  # where an SCD4x would be
    fake_buses(monkeypatch, {5: bus})
    result = runner.invoke(app, ["probe", "--bus", "5", "--no-mavlink", "--json"])
    (found,) = json.loads(result.stdout)["i2c"][0]["devices"]
    assert found["status"] == "not_probed"
    assert "MCP4725" in found["claims"][0]["detail"] and dac.output == "code 0x816"
    text = runner.invoke(app, ["probe", "--bus", "5", "--no-mavlink"])
    assert "not probed as a SCD4x" in text.stdout.replace("\n", " ")
    forced = runner.invoke(app, ["probe", "--bus", "5", "--no-mavlink", "--force", "--json"])
    (found,) = json.loads(forced.stdout)["i2c"][0]["devices"]
    assert found["status"] == "not_identified"
    assert dac.output == "500 kOhm to ground"  # the SCD4x identification reached the DAC


def test_a_configured_device_is_probed_without_the_read_only_check(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
) -> None:
    from companion_core.emulation.foreign import TCA9548A

    bus = EmulatedBus(number=5, clock=SimClock())
    bus.attach(TCA9548A(control=0x02), 0x70)
    fake_buses(monkeypatch, {5: bus})
    config = tmp_path / "companion.toml"
    config.write_text('[i2c]\nbuses = [5]\n[[sensors.devices]]\nplugin = "shtc3"\nbus = 5\n')
    result = runner.invoke(app, ["probe", "--config", str(config), "--no-mavlink", "--json"])
    (found,) = json.loads(result.stdout)["i2c"][0]["devices"]
    assert found["claims"][0]["detail"].startswith("configured in sensors.devices")


def test_a_configured_device_matches_its_plugin_in_any_case() -> None:
    # the runner takes `SHTC3` as the installed shtc3, so the probe must treat it as listed
    from companion_core.cli.probe import configured_devices
    from companion_core.config import load_config
    from companion_core.registry import load_registry

    loaded = load_config(environ={}, overrides={"i2c.buses": [5], "sensors.devices": [
        {"plugin": "SHTC3", "bus": 5}]})
    assert configured_devices(loaded.settings, load_registry()) == {5: {0x70: ["shtc3"]}}
