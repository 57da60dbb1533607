"""Sensor health states, fault counters and the retry backoff."""

from __future__ import annotations

import dataclasses
import enum
from typing import Any


class Health(enum.StrEnum):
    STARTING = "starting"  # not tried yet
    OK = "ok"  # open and producing readings
    FAILING = "failing"  # was working (or was detected), now fails; retried with backoff
    MISSING = "missing"  # configured but never found; retried with backoff


RETRY_PERIODS = 2.0
"""A failing sensor is retried at least every this many of its sample periods (but never more
often than ``retry_initial``): once its fault clears it is back within a couple of periods,
whatever ``retry_max`` says, as a slow backoff would otherwise lose up to ``retry_max`` seconds
of a sensor whose connector glitched for a moment."""


def retry_limit(period: float, initial: float, maximum: float) -> float:
    """The longest retry delay, in seconds, of a sensor sampled every ``period`` seconds."""
    return min(maximum, max(initial, RETRY_PERIODS * period))


class Backoff:
    """Retry delays: ``initial`` seconds, doubling up to ``maximum``; ``reset()`` on success."""

    def __init__(self, initial: float, maximum: float) -> None:
        if initial <= 0 or maximum < initial:
            raise ValueError(f"backoff needs 0 < initial <= maximum (got {initial}, {maximum})")
        self.initial = initial
        self.maximum = maximum
        self._next = initial

    def next(self) -> float:
        """The delay before the next attempt, in seconds; each call doubles the following one."""
        delay = self._next
        self._next = min(self._next * 2, self.maximum)
        return delay

    def reset(self) -> None:
        self._next = self.initial


@dataclasses.dataclass
class FaultCounts:
    """What went wrong with one sensor, kept apart by kind (docs/csv-format.md, ``faults``).

    glitches: failed reads ridden out (retried at the next period, the chip untouched).
    outages: times the sensor was failing (``reinit_after`` failures in a row, no data, another
        chip at the address); ``outage_s`` their seconds.
    reinits: successful re-initialisations (``Sensor.recover``), after outages or lost states.
    brownouts: times the chip was found with its configuration lost (power-on defaults).
    """

    glitches: int = 0
    outages: int = 0
    outage_s: float = 0.0
    reinits: int = 0
    brownouts: int = 0

    def since(self, earlier: FaultCounts) -> FaultCounts:
        return FaultCounts(**{f.name: getattr(self, f.name) - getattr(earlier, f.name)
                              for f in dataclasses.fields(self)})

    def as_dict(self) -> dict[str, Any]:
        # every field is a number: no deep copy (dataclasses.asdict) for a once-a-second status
        data = {name: getattr(self, name) for name in _FAULT_FIELDS}
        data["outage_s"] = round(data["outage_s"], 3)
        return data


_FAULT_FIELDS = tuple(f.name for f in dataclasses.fields(FaultCounts))
