"""The service (`companion log`) on telemetry links in real time: a tlog replay that ends the
run, emulated sensors against another autopilot link, sensor values to the ground station.
Each runs a few seconds."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

from companion_core.config import load_config
from companion_core.registry import load_registry
from companion_core.runner.build import build
from companion_core.sim import SimulatedVehicle
from companion_core.sim.recording import record_tlog

from .conftest import Log

COMPANION = str(Path(sys.executable).with_name("companion"))


def isolated(tmp_path: Path) -> dict[str, str]:
    """An environment without the machine's configuration files."""
    import os

    env = {k: v for k, v in os.environ.items() if not k.startswith("COMPANION_")}
    env["XDG_CONFIG_HOME"] = str(tmp_path / "config")
    return env


def test_the_end_of_a_replayed_tlog_ends_the_run_with_every_file_finished(tmp_path) -> None:
    tlog = record_tlog(tmp_path / "flight.tlog", 5.0, armed_schedule="disarmed:0.5,armed:2.5,"
                       "disarmed")
    logs = tmp_path / "logs"
    start = time.monotonic()
    done = subprocess.run(
        [COMPANION, "log", "--connection", str(tlog), "--log-dir", str(logs), "--bus", "250"],
        capture_output=True, text=True, timeout=60, env=isolated(tmp_path))
    elapsed = time.monotonic() - start
    assert done.returncode == 0, done.stderr
    assert "end of the telemetry log" in done.stderr
    assert elapsed < 30  # not until a --duration or a signal
    [path] = sorted(logs.glob("*.csv"))
    log = Log.read(path)
    assert path.name.startswith("00001_20150601-12000")  # the log's date, not today's
    assert log.rows[0]["utc"].startswith("2015-06-01T12:00:0")
    assert log.sidecar["finished"] is True and log.sidecar["clock"]["utc_source"] == "tlog"
    assert log.sidecar["ended"]["reason"] == "disarmed"
    assert {r["state"] for r in log.rows} == {"armed"}
    assert not path.stat().st_mode & 0o222


def test_emulated_sensors_against_a_real_autopilot_link(tmp_path) -> None:
    with SimulatedVehicle(armed_schedule="armed", heartbeat_hz=5.0) as autopilot:
        logs = tmp_path / "logs"
        runtime = tmp_path / "run"
        done = subprocess.run(
            [COMPANION, "log", "--sim-sensors", "--connection", autopilot.device, "--log-dir",
             str(logs), "--duration", "4"],
            capture_output=True, text=True, timeout=60,
            env={**isolated(tmp_path), "RUNTIME_DIRECTORY": str(runtime)})
        interval_requests = autopilot.interval_requests
    assert done.returncode == 0, done.stderr
    assert "simulated sensors" in done.stderr and "simulated vehicle" not in done.stderr
    [path] = sorted(logs.glob("*.csv"))
    log = Log.read(path)
    assert "tmp117.temperature (degC)" in log.header  # the emulated chips
    assert any(r["tmp117.temperature (degC)"] for r in log.rows)
    assert any(r["VFR_HUD.groundspeed (m/s)"] for r in log.rows)  # the autopilot given
    assert {r["state"] for r in log.rows} == {"armed"}
    assert interval_requests  # the streams were asked of that autopilot
    assert log.sidecar["autopilot"]["system_id"] == 1
    # the live page says what the sidecar says: a run with simulated sensors is simulated
    assert log.sidecar["simulated"] is True
    status = json.loads((runtime / "status.json").read_text())
    assert status["simulated"] is True and status["running"] is False


def test_named_values_reach_the_ground_station_at_the_configured_rate(tmp_path) -> None:
    settings = load_config(overrides={
        "log.directory": str(tmp_path / "logs"), "log.min_free": 0, "log.when": "always",
        "mavlink.named_values": {"enabled": True, "rate_hz": 2.0,
                                 "channels": {"tmp117.temperature": "T_air",
                                              "bme280.pressure": "P_baro"}},
    }, environ={}).settings
    runner, world = build(settings, load_registry(), sim=True, schedule="armed")
    assert world is not None and world.vehicle is not None
    vehicle = world.vehicle
    stop = threading.Event()
    try:
        runner.run(duration=5.0, stop=stop)
    finally:
        world.close()
    # the simulator is the ground station's side of the link: what it received, from us
    ours = [m for m in vehicle.messages("NAMED_VALUE_FLOAT")
            if (m.get_srcSystem(), m.get_srcComponent()) == (1, 191)]
    by_name: dict[str, list[float]] = {}
    for msg in ours:
        by_name.setdefault(msg.name, []).append(msg.value)
    assert set(by_name) == {"T_air", "P_baro"}
    temperatures = by_name["T_air"]
    # 2 Hz for the seconds the emulated TMP117 had a reading (it reads at 1 Hz), never faster
    assert 4 <= len(temperatures) <= 2 * 5 + 1
    assert all(10.0 < t < 40.0 for t in temperatures)
    assert all(80_000.0 < p < 110_000.0 for p in by_name["P_baro"])  # Pa
    sidecar = json.loads(next((tmp_path / "logs").glob("*.json")).read_text())
    assert sidecar["configuration"]["mavlink"]["named_values"]["enabled"] is True
