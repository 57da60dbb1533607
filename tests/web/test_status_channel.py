"""The status channel: what `companion log` publishes, written atomically, read without ever
failing, and never a reason for the service to stop or slow down."""

from __future__ import annotations

import dataclasses
import fcntl
import json
import logging
import os
import threading
from pathlib import Path
from typing import Any

import pytest

from companion_core.runner.core import SensorStatus
from companion_core.status import channel
from companion_core.status.channel import FORMAT, read_status, runtime_directory, write_atomic
from companion_core.status.publisher import StatusPublisher, sensor_document, status_document

from .conftest import status_document as sample_document


def flight(tmp_path: Path, logs_kit: Any) -> tuple[Any, Any, Any, Path]:
    runner, _, shtc3 = logs_kit.flight_runner(tmp_path / "logs")
    path = tmp_path / "run" / "status.json"
    publisher = StatusPublisher(runner, path, simulated=True, threaded=False)
    runner.on_tick.append(publisher.on_tick)
    return runner, publisher, shtc3, path


def test_a_flight_is_published_once_a_second(tmp_path: Path, logs_kit: Any) -> None:
    runner, publisher, shtc3, path = flight(tmp_path, logs_kit)
    runner.advance(3.0)
    assert publisher.published == 3  # at 10 rows/s: every tenth tick
    document = json.loads(path.read_text())
    assert document["format"] == FORMAT and document["schema"] == 1
    assert document["running"] and document["simulated"] and document["state"] == "armed"
    assert document["pid"] == os.getpid() and document["boot_id"] == channel.boot_id()
    log = document["log"]
    # the last document went out at 2 s, with the rows written by then (20 rows a second later)
    assert log["file"] == runner.writer.file.path.name
    assert log["rows"] == runner.writer.file.rows - 9
    assert log["rate_hz"] == 10.0 and log["files_this_run"] == 1
    sensors = {s["group"]: s for s in document["sensors"]}
    assert set(sensors) == {"tmp117", "shtc3"}
    temperature = sensors["tmp117"]["values"][0]
    assert (temperature["name"], temperature["unit"]) == ("tmp117.temperature (degC)", "degC")
    assert temperature["value"] == pytest.approx(21.0, abs=0.05)
    assert sensors["shtc3"]["health"] == "ok" and sensors["shtc3"]["age_s"] < 2
    link = document["link"]
    assert link["state"] == "connected" and link["armed"] is True
    assert link["vehicle"]["vehicle_type"] == "GROUND_ROVER"
    assert {m["group"] for m in link["messages"]} == {"VFR_HUD", "SYS_STATUS"}
    disk = document["disk"]
    assert disk["free_bytes"] > 0 and disk["min_free_bytes"] == 0 and disk["logs"] == 1
    runner.advance(2.0)  # the link is lost from 4 s to 7 s
    document = json.loads(path.read_text())
    assert document["state"] == "link_lost" and document["link"]["state"] == "lost"
    shtc3.unplug()
    runner.advance(4.5)  # its values go stale 3 periods after its last reading
    sensors = {s["group"]: s for s in json.loads(path.read_text())["sensors"]}
    assert sensors["shtc3"]["health"] == "failing" and "NackError" in sensors["shtc3"]["error"]
    assert all(v["value"] is None for v in sensors["shtc3"]["values"])
    assert sensors["tmp117"]["values"][0]["value"] is not None
    # the fault counts, as the sidecar will have them
    assert sensors["shtc3"]["counts"]["outages"] == 1
    assert sensors["tmp117"]["counts"] == {"glitches": 0, "outages": 0, "outage_s": 0.0,
                                           "reinits": 0, "brownouts": 0}
    runner.shutdown()
    publisher.close("duration reached")
    final = json.loads(path.read_text())
    assert final["running"] is False and final["state"] == "stopped"
    assert final["reason"] == "duration reached" and final["log"]["last_file"]


