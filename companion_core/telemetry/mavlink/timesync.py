"""The autopilot's GPS time as an offset against our monotonic clock.

SYSTEM_TIME carries ``time_unix_usec``: UTC in microseconds once the autopilot has GPS time, 0
before (ArduPilot also reports nothing before 2019 as valid, so neither do we). Each message,
received at monotonic ``now``, gives a sample ``offset = time_unix_usec / 1e6 - now``; the
transport delay (UART, the receive loop's batching) only ever makes a sample too small, so the
estimate is the largest of the last ``window`` samples: the least delayed one. A sample more
than ``step`` seconds away from the estimate means the autopilot's clock itself jumped (a GPS
fix replacing a battery-backed clock): the window restarts from it.
"""

from __future__ import annotations

import collections
from datetime import UTC, datetime

MIN_VALID_UNIX_US = int(datetime(2019, 1, 1, tzinfo=UTC).timestamp() * 1_000_000)
"""Earlier times are a clock that was never set (ArduPilot ignores them too)."""
WINDOW = 16
MIN_SAMPLES = 2
STEP_S = 1.0


class AutopilotClock:
    """Smoothed UTC offset of one autopilot; fed from the receive thread, read anywhere."""

    def __init__(self, window: int = WINDOW, step: float = STEP_S) -> None:
        self._samples: collections.deque[float] = collections.deque(maxlen=window)
        self.step = step
        self.offset: float | None = None
        """``utc = monotonic + offset`` (seconds), None until ``MIN_SAMPLES`` agree."""

    def sample(self, unix_us: int, now: float) -> None:
        """One SYSTEM_TIME.time_unix_usec received at monotonic ``now``."""
        if unix_us < MIN_VALID_UNIX_US:
            return  # no GPS time yet (0), or a clock never set: keep what we had
        offset = unix_us / 1e6 - now
        samples = self._samples
        if samples and abs(offset - max(samples)) > self.step:
            samples.clear()
        samples.append(offset)
        self.offset = max(samples) if len(samples) >= MIN_SAMPLES else self.offset
