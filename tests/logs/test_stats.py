"""`show`'s statistics and gaps, checked against the flight's script and an independent read
of the same file."""

from __future__ import annotations

import math
import statistics
from array import array
from pathlib import Path
from typing import Any

import pytest

from companion_core.logs import describe, find_log, summarize
from companion_core.logs.gaps import Runs, SensorFault, fault_kind, spans, subtract


@pytest.fixture(scope="module")
def flight(flight_dir: Path) -> Any:
    return summarize(describe(find_log("1", flight_dir)))


def times_of(kit: Any, path: Path) -> list[float]:
    return [float(c) for c in kit.column_cells(path, "time (s)")]


def test_statistics_equal_an_independent_computation(kit: Any, flight: Any) -> None:
    path = flight.info.path
    header, rows = kit.read_rows(path)
    assert flight.rows == len(rows) == 200
    for column in flight.columns:
        cells = [row[header.index(column.column.name)] for row in rows]
        present = [c for c in cells if c]
        assert column.count == len(present), column.column.name
        assert column.missing == len(cells) - len(present)
        assert column.missing_share == pytest.approx(column.missing / len(cells))
        if column.column.type in ("float", "int"):
            convert = float if column.column.type == "float" else int
            values = [convert(c) for c in present]
            assert column.minimum == min(values) and column.maximum == max(values)
            assert column.mean == pytest.approx(statistics.fmean(values), rel=1e-12)
            assert type(column.minimum) is convert
        elif column.column.name == "state":
            assert column.distinct == len(set(present))


def test_physical_values_are_those_the_emulators_were_given(flight: Any) -> None:
    by_name = {c.column.name: c for c in flight.columns}
    temperature = by_name["tmp117.temperature (degC)"]
    assert temperature.minimum == temperature.maximum == temperature.mean == 21.0
    humidity = by_name["shtc3.humidity (%RH)"]
    assert humidity.minimum == pytest.approx(40.0, abs=0.01)
    voltage = by_name["SYS_STATUS.voltage_battery (mV)"]
    assert (voltage.minimum, voltage.maximum) == (12000, 12000)
    states = dict(flight.states)
    assert states == {"armed": 170, "link_lost": 30}  # 20 s at 10 Hz, 3 s of it lost


def test_the_link_loss_is_where_the_script_put_it(kit: Any, flight: Any) -> None:
    (lost,) = flight.link_lost
    start, end = kit.LINK_LOST
    assert (lost.start_s, lost.end_s) == (start, end)
    assert lost.rows == round((end - start) * kit.RATE)
    assert not lost.at_start and not lost.to_end
    # the MAVLink cells empty during the loss are the loss, not stale messages
    assert not [s for s in flight.stale if s.span.start_s < end and s.span.end_s > start]


def test_an_unplugged_sensor_is_a_sensor_fault(kit: Any, flight: Any) -> None:
    path = flight.info.path
    times = times_of(kit, path)
    faults = [f for f in flight.sensor_faults if f.group == "shtc3" and f.kind == "dropout"]
    (fault,) = faults
    unplugged, replugged = kit.UNPLUGGED
    # empty once stale after the unplug, back after the replug (and its retry)
    assert unplugged < fault.span.start_s < replugged
    assert replugged <= fault.span.end_s < replugged + 2.0
    # exactly the rows where every cell of the sensor is empty
    oracle = kit.runs_of_empty(kit.column_cells(path, "shtc3.humidity (%RH)"), times)
    assert (fault.span.start_s, fault.span.end_s, fault.span.rows) in oracle
    assert fault.health_at_end == "ok"
    # the other sensor kept logging: only its first conversion is missing, a start-up
    assert not [f for f in flight.sensor_faults if f.group == "tmp117"]
    tmp117 = [f for f in flight.start_up if f.group == "tmp117"]
    assert [f.kind for f in tmp117] == ["start_up"]
    assert tmp117[0].span.at_start and tmp117[0].span.end_s <= 1.0


def test_stale_spans_of_a_message_and_of_one_field(kit: Any, flight: Any) -> None:
    by_owner = {(s.group, s.column): s.span for s in flight.stale}
    silent = by_owner[("SYS_STATUS", None)]
    # telemetry_stale_after is 3 s: empty from 3 s after it fell silent, to the end
    assert silent.start_s == pytest.approx(kit.SYS_STATUS_SILENT_FROM + 3.0, abs=0.15)
    assert silent.to_end
    alt = by_owner[("VFR_HUD", "VFR_HUD.alt (m)")]
    assert (alt.start_s, alt.end_s) == kit.ALT_MISSING
    assert set(by_owner) == {("SYS_STATUS", None), ("VFR_HUD", "VFR_HUD.alt (m)")}


def test_missing_rows_are_found_between_rows_too_far_apart(kit: Any, logs: Path) -> None:
    logfile = find_log("1", logs)
    kit.make_writable(logfile.path)
    lines = logfile.path.read_text().splitlines(keepends=True)
    del lines[51:56]  # rows 50..54: 5.0 s to 5.4 s
    logfile.path.write_text("".join(lines))
    summary = summarize(describe(logfile))
    (gap,) = summary.missing_rows
    assert (gap.after_s, gap.before_s, gap.missing_rows) == (4.9, 5.5, 5)


