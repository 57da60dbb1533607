"""Reading a log through pyarrow's CSV reader exactly as :mod:`companion_core.logs.reader`
reads it, or not at all.

pyarrow's reader (C++) is many times faster than the stdlib csv module, but it cannot skip
and report a damaged row or cell the way :class:`~companion_core.logs.reader.LogReader` does.
So it reads only a log that is *clean*: every row whole and of the header's width, every cell
of its column's type, a complete last line, valid UTF-8, no field longer than the csv module
accepts. Anything else raises :class:`NotClean` and the caller reads the log with the Python
reader, which gives the answer for every log. ``logs export --format parquet`` and
``logs show`` both decide this way.

Only the standard library is imported here; pyarrow is passed in by the callers, which import
it (the ``parquet`` extra).
"""

from __future__ import annotations

import csv
import dataclasses
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from companion_core.logs.model import TIME, UTC, ColumnInfo, LogInfo

BLOCK_BYTES = 1 << 20
"""Bytes pyarrow parses at a time (its default; larger blocks cost more CPU here)."""


class NotClean(Exception):
    """The log is not one pyarrow's CSV reader can read exactly as the Python reader."""


def arrow_type(pa: Any, column: ColumnInfo) -> Any:
    """The Arrow type of a column: float64, int64, bool, string; ``utc`` a UTC timestamp."""
    if column.name == UTC:
        return pa.timestamp("ms", tz="UTC")
    return {"float": pa.float64(), "int": pa.int64(), "bool": pa.bool_()}.get(
        column.type, pa.string())


def csv_options(pa: Any, info: LogInfo) -> tuple[Any, Any, Any]:
    """pyarrow.csv options that read the cells exactly as the Python reader does, or raise
    ArrowInvalid where they would not: the log's delimiter and RFC 4180 quotes, line breaks
    inside quoted cells, an empty cell as null and nothing else (not ``NA`` or ``null``),
    booleans only as ``true``/``false``, no empty line skipped, the ``utc`` column as text."""
    import pyarrow.csv as pcsv

    names = [c.name for c in info.columns]
    types = {c.name: pa.string() if c.name == UTC else arrow_type(pa, c) for c in info.columns}
    read = pcsv.ReadOptions(column_names=names, skip_rows=1, use_threads=True,
                            block_size=BLOCK_BYTES)
    parse = pcsv.ParseOptions(delimiter=info.delimiter, quote_char='"', double_quote=True,
                              escape_char=False, newlines_in_values=True,
                              ignore_empty_lines=False)
    convert = pcsv.ConvertOptions(column_types=types, null_values=[""],
                                  true_values=["true"], false_values=["false"],
                                  strings_can_be_null=True, quoted_strings_can_be_null=True,
                                  check_utf8=True, include_columns=names)
    return read, parse, convert


@dataclasses.dataclass(frozen=True)
class FileCheck:
    """What :func:`check_file` found: the file's identity (inode, size, modification time),
    to tell later whether it changed, and whether an ``x`` or ``X`` is in a row (see
    :func:`clean_batches`)."""

    identity: tuple[int, int, int]
    x_in_rows: bool


