"""`logs show` through pyarrow gives the Python pass's summary, to the last bit and character,
for every log it reads; every other log falls back to the Python pass.

Logs are generated (numbers, bools, text needing quotes, empty cells, runs of them, whole
sensors and messages empty, link losses, clock steps and missing rows) and summarized both
ways; damaged logs are checked to fall back.
"""

from __future__ import annotations

import csv
import json
import math
import random
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from companion_core.cli.logs import _show_text
from companion_core.logs import arrow_csv, arrow_stats, stats
from companion_core.logs.arrow_csv import NotClean
from companion_core.logs.catalog import describe
from companion_core.logs.gaps import StaleSpans
from companion_core.logs.reader import CHUNK_ROWS, infer_types
from companion_core.logs.stats import MAX_DISTINCT, summarize
from companion_core.sinks.csv import quote
from companion_core.sinks.files import LogFile

PROPERTY = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])
EPOCH = datetime(2026, 12, 13, 10, 30, 0, tzinfo=UTC)
TEXT = "ab ;\"\n\r,é✓x"
STATES = ["armed", "disarmed", "link_lost", "connecting", ""]


# --- writing logs -------------------------------------------------------------------------------


def _float_cell(rng: random.Random, style: str) -> str:
    if style == "zeros":
        return rng.choice(["0.0", "-0.0", "0", "-0", "0.000"])
    if style == "wide":
        value = rng.choice([-1.0, 1.0]) * rng.random() * 10.0 ** rng.randint(-320, 300)
    elif style == "cancel":
        value = rng.choice([1e16, -1e16, 1.0, 0.5, -3.0, 1e-9])
    else:
        value = rng.uniform(-50.0, 1500.0)
    return rng.choice([repr(value), f"{value:.3f}", f"{value:.6g}", f"{value:e}"])


def _int_cell(rng: random.Random, style: str) -> str:
    if style == "huge":  # sums that do not fit in 64 bits
        return str(rng.choice([1, -1]) * rng.randint(2**61, 2**63 - 1))
    return str(rng.randint(-70000, 70000))


def _text_cell(rng: random.Random, style: str) -> str:
    if style == "few":
        return rng.choice(["ok", "warn", "FAIL", "a;b", 'say "hi"'])
    return "".join(rng.choice(TEXT) for _ in range(rng.randint(1, 8)))


def _text_cell_without_cr(rng: random.Random, style: str) -> str:
    # without a sidecar, `describe` reads the last row on its own, with csv.reader on one
    # line: a carriage return in a quoted cell there is beyond it
    return _text_cell(rng, style).replace("\r", "")


CELLS = {"float": _float_cell, "int": _int_cell, "text": _text_cell,
         "bool": lambda rng, style: rng.choice(["true", "false"])}