def test_fault_counts_and_later_counters_are_passed_on() -> None:
    counts = {"glitches": 3, "outages": 1, "outage_s": 2.5, "reinits": 1, "brownouts": 0}
    base = SensorStatus("tmp117", "TMP117", "bus 1 address 0x48", "ok", 0.1, [], "", counts)
    assert sensor_document(base)["counts"] == counts
    Extended = dataclasses.make_dataclass(
        "Extended", [("stalls", int, 0), ("notes", list, dataclasses.field(
            default_factory=list))], bases=(SensorStatus,), frozen=True)
    extended = Extended(*dataclasses.astuple(base), stalls=2, notes=["x"])
    assert sensor_document(extended)["counts"] == {**counts, "stalls": 2}


def test_non_finite_values_are_published_as_null(tmp_path: Path, logs_kit: Any) -> None:
    runner, *_ = logs_kit.flight_runner(tmp_path / "logs")
    runner.advance(1.0)
    status = runner.status()
    sensor = dataclasses.replace(status.sensors[0],
                                 values=[(status.sensors[0].values[0][0], float("nan"))])
    document = status_document(dataclasses.replace(status, sensors=[sensor]), runner,
                               simulated=False, disk={})
    assert document["sensors"][0]["values"][0]["value"] is None
    json.dumps(document, allow_nan=False)
    runner.shutdown()


def test_a_second_instance_does_not_overwrite_the_first(tmp_path: Path, logs_kit: Any,
                                                         caplog: pytest.LogCaptureFixture
                                                         ) -> None:
    runner, publisher, _, path = flight(tmp_path, logs_kit)
    runner.advance(1.0)
    other, _, _ = logs_kit.flight_runner(tmp_path / "other-logs")
    second = StatusPublisher(other, path, threaded=False)
    other.on_tick.append(second.on_tick)
    with caplog.at_level(logging.WARNING, "companion.status"):
        other.advance(3.0)
    assert second.published == 0
    assert json.loads(path.read_text())["log"]["directory"] == str(tmp_path / "logs")
    warnings = [r.getMessage() for r in caplog.records if r.name == "companion.status"]
    assert len(warnings) == 1 and f"pid {os.getpid()}" in warnings[0]
    publisher.close()  # the first goes away: the second takes over
    other.advance(1.0)
    assert second.published == 1
    assert json.loads(path.read_text())["log"]["directory"] == str(tmp_path / "other-logs")
    runner.shutdown()
    other.shutdown()
    second.close()


def test_an_unwritable_directory_is_reported_once_and_logging_goes_on(
    tmp_path: Path, logs_kit: Any, caplog: pytest.LogCaptureFixture
) -> None:
    runner, _, _ = logs_kit.flight_runner(tmp_path / "logs")
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    publisher = StatusPublisher(runner, blocker / "status.json", threaded=False)
    runner.on_tick.append(publisher.on_tick)
    with caplog.at_level(logging.WARNING, "companion.status"):
        runner.advance(5.0)
    assert publisher.published == 0
    problems = [r.getMessage() for r in caplog.records if r.name == "companion.status"]
    assert len(problems) == 1 and "cannot be written" in problems[0]
    assert runner.writer.file is not None and runner.writer.file.rows >= 49
    runner.shutdown()


def test_a_failing_status_never_stops_the_rows(tmp_path: Path, logs_kit: Any,
                                              monkeypatch: pytest.MonkeyPatch,
                                              caplog: pytest.LogCaptureFixture) -> None:
    runner, publisher, _, _ = flight(tmp_path, logs_kit)

    def broken() -> Any:
        raise RuntimeError("boom")

    monkeypatch.setattr(runner, "status", broken)
    with caplog.at_level(logging.ERROR, "companion.status"):
        runner.advance(3.0)
    assert publisher.published == 0 and len(caplog.records) == 1
    assert runner.writer.file.rows >= 29
    runner.shutdown()