def test_invalid_cells_are_counted_and_named(kit: Any, logs: Path) -> None:
    logfile = find_log("2", logs)
    kit.make_writable(logfile.path)
    header, rows = kit.read_rows(logfile.path)
    index = header.index("tmp117.temperature (degC)")
    rows[7][index] = "21,5"  # a decimal comma typed by hand
    logfile.path.write_text("\n".join(";".join(r) for r in [header, *rows]) + "\n")
    summary = summarize(describe(logfile))
    column = next(c for c in summary.columns if c.column.name == header[index])
    assert column.invalid == 1 and column.first_invalid == (7, "21,5")
    assert column.count == len(rows) - 1 - column.missing
    assert any("row 8: '21,5'" in m for m in summary.messages())


def test_show_json_schema(flight: Any) -> None:
    doc = flight.to_json()
    assert doc["schema"] == 1
    assert set(doc) == {"schema", "log", "rows", "duration_s", "period_s", "states",
                        "columns", "gaps", "problems"}
    assert doc["log"]["file"] == flight.info.name
    for column in doc["columns"]:
        assert set(column) >= {"name", "group", "field", "unit", "type", "kind", "count",
                               "missing", "missing_share", "invalid", "min", "max", "mean",
                               "gaps", "longest_gap_s"}
        assert 0.0 <= column["missing_share"] <= 1.0
        if column["mean"] is not None:
            assert math.isfinite(column["mean"])
    gaps = doc["gaps"]
    assert set(gaps) == {"start_up", "link_lost", "sensor_faults", "stale", "missing_rows",
                         "omitted"}
    span_keys = {"start_s", "end_s", "duration_s", "rows", "first_row", "last_row",
                 "at_start", "to_end"}
    (lost,) = gaps["link_lost"]
    assert set(lost) == span_keys
    assert lost["first_row"] == 41  # rows count from 1: 4.0 s is the 41st row at 10 Hz
    assert all(set(f) == span_keys | {"group", "kind", "health_at_end"}
               for f in gaps["sensor_faults"] + gaps["start_up"])
    assert {f["kind"] for f in gaps["start_up"]} == {"start_up"}
    assert all(set(s) == span_keys | {"group", "column"} for s in gaps["stale"])
    assert set(doc["problems"]) >= {"malformed_rows", "torn_last_line", "invalid_cells"}


def test_runs_and_subtract() -> None:
    runs = Runs()
    runs.add_many(0, [1, 2, 3, 7])
    runs.add_range(8, 10)
    runs.add(12)
    assert runs.finish() == [(1, 3), (7, 10), (12, 12)]
    assert subtract([(0, 10), (20, 25)], [(2, 3), (5, 5), (9, 21)]) == [
        (0, 1), (4, 4), (6, 8), (22, 25)]
    assert subtract([(0, 4)], []) == [(0, 4)]
    assert subtract([(3, 4)], [(0, 10)]) == []


@pytest.mark.parametrize(("seconds", "kind"), [(4.2, "start_up"), (15.0, "start_up"),
                                               (15.2, "no_data_yet")])
def test_a_first_value_within_the_staleness_limit_is_a_start_up_not_a_fault(
    seconds: float, kind: str,
) -> None:
    """An SCD4x (stale after 15 s) takes 5 s for its first measurement: that is no fault."""
    times = array("d", [k * 0.2 for k in range(200)])
    rows = round(seconds / 0.2)
    (span,) = spans([(0, rows - 1)], times)
    assert span.duration_s == pytest.approx(seconds)
    assert fault_kind(span, 15.0) == kind
    assert fault_kind(span, None) == "no_data_yet"  # without a sidecar: unknown, reported
    text = SensorFault("scd4x", fault_kind(span, 15.0), span).text()
    assert ("first value after" in text) == (kind == "start_up")


def test_spans_are_built_when_looked_at_and_equal_the_eager_ones() -> None:
    """A log with scattered empty cells has hundreds of thousands of runs: the Python pass
    keeps them as row ranges and makes a Span (or StaleSpan) only when one is looked at."""
    from companion_core.logs.gaps import RangeSpans, StaleSpan, StaleSpans, span_of, spans

    times = [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.4]
    ranges = [(0, 0), (2, 3), (6, 6)]
    lazy = spans(ranges, times)
    eager = [span_of(first, last, times) for first, last in ranges]
    assert isinstance(lazy, RangeSpans) and lazy.ranges is ranges
    assert lazy == eager and list(lazy) == eager and lazy[1] == eager[1] and lazy[-1] == eager[2]
    assert lazy[0:2] == eager[0:2] and len(lazy) == 3 and bool(spans([], times)) is False
    assert lazy.longest_s() == max(s.duration_s for s in eager) == 0.4
    assert spans([], times).longest_s() is None
    stale = StaleSpans([(2, "VFR_HUD", "VFR_HUD.alt (m)", 3), (0, "VFR_HUD", "", 0)], times)
    assert list(stale) == [StaleSpan("VFR_HUD", None, eager[0]),
                           StaleSpan("VFR_HUD", "VFR_HUD.alt (m)", eager[1])]  # sorted
