"""``companion logs show`` through pyarrow: the summary of :mod:`companion_core.logs.stats`,
a column at a time in C, for a log that reads cleanly (:mod:`companion_core.logs.arrow_csv`).

The result is the Python pass's, value for value and so character for character in the text
and the JSON. Where the Python pass's answer depends on how it goes through the rows, this
goes the same way:

* the rows in the same chunks of :data:`~companion_core.logs.reader.CHUNK_ROWS`: a float
  column's total is the ``math.fsum`` of each chunk added chunk after chunk, and a text
  column's distinct values are no longer collected after the chunk that reaches
  :data:`~companion_core.logs.stats.MAX_DISTINCT`;
* of equal values the first is kept as minimum or maximum (``0.0`` or ``-0.0``), and of
  equal gap durations the first as the longest;
* every row of the log is in the same order, and the gaps are found on the same rows.

Gaps are kept as arrays of first and last rows (a log with scattered empty cells has a
hundred thousand of them); a :class:`~companion_core.logs.gaps.Span` is built when one is
looked at. ``tests/logs/test_arrow_stats.py`` generates logs and compares both passes.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from companion_core.logs.arrow_csv import NotClean, clean_batches
from companion_core.logs.gaps import (
    LazySpans,
    RowGap,
    SensorFault,
    Span,
    StaleSpan,
    fault_kind,
    row_period,
    span_of,
    spans,
)
from companion_core.logs.model import LINK_LOST, STATE, TIME, LogInfo
from companion_core.logs.reader import CHUNK_ROWS, ReadProblems
from companion_core.logs.stats import (
    MAX_DISTINCT,
    ColumnSummary,
    Summary,
    column_groups,
    log_duration,
)

UNIT_CHUNKS = 16
"""Chunks read into one table before its columns are summarized: large enough that the cost
of each call into numpy or pyarrow is spread over many rows, small enough for a Pi's memory
(16,384 rows of 150 columns, about 20 MB; the last table up to a quarter more)."""

INT64_SAFE = 2**63
STATE_ORDER_LIMIT = 64
"""Distinct states whose order of first appearance is looked up one by one; a ``state``
column with more (not one the logger writes) is counted in Python, in the same order."""

Runs = tuple[np.ndarray, np.ndarray]
"""First and last rows (inclusive, from 0) of runs of rows, as two int64 arrays."""


class SpanArray(LazySpans[Span]):
    """Spans held as arrays of first and last rows; a :class:`Span` is built when asked for."""

    def __init__(self, runs: Runs, times: list[float]) -> None:
        self.first, self.last = runs
        self.times = times

    def __len__(self) -> int:
        return len(self.first)

    def _item(self, index: int) -> Span:
        return span_of(int(self.first[index]), int(self.last[index]), self.times)

    def __iter__(self) -> Iterator[Span]:
        for first, last in zip(self.first.tolist(), self.last.tolist(), strict=True):
            yield span_of(first, last, self.times)


class StaleArray(LazySpans[StaleSpan]):
    """Stale spans, the runs of each owner (a (group, column) pair of ``owners``) as arrays.
    Seen as a sequence, they are in the Python pass's order (first row, group, column),
    sorted at the first look; :meth:`per_owner`, all that the text and the JSON need, does
    without sorting them."""

    def __init__(self, parts: list[Runs], owners: list[tuple[str, str | None]],
                 times: list[float]) -> None:
        self.parts = parts
        self.owners = owners
        self.times = times
        ordered = sorted(range(len(owners)), key=lambda o: (owners[o][0], owners[o][1] or ""))
        self.rank = [0] * len(owners)
        for position, index in enumerate(ordered):
            self.rank[index] = position
        self._length = sum(len(first) for first, _ in parts)
        self._sorted: tuple[list[int], list[int], list[int]] | None = None

    def __len__(self) -> int:
        return self._length

    def _span(self, owner: int, first: int, last: int) -> StaleSpan:
        group, column = self.owners[owner]
        return StaleSpan(group, column, span_of(first, last, self.times))

    def _in_order(self) -> tuple[list[int], list[int], list[int]]:
        if self._sorted is None:
            first = np.concatenate([f for f, _ in self.parts]) if self.parts else _EMPTY[0]
            last = np.concatenate([lst for _, lst in self.parts]) if self.parts else _EMPTY[1]
            owner = np.repeat(np.arange(len(self.parts)), [len(f) for f, _ in self.parts])
            # one key, first row then owner; the stable sort merges the owners' sorted runs
            key = first * max(len(self.parts), 1) + np.asarray(self.rank, dtype=np.int64)[
                owner] if len(first) else first
            order = np.argsort(key, kind="stable")
            self._sorted = (first[order].tolist(), last[order].tolist(),
                            owner[order].tolist())
        return self._sorted

    def _item(self, index: int) -> StaleSpan:
        first, last, owner = self._in_order()
        return self._span(owner[index], first[index], last[index])

    def __iter__(self) -> Iterator[StaleSpan]:
        first, last, owner = self._in_order()
        return (self._span(o, f, lst) for f, lst, o in zip(first, last, owner, strict=True))

    def per_owner(self, owner: Callable[[StaleSpan], str], limit: int
                  ) -> tuple[list[StaleSpan], dict[str, int]]:
        """:func:`companion_core.logs.stats.first_per_owner` of these spans, building only
        the spans listed (``owner`` is asked once per (group, column), of its first span)."""
        members: dict[str, list[int]] = {}
        for index, (first, last) in enumerate(self.parts):
            who = owner(self._span(index, int(first[0]), int(last[0])))
            members.setdefault(who, []).append(index)
        listed: list[tuple[int, int, int, int]] = []
        counts: dict[str, int] = {}
        appears: dict[str, tuple[int, int]] = {}
        for who, indexes in members.items():
            # an owner's first spans in the Python pass's order (first row, then rank)
            firsts = sorted((f, self.rank[k], k, lst) for k in indexes
                            for f, lst in zip(self.parts[k][0][:limit].tolist(),
                                              self.parts[k][1][:limit].tolist(), strict=True))
            listed += firsts[:limit]
            counts[who] = sum(len(self.parts[k][0]) for k in indexes)
            appears[who] = firsts[0][:2]
        listed.sort()
        return ([self._span(k, f, lst) for f, _, k, lst in listed],
                {who: counts[who] for who in sorted(counts, key=appears.__getitem__)})


# --- reading ------------------------------------------------------------------------------------


def _units(batches: Iterable[Any]) -> Iterator[Any]:
    """The batches regrouped into tables of whole chunks (the last one may end with a part
    of one), so a chunk never straddles two tables. A rest shorter than a quarter of a
    table joins the table before it rather than making one of its own (a one-hour log at
    5 Hz is then one table)."""
    size = CHUNK_ROWS * UNIT_CHUNKS
    held = None  # the last whole table, until the rest is known to be more than a short tail
    pending: list[Any] = []
    count = 0
    for batch in batches:
        pending.append(batch)
        count += batch.num_rows
        if held is not None and count > size // 4:
            yield held
            held = None
        if held is None and count >= size:
            table = pa.Table.from_batches(pending)
            whole = count - count % CHUNK_ROWS
            held = table.slice(0, whole)
            rest = table.slice(whole)
            pending, count = rest.to_batches(), rest.num_rows
    if held is not None and count:
        yield pa.concat_tables([held, pa.Table.from_batches(pending)])
    elif held is not None:
        yield held
    elif count:
        yield pa.Table.from_batches(pending)


def _runs_of(mask: np.ndarray, base: int) -> Runs:
    """The runs of True in ``mask``, as rows from ``base``."""
    changes = np.flatnonzero(mask[1:] != mask[:-1]) + 1
    bounds = np.empty(len(changes) + 2, dtype=np.int64)
    bounds[0], bounds[-1] = 0, len(mask)
    bounds[1:-1] = changes
    # stretches of equal values between the bounds alternate; the first is mask[0]'s
    odd = 0 if mask[0] else 1
    return bounds[odd:-1:2] + base, bounds[odd + 1::2] - 1 + base


def _runs_at(rows: np.ndarray, base: int) -> Runs:
    """The runs of consecutive rows in ``rows`` (increasing), as rows from ``base``."""
    if not len(rows):
        return _EMPTY
    breaks = np.flatnonzero(rows[1:] - rows[:-1] != 1)
    starts = np.empty(len(breaks) + 1, dtype=np.int64)
    starts[0] = 0
    starts[1:] = breaks + 1
    ends = np.empty(len(breaks) + 1, dtype=np.int64)
    ends[:-1] = breaks
    ends[-1] = len(rows) - 1
    return rows[starts] + base, rows[ends] + base


def _subtract(runs: Runs, cover: Runs) -> Runs:
    """:func:`companion_core.logs.gaps.subtract` on arrays: the parts of ``runs`` outside
    ``cover`` (both sorted, disjoint, inclusive)."""
    if not len(runs[0]) or not len(cover[0]):
        return runs
    # the rows outside cover: before its first run, between its runs, after its last
    outside_first = np.concatenate(([np.iinfo(np.int64).min], cover[1] + 1))
    outside_last = np.concatenate((cover[0] - 1, [np.iinfo(np.int64).max]))
    keep = outside_first <= outside_last
    outside_first, outside_last = outside_first[keep], outside_last[keep]
    # each run meets the outside stretches lo..hi-1: every meeting is one part
    lo = np.searchsorted(outside_last, runs[0], side="left")
    hi = np.searchsorted(outside_first, runs[1], side="right")
    meetings = hi - lo
    which = np.repeat(np.arange(len(lo)), meetings)
    stretch = np.arange(len(which)) - np.repeat(np.cumsum(meetings) - meetings - lo, meetings)
    return (np.maximum(runs[0][which], outside_first[stretch]),
            np.minimum(runs[1][which], outside_last[stretch]))


def _union(a: Runs, b: Runs) -> Runs:
    """Rows in either, as runs (runs that touch become one)."""
    if not len(b[0]):
        return a
    if not len(a[0]):
        return b
    first = np.concatenate((a[0], b[0]))
    last = np.concatenate((a[1], b[1]))
    order = np.argsort(first, kind="stable")
    first, last = first[order], last[order]
    reach = np.maximum.accumulate(last)
    new = np.ones(len(first), dtype=bool)
    new[1:] = first[1:] > reach[:-1] + 1
    starts = np.flatnonzero(new)
    return first[starts], np.maximum.reduceat(last, starts)


_EMPTY: Runs = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))


class _RunList:
    """Runs collected table by table; runs that meet at a table's edge become one."""

    def __init__(self) -> None:
        self.parts: list[Runs] = []

    def add(self, runs: Runs) -> None:
        if len(runs[0]):
            self.parts.append(runs)

    def finish(self) -> Runs:
        if not self.parts:
            return _EMPTY
        if len(self.parts) > 1:
            first = np.concatenate([p[0] for p in self.parts])
            last = np.concatenate([p[1] for p in self.parts])
            if any(a[1][-1] + 1 == b[0][0] for a, b in itertools.pairwise(self.parts)):
                new = np.ones(len(first), dtype=bool)
                new[1:] = first[1:] != last[:-1] + 1
                first, last = first[new], last[np.append(new[1:], True)]
            self.parts = [(first, last)]
        return self.parts[0]


