"""One sensor instance in the runner: its driver's life cycle, latest reading and health.

A slot is stepped only by the worker thread of its bus, so the driver is never used from two
threads. The row loop reads :attr:`SensorSlot.latest` (one tuple, replaced atomically) and
never waits for the bus.

Fault policy (docs/plugin-guide.md, "Faults"):

* a **glitch**, a failed read (a NACK, a corrupted frame), is retried at the next period without
  touching the chip: no re-initialisation, no close, nothing logged above debug. Glitches are
  counted (``FaultCounts.glitches``);
* ``reinit_after`` failed reads in a row, a chip that answers but stops delivering data, or an
  identity mismatch is an **outage**: the sensor is *failing* (said once), and is re-initialised
  with the driver's ``recover()``, which keeps what the chip still runs (the CCS811's heater,
  the SCD4x's periodic measurement), retried with backoff until it delivers again (said once);
  a chip of another kind at the address is never written to (its driver is dropped, not
  closed);
* a **lost state** (``check_state()`` every ``state_check_interval`` seconds, or a read raising
  StateLostError: power-on defaults found after a brown-out) is reconfigured at once with
  ``recover()``, said once per event, and counted (``FaultCounts.brownouts``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections.abc import Callable
from typing import Any

from companion_core.bus.scan import admit
from companion_core.errors import BusError, CompanionError, IdentityError, StateLostError
from companion_core.readings import Column
from companion_core.runner.health import Backoff, FaultCounts, Health
from companion_core.sensor import DeviceInfo, Sensor, SensorOptions
from companion_core.state import SensorState

log = logging.getLogger("companion.sensors")

POLL_FRACTION = 0.2
"""After a read with no new data, poll again after this fraction of the period, so readings are
taken soon after the chip produces them instead of up to a whole period late."""

NO_DATA_PERIODS = 5.0
"""A chip that answers but gives no new data for this many periods (or its stale_after, if
longer) is treated as failing and re-initialised: a chip stuck busy must not go unnoticed."""

REINIT_AFTER = 3
"""Failed reads in a row before a sensor counts as failing and is re-initialised (the default of
``sensors.reinit_after``): one NACK, or two, is a glitch on the wire, not a failure."""

STATE_CHECK_INTERVAL = 10.0
"""Seconds between two ``check_state()`` calls of a sensor (``sensors.state_check_interval``)."""


class SensorSlot:
    """A configured or detected sensor at (bus, address).

    ``period`` is seconds between reads, ``stale_after`` seconds after which a value is written
    empty; ``group`` is the column group (``tmp117`` or ``tmp117@1:0x49``). ``explicit`` marks
    a sensor from the configuration (reported as *missing* until first found). ``reinit_after``
    and ``state_check_interval`` set the fault policy above; ``state`` is given to the driver
    (``Sensor.state``) for what must survive a restart.
    """

    def __init__(
        self,
        cls: type[Sensor],
        bus: int,
        address: int,
        *,
        group: str,
        options: SensorOptions,
        period: float,
        stale_after: float,
        backoff: Backoff,
        explicit: bool = False,
        info: DeviceInfo | None = None,
        reinit_after: int = REINIT_AFTER,
        state_check_interval: float = STATE_CHECK_INTERVAL,
        state: SensorState | None = None,
    ) -> None:
        if reinit_after < 1:
            raise ValueError(f"reinit_after must be at least 1, not {reinit_after}")
        self.cls = cls
        self.bus = bus
        self.address = address
        self.group = group
        self.options = options
        self.period = period
        self.stale_after = stale_after
        self.backoff = backoff
        self.explicit = explicit
        self.info = info
        self.columns: list[Column] = cls.columns(group)
        # ``group.field`` of each column, the names the ground station gets (NAMED_VALUE_FLOAT)
        self.names: tuple[str, ...] = tuple(f"{c.group}.{c.field}" for c in self.columns)
        self.driver: Sensor | None = None
        self.health = Health.STARTING
        self.latest: tuple[tuple[Any, ...], float] | None = None
        self.next_due = 0.0
        self.failures = 0  # failed attempts since the last success
        self.total_failures = 0
        self.reads = 0
        self.last_error = ""
        self.failing_since: float | None = None
        self.last_data = 0.0
        self.before_read: Callable[[SensorSlot, float], None] | None = None
        self.reinit_after = reinit_after
        self.state_check_interval = state_check_interval
        self.state = state
        self.consecutive = 0  # failed reads in a row of the open driver (a glitch, until the limit)
        self.recovering = False  # an outage: the driver waits for a successful recover()
        self.generation = 0  # +1 at every open, recover and reconfiguration (compensation re-sends)
        self.counts = FaultCounts()
        self._session_counts = FaultCounts()
        self._session_start = 0.0
        self._outage_since: float | None = None
        self._next_state_check = 0.0
        self._last_step = 0.0

    @property
    def where(self) -> str:
        return f"bus {self.bus} address 0x{self.address:02x}"

    @property
    def label(self) -> str:
        return f"{self.group} ({self.cls.chip} on {self.where})"

    # --- the row loop's view ------------------------------------------------------------------

    def values_at(self, now: float) -> tuple[Any, ...]:
        """The latest values, or Nones when there are none or they are older than stale_after."""
        latest = self.latest
        if latest is None or now - latest[1] > self.stale_after:
            return (None,) * len(self.columns)
        return latest[0]

    def value(self, field: str, now: float) -> float | None:
        """One fresh value by field name (compensation), or None."""
        for index, column in enumerate(self.columns):
            if column.field == field:
                value = self.values_at(now)[index]
                return value if isinstance(value, int | float) else None
        return None

    # --- the bus worker's side ------------------------------------------------------------------

    def step(self, bus: Any, now: float, clock_now: Callable[[], float]) -> None:
        """Open, recover or read once, then set :attr:`next_due`. Never raises for sensor
        trouble."""
        self._last_step = now
        if self.driver is None:
            self._open(bus, now)
            return
        if self.recovering:
            self._recover(clock_now())
            return
        try:
            if now >= self._next_state_check:
                self._next_state_check = now + self.state_check_interval
                lost = self.driver.check_state()
                if lost:
                    raise StateLostError(lost)
            if self.before_read is not None:
                self.before_read(self, now)
            reading = self.driver.read()
            values = None if reading is None else self._values_of(reading)
        except StateLostError as exc:
            self._state_lost(exc, clock_now())
            return
        except IdentityError as exc:
            self._outage(exc, clock_now(), identity=True)
            return
        except Exception as exc:  # any failure of a plugin is isolated to its own columns
            self._read_failed(exc, clock_now())
            return
        stamp = clock_now()  # acquisition time: right after the transfer that returned data
        self._answered()
        if values is None:
            limit = max(self.stale_after, NO_DATA_PERIODS * self.period)
            if stamp - self.last_data > limit:
                self._outage(TimeoutError(f"no new data for {stamp - self.last_data:.1f} s"),
                             stamp)
                return
            self.next_due = stamp + self.period * POLL_FRACTION
            return
        self.latest = (values, stamp)
        self.last_data = stamp
        if self.health != Health.OK:
            self._first_data(stamp)
        self.reads += 1
        self.next_due = stamp + self.period

    # --- faults ---------------------------------------------------------------------------------

    def _answered(self) -> None:
        """A read went through: the failed reads before it were glitches, ridden out."""
        if self.consecutive:
            self.counts.glitches += self.consecutive
            self.consecutive = 0

    def _read_failed(self, exc: BaseException, now: float) -> None:
        self.consecutive += 1
        glitch = (isinstance(exc, CompanionError | OSError)  # not a plugin bug
                  and self._outage_since is None  # not a re-initialised chip failing again
                  and self.consecutive < self.reinit_after)
        if glitch:
            self.total_failures += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            # A glitch: the chip keeps running as it is; the next period's read retries.
            log.debug("%s: read failed (%s), %d in a row; retried at the next period",
                      self.label, self.last_error, self.consecutive)
            self.next_due = now + self.period
            return
        self._outage(exc, now)

    def _outage(self, exc: BaseException, now: float, *, identity: bool = False) -> None:
        """Too many failures in a row, no data, or another chip at the address: failing until
        ``recover()`` (or, for another chip, a new open) brings data again."""
        self.consecutive = 0
        if self._outage_since is None:
            self._outage_since = now
            self.counts.outages += 1
        if identity:
            # Not our chip any more: never write to it again (no close()); open() identifies.
            self.driver = None
            self.recovering = False
        else:
            self.recovering = True
        self._failed(exc, now)

    def _admission_problem(self, bus: Any) -> CompanionError | None:
        """An auto-detected chip that went away may have been replaced by another device: its
        identification goes out again only under the scan rules (a configured one is the user's
        word). An IdentityError when another device answers; a BusError when the read-only check
        itself failed on the bus (the chip still gone: try again later)."""
        if self.explicit:
            return None
        admission = admit(self.cls, bus, self.address)
        if admission.allowed:
            return None
        if admission.transient:
            return BusError(f"read-only check before re-identification failed: "
                            f"{admission.reason}", address=self.address)
        return IdentityError(f"not probed again: {admission.reason}")

    def _recover(self, now: float) -> None:
        driver = self.driver
        assert driver is not None
        refused = self._admission_problem(driver.bus)
        if isinstance(refused, IdentityError):
            self.driver = None  # never written to; open() tries again later, under the rules
            self.recovering = False
        if refused is not None:
            self._failed(refused, now)
            return
        try:
            info = driver.recover()
            if not isinstance(info, DeviceInfo):
                raise TypeError(f"{self.cls.__name__}.recover() returned {type(info).__name__}, "
                                "not a DeviceInfo: a bug in the plugin")
        except IdentityError as exc:
            self.driver = None  # another chip answers: left alone, identified again by open()
            self.recovering = False
            self._failed(exc, now)
            return
        except Exception as exc:
            self._failed(exc, now)
            return
        self.recovering = False
        self._reinitialised(info, now)
        log.debug("%s re-initialised", self.label)

    def _state_lost(self, exc: StateLostError, now: float) -> None:
        self.counts.brownouts += 1
        driver = self.driver
        assert driver is not None
        try:
            info = driver.recover()
        except Exception as failure:
            log.warning("%s lost its configuration (%s) and could not be reconfigured",
                        self.label, exc)
            self._outage(failure, now, identity=isinstance(failure, IdentityError))
            return
        self._reinitialised(info, now)
        log.warning("%s lost its configuration (%s): it browned out, lost power or was reset; "
                    "reconfigured", self.label, exc)

    def _reinitialised(self, info: DeviceInfo, now: float) -> None:
        self.counts.reinits += 1
        self.generation += 1
        self.info = info
        self.last_data = now
        self._next_state_check = now + self.state_check_interval
        self.next_due = now + self.period * POLL_FRACTION

    # --- sessions -------------------------------------------------------------------------------

    def new_session(self, now: float) -> None:
        """Start counting faults for a new log file."""
        self._session_counts = dataclasses.replace(self.counts)
        self._session_start = now
        self._last_step = max(self._last_step, now)

    def faults(self, now: float) -> dict[str, Any]:
        """Glitches, outages (with their seconds), re-initialisations and brown-outs since the
        last :meth:`new_session`, for the sidecar."""
        counts = self.counts.since(self._session_counts)
        if self._outage_since is not None:  # an outage still going on
            counts.outage_s += now - max(self._outage_since, self._session_start)
        return counts.as_dict()

    def _values_of(self, reading: Any) -> tuple[Any, ...]:
        """The column values of a reading; TypeError when the plugin returned something else
        (a bug that must fail this sensor, not the bus worker)."""
        if not isinstance(reading, self.cls.Reading):
            raise TypeError(f"{self.cls.__name__}.read() returned {type(reading).__name__}, "
                            f"not a {self.cls.Reading.__name__} or None: a bug in the plugin")
        return tuple(getattr(reading, c.field) for c in self.columns)

    def _open(self, bus: Any, now: float) -> None:
        refused = self._admission_problem(bus) if self.info is not None else None
        if refused is not None:
            self._failed(refused, now)
            return
        try:
            driver = self.cls(bus, self.address, self.options)
            driver.state = self.state
            info = driver.open()
            if not isinstance(info, DeviceInfo):
                # close what the open may have started; the error is the plugin's bug
                with contextlib.suppress(Exception):
                    driver.close()
                raise TypeError(f"{self.cls.__name__}.open() returned {type(info).__name__}, "
                                "not a DeviceInfo: a bug in the plugin")
        except Exception as exc:
            self._failed(exc, now)
            return
        self.driver = driver
        self.info = info
        self.last_data = now
        self.consecutive = 0
        self.generation += 1
        self._next_state_check = now + self.state_check_interval
        if self.health == Health.STARTING:
            log.info("%s opened%s", self.label, f", serial {info.serial}" if info.serial else "")
        else:
            # Not recovered yet: that is declared on the first reading (a chip may open and
            # still never deliver, e.g. stuck busy).
            log.debug("%s reopened", self.label)
        # A fresh open: the chip needs a conversion before its first result.
        self.next_due = now + self.period * POLL_FRACTION

    def _first_data(self, now: float) -> None:
        previous = self.health
        self.health = Health.OK
        if self._outage_since is not None:
            self.counts.outage_s += now - max(self._outage_since, self._session_start)
            self._outage_since = None
        if previous == Health.MISSING:
            log.info("%s found after %d attempts", self.label, self.failures)
        elif previous == Health.FAILING:
            down = now - self.failing_since if self.failing_since is not None else 0.0
            log.info("%s recovered after %.1f s (%d failed attempts)", self.label, down,
                     self.failures)
        self.failures = 0
        self.failing_since = None
        self.backoff.reset()

    def _close_driver(self) -> None:
        driver, self.driver = self.driver, None
        if driver is None:
            return
        try:
            driver.close()
        except Exception as exc:  # closing a chip that just failed usually fails too
            log.debug("%s: close failed: %s", self.label, exc)

    def _failed(self, exc: BaseException, now: float) -> None:
        self.failures += 1
        self.total_failures += 1
        self.last_error = f"{type(exc).__name__}: {exc}"
        delay = self.backoff.next()
        self.next_due = now + delay
        previous = self.health
        if previous == Health.STARTING:
            never_opened = self.driver is None and self.info is None
            self.health = Health.MISSING if self.explicit and never_opened else Health.FAILING
        elif previous == Health.OK:
            self.health = Health.FAILING
        else:
            log.debug("%s still failing (%s); next attempt in %.1f s", self.label,
                      self.last_error, delay)
            return
        self.failing_since = now
        verb = "not found" if self.health == Health.MISSING else "failing"
        # A plugin bug (not a bus or chip error) gets its traceback once, to be reported.
        expected = isinstance(exc, CompanionError | OSError)
        log.warning(
            "%s %s: %s; its columns stay empty, retrying in %.1f s, then with backoff up to "
            "%.0f s", self.label, verb, self.last_error, delay, self.backoff.maximum,
            exc_info=None if expected else exc,
        )

    def close(self) -> None:
        """Close the driver (shutdown)."""
        self._close_driver()

    def describe(self) -> dict[str, Any]:
        """Sidecar metadata for this sensor."""
        info = self.info
        return {
            "group": self.group,
            "plugin": self.cls.name,
            "chip": info.chip if info else self.cls.chip,
            "bus": self.bus,
            "address": f"0x{self.address:02x}",
            "serial": info.serial if info else None,
            "revision": info.revision if info else None,
            "variant": info.variant if info else None,
            "options": self.options.model_dump(mode="json"),
            "period_s": self.period,
            "stale_after_s": self.stale_after,
            "health": str(self.health),
            "configured": self.explicit,
            "faults": self.faults(self._last_step),
        }