def test_the_threaded_publisher_writes_off_the_row_loop(tmp_path: Path, logs_kit: Any) -> None:
    runner, _, _ = logs_kit.flight_runner(tmp_path / "logs")
    path = tmp_path / "run" / "status.json"
    publisher = StatusPublisher(runner, path, threaded=True)
    gate = threading.Event()
    original = publisher.publish

    def slow(**kwargs: Any) -> bool:
        gate.wait(5.0)  # a stalled write: the row loop must not wait for it
        return original(**kwargs)

    publisher.publish = slow  # type: ignore[method-assign]
    runner.on_tick.append(publisher.on_tick)
    runner.advance(2.0)
    assert runner.writer.file.rows >= 19 and not path.exists()
    gate.set()
    publisher._stop.set()
    publisher._thread.join(5.0)
    assert path.exists()
    runner.shutdown()


def test_writes_are_atomic_and_refuse_symlinks(tmp_path: Path) -> None:
    path = tmp_path / "status.json"
    write_atomic(path, b'{"a": 1}')
    assert path.read_bytes() == b'{"a": 1}' and oct(path.stat().st_mode & 0o777) == "0o644"
    assert [p.name for p in tmp_path.iterdir()] == ["status.json"]
    target = tmp_path / "elsewhere"
    (tmp_path / f".status.json.{os.getpid()}.tmp").symlink_to(target)
    with pytest.raises(OSError):
        write_atomic(path, b"{}")
    assert not target.exists()
    linked = tmp_path / "linked"
    linked.symlink_to(tmp_path)
    with pytest.raises(PermissionError):
        channel.prepare_directory(linked)


def test_reading_never_fails(tmp_path: Path) -> None:
    path = tmp_path / "status.json"
    assert "not running" in read_status(path).problem
    for content, problem in ((b"{", "not valid JSON"), (b"[1]", "not a companion-status"),
                             (b'{"format": "x"}', "not a companion-status"),
                             (b"\xff\xfe", "not valid JSON")):
        path.write_bytes(content)
        read = read_status(path)
        assert read.document is None and problem in read.problem and read.stale
    path.unlink()
    os.mkfifo(path)  # would block a plain open()
    assert "not a regular file" in read_status(path).problem
    path.unlink()
    path.write_bytes(b" " * (channel.MAX_BYTES + 1))
    assert "too large" in read_status(path).problem


def test_age_is_on_the_shared_monotonic_clock(tmp_path: Path) -> None:
    path = tmp_path / "status.json"
    document = sample_document(utc="1970-01-01T00:00:00.000Z")  # a wall clock far off
    path.write_text(json.dumps(document))
    read = read_status(path, now=document["monotonic"] + 1.5)
    assert read.age_s == pytest.approx(1.5) and not read.stale and read.running
    later = read.aged(document["monotonic"] + 60)
    assert later.stale and not later.running
    path.write_text(json.dumps(sample_document(boot_id="another-boot")))
    read = read_status(path)
    assert read.stale and read.age_s is None and read.problem == "from an earlier boot"


def test_where_the_file_lives() -> None:
    assert runtime_directory({"RUNTIME_DIRECTORY": "/run/companion:/run/x"}) == Path(
        "/run/companion")
    if os.geteuid() != 0:
        assert runtime_directory({"XDG_RUNTIME_DIR": "/run/user/1000"}) == Path(
            "/run/user/1000/companion")
    else:
        assert runtime_directory({"XDG_RUNTIME_DIR": "/run/user/0"}) == Path("/run/companion")
    assert channel.status_file_candidates({"RUNTIME_DIRECTORY": "/tmp/r"}) == [
        Path("/run/companion/status.json"), Path("/tmp/r/status.json")]


def test_the_lock_is_released_when_the_process_dies(tmp_path: Path) -> None:
    lock = tmp_path / channel.LOCK_NAME
    code = ("import fcntl, os, sys; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT); "
            "fcntl.flock(fd, fcntl.LOCK_EX); os.kill(os.getpid(), 9)")
    import subprocess
    import sys

    subprocess.run([sys.executable, "-c", code, str(lock)], check=False)
    fd = os.open(lock, os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # a crashed holder leaves nothing held
    os.close(fd)
