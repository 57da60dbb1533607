"""CSV records as bytes: where complete rows end, without parsing a single cell.

A record ends at a newline that is not inside a quoted cell (a text cell may hold a line
break, quoted as RFC 4180 says); a quote inside a quoted cell is doubled, so counting quotes
tells inside from outside. Rows are published and rebuilt as the exact bytes of the file.
"""

from __future__ import annotations

import os
from typing import Any

QUOTE = b'"'
NEWLINE = b"\n"
READ_BLOCK = 1 << 20
MAX_RECORD = 1 << 20
"""A longer "row" is garbage, as for the CSV sink's repair: it is never waited for."""


def complete_records(data: bytes, max_rows: int, start: int = 0) -> tuple[int, int]:
    """``(rows, end)``: how many complete records ``data[start:]`` begins with (at most
    ``max_rows``) and the offset just after the last of them."""
    rows, end, pos = 0, start, start
    quoted = QUOTE in data
    inside = False
    while rows < max_rows:
        newline = data.find(NEWLINE, pos)
        if newline < 0:
            break
        if quoted and data.count(QUOTE, pos, newline) % 2:
            inside = not inside
        pos = newline + 1
        if not inside:
            rows += 1
            end = pos
    return rows, end


def read_records(fd: int, offset: int, max_rows: int, max_bytes: int) -> tuple[bytes, int]:
    """``(data, rows)``: up to ``max_rows`` complete records from ``offset``, in about
    ``max_bytes`` (more when the first record alone is longer). Empty when none is complete."""
    size = max(1, max_bytes)
    while True:
        data = os.pread(fd, size, offset)
        rows, end = complete_records(data, max_rows)
        if rows or len(data) < size or size >= MAX_RECORD:
            return data[:end], rows
        size = min(size * 4, MAX_RECORD)


def header_of(fd: int) -> bytes | None:
    """The header record (with its newline), or None while it is not complete."""
    data, rows = read_records(fd, 0, 1, 8192)
    return data if rows else None


def count_records(fd: int, start: int, stop: int) -> tuple[int, int]:
    """``(rows, end)``: the complete records between ``start`` and ``stop`` (streamed, so a
    large file needs no memory), and where the last of them ends."""
    rows, end = 0, start
    while end < stop:
        data = os.pread(fd, min(READ_BLOCK, stop - end), end)
        if not data:
            break
        count, length = complete_records(data, 1 << 62)
        if count == 0:
            break
        rows += count
        end += length
    return rows, end


def finished_rows(sidecar: Any) -> int | None:
    """The row count a parsed sidecar declares final, or None while the log is not finished
    (or for anything that is not a sidecar: a subscriber's payload is never trusted)."""
    if not isinstance(sidecar, dict) or not sidecar.get("finished"):
        return None
    rows = sidecar.get("rows")
    return rows if isinstance(rows, int) and not isinstance(rows, bool) else None
