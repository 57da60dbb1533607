"""Reading a log's rows with the stdlib csv module, streaming, in column chunks.

A 1-hour log at 10 Hz with 150 columns is 36 000 rows and 5.4 million cells: rows are read a
chunk at a time and handed over transposed (one tuple of cells per column), so callers work a
column at a time with C-speed builtins (``count``, ``map(float, ...)``, ``min``) and keep only
what they need (a float array per plotted column, running sums for a summary).

A file being written (or left by a power cut) may end in a torn line: a last line without its
newline is dropped, and rows with the wrong number of cells are skipped and counted, so a
damaged file still gives everything it holds.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import math
import re
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from companion_core.logs.model import ColumnInfo, LogError, LogInfo

CHUNK_ROWS = 1024
READ_HINT = 1 << 18
"""Bytes of lines read at a time (256 KiB)."""
INT_CELL = re.compile(r"^[+-]?\d+$")
BOOL_CELLS = {"true": True, "false": False}


@dataclasses.dataclass
class ReadProblems:
    """What did not read cleanly: skipped rows (wrong cell count, unreadable bytes) and a torn
    last line. ``first_bad_line`` is a line number of the file (the header is line 1)."""

    malformed_rows: int = 0
    first_bad_line: int | None = None
    first_bad_detail: str = ""
    torn_last_line: bool = False

    def record(self, line: int, detail: str) -> None:
        self.malformed_rows += 1
        if self.first_bad_line is None:
            self.first_bad_line, self.first_bad_detail = line, detail

    def messages(self) -> list[str]:
        found = []
        if self.malformed_rows:
            found.append(f"{self.malformed_rows} malformed row(s) skipped, the first at line "
                         f"{self.first_bad_line}: {self.first_bad_detail}")
        if self.torn_last_line:
            found.append("the last line is incomplete (the file is being written, or was cut "
                         "by a power loss) and was left out")
        return found

    def to_json(self) -> dict[str, Any]:
        return {"malformed_rows": self.malformed_rows, "first_bad_line": self.first_bad_line,
                "first_bad_detail": self.first_bad_detail or None,
                "torn_last_line": self.torn_last_line}


@dataclasses.dataclass(frozen=True)
class Chunk:
    """Consecutive rows, transposed: ``columns[k]`` holds the cells of the k-th selected
    column; ``start`` is the index (from 0) of the chunk's first row in the log."""

    start: int
    columns: list[tuple[str, ...]]

    @property
    def size(self) -> int:
        return len(self.columns[0]) if self.columns else 0


class LogReader:
    """Streams the rows of one log; :attr:`problems` fills in as rows are read."""

    def __init__(self, info: LogInfo) -> None:
        self.info = info
        self.problems = ReadProblems()
        self._last_line_complete = True

    def _blocks(self, handle: Any) -> Iterator[list[str]]:
        # lines a block at a time (the csv module takes them through a C-level chain), so
        # the per-line cost is the parser's alone; the last line read tells a torn end
        while True:
            lines = handle.readlines(READ_HINT)
            if not lines:
                return
            self._last_line_complete = lines[-1].endswith("\n")
            yield lines

    def rows(self) -> Iterator[list[str]]:
        """Every complete, well-formed row as a list of cells, in file order."""
        width = len(self.info.columns)
        self.problems = ReadProblems()
        try:
            handle = self.info.path.open(newline="", encoding="utf-8", errors="replace")
        except OSError as exc:
            raise LogError(f"cannot read {self.info.path}: {exc.strerror or exc}") from None
        with handle:
            reader = csv.reader(itertools.chain.from_iterable(self._blocks(handle)),
                                delimiter=self.info.delimiter)
            try:
                next(reader)  # the header, already parsed into info.columns
            except (StopIteration, csv.Error):
                return
            pending: tuple[list[str], int] | None = None
            while True:
                try:
                    for row in reader:
                        if pending is not None:
                            if len(pending[0]) == width:
                                yield pending[0]
                            else:
                                self._bad(pending, width)
                        pending = (row, reader.line_num)
                except csv.Error as exc:
                    self.problems.record(reader.line_num, str(exc))
                    continue
                break
            if pending is not None:
                if not self._last_line_complete:
                    self.problems.torn_last_line = True
                elif len(pending[0]) == width:
                    yield pending[0]
                else:
                    self._bad(pending, width)

    def _bad(self, pending: tuple[list[str], int], width: int) -> None:
        row, line = pending
        self.problems.record(line, f"{len(row)} cells where the header has {width}")

    def chunks(self, names: Sequence[str] | None = None, size: int = CHUNK_ROWS
               ) -> Iterator[Chunk]:
        """The rows ``size`` at a time, transposed, holding only the columns ``names`` (every
        column when None) in that order."""
        header = [c.name for c in self.info.columns]
        try:
            wanted = list(range(len(header))) if names is None else [header.index(n)
                                                                    for n in names]
        except ValueError:
            missing = [n for n in names or () if n not in header]
            raise LogError(f"{self.info.name} has no column {missing[0]!r}") from None
        start = 0
        batch: list[list[str]] = []
        for row in self.rows():
            batch.append(row)
            if len(batch) >= size:
                yield _transpose(start, batch, wanted)
                start += len(batch)
                batch = []
        if batch:
            yield _transpose(start, batch, wanted)


