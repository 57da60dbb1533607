"""Export: Parquet read back with pyarrow keeps types, values and units; csv-comma keeps the
headers and cells, quoted where needed; outputs are never overwritten by surprise."""

from __future__ import annotations

import csv
import json
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from companion_core.cli import app
from companion_core.logs import LogUsageError, describe, find_log
from companion_core.logs import export as export_module
from companion_core.logs.export import export_log

ODD_HEADER = ["time (s)", "utc", "state", "probe.ok", "probe.count (n)", "MSG.text"]
ODD_ROWS = [
    ["0.000", "2026-12-13T10:30:00.000Z", "armed", "true", "3", "hello, world"],
    ["0.100", "2026-12-13T10:30:00.100Z", "armed", "false", "", 'say "hi"'],
    ["0.200", "2026-12-13T10:30:00.200Z", "link_lost", "", "-4", "two\nlines"],
]


@pytest.fixture
def odd_log(tmp_path: Path) -> Path:
    """A log with a bool, an int and a text column whose cells need quoting."""
    directory = tmp_path / "odd"
    directory.mkdir()
    path = directory / "00001_20261213-103000.csv"
    text = (
        "time (s);utc;state;probe.ok;probe.count (n);MSG.text\n"
        '0.000;2026-12-13T10:30:00.000Z;armed;true;3;hello, world\n'
        '0.100;2026-12-13T10:30:00.100Z;armed;false;;"say ""hi"""\n'
        '0.200;2026-12-13T10:30:00.200Z;link_lost;;-4;"two\nlines"\n'
    )
    path.write_text(text)
    columns = [{"name": n} for n in ODD_HEADER[:3]] + [
        {"name": "probe.ok", "group": "probe", "field": "ok", "unit": "", "type": "bool"},
        {"name": "probe.count (n)", "group": "probe", "field": "count", "unit": "n",
         "type": "int"},
        {"name": "MSG.text", "group": "MSG", "field": "text", "unit": "", "type": "str",
         "source": "mavlink"},
    ]
    path.with_suffix(".json").write_text(json.dumps({
        "format": "companion-csv", "finished": True, "delimiter": ";", "rows": 3,
        "columns": columns, "sensors": [{"group": "probe"}],
        "started": {"utc": ODD_ROWS[0][1], "monotonic": 5.0},
        "ended": {"utc": ODD_ROWS[-1][1], "monotonic": 5.2}}))
    return path


def expected(cell: str, kind: str, name: str) -> Any:
    """A CSV cell as the value Parquet should hold, parsed independently."""
    if cell == "":
        return None
    if name == "utc":
        return datetime.strptime(cell, "%Y-%m-%dT%H:%M:%S.%f%z")
    return {"float": float, "int": int, "bool": lambda c: c == "true"}.get(kind, str)(cell)


def test_parquet_keeps_types_values_and_units(kit: Any, flight_dir: Path,
                                              tmp_path: Path) -> None:
    info = describe(find_log("1", flight_dir))
    output = tmp_path / "flight.parquet"
    result = export_log(info, "parquet", output)
    assert result.rows == info.rows and result.messages() == []
    table = pq.read_table(output)
    header, rows = kit.read_rows(info.path)
    assert table.column_names == header and table.num_rows == len(rows)
    sidecar = json.loads(info.sidecar_path.read_text())
    declared = {c["name"]: c for c in sidecar["columns"]}
    arrow_kind = {"float": pa.float64(), "int": pa.int64(), "str": pa.string()}
    for index, name in enumerate(header):
        field = table.schema.field(name)
        kind = declared[name]["type"]
        want = pa.timestamp("ms", tz="UTC") if name == "utc" else arrow_kind[kind]
        assert field.type == want, name
        assert field.metadata[b"unit"].decode() == declared[name]["unit"]
        assert field.metadata[b"type"].decode() == kind
        values = table.column(name).to_pylist()
        assert values == [expected(row[index], kind, name) for row in rows], name
    units = {c["name"]: c["unit"] for c in sidecar["columns"]}
    assert json.loads(table.schema.metadata[b"companion.units"]) == units
    # the same key-value metadata is in the Parquet file's own footer
    footer = pq.ParquetFile(output).metadata.metadata
    assert json.loads(footer[b"companion.units"]) == units
    assert json.loads(footer[b"companion.sidecar"])["file"] == info.name