def check_file(info: LogInfo) -> FileCheck:
    """Raise NotClean unless the file itself can be read by pyarrow as by the Python reader:
    unique column names with ``time (s)`` among them, a last line with its newline (else it is
    torn, and the Python reader leaves it out), and no line longer than the csv module's
    field limit (a longer cell is a malformed row for it, a value for pyarrow)."""
    names = [c.name for c in info.columns]
    if len(set(names)) != len(names) or TIME not in names:
        raise NotClean
    header_end: int | None = None
    x_in_rows = False
    # A line longer than the limit covers a whole window of half the limit (or less) without
    # a newline; the last window holds the file's last newline.
    window = max(min(csv.field_size_limit() // 2, 1 << 16), 1)
    block = bytearray(16 * window)
    try:
        with info.path.open("rb", buffering=0) as handle:
            stat = os.fstat(handle.fileno())
            size = stat.st_size
            if size == 0 or os.pread(handle.fileno(), 1, size - 1) != b"\n":
                raise NotClean
            start = 0
            while count := handle.readinto(block):
                if any(block.find(b"\n", k, min(k + window, count)) < 0
                       for k in range(0, count, window)):
                    raise NotClean
                if header_end is None:
                    header_end = start + block.index(b"\n")
                if not x_in_rows:
                    after = max(header_end + 1 - start, 0)
                    x_in_rows = (block.find(b"x", after, count) >= 0
                                 or block.find(b"X", after, count) >= 0)
                start += count
    except OSError:
        raise NotClean from None  # the Python reader says what is wrong
    return FileCheck((stat.st_ino, size, stat.st_mtime_ns), x_in_rows)


def _identity(path: Path) -> tuple[int, int, int]:
    try:
        stat = path.stat()
    except OSError:
        raise NotClean from None
    return stat.st_ino, stat.st_size, stat.st_mtime_ns


def _check_batch(pc: Any, batch: Any, time_index: int, texts: list[int], limit: int) -> None:
    """Raise NotClean unless every row of ``batch`` has its time (an empty line reads as a
    row of nulls) and its text cells are within the csv module's field limit."""
    if batch.column(time_index).null_count:
        raise NotClean
    for index in texts:
        cells = batch.column(index)
        # every byte of a valid UTF-8 string is at most one character: this never lets a
        # cell over the limit through (it may refuse one of multi-byte characters below it);
        # the bytes of all the batch's cells tell most of the time
        text_bytes = cells.buffers()[2]
        if (text_bytes is not None and text_bytes.size > limit
                and pc.max(pc.binary_length(cells)).as_py() > limit):
            raise NotClean


def _no_hex(pa: Any, pc: Any, pcsv: Any, info: LogInfo, ints: list[str]) -> None:
    """Raise NotClean if a cell of an int column holds an ``x`` or ``X``: pyarrow reads
    ``0x1F`` as 31, the Python reader as an invalid cell. The int columns are read again, as
    text, only for a log with an ``x`` in its rows at all (not one the logger writes: its
    numbers are decimal, its states and times have none)."""
    read, parse, _ = csv_options(pa, info)
    as_text = pcsv.ConvertOptions(
        column_types=dict.fromkeys(ints, pa.string()), null_values=[""],
        strings_can_be_null=True, quoted_strings_can_be_null=True, check_utf8=False,
        include_columns=ints)
    try:
        with pcsv.open_csv(info.path, read, parse, as_text) as reader:
            for batch in reader:
                for cells in batch.columns:
                    if any(pc.any(pc.match_substring(cells, letter)).as_py()
                           for letter in ("x", "X")):
                        raise NotClean
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        raise NotClean from None


def clean_batches(pa: Any, info: LogInfo) -> Iterator[Any]:
    """The log's rows as pyarrow RecordBatches, in file order; raises NotClean (before or
    between batches) where the Python reader would read something else.

    A float cell ``nan`` or ``inf`` is read as that float: the logger never writes one, the
    Python reader parses it too (``float()``), and what a caller makes of it is its own (the
    statistics count it as invalid, and look for it themselves)."""
    import pyarrow.compute as pc
    import pyarrow.csv as pcsv

    before = check_file(info)
    ints = [c.name for c in info.columns if c.type == "int" and c.name != UTC]
    if before.x_in_rows and ints:
        _no_hex(pa, pc, pcsv, info, ints)
    time_index = next(k for k, c in enumerate(info.columns) if c.name == TIME)
    texts = [k for k, c in enumerate(info.columns)
             if c.type not in ("float", "int", "bool") or c.name == UTC]
    limit = csv.field_size_limit()
    try:
        with pcsv.open_csv(info.path, *csv_options(pa, info)) as reader:
            for batch in reader:
                _check_batch(pc, batch, time_index, texts, limit)
                yield batch
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, UnicodeDecodeError):
        # a cell, a row or a byte the Python reader handles cell by cell
        raise NotClean from None
    if _identity(info.path) != before.identity:
        # written to while it was read (a live log): its last rows may be a torn line that
        # pyarrow took for a row; the Python reader leaves such a line out
        raise NotClean
