"""Describing logs: from the sidecar, from the CSV when the sidecar is missing or unreadable,
repaired and unfinished logs, and naming a log by index or path."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from companion_core.config import load_config
from companion_core.logs import LogError, LogUsageError, describe, find_log, list_directory
from companion_core.logs.model import parse_header_name
from companion_core.sinks.csv import CsvSink
from companion_core.sinks.files import LogFile


def only(directory: Path, index: int = 1) -> LogFile:
    return next(f for f in list_directory(directory) if f[0].index == index)[0]


def test_two_finished_logs_are_described_from_their_sidecars(kit: Any, flight_dir: Path) -> None:
    found = list_directory(flight_dir)
    assert [f.index for f, _ in found] == [1, 2]
    for logfile, info in found:
        assert not isinstance(info, LogError)
        header, rows = kit.read_rows(logfile.path)
        sidecar = json.loads(logfile.sidecar.read_text())
        assert info.source == "sidecar" and info.sidecar_problem is None
        assert info.status == "finished" and info.finished and info.repaired is None
        assert info.rows == len(rows)
        assert info.duration_s == pytest.approx(float(rows[-1][0]) - float(rows[0][0]), abs=1e-3)
        assert info.started_utc == rows[0][1] and info.ended_utc == rows[-1][1]
        assert [c.name for c in info.columns] == header
        assert info.size == logfile.path.stat().st_size
        assert info.sidecar_size == logfile.sidecar.stat().st_size
        assert info.rate_hz == 10.0
        assert info.vehicle_text == "ARDUPILOTMEGA GROUND_ROVER, firmware 4.5.7, system 1"
        assert {k: info.vehicle[k] for k in kit.VEHICLE} == kit.VEHICLE
        assert [s.group for s in info.sensors] == ["shtc3", "tmp117"]
        assert {s.chip for s in info.sensors} == {"SHTC3", "TMP117"}
        synced = sidecar["clock"]["system_clock_synchronized"]
        assert info.clock_synchronized == synced
        assert info.clock_source.startswith("system clock, ")
        assert info.start_reason == "armed"
    assert found[0][1].end_reason == "disarmed"  # type: ignore[union-attr]
    assert found[1][1].end_reason == "stopped"  # type: ignore[union-attr]


def test_columns_carry_units_types_and_kinds(flight_dir: Path) -> None:
    info = describe(only(flight_dir))
    by_name = {c.name: c for c in info.columns}
    assert (by_name["time (s)"].unit, by_name["time (s)"].type) == ("s", "float")
    assert by_name["state"].kind == "fixed" and by_name["state"].group is None
    humidity = by_name["shtc3.humidity (%RH)"]
    assert (humidity.group, humidity.field, humidity.unit, humidity.type, humidity.kind) == (
        "shtc3", "humidity", "%RH", "float", "sensor")
    voltage = by_name["SYS_STATUS.voltage_battery (mV)"]
    assert (voltage.type, voltage.kind, voltage.unit) == ("int", "telemetry", "mV")


def test_a_missing_sidecar_falls_back_to_the_csv(logs: Path) -> None:
    with_sidecar = describe(only(logs))
    only(logs).sidecar.unlink()
    info = describe(only(logs))
    assert info.source == "csv" and info.sidecar_problem == "missing" and info.sidecar is None
    assert any("sidecar missing" in note for note in info.notes)
    # a closed file is read-only: that still says finished
    assert info.status == "finished"
    assert (info.rows, info.duration_s) == (with_sidecar.rows, with_sidecar.duration_s)
    assert (info.started_utc, info.ended_utc) == (with_sidecar.started_utc,
                                                  with_sidecar.ended_utc)
    # the header alone gives the units, and upper-case groups are MAVLink messages
    assert [(c.name, c.unit, c.kind) for c in info.columns] == [
        (c.name, c.unit, c.kind) for c in with_sidecar.columns]
    assert [s.group for s in info.sensors] == ["shtc3", "tmp117"]
    assert info.vehicle is None and "no sidecar" in info.vehicle_text
    assert info.clock_source == "unknown (no sidecar)" and info.rate_hz is None


def test_a_quoted_cell_with_a_carriage_return_is_read_as_one_cell(logs: Path) -> None:
    """Without a sidecar the first and last rows are read from the CSV: a quoted text cell
    holding a carriage return (a STATUSTEXT, say) is one cell, not a parse error."""
    logfile = only(logs)
    logfile.sidecar.unlink()
    data = logfile.path.read_bytes()
    _header, first, *_, last = data.decode().split("\n")[:-1]
    cells = last.split(";")
    cells[1] = cells[1].replace(cells[1][:4], "2031")  # a later utc, so this is the last row
    cells[-1] = '"line one\rline two"'
    logfile.path.chmod(0o644)
    logfile.path.write_bytes(data + (";".join(cells) + "\n").encode())
    first_cells = first.split(";")
    first_cells[-1] = '"a\rb"'
    logfile.path.write_bytes(logfile.path.read_bytes().replace(
        (first + "\n").encode(), (";".join(first_cells) + "\n").encode(), 1))
    logfile.path.chmod(0o444)
    info = describe(only(logs))
    assert info.ended_utc == cells[1] and info.started_utc == first_cells[1]


def test_a_writable_csv_without_sidecar_is_unfinished(kit: Any, logs: Path) -> None:
    logfile = only(logs)
    logfile.sidecar.unlink()
    kit.make_writable(logfile.path)
    assert describe(logfile).status == "unfinished"


def test_an_unreadable_sidecar_is_reported_and_the_csv_used(kit: Any, logs: Path) -> None:
    logfile = only(logs, 2)
    kit.make_writable(logfile.sidecar)
    logfile.sidecar.write_text('{"format": "companion-csv", "rows": ')
    info = describe(logfile)
    assert info.source == "csv"
    assert info.sidecar_problem is not None
    assert info.sidecar_problem.startswith("unreadable: not valid JSON")
    assert info.rows == len(kit.read_rows(logfile.path)[1])


def crash(kit: Any, logfile: LogFile, torn: bytes) -> dict[str, object]:
    """Leave ``logfile`` as a power cut does: writable, the sidecar as written at the start of
    the file (not finished), and half a row at the end. Returns the original sidecar."""
    original = json.loads(logfile.sidecar.read_text())
    kit.make_writable(logfile.path)
    kit.make_writable(logfile.sidecar)
    unfinished = {**original, "finished": False, "rows": None, "ended": None}
    logfile.sidecar.write_text(json.dumps(unfinished))
    with logfile.path.open("ab") as handle:
        handle.write(torn)
    return original


def test_an_unfinished_log_is_counted_from_its_csv_without_the_torn_line(
    kit: Any, logs: Path
) -> None:
    logfile = only(logs)
    _, rows = kit.read_rows(logfile.path)
    crash(kit, logfile, b"20.000;2026-12-13T10:30:20.001Z;arm")
    info = describe(logfile)
    assert info.status == "unfinished" and not info.finished
    assert info.rows == len(rows)
    assert info.ended_utc == rows[-1][1]
    assert info.duration_s == pytest.approx(float(rows[-1][0]))
    assert any("not finished" in note for note in info.notes)


def test_a_repaired_log_says_so_with_what_was_cut(kit: Any, logs: Path) -> None:
    logfile = only(logs)
    _, rows = kit.read_rows(logfile.path)
    torn = b"20.000;2026-12-13T10:30:20.001Z;armed;24.9"
    crash(kit, logfile, torn)
    settings = load_config(overrides={"log.directory": str(logs), "log.min_free": 0},
                           environ={}).settings
    messages = CsvSink(settings.log).recover()
    assert len(messages) == 1 and "repaired" in messages[0]
    info = describe(logfile)
    assert info.status == "repaired" and info.finished
    assert info.repaired is not None and info.repaired["truncated_bytes"] == len(torn)
    assert info.rows == len(rows)
    assert info.end_reason == "recovered after an unclean shutdown"
    assert info.ended_utc == rows[-1][1]
    # the repaired sidecar has no monotonic end: the duration comes from the CSV's last row
    assert info.duration_s == pytest.approx(float(rows[-1][0]))


def test_a_sidecar_rebuilt_from_the_header_has_no_types_yet(kit: Any, logs: Path) -> None:
    logfile = only(logs, 2)
    header, _ = kit.read_rows(logfile.path)
    kit.make_writable(logfile.sidecar)
    logfile.sidecar.write_text(json.dumps({
        "format": "companion-csv", "delimiter": ";", "columns": [{"name": n} for n in header],
        "note": "sidecar rebuilt from the header: the original was missing"}))
    info = describe(logfile)
    assert info.source == "sidecar"
    assert any("rebuilt" in note for note in info.notes)
    assert info.column("tmp117.temperature (degC)").type == ""
    assert info.column("tmp117.temperature (degC)").unit == "degC"
    assert info.rows == len(kit.read_rows(logfile.path)[1])


def test_find_log_by_index_name_or_path(flight_dir: Path, tmp_path: Path) -> None:
    first = only(flight_dir)
    for ref in ("1", "00001", first.path.name, str(first.path), str(first.sidecar)):
        assert find_log(ref, flight_dir).path == first.path, ref
    with pytest.raises(LogUsageError, match=r"no log with index 9 in .* \(indexes 1 to 2\)"):
        find_log("9", flight_dir)
    with pytest.raises(LogUsageError, match="neither a log index nor an existing file"):
        find_log("nothing.csv", flight_dir)
    with pytest.raises(LogUsageError, match="does not exist"):
        find_log("3", tmp_path / "nowhere")
    other = tmp_path / "notes.csv"
    other.write_text("a;b\n1;2\n")
    with pytest.raises(LogError, match="not a Companion log"):
        describe(find_log(str(other), flight_dir))


def test_list_directory_reports_a_file_that_is_not_a_log(logs: Path) -> None:
    (logs / "00009_20261213-120000.csv").write_text("garbage\n")
    found = list_directory(logs)
    assert [f.index for f, _ in found] == [1, 2, 9]
    assert isinstance(found[-1][1], LogError) and "not a Companion log" in str(found[-1][1])
    with pytest.raises(LogError, match="does not exist"):
        list_directory(logs / "missing")


@pytest.mark.parametrize(("name", "parsed"), [
    ("tmp117.temperature (degC)", ("tmp117", "temperature", "degC")),
    ("tmp117@1:0x49.temperature (degC)", ("tmp117@1:0x49", "temperature", "degC")),
    ("HEARTBEAT.type", ("HEARTBEAT", "type", "")),
    ("BATTERY_STATUS.voltages[0] (mV)", ("BATTERY_STATUS", "voltages[0]", "mV")),
    ("time (s)", (None, "time", "s")),
    ("state", (None, "state", "")),
])
def test_header_names(name: str, parsed: tuple[str | None, str, str]) -> None:
    assert parse_header_name(name) == parsed
