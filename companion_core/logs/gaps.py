"""Gaps in a log: runs of rows, as row ranges and as spans of time.

Four kinds, each read from the file itself:

* **link lost**: rows whose ``state`` is ``link_lost`` (the autopilot went silent; the sensors
  kept logging, the MAVLink cells are empty);
* **sensor faults**: rows where *every* column of a sensor is empty. The logger empties a
  sensor's cells once its latest reading is older than its ``stale_after``, so this is a
  sensor that was not delivering: not found yet, failing, unplugged, stuck. The empty rows at
  the start of a log that end within the sensor's ``stale_after`` are its **start-up** (the
  first conversion, an SCD4x's 5 s first measurement), not a fault;
* **stale spans**: empty cells not explained by the two above: a MAVLink message that stopped
  arriving (or had not arrived yet) while the link was up, or a single field without a value
  while the rest of its group had one;
* **missing rows**: the time between two rows is more than 1.5 periods (rows the logger could
  not write, e.g. a stalled disk).

A span runs from the first row without a value to the row where the value is back (or to the
last row, when it never came back), so its duration is the time without data.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import operator
from array import array
from collections.abc import Iterator, Sequence
from typing import Any, Literal, TypeVar, overload

RowRange = tuple[int, int]
"""First and last row (inclusive), counted from 0."""

FaultKind = Literal["never", "no_data_yet", "dropout", "lost", "start_up"]

FAULT_TEXT = {
    "never": "no data at all",
    "no_data_yet": "no data yet at the start",
    "dropout": "no data",
    "lost": "no data until the end",
    "start_up": "first value",
}


class Runs:
    """Collects row indexes (in increasing order) into runs of consecutive rows."""

    def __init__(self) -> None:
        self.ranges: list[RowRange] = []
        self._first: int | None = None
        self._last = -2

    def add(self, index: int) -> None:
        if index == self._last + 1 and self._first is not None:
            self._last = index
            return
        self._close()
        self._first = self._last = index

    def add_many(self, base: int, positions: list[int]) -> None:
        """Rows ``base + p`` for each position ``p`` (increasing)."""
        # add() inlined: a long log with scattered empty cells calls this for every one
        first, last, ranges = self._first, self._last, self.ranges
        for position in positions:
            index = base + position
            if index == last + 1 and first is not None:
                last = index
                continue
            if first is not None:
                ranges.append((first, last))
            first = last = index
        self._first, self._last = first, last

    def add_range(self, first: int, last: int) -> None:
        """Rows ``first`` to ``last`` inclusive, at once (a whole empty chunk)."""
        if first > last:
            return
        if self._first is not None and first == self._last + 1:
            self._last = last
            return
        self._close()
        self._first, self._last = first, last

    def _close(self) -> None:
        if self._first is not None:
            self.ranges.append((self._first, self._last))
        self._first, self._last = None, -2

    def finish(self) -> list[RowRange]:
        self._close()
        return self.ranges


def subtract(ranges: list[RowRange], cover: list[RowRange]) -> list[RowRange]:
    """The parts of ``ranges`` outside ``cover`` (both sorted, non-overlapping, inclusive)."""
    result: list[RowRange] = []
    k = 0
    for first, last in ranges:
        start = first
        while k < len(cover) and cover[k][1] < start:
            k += 1
        j = k
        while j < len(cover) and cover[j][0] <= last and start <= last:
            if cover[j][0] > start:
                result.append((start, cover[j][0] - 1))
            start = max(start, cover[j][1] + 1)
            j += 1
        if start <= last:
            result.append((start, last))
    return result


@dataclasses.dataclass(frozen=True)
class Span:
    """A run of rows and its time: ``start_s`` is the first row's ``time (s)``, ``end_s`` the
    time of the row after the run (the last row's own time when the run reaches the end)."""

    first_row: int
    last_row: int
    start_s: float
    end_s: float
    at_start: bool
    to_end: bool

    @property
    def rows(self) -> int:
        return self.last_row - self.first_row + 1

    @property
    def duration_s(self) -> float:
        return round(self.end_s - self.start_s, 3)

    def to_json(self) -> dict[str, Any]:
        """Rows numbered from 1, as people count them (the header is not a row)."""
        return {"start_s": self.start_s, "end_s": self.end_s, "duration_s": self.duration_s,
                "rows": self.rows, "first_row": self.first_row + 1,
                "last_row": self.last_row + 1, "at_start": self.at_start,
                "to_end": self.to_end}

    def text(self) -> str:
        until = "the end" if self.to_end else f"{self.end_s:.1f} s"
        return (f"{self.start_s:.1f} s to {until} ({self.duration_s:.1f} s, "
                f"{self.rows} row{'s' if self.rows != 1 else ''})")


T = TypeVar("T")


class LazySpans(Sequence[T]):
    """A sequence of spans built when looked at, equal to a list of the same spans.

    A long log with scattered empty cells has hundreds of thousands of runs (120,000 in an hour
    of the offline benchmark's log); a :class:`Span` object for each was most of what
    ``logs show`` held (40 MiB an hour), while all it lists are 20 per owner and counts."""

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Sequence):
            return NotImplemented
        return len(self) == len(other) and list(self) == list(other)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"{type(self).__name__}({len(self)} spans)"

    def _item(self, index: int) -> T:
        """The item at ``index``, 0 <= index < len(self)."""
        raise NotImplementedError

    @overload
    def __getitem__(self, index: int) -> T: ...
    @overload
    def __getitem__(self, index: slice) -> list[T]: ...
    def __getitem__(self, index: int | slice) -> T | list[T]:
        if isinstance(index, slice):
            return [self._item(k) for k in range(*index.indices(len(self)))]
        return self._item(range(len(self))[operator.index(index)])  # IndexError, negatives


