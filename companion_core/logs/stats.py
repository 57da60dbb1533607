"""``companion logs show``: per-column statistics and the gaps, in one streaming pass.

Memory stays small whatever the log's length: running sums per column, the runs of empty
rows, and one float per row for ``time (s)`` (to turn row ranges into seconds).

With pyarrow and numpy installed (the ``parquet`` extra), a log that reads cleanly is
summarized by :mod:`companion_core.logs.arrow_stats` instead, to the same result, ten times
faster once pyarrow is imported; every other log, and every log without the extra, by the
Python pass here.
"""

from __future__ import annotations

import collections
import dataclasses
import importlib
import itertools
import math
import operator
import sys
from array import array
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from companion_core.logs.gaps import (
    RangeSpans,
    RowGap,
    RowRange,
    Runs,
    SensorFault,
    Span,
    StaleSpan,
    StaleSpans,
    fault_kind,
    row_gaps,
    row_period,
    spans,
    subtract,
)
from companion_core.logs.model import LINK_LOST, STATE, TIME, ColumnInfo, LogInfo
from companion_core.logs.reader import (
    LogReader,
    ReadProblems,
    floats,
    infer_types,
    parse_column,
)

MAX_DISTINCT = 1000
"""Distinct values counted per text column before counting stops (``distinct`` is then a
lower bound)."""

ARROW_MIN_BYTES = 3_000_000
"""A log of this size or more is read through pyarrow when it is installed: importing pyarrow
costs about what the Python pass needs for a log this size (a quarter of a second of CPU on
the benchmark machine, see docs/performance.md). Once pyarrow is imported (the web page, an
export in the same process), every log is."""

LISTED_PER_OWNER = 20
"""At most this many spans are listed per sensor, group or column in the JSON; the rest are
counted in ``omitted``."""


@dataclasses.dataclass
class ColumnSummary:
    """Statistics of one column over the whole log.

    ``count`` cells with a value, ``missing`` empty cells, ``invalid`` cells that are not of
    the column's type (left out of the statistics). ``minimum``/``maximum``/``mean`` are in the
    column's unit (None for text, or without any value); for a bool column the mean is the
    share of ``true``. ``gaps`` are the column's runs of empty cells, whatever their cause,
    ``longest_gap_s`` the longest one's duration.
    """

    column: ColumnInfo
    count: int = 0
    missing: int = 0
    invalid: int = 0
    first_invalid: tuple[int, str] | None = None
    minimum: Any = None
    maximum: Any = None
    total: float | int = 0
    distinct: int | None = None
    gaps: Sequence[Span] = dataclasses.field(default_factory=list)
    longest_gap_s: float | None = None

    @property
    def mean(self) -> float | None:
        if not self.count or not self.column.numeric:
            return None
        return float(self.total) / self.count

    @property
    def missing_share(self) -> float:
        cells = self.count + self.missing + self.invalid
        return self.missing / cells if cells else 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            **self.column.to_json(),
            "count": self.count, "missing": self.missing,
            "missing_share": round(self.missing_share, 6),
            "invalid": self.invalid,
            "first_invalid": (None if self.first_invalid is None else
                              {"row": self.first_invalid[0] + 1, "text": self.first_invalid[1]}),
            "min": self.minimum, "max": self.maximum, "mean": self.mean,
            "distinct": self.distinct,
            "gaps": len(self.gaps), "longest_gap_s": self.longest_gap_s,
        }


@dataclasses.dataclass
class Summary:
    """Everything ``companion logs show`` reports about a log, read from its rows."""

    info: LogInfo
    rows: int
    duration_s: float | None
    period_s: float | None
    states: list[tuple[str, int]]
    columns: list[ColumnSummary]
    link_lost: Sequence[Span]
    sensor_faults: list[SensorFault]
    stale: Sequence[StaleSpan]
    missing_rows: list[RowGap]
    problems: ReadProblems
    start_up: list[SensorFault] = dataclasses.field(default_factory=list)
    """Sensors' empty rows at the start that end within their ``stale_after``: the first
    conversion, not a fault (kind ``start_up``)."""

    def to_json(self) -> dict[str, Any]:
        """The ``companion logs show --json`` document (schema 1)."""
        omitted: dict[str, int] = {}
        return {
            "schema": 1,
            "log": self.info.to_json(),
            "rows": self.rows,
            "duration_s": self.duration_s,
            "period_s": self.period_s,
            "states": [{"state": s, "rows": n, "share": round(n / self.rows, 6)}
                       for s, n in self.states],
            "columns": [c.to_json() for c in self.columns],
            "gaps": {
                "link_lost": _capped(self.link_lost, lambda s: "", omitted, "link_lost"),
                "start_up": [f.to_json() for f in self.start_up],
                "sensor_faults": _capped(self.sensor_faults, lambda f: f.group, omitted,
                                         "sensor_faults"),
                "stale": _capped(self.stale, lambda s: f"{s.group}|{s.column}", omitted,
                                 "stale"),
                "missing_rows": _capped(self.missing_rows, lambda g: "", omitted,
                                        "missing_rows"),
                "omitted": omitted,
            },
            "problems": {**self.problems.to_json(),
                         "invalid_cells": sum(c.invalid for c in self.columns),
                         "messages": self.messages()},
        }

    def messages(self) -> list[str]:
        found = self.problems.messages()
        for column in self.columns:
            if column.invalid and column.first_invalid is not None:
                row, text = column.first_invalid
                found.append(f"{column.column.name}: {column.invalid} cell(s) are not "
                             f"{column.column.type}, the first at row {row + 1}: {text!r}")
        return found


