"""``companion logs export``: a log as Parquet or as a comma-separated CSV, for analysis tools.

Parquet keeps every column's type (``float`` as float64, ``int`` as int64, ``bool`` as bool,
text as string, ``utc`` as a UTC timestamp in milliseconds) and its unit twice: in each
field's metadata (``unit``, plus ``type``, ``group``, ``field``, ``kind``, ``source``,
``description``) and in the file's key-value metadata (``companion.units``: a JSON object of
column name to unit; ``companion.columns``, ``companion.log``, and ``companion.sidecar`` when
the log has one). Column names are the CSV headers, unchanged. Rows are written a row group at
a time, so memory stays bounded whatever the log's length.

``csv-comma`` is the same header and cells with ``,`` between them, quoted (RFC 4180) where a
cell holds a comma, a quote or a line break; decimals stay ``.``. It suits tools that cannot
be told the delimiter.

pyarrow is an optional extra (``pip install 'companion-core[parquet]'``), imported only for a
Parquet export.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import os
from collections.abc import Callable, Iterator
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

from companion_core.logs.arrow_csv import NotClean, arrow_type, clean_batches
from companion_core.logs.model import (
    UTC,
    ColumnInfo,
    LogError,
    LogInfo,
    LogUsageError,
    MissingExtraError,
)
from companion_core.logs.reader import (
    LogReader,
    ReadProblems,
    converter,
    infer_types,
    parse_cell,
)

Format = Literal["parquet", "csv-comma"]
FORMATS: tuple[Format, ...] = ("parquet", "csv-comma")
SUFFIXES: dict[str, str] = {"parquet": ".parquet", "csv-comma": "-comma.csv"}
ROW_GROUP_ROWS = 16384
"""Rows per Parquet row group: large enough for readers, small enough for a Pi's memory."""
INT64 = (-(2**63), 2**63 - 1)
EXPORT_FORMAT = {"format": "companion-parquet", "format_version": 1}


def require_pyarrow() -> Any:
    """The pyarrow module (with pyarrow.parquet loaded), or MissingExtraError."""
    try:
        import pyarrow
        import pyarrow.parquet  # the submodule must load too
    except ImportError:
        raise MissingExtraError("Parquet export", "pyarrow", "parquet") from None
    return pyarrow


@dataclasses.dataclass
class ExportResult:
    """What an export wrote: ``rows`` rows of ``columns`` columns; ``invalid_cells`` cells
    that were not of their column's type and were written empty (null), the first of them
    described in ``first_invalid``."""

    path: Path
    format: Format
    rows: int
    columns: int
    invalid_cells: int
    first_invalid: str | None
    problems: ReadProblems

    def messages(self) -> list[str]:
        found = self.problems.messages()
        if self.invalid_cells:
            found.append(f"{self.invalid_cells} cell(s) were not of their column's type and "
                         f"were written empty; the first: {self.first_invalid}")
        return found


def default_output(info: LogInfo, fmt: Format, directory: Path | None = None) -> Path:
    """``<stem>.parquet`` or ``<stem>-comma.csv`` in ``directory`` (default: the current one,
    so the log directory, which the service owns, is never written)."""
    return (directory or Path.cwd()) / f"{info.path.stem}{SUFFIXES[fmt]}"


def export_log(info: LogInfo, fmt: Format, output: Path, *, overwrite: bool = False
               ) -> ExportResult:
    """Write ``info`` to ``output`` in format ``fmt``; the file appears whole or not at all.

    Raises MissingExtraError (Parquet without pyarrow) and LogError (an existing output
    without ``overwrite``, an output that would replace the log, a directory that is missing
    or not writable).
    """
    if fmt not in FORMATS:
        raise LogUsageError(f"unknown export format {fmt!r}: use one of {', '.join(FORMATS)}")
    if fmt == "parquet":
        require_pyarrow()
    output = output.expanduser()
    if output.resolve() in (info.path.resolve(), info.sidecar_path.resolve()):
        raise LogUsageError(f"the output {output} is the log itself: choose another name with -o")
    if output.is_dir():
        output = output / default_output(info, fmt).name
    if output.exists() and not overwrite:
        raise LogUsageError(f"{output} exists: pass --force to replace it, or choose another name "
                       "with -o")
    if not output.parent.is_dir():
        raise LogError(f"cannot write {output}: the directory {output.parent} does not exist")
    info = infer_types(info)
    tmp = output.with_name(f".{output.name}.tmp")
    try:
        result = _parquet(info, tmp) if fmt == "parquet" else _csv_comma(info, tmp)
        os.replace(tmp, output)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise LogError(f"cannot write {output}: {exc.strerror or exc}") from None
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    result.path = output
    return result


# --- csv-comma ------------------------------------------------------------------------------------


def _csv_comma(info: LogInfo, path: Path) -> ExportResult:
    reader = LogReader(info)
    rows = 0
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle, delimiter=",", quotechar='"', quoting=csv.QUOTE_MINIMAL,
                            lineterminator="\n")
        writer.writerow([c.name for c in info.columns])
        for row in reader.rows():
            writer.writerow(row)
            rows += 1
    return ExportResult(path, "csv-comma", rows, len(info.columns), 0, None, reader.problems)


# --- Parquet --------------------------------------------------------------------------------------


def field_metadata(column: ColumnInfo) -> dict[str, str]:
    """A field's metadata: the unit first, then what else the sidecar says of the column."""
    return {"unit": column.unit, "type": column.type, "group": column.group or "",
            "field": column.field, "kind": column.kind, "source": column.source,
            "description": column.description}