class RangeSpans(LazySpans[Span]):
    """Row ranges (``ranges``, kept as they are) seen as spans of time."""

    def __init__(self, ranges: list[RowRange], times: Sequence[float]) -> None:
        self.ranges = ranges
        self.times = times

    def __len__(self) -> int:
        return len(self.ranges)

    def _item(self, index: int) -> Span:
        first, last = self.ranges[index]
        return span_of(first, last, self.times)

    def __iter__(self) -> Iterator[Span]:
        times = self.times
        for first, last in self.ranges:
            yield span_of(first, last, times)

    def longest_s(self) -> float | None:
        """The longest span's ``duration_s``, without building the spans."""
        times = self.times
        longest: float | None = None
        for first, last in self.ranges:
            duration = round(span_end(last, times) - times[first], 3)  # Span.duration_s
            if longest is None or duration > longest:
                longest = duration
        return longest


def spans(ranges: list[RowRange], times: Sequence[float]) -> RangeSpans:
    """Row ranges as spans of time, given every row's ``time (s)`` (built when looked at)."""
    return RangeSpans(ranges, times)


def span_end(last: int, times: Sequence[float]) -> float:
    """A span's ``end_s``: the time of the row after its ``last``, or of ``last`` at the end."""
    return times[last + 1] if last < len(times) - 1 else times[last]


def span_of(first: int, last: int, times: Sequence[float]) -> Span:
    """Rows ``first`` to ``last`` as a span of time, given every row's ``time (s)``."""
    return Span(first, last, times[first], span_end(last, times), first == 0,
                last == len(times) - 1)


def fault_kind(span: Span, stale_after_s: float | None = None) -> FaultKind:
    """What an empty span of a sensor is; ``stale_after_s`` tells a start-up from a fault
    (also in a log shorter than the sensor's first conversion)."""
    if span.at_start:
        if stale_after_s is not None and span.duration_s <= stale_after_s + 1e-6:
            return "start_up"
        return "never" if span.to_end else "no_data_yet"
    return "lost" if span.to_end else "dropout"


@dataclasses.dataclass(frozen=True)
class SensorFault:
    """A sensor with every cell empty for ``span``; ``health_at_end`` from the sidecar."""

    group: str
    kind: FaultKind
    span: Span
    health_at_end: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {"group": self.group, "kind": self.kind, "health_at_end": self.health_at_end,
                **self.span.to_json()}

    def text(self) -> str:
        if self.kind == "start_up" and self.span.to_end:
            return (f"{self.group}: no first value yet when the log ended "
                    f"{self.span.duration_s:.1f} s after it began (still starting up)")
        if self.kind == "start_up":
            return (f"{self.group}: first value after {self.span.duration_s:.1f} s "
                    f"({self.span.rows} row{'s' if self.span.rows != 1 else ''} before it)")
        return f"{self.group}: {FAULT_TEXT[self.kind]}, {self.span.text()}"


@dataclasses.dataclass(frozen=True)
class StaleSpan:
    """Empty cells of a whole message group (``column`` None) or of one column."""

    group: str
    column: str | None
    span: Span

    def to_json(self) -> dict[str, Any]:
        return {"group": self.group, "column": self.column, **self.span.to_json()}

    def text(self) -> str:
        what = self.column or f"{self.group} (every field)"
        return f"{what}: empty {self.span.text()}"


class StaleSpans(LazySpans[StaleSpan]):
    """Stale spans kept as ``(first row, group, column, last row)`` tuples, sorted, each
    :class:`StaleSpan` built when looked at."""

    def __init__(self, items: list[tuple[int, str, str, int]], times: Sequence[float]) -> None:
        items.sort()
        self.items = items
        self.times = times

    def __len__(self) -> int:
        return len(self.items)

    def _item(self, index: int) -> StaleSpan:
        first, group, column, last = self.items[index]
        return StaleSpan(group, column or None, span_of(first, last, self.times))

    def __iter__(self) -> Iterator[StaleSpan]:
        return map(self._item, range(len(self.items)))


@dataclasses.dataclass(frozen=True)
class RowGap:
    """Rows missing between row ``after_row`` (from 0) and the next: ``gap_s`` apart where
    ``period_s`` was expected."""

    after_row: int
    after_s: float
    before_s: float
    missing_rows: int

    @property
    def gap_s(self) -> float:
        return round(self.before_s - self.after_s, 3)

    def to_json(self) -> dict[str, Any]:
        return {"after_row": self.after_row + 1, "after_s": self.after_s,
                "before_s": self.before_s, "gap_s": self.gap_s,
                "missing_rows": self.missing_rows}

    def text(self) -> str:
        return (f"{self.missing_rows} row(s) missing between {self.after_s:.1f} s and "
                f"{self.before_s:.1f} s ({self.gap_s:.2f} s apart)")


def row_period(rate_hz: float | None, times: Sequence[float]) -> float | None:
    """Seconds between rows: from the sidecar's rate, else the median spacing of the first
    thousand rows."""
    if rate_hz:
        return 1.0 / rate_hz
    steps = sorted(b - a for a, b in itertools.pairwise(times[:1001])
                   if math.isfinite(b - a) and b > a)
    return steps[len(steps) // 2] if steps else None


def row_gaps(times: array[float], period_s: float | None) -> list[RowGap]:
    """Consecutive rows more than 1.5 periods apart."""
    if period_s is None or period_s <= 0 or len(times) < 2:
        return []
    limit = 1.5 * period_s
    found = []
    previous = times[0]
    for index in range(1, len(times)):
        now = times[index]
        if now - previous > limit:
            missing = max(round((now - previous) / period_s) - 1, 1)
            found.append(RowGap(index - 1, previous, now, missing))
        previous = now
    return found