T = TypeVar("T")


def first_per_owner(items: Sequence[T], owner: Callable[[T], str], limit: int
                    ) -> tuple[list[T], dict[str, int]]:
    """The first ``limit`` items of each owner, in order, and how many items each owner has,
    owners in the order they first appear. ``owner`` depends on an item's group and column
    only. A sequence of arrow_stats, which holds its spans as arrays, answers itself
    (``per_owner``) without building an object per span."""
    fast = getattr(items, "per_owner", None)
    if fast is not None:
        return fast(owner, limit)  # type: ignore[no-any-return]
    listed = []
    counts: dict[str, int] = {}
    for item in items:
        who = owner(item)
        counts[who] = counts.get(who, 0) + 1
        if counts[who] <= limit:
            listed.append(item)
    return listed, counts


def _capped(items: Sequence[Any], owner: Any, omitted: dict[str, int], key: str
            ) -> list[dict[str, Any]]:
    listed, counts = first_per_owner(items, owner, LISTED_PER_OWNER)
    extra = sum(max(n - LISTED_PER_OWNER, 0) for n in counts.values())
    if extra:
        omitted[key] = extra
    return [item.to_json() for item in listed]


@dataclasses.dataclass
class _Acc:
    """Running statistics of one column."""

    summary: ColumnSummary
    runs: Runs = dataclasses.field(default_factory=Runs)
    seen: set[str] = dataclasses.field(default_factory=set)


_NONE: list[int] = []
_ALL: list[int] = [-1]


def summarize(info: LogInfo, *, arrow: bool = True) -> Summary:
    """Read the whole log once and summarize it. Raises LogError if it cannot be read.

    ``arrow``: through pyarrow's CSV reader when pyarrow and numpy are installed, the log
    reads cleanly and is worth pyarrow's import (:data:`ARROW_MIN_BYTES`): the same summary,
    faster. False always takes the Python pass.
    """
    info = infer_types(info)
    if arrow:
        summary = _through_arrow(info)
        if summary is not None:
            return summary
    reader = LogReader(info)
    columns = info.columns
    accs = [_Acc(ColumnSummary(c)) for c in columns]
    time_index = next(i for i, c in enumerate(columns) if c.name == TIME)
    state_index = next((i for i, c in enumerate(columns) if c.name == STATE), None)
    groups = column_groups(columns)
    group_runs = {g: Runs() for g in groups}
    link_runs = Runs()
    states: collections.Counter[str] = collections.Counter()
    times = array("d")
    rows = 0

    for chunk in reader.chunks():
        base, size = chunk.start, chunk.size
        rows += size
        empties: list[list[int]] = []
        for k, cells in enumerate(chunk.columns):
            acc = accs[k]
            blank = cells.count("")
            if blank == size:
                acc.runs.add_range(base, base + size - 1)
                empties.append(_ALL)
            elif blank:
                positions = list(itertools.compress(range(size), map(operator.not_, cells)))
                acc.runs.add_many(base, positions)
                empties.append(positions)
            else:
                empties.append(_NONE)
            _update(acc, cells, blank, base)
        times.extend(floats(chunk.columns[time_index], "float"))
        if state_index is not None:
            cells = chunk.columns[state_index]
            states.update(cells)
            if LINK_LOST in cells:
                link_runs.add_many(base, [i for i, s in enumerate(cells) if s == LINK_LOST])
        for group, members in groups.items():
            _group_empty(group_runs[group], [empties[k] for k in members], base, size)

    for acc in accs:
        gaps = spans(acc.runs.finish(), times)
        acc.summary.gaps = gaps
        acc.summary.longest_gap_s = gaps.longest_s()
    link_ranges = link_runs.finish()
    period = row_period(info.rate_hz, times)
    faults, stale = _classify(info, groups, group_runs, accs, link_ranges, times)
    return Summary(
        info=info, rows=rows, duration_s=log_duration(times), period_s=period,
        states=sorted(states.items(), key=lambda item: -item[1]),
        columns=[a.summary for a in accs], link_lost=spans(link_ranges, times),
        sensor_faults=[f for f in faults if f.kind != "start_up"], stale=stale,
        missing_rows=row_gaps(times, period), problems=reader.problems,
        start_up=[f for f in faults if f.kind == "start_up"],
    )


