"""SCD41 single shot and power-down, the ASC target and periods, and recovery without a stop."""

from __future__ import annotations

import pytest

from companion_core.clock import SimClock
from companion_core.emulation import EmulatedBus
from companion_core.errors import SensorError
from companion_plugin_scd4x import SCD4x, SCD4xEmulator
from companion_plugin_scd4x import driver as d


def opened(chip: SCD4xEmulator | None = None, **options: object) -> tuple[
        SCD4x, SCD4xEmulator, SimClock]:
    clock = SimClock()
    bus = EmulatedBus(number=1, clock=clock)
    chip = bus.attach(chip or SCD4xEmulator())
    clock.advance(d.POWER_UP_TIME_S)
    sensor = SCD4x(bus, options=options)
    sensor.open()
    return sensor, chip, clock


def accepted(chip: SCD4xEmulator, since: int = 0) -> list[int]:
    return [r.command for r in chip.history[since:] if r.accepted]


def test_single_shot_measures_on_each_read_and_discards_the_first_after_power_up() -> None:
    chip = SCD4xEmulator(co2=700.0)
    chip.first_shot_error = 150.0  # the first shot after power-up is off by this much
    sensor, chip, clock = opened(chip, mode="single_shot", single_shot_interval=300.0)
    assert sensor.period == 300.0 and chip.mode == "idle"
    start = clock.monotonic()
    reading = sensor.read()
    assert reading is not None and reading.co2 == 700  # the second shot, not the first
    assert clock.monotonic() - start == pytest.approx(10.0, abs=0.5)  # two shots of 5 s
    assert chip.shots == 2
    mark = len(chip.history)
    clock.advance(295.0)
    assert sensor.read() is not None and chip.shots == 3  # one shot from now on
    assert d.MEASURE_SINGLE_SHOT.code in accepted(chip, mark)
    assert d.START_PERIODIC_MEASUREMENT.code not in accepted(chip)


def test_power_down_between_shots_wakes_discards_and_sleeps() -> None:
    chip = SCD4xEmulator(co2=650.0)
    chip.first_shot_error = -120.0
    sensor, chip, clock = opened(chip, mode="single_shot", power_down=True)
    assert chip.asleep  # powered down right after configuring
    for _ in range(3):
        mark = len(chip.history)
        reading = sensor.read()
        assert reading is not None and reading.co2 == 650
        assert chip.asleep
        commands = [r.command for r in chip.history[mark:]]
        assert commands[0] == d.WAKE_UP.code and not chip.history[mark].accepted  # never ACKed
        assert commands.count(d.MEASURE_SINGLE_SHOT.code) == 2  # the first after waking is dropped
        assert commands[-1] == d.POWER_DOWN.code
        clock.advance(300.0)
    assert sensor.check_state() is None  # asleep: nothing to check, nothing lost


def test_single_shot_and_power_down_need_an_scd41_or_scd43() -> None:
    with pytest.raises(SensorError, match="needs an SCD41 or SCD43"):
        opened(SCD4xEmulator(variant="SCD40"), mode="single_shot")
    with pytest.raises(ValueError, match="single_shot"):
        d.SCD4xOptions(power_down=True)


def test_asc_target_and_periods_are_written_as_words() -> None:
    sensor, chip, _ = opened(asc_target=420, asc_initial_period=24, asc_standard_period=168)
    assert (chip.settings.asc_target, chip.settings.asc_initial_period,
            chip.settings.asc_standard_period) == (420, 24, 168)
    mark = len(chip.history)
    sensor.reinit()  # re-applied: only what differs from EEPROM (all three here)
    assert chip.settings.asc_target == 420
    assert d.SET_ASC_TARGET.code in accepted(chip, mark)


def test_factory_defaults_write_nothing() -> None:
    _, chip, _ = opened()
    setters = {d.SET_ASC_TARGET.code, d.SET_ASC_INITIAL_PERIOD.code, d.SET_ASC_STANDARD_PERIOD.code}
    assert not setters & set(accepted(chip))


def test_single_shot_scales_the_asc_periods_by_the_interval() -> None:
    # the chip counts single shots as 5 minutes: a 10-minute interval halves the value
    assert d.asc_period_word(156, 600.0) == 80  # 78 h, to the nearest multiple of 4 (half up)
    assert d.asc_period_word(150, 600.0) == 76  # 75 h
    assert d.asc_period_word(44, 300.0) == 44 and d.asc_period_word(44) == 44
    _, chip, _ = opened(mode="single_shot", single_shot_interval=600.0, asc_standard_period=160)
    assert chip.settings.asc_standard_period == 80


def test_asc_periods_are_refused_on_an_scd40() -> None:
    with pytest.raises(SensorError, match="no ASC period commands"):
        opened(SCD4xEmulator(variant="SCD40"), asc_initial_period=24)
    _sensor, chip, _ = opened(SCD4xEmulator(variant="SCD40"), asc_target=410)
    assert chip.settings.asc_target == 410  # the target exists on every variant


def test_recover_leaves_a_running_measurement_running() -> None:
    sensor, chip, clock = opened()
    clock.advance(5.0)
    assert sensor.read() is not None
    mark = len(chip.history)
    sensor.recover()
    stop_start = {d.STOP_PERIODIC_MEASUREMENT.code, d.START_PERIODIC_MEASUREMENT.code}
    assert not stop_start & set(accepted(chip, mark)) and chip.mode == "periodic"
    assert sensor.check_state() is None


def test_a_power_cycle_is_found_by_the_state_check_and_recovered() -> None:
    sensor, chip, clock = opened(temperature_offset=6.0)
    clock.advance(5.0)
    assert sensor.read() is not None
    chip.replug()
    clock.advance(d.POWER_UP_TIME_S)
    assert sensor.check_state() == ("idle instead of measuring (the power-on state): its RAM "
                                    "settings are lost too")
    sensor.recover()
    assert chip.mode == "periodic"
    assert chip.settings.temperature_offset == d.temperature_offset_word(6.0)


def test_a_power_cycle_in_single_shot_mode_is_found_and_the_next_first_shot_dropped() -> None:
    chip = SCD4xEmulator(co2=700.0)
    chip.first_shot_error = 150.0
    sensor, chip, clock = opened(chip, mode="single_shot", temperature_offset=6.0)
    assert sensor.read() is not None and sensor.check_state() is None
    chip.replug()  # a brown-out: idle again, the temperature offset back to 4 degC
    clock.advance(d.POWER_UP_TIME_S)
    problem = sensor.check_state()
    assert problem is not None and "temperature offset word 0x05da" in problem
    sensor.recover()
    assert chip.settings.temperature_offset == d.temperature_offset_word(6.0)
    assert sensor.check_state() is None and chip.mode == "idle"
    reading = sensor.read()
    assert reading is not None and reading.co2 == 700  # the first shot since power-up dropped
    assert chip.shots == 2