def _transpose(start: int, batch: list[list[str]], wanted: list[int]) -> Chunk:
    columns = list(zip(*batch, strict=True))
    return Chunk(start, [columns[i] for i in wanted])


# --- cells to values ----------------------------------------------------------------------------


def parse_cell(text: str, kind: str) -> Any:
    """One non-empty cell as a value of the column's type; raises ValueError when it is not
    one (a non-finite float included: the logger never writes one)."""
    if kind == "float":
        value = float(text)
        if not math.isfinite(value):
            raise ValueError(f"{text!r} is not a finite number")
        return value
    if kind == "int":
        if INT_CELL.match(text):
            return int(text)
        number = float(text)
        if not number.is_integer():
            raise ValueError(f"{text!r} is not an integer")
        return int(number)
    if kind == "bool":
        try:
            return BOOL_CELLS[text]
        except KeyError:
            raise ValueError(f"{text!r} is not true or false") from None
    return text


def converter(kind: str) -> Callable[[str], Any]:
    """A fast cell parser for a column of type ``kind`` (float, int, bool, str)."""
    if kind == "float":
        return float
    if kind == "int":
        return int
    if kind == "bool":
        return BOOL_CELLS.__getitem__
    return str


def parse_column(cells: Sequence[str], kind: str) -> tuple[list[Any], list[tuple[int, str]]]:
    """The non-empty cells' values in order, and ``(position, text)`` of cells that are not
    of type ``kind`` (left out of the values).

    The common case, every cell valid, runs at C speed; only a column with a bad cell is
    parsed again one cell at a time.
    """
    if kind == "str":
        return [c for c in cells if c], []
    try:
        values = list(map(converter(kind), filter(None, cells)))
    except (ValueError, KeyError):
        values = None
    if values is not None and (kind != "float" or all(map(math.isfinite, values))):
        return values, []
    values, bad = [], []
    for position, text in enumerate(cells):
        if not text:
            continue
        try:
            values.append(parse_cell(text, kind))
        except ValueError:
            bad.append((position, text))
    return values, bad


def infer_type(cells: Sequence[str]) -> str:
    """The narrowest type that every non-empty cell fits: bool, int, float or str
    (``""`` when there is no value to tell)."""
    present = [c for c in cells if c]
    if not present:
        return ""
    if all(c in BOOL_CELLS for c in present):
        return "bool"
    if all(INT_CELL.match(c) for c in present):
        return "int"
    try:
        values = list(map(float, present))
    except ValueError:
        return "str"
    return "float" if all(map(math.isfinite, values)) else "str"


_WIDER = {"": 0, "bool": 1, "int": 2, "float": 3, "str": 4}


def _join(a: str, b: str) -> str:
    if "" in (a, b):
        return a or b
    if a == b:
        return a
    if "bool" in (a, b):
        return "str"  # true/false mixed with numbers is text
    return max(a, b, key=_WIDER.__getitem__)


def infer_types(info: LogInfo) -> LogInfo:
    """``info`` with the type of every column whose type is unknown (a sidecar rebuilt from the
    header, or none): the type its source declares (the installed plugin, pymavlink), so one
    column has one type in every file; else inferred from all of its values, float for a column
    without any value."""
    from companion_core.logs.declared import declared_types

    declared = declared_types(info, [c for c in info.columns if not c.type])
    if declared:
        info = dataclasses.replace(info, columns=[
            dataclasses.replace(c, type=declared[c.name]) if c.name in declared else c
            for c in info.columns])
    unknown = [c.name for c in info.columns if not c.type]
    if not unknown:
        return info
    found = dict.fromkeys(unknown, "")
    for chunk in LogReader(info).chunks(unknown):
        for name, cells in zip(unknown, chunk.columns, strict=True):
            found[name] = _join(found[name], infer_type(cells))
    columns: list[ColumnInfo] = [
        dataclasses.replace(c, type=found[c.name] or "float") if c.name in found else c
        for c in info.columns
    ]
    return dataclasses.replace(info, columns=columns)



def floats(cells: Sequence[str], kind: str) -> list[float]:
    """Every cell as a float, NaN where it is empty or not a number (for plotting); a bool
    column gives 1.0 and 0.0."""
    if kind == "bool":
        return [1.0 if c == "true" else 0.0 if c == "false" else math.nan for c in cells]
    try:
        return [float(c) if c else math.nan for c in cells]
    except ValueError:
        found = []
        for cell in cells:
            try:
                found.append(float(cell) if cell else math.nan)
            except ValueError:
                found.append(math.nan)
        return found