def parquet_schema(pa: Any, info: LogInfo) -> Any:
    """The Arrow schema of ``info``'s export, with the units in field and file metadata."""
    fields = [pa.field(c.name, arrow_type(pa, c), nullable=True, metadata=field_metadata(c))
              for c in info.columns]
    metadata = {
        "companion.units": json.dumps({c.name: c.unit for c in info.columns},
                                      ensure_ascii=False),
        "companion.columns": json.dumps([c.to_json() for c in info.columns],
                                        ensure_ascii=False),
        "companion.log": json.dumps(info.to_json(), ensure_ascii=False),
        "companion.export": json.dumps({**EXPORT_FORMAT, "source_file": info.name}),
    }
    if info.sidecar is not None:
        metadata["companion.sidecar"] = json.dumps(info.sidecar, ensure_ascii=False)
    return pa.schema(fields, metadata=metadata)


@dataclasses.dataclass
class _Invalid:
    count: int = 0
    first: str | None = None

    def add(self, column: str, row: int, text: str) -> None:
        self.count += 1
        if self.first is None:
            self.first = f"row {row + 1}, {column}: {text!r}"


def _utc(text: str) -> datetime:
    moment = datetime.fromisoformat(text)
    if moment.tzinfo is None:
        raise ValueError(f"{text!r} has no time zone")
    return moment


def _values(column: ColumnInfo, cells: tuple[str, ...], start: int, invalid: _Invalid
            ) -> list[Any]:
    """The cells as values of the column's type, None for empty and invalid cells."""
    kind = column.type
    fast: Callable[[str], Any] = _utc if column.name == UTC else converter(kind)
    try:
        values = [fast(c) if c else None for c in cells]
    except (ValueError, KeyError):
        values = []
        for position, cell in enumerate(cells):
            try:
                values.append((_utc(cell) if column.name == UTC else parse_cell(cell, kind))
                              if cell else None)
            except ValueError:
                invalid.add(column.name, start + position, cell)
                values.append(None)
    if kind == "int":
        low, high = INT64
        for position, value in enumerate(values):
            if value is not None and not low <= value <= high:
                invalid.add(column.name, start + position, cells[position])
                values[position] = None
    return values


def _batches(pa: Any, info: LogInfo, schema: Any, reader: LogReader, invalid: _Invalid
             ) -> Iterator[Any]:
    for chunk in reader.chunks():
        arrays = [pa.array(_values(c, cells, chunk.start, invalid), type=field.type)
                  for c, cells, field in zip(info.columns, chunk.columns, schema, strict=True)]
        yield pa.RecordBatch.from_arrays(arrays, schema=schema)


def _parquet(info: LogInfo, path: Path) -> ExportResult:
    pa = require_pyarrow()
    schema = parquet_schema(pa, info)
    try:
        return _parquet_arrow_csv(pa, info, schema, path)
    except NotClean:
        pass  # a row, a cell or a byte the Python reader handles one at a time (see below)
    return _parquet_python(pa, info, schema, path)


def _parquet_arrow_csv(pa: Any, info: LogInfo, schema: Any, path: Path) -> ExportResult:
    """The export through pyarrow's CSV reader (C++, several threads): the same file as
    :func:`_parquet_python` gives, for a log that reads cleanly (see
    :mod:`companion_core.logs.arrow_csv`). Anything else raises NotClean, and the Python
    path, which skips and reports what it cannot read, takes over."""
    import pyarrow.parquet as pq

    names = [c.name for c in info.columns]
    utc_index = names.index(UTC) if UTC in names else None
    invalid = _Invalid()
    rows = 0
    pending: list[Any] = []
    pending_rows = 0
    with pq.ParquetWriter(path, schema) as writer:
        for batch in clean_batches(pa, info):
            arrays = list(batch.columns)
            if utc_index is not None:
                cells = tuple(cell or "" for cell in arrays[utc_index].to_pylist())
                arrays[utc_index] = pa.array(
                    _values(info.columns[utc_index], cells, rows + pending_rows, invalid),
                    type=schema.field(utc_index).type)
            pending.append(pa.RecordBatch.from_arrays(arrays, schema=schema))
            pending_rows += batch.num_rows
            while pending_rows >= ROW_GROUP_ROWS:  # row groups as the Python path makes them
                table = pa.Table.from_batches(pending, schema=schema)
                writer.write_table(table.slice(0, ROW_GROUP_ROWS))
                rest = table.slice(ROW_GROUP_ROWS)
                rows += ROW_GROUP_ROWS
                pending, pending_rows = rest.to_batches(), rest.num_rows
        if pending_rows or rows == 0:
            writer.write_table(pa.Table.from_batches(pending, schema=schema))
            rows += pending_rows
    return ExportResult(path, "parquet", rows, len(info.columns), invalid.count, invalid.first,
                        ReadProblems())


def _parquet_python(pa: Any, info: LogInfo, schema: Any, path: Path) -> ExportResult:
    """The export a chunk of rows at a time with the stdlib csv reader, cell by cell where a
    cell is not of its column's type (written null and counted) and skipping (and reporting)
    rows that do not read."""
    import pyarrow.parquet as pq

    reader = LogReader(info)
    invalid = _Invalid()
    rows = 0
    pending: list[Any] = []
    pending_rows = 0
    with pq.ParquetWriter(path, schema) as writer:
        for batch in _batches(pa, info, schema, reader, invalid):
            pending.append(batch)
            pending_rows += batch.num_rows
            if pending_rows >= ROW_GROUP_ROWS:
                writer.write_table(pa.Table.from_batches(pending, schema=schema))
                rows += pending_rows
                pending, pending_rows = [], 0
        if pending or rows == 0:
            writer.write_table(pa.Table.from_batches(pending, schema=schema))
            rows += pending_rows
    return ExportResult(path, "parquet", rows, len(info.columns), invalid.count, invalid.first,
                        reader.problems)
