"""The row loop's deadlines, shared with the threads that feed it.

A reading taken between two rows is never written (a row holds the latest value), so the bus
workers and the telemetry source do their periodic work just before the rows that use it,
``lead`` seconds ahead of a deadline ``t0 + k/rate``: several sensors of a bus are then served in
one wake-up of its thread, the MAVLink receive thread reads once per row, and a value in a row
is as fresh as the work allows (``lead`` old, not up to a period). Until the row loop has
started (``origin`` unset) nothing is aligned.
"""

from __future__ import annotations

import math

BUS_LEAD = 0.04
"""Seconds before a row that a bus worker's aligned reads start: room for conversions (an SHTC3
measures for 12 ms, an MPR for 5 ms; their waits overlap, see :meth:`BusWorker.wait`)."""
LINK_LEAD = 0.01
"""Seconds before a row that the MAVLink receive thread reads what arrived."""
MULTIPLE_TOLERANCE = 0.01
"""A period within this fraction of a whole number of row periods is aligned to the rows."""


class RowSchedule:
    """Deadlines ``origin + k * period`` of the row loop (monotonic seconds)."""

    def __init__(self, period: float) -> None:
        if not period > 0:
            raise ValueError(f"the row period must be positive, not {period!r}")
        self.period = period
        self.origin: float | None = None

    def start(self, origin: float) -> None:
        """The row loop's first deadline is ``origin``."""
        self.origin = origin

    @property
    def started(self) -> bool:
        return self.origin is not None

    def aligns(self, period: float) -> bool:
        """True when work every ``period`` seconds fits the rows: a whole number of row
        periods (a 1 s sensor with rows at 5 Hz), never a fraction of one."""
        rows = period / self.period
        whole = round(rows)
        return whole >= 1 and abs(rows - whole) <= MULTIPLE_TOLERANCE * whole

    def nearest(self, when: float, lead: float) -> float:
        """The deadline minus ``lead`` nearest to ``when`` (``when`` itself before the start)."""
        origin = self.origin
        if origin is None:
            return when
        base = origin - lead
        return base + round((when - base) / self.period) * self.period

    def next_after(self, now: float, lead: float) -> float:
        """The first deadline minus ``lead`` strictly after ``now`` (``now`` before the start)."""
        origin = self.origin
        if origin is None:
            return now
        base = origin - lead
        k = math.floor((now - base) / self.period) + 1
        return base + k * self.period

    def align(self, due: float, period: float, now: float, lead: float) -> float:
        """When work nominally ``due`` (every ``period`` s) runs: at the nearest deadline minus
        ``lead`` if ``period`` fits the rows, never before ``now``; else ``due`` unchanged."""
        if self.origin is None or not self.aligns(period):
            return due
        aligned = self.nearest(due, lead)
        while aligned <= now:
            aligned += self.period
        return aligned