def _empty_runs(rng: random.Random, rows: int, mode: str) -> set[int]:
    """Rows whose cell is empty: scattered, in runs, at the start or the end, all, none."""
    if not rows or mode == "none":
        return set()
    if mode == "all":
        return set(range(rows))
    if mode == "scattered":
        return {r for r in range(rows) if rng.random() < 0.05}
    empty: set[int] = set()
    for _ in range(rng.randint(1, 4)):
        start = rng.choice([0, rows - 1, rng.randrange(rows)])
        empty.update(range(start, min(rows, start + rng.randint(1, max(rows // 3, 1)))))
    return empty


@st.composite
def log_specs(draw: Any) -> dict[str, Any]:
    groups = draw(st.lists(st.tuples(
        st.sampled_from(["sensor", "telemetry"]),
        st.lists(st.tuples(st.sampled_from(["float", "int", "bool", "text"]),
                           st.sampled_from(["plain", "zeros", "wide", "cancel", "huge",
                                            "few"]),
                           st.sampled_from(["none", "scattered", "runs", "all"])),
                 min_size=1, max_size=3),
        st.sampled_from(["none", "runs", "all"])), min_size=1, max_size=4))
    return {
        "rows": draw(st.one_of(st.integers(0, 40), st.integers(900, 2600))),
        "seed": draw(st.integers(0, 2**32)),
        "groups": groups,
        "sidecar": draw(st.booleans()),
        "rate": draw(st.sampled_from([None, 4.0, 5.0, 10.0])),
        "clock": draw(st.sampled_from(["steady", "gaps", "step_back", "equal"])),
        "states": draw(st.sampled_from(["armed", "mixed", "link_lost_runs", "none"])),
        "unit_chunks": draw(st.sampled_from([1, 2, arrow_stats.UNIT_CHUNKS])),
        "block_bytes": draw(st.sampled_from([4096, arrow_csv.BLOCK_BYTES])),
    }


def write_log(directory: Path, spec: dict[str, Any]) -> Path:
    """The log of ``spec`` as the logger writes it (its quoting, a sidecar with the types and
    the sensors when ``spec['sidecar']``)."""
    rng = random.Random(spec["seed"])
    rows = spec["rows"]
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "00001_20261213-103000.csv"
    names = ["time (s)", "utc"] + (["state"] if spec["states"] != "none" else [])
    columns: list[dict[str, Any]] = [{"name": n} for n in names]
    cells: list[list[str]] = []
    sensors = []
    period = 1.0 / (spec["rate"] or 10.0)
    times, t = [], 1000.0 * rng.random()
    for _ in range(rows):
        times.append(round(t, 3))
        step = period
        if spec["clock"] == "gaps" and rng.random() < 0.01:
            step *= rng.choice([1.5, 2, 3, 40])  # 1.5 periods: not yet a gap
        elif spec["clock"] == "step_back" and rng.random() < 0.01:
            step = -rng.random() * 0.05
        elif spec["clock"] == "equal" and rng.random() < 0.05:
            step = 0.0
        t += step
    cells.append([f"{x:.3f}" for x in times])
    cells.append([(EPOCH + timedelta(seconds=x)).isoformat(timespec="milliseconds")
                  .replace("+00:00", "Z") for x in times])
    lost: set[int] = set()
    if spec["states"] != "none":
        if spec["states"] == "armed":
            state = ["armed"] * rows
        elif spec["states"] == "mixed":
            state = [rng.choice(STATES) for _ in range(rows)]
        else:
            state = ["armed"] * rows
            for r in _empty_runs(rng, rows, "runs"):
                state[r] = "link_lost"
        lost = {r for r, s in enumerate(state) if s == "link_lost"}
        cells.append(state)
    for g, (kind, members, whole) in enumerate(spec["groups"]):
        group = f"sens{g}" if kind == "sensor" else f"MSG_{g}"
        if kind == "sensor":
            sensors.append({"group": group, "health": rng.choice(["ok", "failed", None]),
                            "stale_after_s": rng.choice([None, 0.5, 5.0])})
        group_empty = _empty_runs(rng, rows, whole)
        for f, (ctype, style, mode) in enumerate(members):
            name = f"{group}.f{f} (u)"
            own = group_empty | _empty_runs(rng, rows, mode)
            if kind == "telemetry":
                own |= {r for r in lost if rng.random() < 0.9}
            write = (_text_cell_without_cr if ctype == "text" and not spec["sidecar"]
                     else CELLS[ctype])
            cells.append(["" if r in own else write(rng, style) for r in range(rows)])
            names.append(name)
            columns.append({"name": name, "group": group, "field": f"f{f}", "unit": "u",
                            "type": "str" if ctype == "text" else ctype})
    lines = [names, *zip(*cells, strict=True)]
    path.write_text("".join(";".join(quote(c, ";") for c in line) + "\n" for line in lines),
                    encoding="utf-8", newline="")
    if spec["sidecar"]:
        path.with_suffix(".json").write_text(json.dumps({
            "format": "companion-csv", "finished": True, "delimiter": ";", "rows": rows,
            "rate_hz": spec["rate"], "columns": columns, "sensors": sensors,
            "started": {"utc": "2026-12-13T10:30:00.000Z", "monotonic": 0.0},
            "ended": {"utc": "2026-12-13T10:40:00.000Z", "monotonic": 600.0}}))
    return path


def info_of(path: Path) -> Any:
    return describe(LogFile(1, path), writer=None)


def assert_same(arrow: Any, python: Any) -> None:
    """Equal as values, as JSON (every float's repr, -0.0 included) and as text."""
    assert [repr(c.total) for c in arrow.columns] == [repr(c.total) for c in python.columns]
    document = json.dumps(arrow.to_json(), indent=1, ensure_ascii=False)
    assert document == json.dumps(python.to_json(), indent=1, ensure_ascii=False)
    assert _show_text(arrow) == _show_text(python)
    if "NaN" not in document:  # a row without its time: NaN is not NaN
        assert arrow == python


def both_ways(path: Path) -> tuple[Any, Any]:
    info = info_of(path)
    python = summarize(info, arrow=False)
    arrow = arrow_stats.summarize_clean(infer_types(info))
    return arrow, python


# --- equivalence --------------------------------------------------------------------------------


@PROPERTY
@given(spec=log_specs())
def test_the_arrow_summary_is_the_python_summary(spec: dict[str, Any], tmp_path_factory: Any
                                                 ) -> None:
    path = write_log(tmp_path_factory.mktemp("gen"), spec)
    with pytest.MonkeyPatch.context() as patch:
        # tables of one or two chunks and batches of a few rows: every edge is crossed
        patch.setattr(arrow_stats, "UNIT_CHUNKS", spec["unit_chunks"])
        patch.setattr(arrow_csv, "BLOCK_BYTES", spec["block_bytes"])
        arrow, python = both_ways(path)
    assert isinstance(arrow.stale, arrow_stats.StaleArray)
    assert python.problems.messages() == []
    assert_same(arrow, python)


@settings(max_examples=150, deadline=None)
@given(text=st.text(alphabet="0123456789+-.eE_ xX,infatyuro\u0663\t", min_size=1, max_size=8),
       kind=st.sampled_from(["float", "int", "bool"]))
@example(text="0x1F", kind="int")  # 31 for pyarrow
@example(text=" 0XA", kind="int")
@example(text="nan", kind="float")
@example(text="1_000", kind="float")  # 1000.0 for Python, not a number for pyarrow
def test_a_cell_pyarrow_reads_is_the_value_the_python_reader_reads(
    text: str, kind: str, tmp_path_factory: Any
) -> None:
    """Whatever a number cell holds: pyarrow reads the same value or the log falls back."""
    directory = tmp_path_factory.mktemp("cell")
    path = write_log(directory, {"rows": 3, "seed": 1, "sidecar": True, "rate": 10.0,
                                 "clock": "steady", "states": "armed", "groups": [],
                                 "unit_chunks": 16, "block_bytes": 1 << 20})
    lines = path.read_text().splitlines()
    columns = json.loads(path.with_suffix(".json").read_text())
    columns["columns"].append({"name": "p.v", "group": "p", "field": "v", "unit": "",
                               "type": kind})
    path.with_suffix(".json").write_text(json.dumps(columns))
    rows = [lines[0] + ";p.v", *(line + ";" + ("1" if kind != "bool" else "true")
                                 for line in lines[1:])]
    rows[2] = lines[2] + ";" + next(csv.reader([text], delimiter=";"))[0].replace("\n", "")
    path.write_text("\n".join(rows) + "\n")
    info = info_of(path)
    python = summarize(info, arrow=False)
    try:
        arrow = arrow_stats.summarize_clean(infer_types(info))
    except NotClean:
        assert summarize(info) == python  # the fallback
        return
    assert_same(arrow, python)


@settings(max_examples=150, deadline=None)
@given(cells=st.lists(st.text(alphabet='ab ;"\n\r\x00é', max_size=6), min_size=1, max_size=12))
def test_text_cells_as_they_are_give_the_python_summary(cells: list[str],
                                                        tmp_path_factory: Any) -> None:
    """Text cells written without quoting (a file edited by hand, or broken): quotes, delimiters
    and line breaks where they fall. pyarrow reads the same, or the log falls back."""
    path = _one_column_log(tmp_path_factory.mktemp("raw"), "str", ["x"] * len(cells))
    lines = path.read_text().split("\n")
    lines[1:-1] = [line[:-1] + cell for line, cell in zip(lines[1:-1], cells, strict=True)]
    path.write_text("\n".join(lines), newline="")
    info = info_of(path)
    python = summarize(info, arrow=False)
    try:
        arrow = arrow_stats.summarize_clean(infer_types(info))
    except NotClean:
        arrow = summarize(info)
        assert isinstance(arrow.stale, StaleSpans)  # the fallback: the Python pass
    assert_same(arrow, python)


# --- the numbers that depend on how the Python pass goes through the rows -------------------


def _one_column_log(directory: Path, kind: str, cells: list[str]) -> Path:
    path = write_log(directory, {"rows": len(cells), "seed": 2, "sidecar": True,
                                 "rate": 10.0, "clock": "steady", "states": "none",
                                 "groups": [], "unit_chunks": 16, "block_bytes": 1 << 20})
    sidecar = json.loads(path.with_suffix(".json").read_text())
    sidecar["columns"].append({"name": "p.v", "group": "p", "field": "v", "unit": "",
                               "type": kind})
    path.with_suffix(".json").write_text(json.dumps(sidecar))
    lines = path.read_text().splitlines()
    body = [f"{line};{cell}" for line, cell in zip(lines[1:], cells, strict=True)]
    path.write_text("\n".join([lines[0] + ";p.v", *body]) + "\n")
    return path


def test_a_mean_is_the_sum_of_each_chunks_fsum_as_in_the_python_pass(tmp_path: Path) -> None:
    # 1e16 + 1 rounds back to 1e16: in its own chunk the 1.0 is lost, in the next it counts
    cells = [""] * (CHUNK_ROWS + 5)
    cells[0], cells[1], cells[CHUNK_ROWS + 2] = "1e16", "1.0", "1.0"
    arrow, python = both_ways(_one_column_log(tmp_path, "float", cells))
    column = arrow.columns[-1]
    assert column.mean == python.columns[-1].mean == (1e16 + 1.0) / 3
    assert column.mean != math.fsum([1e16, 1.0, 1.0]) / 3  # not one fsum of the whole column
    assert_same(arrow, python)


def test_negative_zero_and_the_first_of_equal_values(tmp_path: Path) -> None:
    cells = ["-0.0", "0.0", "", "-0.0", "0.0"] * 300
    arrow, python = both_ways(_one_column_log(tmp_path, "float", cells))
    assert repr(arrow.columns[-1].minimum) == "-0.0"  # the first zero, as min() keeps it
    assert_same(arrow, python)


def _with_times(path: Path, times: list[str]) -> Path:
    lines = path.read_text().splitlines()
    body = [";".join([t, *line.split(";")[1:]]) for t, line in zip(times, lines[1:],
                                                                      strict=True)]
    path.write_text("\n".join([lines[0], *body]) + "\n")
    return path


def test_the_longest_gap_of_equal_durations_is_the_first(tmp_path: Path) -> None:
    # gaps of -0.0004 s (the clock stepped back) and 0 s: both round to a zero duration,
    # and max() keeps the first, -0.0 (printed "-0.0 s")
    path = _one_column_log(tmp_path, "float", ["1", "", "1", "1", "", "1"])
    path = _with_times(path, ["0.1", "0.2", "0.1996", "0.3", "0.4", "0.4"])
    arrow, python = both_ways(path)
    assert repr(arrow.columns[-1].longest_gap_s) == repr(python.columns[-1].longest_gap_s)
    assert repr(python.columns[-1].longest_gap_s) == "-0.0"
    assert_same(arrow, python)


def test_rows_1_5_periods_apart_are_not_missing_rows(tmp_path: Path) -> None:
    path = _one_column_log(tmp_path, "int", ["1"] * 5)
    sidecar = json.loads(path.with_suffix(".json").read_text())
    path.with_suffix(".json").write_text(json.dumps({**sidecar, "rate_hz": 4.0}))
    path = _with_times(path, ["0.0", "0.25", "0.625", "1.0", "1.5"])  # 0.375 s, then 0.5 s
    arrow, python = both_ways(path)
    assert [(g.after_s, g.before_s) for g in python.missing_rows] == [(1.0, 1.5)]
    assert_same(arrow, python)


def test_distinct_texts_stop_after_the_chunk_that_reaches_the_limit(tmp_path: Path) -> None:
    # 900 texts in the first chunk, 500 new ones in the second, more in the third (not counted)
    cells = [f"a{k % 900}" for k in range(CHUNK_ROWS)]
    cells += [f"b{k % 500}" for k in range(CHUNK_ROWS)]
    cells += [f"c{k}" for k in range(CHUNK_ROWS)]
    for unit_chunks in (1, 2, 16):
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(arrow_stats, "UNIT_CHUNKS", unit_chunks)
            arrow, python = both_ways(_one_column_log(tmp_path / str(unit_chunks), "str",
                                                      cells))
        assert arrow.columns[-1].distinct == python.columns[-1].distinct == 1400
        assert MAX_DISTINCT < 1400
        assert_same(arrow, python)


def test_a_state_column_of_many_texts_is_counted_in_their_order(tmp_path: Path) -> None:
    # not what the logger writes: more states than are looked up one by one
    path = write_log(tmp_path, {"rows": 3000, "seed": 5, "sidecar": True, "rate": 10.0,
                                "clock": "steady", "states": "armed", "unit_chunks": 16,
                                "block_bytes": 1 << 20,
                                "groups": [("telemetry", [("int", "plain", "none")], "none")]})
    rng = random.Random(5)
    states = [rng.choice([f"s{k}" for k in range(100)] + ["link_lost", ""] * 20)
              for _ in range(3000)]
    lines = path.read_text().splitlines()
    body = [";".join([*line.split(";")[:2], state, *line.split(";")[3:]])
            for line, state in zip(lines[1:], states, strict=True)]
    path.write_text("\n".join([lines[0], *body]) + "\n")
    arrow, python = both_ways(path)
    assert len(python.states) > arrow_stats.STATE_ORDER_LIMIT and python.link_lost
    assert_same(arrow, python)


def test_a_run_across_the_edge_of_two_tables_is_one_gap(tmp_path: Path) -> None:
    # rows 1000 to 1099 empty: tables of one chunk (1024 rows) from batches of a few rows
    cells = ["1"] * 1000 + [""] * 100 + ["1"] * 1500
    path = _one_column_log(tmp_path, "float", cells)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(arrow_stats, "UNIT_CHUNKS", 1)
        patch.setattr(arrow_csv, "BLOCK_BYTES", 4096)
        arrow, python = both_ways(path)
    (gap,) = arrow.columns[-1].gaps
    assert (gap.first_row, gap.last_row) == (1000, 1099)
    assert_same(arrow, python)


def test_int_sums_beyond_64_bits_are_exact(tmp_path: Path) -> None:
    cells = [str(2**63 - 1)] * 40 + ["-5"]
    arrow, python = both_ways(_one_column_log(tmp_path, "int", cells))
    assert arrow.columns[-1].total == 40 * (2**63 - 1) - 5
    assert_same(arrow, python)


@settings(max_examples=200, deadline=None)
@given(rows=st.lists(st.lists(st.floats(min_value=-(2.0**1000), max_value=2.0**1000,
                                        allow_nan=False, allow_subnormal=True),
                              max_size=CHUNK_ROWS), min_size=1, max_size=4))
def test_chunk_fsums_is_math_fsum_of_each_row(rows: list[list[float]]) -> None:
    grid = np.zeros((len(rows), CHUNK_ROWS))
    for k, row in enumerate(rows):
        grid[k, :len(row)] = row
    top = float(np.abs(grid).max())
    got = arrow_stats.chunk_fsums(grid, top)
    assert got is not None
    for total, row in zip(got, rows, strict=True):
        want = math.fsum(row)
        assert total == want and (want == 0.0 or total.hex() == want.hex())


def test_chunk_fsums_leaves_values_that_could_overflow_to_math_fsum() -> None:
    grid = np.zeros((1, CHUNK_ROWS))
    grid[0, :2] = 2.0**1020
    assert arrow_stats.chunk_fsums(grid, 2.0**1020) is None


# --- logs pyarrow does not read as the Python reader: the Python pass -----------------------


def _clean(tmp_path: Path) -> Path:
    return write_log(tmp_path / "damaged", {
        "rows": 30, "seed": 3, "sidecar": True, "rate": 10.0, "clock": "steady",
        "states": "link_lost_runs", "unit_chunks": 16, "block_bytes": 1 << 20,
        "groups": [("sensor", [("float", "plain", "runs"), ("int", "plain", "none")], "none"),
                   ("telemetry", [("text", "few", "scattered"), ("bool", "plain", "none")],
                    "none")]})


def _cell(text: str, row: int, column: int, new: str) -> str:
    lines = text.split("\n")
    cells = lines[row].split(";")
    cells[column] = new
    lines[row] = ";".join(cells)
    return "\n".join(lines)


DAMAGE = {
    # what -> how the file changes, and whether the Python pass reports a problem
    "a decimal comma": (lambda t: _cell(t, 5, 3, "21,5"), True),
    "nan": (lambda t: _cell(t, 5, 3, "nan"), True),
    "inf": (lambda t: _cell(t, 5, 3, "inf"), True),
    "a number too large for a float": (lambda t: _cell(t, 5, 3, "1e400"), True),
    "an int beyond 64 bits": (lambda t: _cell(t, 5, 4, str(2**64)), False),
    "an int written as a float": (lambda t: _cell(t, 5, 4, "3.0"), False),
    "an int in hexadecimal": (lambda t: _cell(t, 5, 4, "0x1F"), True),
    "a 1 in a bool column": (lambda t: _cell(t, 5, 6, "1"), True),
    "a short row": (lambda t: t + "3.000;2026-12-13T10:30:03.000Z;armed\n", True),
    "a long row": (lambda t: t.replace("\n", ";x\n", 3).replace(";x\n", "\n", 2), True),
    "an empty line": (lambda t: t.replace("\n", "\n\n", 4).replace("\n\n", "\n", 3), True),
    "a torn last line": (lambda t: t + "3.000;2026-12-13T10:3", True),
    "no newline at the end": (lambda t: t.rstrip("\n"), True),
    "bytes that are not UTF-8": (lambda t: _cell(t, 5, 5, "h\udcffllo"), False),
    "a row without its time": (lambda t: _cell(t, 5, 0, ""), False),
    "a number longer than the csv module takes": (
        lambda t: _cell(t, 5, 4, "0" * 200_000 + "1"), True),
    "a text longer than the csv module takes": (lambda t: _cell(t, 5, 5, "y" * 140_000), True),
    "the same over lines shorter than that": (
        lambda t: _cell(t, 5, 5, '"' + ("y" * 50_000 + "\n") * 3 + '"'), True),
    "a header naming a column twice": (
        lambda t: t.replace("sens0.f1 (u)", "sens0.f0 (u)", 1), False),
}


@pytest.mark.parametrize("what", list(DAMAGE))
def test_a_log_that_does_not_read_cleanly_falls_back_to_the_python_pass(
    what: str, tmp_path: Path
) -> None:
    path = _clean(tmp_path)
    change, reported = DAMAGE[what]
    path.write_bytes(change(path.read_text()).encode("utf-8", "surrogateescape"))
    info = info_of(path)
    with pytest.raises(NotClean):
        arrow_stats.summarize_clean(infer_types(info))
    python = summarize(info, arrow=False)
    summary = summarize(info)
    assert isinstance(summary.stale, StaleSpans)  # the Python pass's
    assert_same(summary, python)
    assert bool(summary.messages()) == reported, summary.messages()


def test_an_x_in_a_text_cell_is_no_reason_to_fall_back(tmp_path: Path) -> None:
    path = _clean(tmp_path)
    path.write_text(_cell(path.read_text(), 5, 5, "max 0x1F"))
    assert arrow_csv.check_file(info_of(path)).x_in_rows
    arrow, python = both_ways(path)  # the int columns read again as text: no hexadecimal
    assert_same(arrow, python)


def test_a_log_written_to_while_pyarrow_reads_it_falls_back(tmp_path: Path) -> None:
    """A live log grows under the reader: pyarrow may have taken a torn line for a row."""
    path = write_log(tmp_path, {"rows": 400, "seed": 4, "sidecar": True, "rate": 10.0,
                                "clock": "steady", "states": "armed", "unit_chunks": 16,
                                "block_bytes": 1 << 20,
                                "groups": [("sensor", [("float", "plain", "none")], "none")]})
    info = infer_types(info_of(path))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(arrow_csv, "BLOCK_BYTES", 2048)
        batches = arrow_csv.clean_batches(arrow_stats.pa, info)
        next(batches)
        with path.open("a") as handle:
            handle.write("40.000;2026-12-13T10:30:40.000Z;armed;21.5\n")
        with pytest.raises(NotClean):
            list(batches)


def test_show_goes_through_pyarrow_for_a_clean_log(flight_dir: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    used: list[int] = []
    clean = arrow_stats.summarize_clean
    monkeypatch.setattr(arrow_stats, "summarize_clean",
                        lambda info: used.append(1) or clean(info))
    info = info_of(next(flight_dir.glob("00001_*.csv")))
    summary = summarize(info)
    assert used == [1] and isinstance(summary.stale, arrow_stats.StaleArray)
    assert_same(summary, summarize(info, arrow=False))
    # the flight is small: only because pyarrow is imported here is it worth reading with it
    assert info.size < stats.ARROW_MIN_BYTES
