"""What an emulated chip (or the simulated vehicle) saw, kept for tests, bounded for long runs.

A test looks at the last few commands a chip received; ``companion log --sim`` runs the same
emulators for hours, where an unbounded record grew by megabytes an hour (the MPR's, one entry
per transfer). :class:`History` is a list that keeps only the newest ``limit`` entries: once it
is longer, the oldest half is dropped in one go (counted in ``dropped``), so an index taken from
``len()`` stays valid until then.
"""

from __future__ import annotations

from typing import Any

HISTORY_LIMIT = 4096
"""Entries an emulator's record keeps (a few hundred kB at most)."""


class History(list[Any]):
    """A list of the newest ``limit`` entries appended (default ``HISTORY_LIMIT``)."""

    def __init__(self, limit: int | None = None) -> None:
        super().__init__()
        limit = HISTORY_LIMIT if limit is None else limit
        if limit < 2:
            raise ValueError(f"a history keeps at least 2 entries, not {limit}")
        self.limit = limit
        self.dropped = 0

    def append(self, item: Any) -> None:
        super().append(item)
        if len(self) > self.limit:
            drop = len(self) - self.limit // 2
            del self[:drop]
            self.dropped += drop

    def extend(self, items: Any) -> None:
        for item in items:
            self.append(item)