def test_parquet_bool_int_and_text_columns(odd_log: Path, tmp_path: Path) -> None:
    output = tmp_path / "odd.parquet"
    export_log(describe(find_log(str(odd_log), odd_log.parent)), "parquet", output)
    table = pq.read_table(output)
    assert table.schema.field("probe.ok").type == pa.bool_()
    assert table.column("probe.ok").to_pylist() == [True, False, None]
    assert table.column("probe.count (n)").to_pylist() == [3, None, -4]
    assert table.column("MSG.text").to_pylist() == ["hello, world", 'say "hi"', "two\nlines"]
    assert table.schema.field("probe.count (n)").metadata[b"unit"] == b"n"


def test_csv_comma_keeps_headers_and_cells_and_quotes(kit: Any, flight_dir: Path,
                                                      odd_log: Path, tmp_path: Path) -> None:
    info = describe(find_log("1", flight_dir))
    output = tmp_path / "flight.csv"
    export_log(info, "csv-comma", output)
    assert kit.read_rows(output, ",") == kit.read_rows(info.path)
    odd = tmp_path / "odd.csv"
    export_log(describe(find_log(str(odd_log), odd_log.parent)), "csv-comma", odd)
    with odd.open(newline="") as handle:
        assert list(csv.reader(handle)) == [ODD_HEADER, *ODD_ROWS]
    text = odd.read_text()
    assert '"hello, world"' in text and '"say ""hi"""' in text and '"two\nlines"' in text
    assert text.splitlines()[0] == ",".join(ODD_HEADER)


def test_parquet_of_a_log_without_sidecar_infers_types_and_keeps_header_units(
    logs: Path, tmp_path: Path
) -> None:
    logfile = find_log("1", logs)
    logfile.sidecar.unlink()
    output = tmp_path / "one.parquet"
    export_log(describe(logfile), "parquet", output)
    schema = pq.read_schema(output)
    assert schema.field("SYS_STATUS.voltage_battery (mV)").type == pa.int64()
    assert schema.field("SYS_STATUS.voltage_battery (mV)").metadata[b"unit"] == b"mV"
    assert schema.field("shtc3.humidity (%RH)").metadata[b"unit"] == b"%RH"
    assert b"companion.sidecar" not in schema.metadata


def test_existing_outputs_need_force_and_the_log_is_never_replaced(
    flight_dir: Path, tmp_path: Path
) -> None:
    info = describe(find_log("2", flight_dir))
    output = tmp_path / "two.csv"
    output.write_text("keep me")
    with pytest.raises(LogUsageError, match="exists: pass --force"):
        export_log(info, "csv-comma", output)
    assert output.read_text() == "keep me"
    export_log(info, "csv-comma", output, overwrite=True)
    assert output.read_text().startswith("time (s),utc,state,")
    with pytest.raises(LogUsageError, match="is the log itself"):
        export_log(info, "csv-comma", info.path, overwrite=True)
    assert not list(tmp_path.glob(".*.tmp"))