SPREAD = 11
"""2**SPREAD is at least a chunk's number of values plus 2 (see chunk_fsums)."""
LEFT_PER_PASS = 42
"""Bits of a value below the grid of one pass of chunk_fsums: 53 - SPREAD."""
PASSES = 4


def chunk_fsums(grid: np.ndarray, top: float, high: np.ndarray | None = None
                ) -> list[float] | None:
    """``math.fsum`` of each row of ``grid`` (finite floats, at most ``top`` in magnitude), to
    the last bit, or None when the values are too large for the method (above 2**1000:
    math.fsum itself may overflow on them). ``grid`` is used up.

    Each pass splits every value exactly into a high part on a grid coarse enough that a
    row's high parts add up without rounding (numpy's sum of them is exact) and the rest
    (Rump, Ogita and Oishi, "Accurate floating-point summation", ExtractVector): with
    ``sigma`` a power of two at least 2**SPREAD times every ``|x|``, ``q = (sigma + x) -
    sigma`` and ``x - q`` are exact and ``|x - q| <= 2**-53 * sigma``. Each pass takes about 42
    bits off the values; the few values left after the last go to math.fsum with the exact
    sums of the passes. math.fsum rounds the exact sum of what it is given, so this is
    math.fsum of the row. ``high``, of the shape of ``grid``, is room to work in.
    """
    if grid.shape[1] > 2**SPREAD - 2:
        raise ValueError("a row of chunk_fsums holds at most 2**SPREAD - 2 values")
    if top > 2.0**1000:
        return None  # sigma would overflow
    sigma = math.ldexp(1.0, math.frexp(top)[1] + SPREAD)
    high = np.empty_like(grid) if high is None else high
    parts = []
    for _ in range(PASSES):
        np.add(grid, sigma, out=high)
        high -= sigma
        grid -= high
        parts.append(high.sum(axis=1))
        sigma = math.ldexp(sigma, -LEFT_PER_PASS)
        if sigma == 0.0 or not grid.any():
            break  # below the smallest float, what is left goes to math.fsum as it is
    terms: list[list[float]] = np.stack(parts, axis=1).tolist()
    for row in np.flatnonzero(np.count_nonzero(grid, axis=1)).tolist():
        rest = grid[row]
        terms[row] += rest[rest != 0.0].tolist()
    return [math.fsum(t) for t in terms]