def _through_arrow(info: LogInfo) -> Summary | None:
    """The summary through pyarrow, or None: pyarrow or numpy missing, or a log that does not
    read cleanly (the Python pass reads it, and reports what it skips), or a small log while
    pyarrow is not imported yet."""
    if info.size < ARROW_MIN_BYTES and sys.modules.get("pyarrow") is None:
        return None
    try:
        # the parquet extra; then numpy, an optional dependency of pyarrow (never imported
        # without pyarrow)
        for module in ("pyarrow.csv", "pyarrow.compute", "numpy"):
            importlib.import_module(module)
    except ImportError:
        return None
    from companion_core.logs.arrow_csv import NotClean
    from companion_core.logs.arrow_stats import summarize_clean

    try:
        return summarize_clean(info)
    except NotClean:
        return None


def column_groups(columns: Sequence[ColumnInfo]) -> dict[str, list[int]]:
    """Each sensor or message group, in column order, with the indexes of its columns."""
    groups: dict[str, list[int]] = {}
    for k, column in enumerate(columns):
        if column.group is not None:
            groups.setdefault(column.group, []).append(k)
    return groups


def log_duration(times: Sequence[float]) -> float | None:
    """Seconds from the first row to the last, None without two finite times."""
    finite = [t for t in (times[0], times[-1]) if math.isfinite(t)] if len(times) else []
    return round(finite[-1] - finite[0], 3) if len(finite) == 2 else None


def _update(acc: _Acc, cells: tuple[str, ...], blank: int, base: int) -> None:
    summary = acc.summary
    summary.missing += blank
    kind = summary.column.type
    if kind == "str":
        summary.count += len(cells) - blank
        if len(acc.seen) < MAX_DISTINCT:
            acc.seen.update(cells)
            acc.seen.discard("")
        summary.distinct = len(acc.seen)
        return
    values, bad = parse_column(cells, kind)
    if bad:
        summary.invalid += len(bad)
        if summary.first_invalid is None:
            summary.first_invalid = (base + bad[0][0], bad[0][1])
    if not values:
        return
    summary.count += len(values)
    low, high = min(values), max(values)
    summary.minimum = low if summary.minimum is None else min(summary.minimum, low)
    summary.maximum = high if summary.maximum is None else max(summary.maximum, high)
    # ints add up exactly as Python ints; floats through fsum, so a long log's mean does not
    # drift with the order of additions
    summary.total += sum(values) if kind in ("int", "bool") else math.fsum(values)


def _group_empty(runs: Runs, members: list[list[int]], base: int, size: int) -> None:
    """Add the rows of this chunk where every column of the group is empty."""
    if any(m is _NONE for m in members):
        return
    partial = [m for m in members if m is not _ALL]
    if not partial:
        runs.add_range(base, base + size - 1)
        return
    common = set(min(partial, key=len))
    for other in partial:
        common.intersection_update(other)
    runs.add_many(base, sorted(common))


def _classify(
    info: LogInfo, groups: dict[str, list[int]], group_runs: dict[str, Runs], accs: list[_Acc],
    link_ranges: list[RowRange], times: array[float],
) -> tuple[list[SensorFault], Sequence[StaleSpan]]:
    health = {s.group: s.health for s in info.sensors}
    stale_after = {s.group: s.stale_after_s for s in info.sensors}
    faults: list[SensorFault] = []
    stale: list[tuple[int, str, str, int]] = []  # (first row, group, column, last row)
    for group, members in groups.items():
        empty = group_runs[group].finish()
        sensor = info.columns[members[0]].kind == "sensor"
        if sensor:
            faults += [SensorFault(group, fault_kind(s, stale_after.get(group)), s,
                                   health.get(group)) for s in spans(empty, times)]
            explained = empty
        else:
            # While the link is lost every MAVLink cell is empty: that is the link loss, not a
            # stale message; what remains is a message that stopped arriving with the link up.
            stale += [(first, group, "", last)
                      for first, last in subtract(empty, link_ranges)]
            explained = _union(empty, link_ranges)
        for k in members:
            column = accs[k].summary
            gaps = column.gaps
            own = (gaps.ranges if isinstance(gaps, RangeSpans)
                   else [(g.first_row, g.last_row) for g in gaps])
            name = column.column.name
            stale += [(first, group, name, last) for first, last in subtract(own, explained)]
    return faults, StaleSpans(stale, times)


def _union(a: list[RowRange], b: list[RowRange]) -> list[RowRange]:
    merged: list[RowRange] = []
    for first, last in sorted(a + b):
        if merged and first <= merged[-1][1] + 1:
            merged[-1] = (merged[-1][0], max(merged[-1][1], last))
        else:
            merged.append((first, last))
    return merged
