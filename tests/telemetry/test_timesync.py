"""The autopilot's GPS time as an offset: the rules of AutopilotClock, sample by sample."""

from __future__ import annotations

import pytest

from companion_core.telemetry.mavlink.timesync import MIN_VALID_UNIX_US, AutopilotClock

GPS_US = 1_750_000_000_000_000  # June 2025, in µs


def test_no_gps_time_or_a_clock_never_set_gives_no_offset() -> None:
    clock = AutopilotClock()
    for now in (1.0, 2.0, 3.0):
        clock.sample(0, now)  # ArduPilot before its GPS fix
    clock.sample(MIN_VALID_UNIX_US - 1, 4.0)  # a clock left in 2018
    clock.sample(MIN_VALID_UNIX_US - 1, 5.0)
    assert clock.offset is None


def test_the_least_delayed_sample_wins_and_one_sample_is_not_enough() -> None:
    clock = AutopilotClock()
    clock.sample(GPS_US + 10_000, 10.0)
    assert clock.offset is None
    clock.sample(GPS_US + 1_000_000, 11.05)  # 50 ms more delay: an offset 50 ms too small
    assert clock.offset == pytest.approx(GPS_US / 1e6 - 9.99, abs=1e-6)  # the less delayed one


def test_gps_time_lost_after_a_reboot_keeps_the_offset() -> None:
    clock = AutopilotClock()
    clock.sample(GPS_US, 1.0)
    clock.sample(GPS_US + 1_000_000, 2.0)
    known = clock.offset
    clock.sample(0, 3.0)  # rebooted, no fix yet: the offset against our clock still holds
    assert clock.offset == known


def test_a_jump_of_the_autopilots_clock_restarts_the_window() -> None:
    clock = AutopilotClock()
    clock.sample(GPS_US, 1.0)
    clock.sample(GPS_US + 1_000_000, 2.0)
    before = clock.offset
    # the GPS fix replaces a battery-backed clock that was 30 s behind
    clock.sample(GPS_US + 32_000_000, 3.0)
    assert clock.offset == before  # one sample of the new time is not yet enough
    clock.sample(GPS_US + 33_000_000, 4.0)
    assert clock.offset == pytest.approx(GPS_US / 1e6 + 29.0, abs=1e-6)  # old samples dropped