def test_export_command_defaults_to_the_current_directory(
    flight_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    result = runner.invoke(app, ["logs", "export", "2", "--dir", str(flight_dir),
                                 "--format", "parquet"])
    assert result.exit_code == 0, result.output
    written = tmp_path / "00002_20261213-103023.parquet"
    assert f"wrote {written}: 30 rows" in result.stdout
    assert pq.read_table(written).num_rows == 30
    again = runner.invoke(app, ["logs", "export", "2", "--dir", str(flight_dir),
                                "--format", "parquet"])
    assert again.exit_code == 2 and "--force" in again.output
    comma = runner.invoke(app, ["logs", "export", "2", "--dir", str(flight_dir),
                                "--format", "csv-comma"])
    assert comma.exit_code == 0 and (tmp_path / "00002_20261213-103023-comma.csv").is_file()


def test_parquet_without_pyarrow_says_which_extra_to_install(
    flight_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in [m for m in sys.modules if m == "pyarrow" or m.startswith("pyarrow.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    output = tmp_path / "x.parquet"
    runner = CliRunner()
    result = runner.invoke(app, ["logs", "export", "1", "--dir", str(flight_dir),
                                 "--format", "parquet", "-o", str(output)])
    assert result.exit_code == 1
    assert "pip install 'companion-core[parquet]'" in result.output
    assert not output.exists() and "Traceback" not in result.output
    # csv-comma needs no extra
    comma = runner.invoke(app, ["logs", "export", "1", "--dir", str(flight_dir),
                                "--format", "csv-comma", "-o", str(tmp_path / "x.csv")])
    assert comma.exit_code == 0, comma.output


def _both_ways(info: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
               ) -> tuple[tuple[Any, Any], tuple[Any, Any]]:
    """The export through pyarrow's CSV reader and through the Python reader, read back with
    the row-group sizes, and the two ExportResults."""
    out = []
    fast = export_module._parquet_arrow_csv
    for name, path in (("arrow", tmp_path / "arrow.parquet"),
                       ("python", tmp_path / "python.parquet")):
        if name == "python":
            def not_clean(*args: Any) -> Any:
                raise export_module.NotClean
            monkeypatch.setattr(export_module, "_parquet_arrow_csv", not_clean)
        result = export_log(info, "parquet", path, overwrite=True)
        monkeypatch.setattr(export_module, "_parquet_arrow_csv", fast)
        meta = pq.ParquetFile(path).metadata
        groups = [meta.row_group(k).num_rows for k in range(meta.num_row_groups)]
        out.append(((pq.read_table(path), groups, meta.metadata), result))
    return out[0], out[1]


def _same_results(a: Any, b: Any) -> None:
    assert (a.rows, a.columns, a.invalid_cells, a.first_invalid, a.problems) == (
        b.rows, b.columns, b.invalid_cells, b.first_invalid, b.problems)
    assert a.messages() == b.messages()


def test_the_pyarrow_csv_reader_gives_the_same_parquet_as_the_python_reader(
    kit: Any, flight_dir: Path, odd_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from benchmarks.offline import write_log

    used: list[str] = []
    python_path = export_module._parquet_python
    monkeypatch.setattr(export_module, "_parquet_python",
                        lambda *a: used.append("python") or python_path(*a))
    long_log = write_log(tmp_path / "long", 33_000)  # scattered empty cells, 3 row groups
    infos = [describe(find_log("1", flight_dir)), describe(find_log(str(odd_log), odd_log.parent)),
             describe(find_log(str(long_log), long_log.parent))]
    for info in infos:
        used.clear()
        (arrow, arrow_result), (python, python_result) = _both_ways(info, tmp_path, monkeypatch)
        assert used == ["python"]  # the first export did not need the Python reader
        assert arrow[0].equals(python[0], check_metadata=True), info.name
        assert arrow[0].schema.metadata == python[0].schema.metadata
        assert arrow[1] == python[1] and arrow[2] == python[2]  # row groups, footer metadata
        _same_results(arrow_result, python_result)
    assert python[1] == [16384, 16384, 33_000 - 2 * 16384]


def test_a_log_that_does_not_read_cleanly_is_exported_by_the_python_reader(
    odd_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    text = odd_log.read_text()
    # what -> the file, and whether the export reports a problem (bytes that are not UTF-8
    # are replaced, as the Python reader reads them, without a message)
    cases = {
        "a bad cell": (text.replace(";3;", ";three;"), True),
        "an int out of range": (text.replace(";3;", f";{2**64};"), True),
        "a short row": (text + "0.300;2026-12-13T10:30:00.300Z;armed\n", True),
        "an empty line": (text + "\n", True),
        "a torn last line": (text + "0.300;2026-12-13T10:30:00.3", True),
        "a bad utc": (text.replace("10:30:00.100Z", "10:30:00.100"), True),
        "a 1 in a bool column": (text.replace(";true;", ";1;"), True),
        "bad bytes": (text.replace("hello", "h\udcffllo"), False),
        # 31 for pyarrow, an invalid cell for the Python reader
        "an int in hexadecimal": (text.replace(";3;", ";0x1F;"), True),
        # a cell for pyarrow, a malformed row for the csv module
        "a cell longer than the csv module takes": (text.replace("hello", "y" * 140_000),
                                                     True),
    }
    for what, (changed, reported) in cases.items():
        odd_log.write_bytes(changed.encode("utf-8", "surrogateescape"))
        info = describe(find_log(str(odd_log), odd_log.parent))
        (arrow, arrow_result), (python, python_result) = _both_ways(info, tmp_path, monkeypatch)
        assert arrow[0].equals(python[0], check_metadata=True), what
        _same_results(arrow_result, python_result)
        assert bool(arrow_result.messages()) == reported, what