def _first_of_equal(values: np.ndarray, found: float) -> float:
    """``found`` (the minimum or maximum), or when it is zero the first zero of ``values``:
    Python's min and max keep the first of equal values, and 0.0 == -0.0."""
    if found != 0.0:
        return found
    return float(values[int(np.argmax(values == 0.0))])


def _one_chunk(cells: Any) -> Any:
    """A table's column (a ChunkedArray) as one Array; an Array as it is."""
    if not isinstance(cells, pa.ChunkedArray):
        return cells
    return cells.combine_chunks() if cells.num_chunks != 1 else cells.chunk(0)


def _numbers_of(cells: Any) -> np.ndarray:
    """A float64 or int64 column's values buffer as numpy sees it, read only: an empty
    cell's slot holds no value. (pyarrow's to_numpy() would import pandas.)"""
    cells = _one_chunk(cells)
    dtype = np.float64 if pa.types.is_floating(cells.type) else np.int64
    return np.frombuffer(cells.buffers()[1], dtype=dtype, count=len(cells),
                         offset=cells.offset * 8)


def _bits(buffer: Any, offset: int, length: int) -> np.ndarray:
    """An Arrow bitmap (validity, or a bool column's values) as one bool per row."""
    packed = np.frombuffer(buffer, dtype=np.uint8)
    return np.unpackbits(packed, count=offset + length, bitorder="little")[offset:].view(bool)


class _Workspace:
    """Two tables of chunks reused from column to column: a fresh array of 128 KiB or more
    is mapped and unmapped by the C library each time, which costs more than the sums."""

    def __init__(self) -> None:
        self._room = np.zeros((2, 0))

    def tables(self, chunks: int) -> tuple[np.ndarray, np.ndarray]:
        """A zeroed table of ``chunks`` rows of CHUNK_ROWS, and one to work in."""
        size = chunks * CHUNK_ROWS
        if self._room.shape[1] < size:
            self._room = np.zeros((2, size))
        grid = self._room[0, :size].reshape(chunks, CHUNK_ROWS)
        grid.fill(0.0)
        return grid, self._room[1, :size].reshape(chunks, CHUNK_ROWS)


class _Column:
    """The running statistics of one column, a table at a time."""

    def __init__(self, summary: ColumnSummary) -> None:
        self.summary = summary
        self.gaps = _RunList()
        self.seen: set[str] = set()

    def add(self, cells: Any, base: int, work: _Workspace) -> np.ndarray | None:
        """Add a table's cells (rows from ``base``); returns where they are empty (None when
        no cell is)."""
        summary = self.summary
        cells = _one_chunk(cells)
        rows, nulls = len(cells), cells.null_count
        summary.missing += nulls
        buffers = cells.buffers()
        empty = ~_bits(buffers[0], cells.offset, rows) if nulls else None
        kind = summary.column.type
        if kind == "str":
            self._texts(cells)
        elif kind == "bool":
            self._bools(_bits(buffers[1], cells.offset, rows), empty)
        else:
            values = _numbers_of(cells)  # an empty cell's slot is left out below
            if kind == "float":
                self._floats(values, empty, rows, work)
            else:
                self._ints(values if empty is None else values[~empty])
        if empty is not None:
            self.gaps.add(_runs_of(empty, base))
        return empty

    def _extremes(self, low: Any, high: Any, count: int) -> None:
        summary = self.summary
        summary.count += count
        summary.minimum = low if summary.minimum is None else min(summary.minimum, low)
        summary.maximum = high if summary.maximum is None else max(summary.maximum, high)

    def _floats(self, values: np.ndarray, empty: np.ndarray | None, rows: int,
                work: _Workspace) -> None:
        valid = None if empty is None else ~empty
        present = values if valid is None else values[valid]
        if not len(present):
            return
        low, high = float(present.min()), float(present.max())
        if not (math.isfinite(low) and math.isfinite(high)):
            raise NotClean  # a NaN or an inf read from the file: invalid for the Python reader
        self._extremes(_first_of_equal(present, low), _first_of_equal(present, high),
                       len(present))
        # the chunks as rows of a table, empty cells and the last chunk's missing rows zero
        chunks = -(-rows // CHUNK_ROWS)
        grid, room = work.tables(chunks)
        flat = grid.reshape(-1)[:rows]
        if valid is None:
            flat[:] = values
            counts = [CHUNK_ROWS] * (chunks - 1) + [rows - (chunks - 1) * CHUNK_ROWS]
        else:
            np.copyto(flat, values, where=valid)
            padded = np.zeros(chunks * CHUNK_ROWS, dtype=bool)
            padded[:rows] = valid
            counts = np.count_nonzero(padded.reshape(chunks, CHUNK_ROWS), axis=1).tolist()
        sums = chunk_fsums(grid, max(-low, high), room)
        summary = self.summary
        for chunk, count in enumerate(counts):
            if not count:
                continue  # a chunk without a value adds nothing, as in stats._update
            total = 0.0 if sums is None else sums[chunk]
            if total == 0.0:
                # math.fsum itself: its overflow error, and the sign of a zero sum
                part = slice(chunk * CHUNK_ROWS, (chunk + 1) * CHUNK_ROWS)
                cells = values[part] if valid is None else values[part][valid[part]]
                total = math.fsum(cells.tolist())
            summary.total += total

    def _ints(self, values: np.ndarray) -> None:
        """Exact sums, as Python ints (an int64 sum that could wrap is done in Python)."""
        if not len(values):
            return
        low, high = int(values.min()), int(values.max())
        self._extremes(low, high, len(values))
        if max(abs(low), abs(high)) * len(values) < INT64_SAFE:
            self.summary.total += int(values.sum())
        else:
            self.summary.total += sum(values.tolist())

    def _bools(self, values: np.ndarray, empty: np.ndarray | None) -> None:
        present = values if empty is None else values[~empty]
        if not len(present):
            return
        trues = int(np.count_nonzero(present))
        # min and max of Python bools: False below True
        self._extremes(trues == len(present), trues > 0, len(present))
        self.summary.total += trues

    def _texts(self, cells: Any) -> None:
        summary = self.summary
        summary.count += len(cells) - cells.null_count
        seen = self.seen
        for start in range(0, len(cells), CHUNK_ROWS):
            if len(seen) >= MAX_DISTINCT:
                break  # as stats._update: no more texts collected after this chunk
            seen.update(pc.unique(cells.slice(start, CHUNK_ROWS)).to_pylist())
            seen.discard(None)
        summary.distinct = len(seen)


def _rows_where(flags: Any) -> np.ndarray:
    """The rows where a bool Array is true (not empty, not false)."""
    found = pc.indices_nonzero(flags)
    return np.frombuffer(found.buffers()[1], dtype=np.uint64, count=len(found),
                         offset=found.offset * 8).astype(np.int64)


def _count_states(states: dict[str, int], cells: Any) -> np.ndarray:
    """Add a table's ``state`` cells to ``states`` (empty cells as ``""``), new states in the
    order they first appear, as collections.Counter adds them; returns the rows whose state
    is ``link_lost``.

    The values compared are pyarrow's own: a Python value would make pyarrow import pandas
    to convert it."""
    cells = _one_chunk(cells)
    counted = pc.value_counts(cells)
    values = counted.field("values")
    names = values.to_pylist()
    counts = counted.field("counts").to_pylist()
    if len(names) > STATE_ORDER_LIMIT:
        texts = ["" if state is None else state for state in cells.to_pylist()]
        for state in texts:
            states[state] = states.get(state, 0) + 1
        return np.flatnonzero(np.array(texts, dtype=object) == LINK_LOST)
    firsts = [int(_rows_where(pc.is_null(cells))[0]) if name is None
              else pc.index(cells, values[k]).as_py() for k, name in enumerate(names)]
    for _, name, count in sorted(zip(firsts, names, counts, strict=True)):
        state = "" if name is None else name
        states[state] = states.get(state, 0) + count
    if LINK_LOST not in names:
        return _EMPTY[0]
    return _rows_where(pc.equal(cells, values[names.index(LINK_LOST)]))


# --- the summary --------------------------------------------------------------------------------


def summarize_clean(info: LogInfo) -> Summary:
    """The summary of ``info`` (types known: after infer_types), identical to the Python
    pass's. Raises NotClean for a log that does not read cleanly, before or while reading."""
    columns = info.columns
    accs = [_Column(ColumnSummary(c)) for c in columns]
    names = [c.name for c in columns]
    time_index = names.index(TIME)
    state_index = names.index(STATE) if STATE in names else None
    groups = column_groups(columns)
    group_runs = {g: _RunList() for g in groups}
    link = _RunList()
    states: dict[str, int] = {}
    times_parts: list[np.ndarray] = []
    rows = 0

    work = _Workspace()
    for table in _units(clean_batches(pa, info)):
        empties = [acc.add(table.column(k), rows, work) for k, acc in enumerate(accs)]
        times_parts.append(_numbers_of(table.column(time_index)).copy())
        if state_index is not None:
            link.add(_runs_at(_count_states(states, table.column(state_index)), rows))
        for group, members in groups.items():
            found = [empties[k] for k in members]
            if any(e is None for e in found):
                continue
            # the empty rows of one member kept where every other is empty too: any member
            # gives the same rows, the one with the fewest empty cells the least work
            fewest = min(members, key=lambda k: accs[k].summary.missing)
            common = np.flatnonzero(empties[fewest])
            for empty in found:
                common = common[empty[common]]  # type: ignore[index]
            group_runs[group].add(_runs_at(common, rows))
        rows += table.num_rows

    times = np.concatenate(times_parts) if times_parts else np.zeros(0)
    moments: list[float] = times.tolist()
    for acc in accs:
        runs = acc.gaps.finish()
        acc.summary.gaps = SpanArray(runs, moments)
        acc.summary.longest_gap_s = _longest(runs, times)
    link_runs = link.finish()
    faults, stale = _classify(info, groups, group_runs, accs, link_runs, moments)
    period = row_period(info.rate_hz, moments[:1001])
    return Summary(
        info=info, rows=rows, duration_s=log_duration(moments), period_s=period,
        states=sorted(states.items(), key=lambda item: -item[1]),
        columns=[a.summary for a in accs], link_lost=spans(_pairs(link_runs), moments),
        sensor_faults=[f for f in faults if f.kind != "start_up"], stale=stale,
        missing_rows=_row_gaps(times, moments, period), problems=ReadProblems(),
        start_up=[f for f in faults if f.kind == "start_up"],
    )


def _pairs(runs: Runs) -> list[tuple[int, int]]:
    return list(zip(runs[0].tolist(), runs[1].tolist(), strict=True))


def _longest(runs: Runs, times: np.ndarray) -> float | None:
    """The largest :attr:`Span.duration_s` of the runs, as ``max()`` of them gives it."""
    first, last = runs
    if not len(first):
        return None
    durations = times[np.minimum(last + 1, len(times) - 1)] - times[first]
    longest = round(float(durations.max()), 3)  # round() keeps the order: max commutes
    if longest != 0.0:
        return longest
    # 0.0 and -0.0 are equal: max() keeps the first span that rounds to zero, and its sign
    for duration in durations.tolist():
        if round(duration, 3) == 0.0:
            return round(duration, 3)
    return longest  # not reached: the largest rounds to zero


def _row_gaps(times: np.ndarray, moments: list[float], period_s: float | None
              ) -> list[RowGap]:
    """:func:`companion_core.logs.gaps.row_gaps`, the comparison done by numpy."""
    if period_s is None or period_s <= 0 or len(moments) < 2:
        return []
    found = []
    for index in np.flatnonzero(np.diff(times) > 1.5 * period_s).tolist():
        previous, now = moments[index], moments[index + 1]
        found.append(RowGap(index, previous, now, max(round((now - previous) / period_s) - 1,
                                                      1)))
    return found


def _classify(
    info: LogInfo, groups: dict[str, list[int]], group_runs: dict[str, _RunList],
    accs: list[_Column], link_runs: Runs, moments: list[float],
) -> tuple[list[SensorFault], StaleArray]:
    """:func:`companion_core.logs.stats._classify` on arrays of runs."""
    health = {s.group: s.health for s in info.sensors}
    stale_after = {s.group: s.stale_after_s for s in info.sensors}
    faults: list[SensorFault] = []
    owners: list[tuple[str, str | None]] = []
    found: list[Runs] = []

    def stale(runs: Runs, group: str, column: str | None) -> None:
        if len(runs[0]):
            found.append(runs)
            owners.append((group, column))

    for group, members in groups.items():
        empty = group_runs[group].finish()
        if accs[members[0]].summary.column.kind == "sensor":
            faults += [SensorFault(group, fault_kind(s, stale_after.get(group)), s,
                                   health.get(group)) for s in spans(_pairs(empty), moments)]
            explained = empty
        else:
            # While the link is lost every MAVLink cell is empty: that is the link loss, not
            # a stale message; what remains is a message that stopped arriving with the link up
            stale(_subtract(empty, link_runs), group, None)
            explained = _union(empty, link_runs)
        for k in members:
            gaps = accs[k].summary.gaps
            assert isinstance(gaps, SpanArray)
            stale(_subtract((gaps.first, gaps.last), explained), group,
                  accs[k].summary.column.name)

    return faults, StaleArray(found, owners, moments)
