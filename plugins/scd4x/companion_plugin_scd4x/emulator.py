"""Byte-level SCD4x emulator: the idle/measuring state machine, timing, settings and calibration.

What it models, from the datasheet:

* power-up: every transfer NACKs for 1 s after power-on (and after a replug);
* busy: while a command executes (stop 500 ms, persist 800 ms, FRC 400 ms, self test 10 s,
  factory reset 1.2 s, reinit 30 ms, single shot 5 s) every further command is NACKed;
* measuring (periodic 5 s or low-power 30 s cadence): only read_measurement,
  get_data_ready_status, stop_periodic_measurement and set/get_ambient_pressure are accepted;
* the data-ready flag, set by each new result and cleared by read_measurement; a
  read_measurement without a result NACKs the read, as the chip does;
* CRCs: argument words with a bad CRC are NACKed and counted (``crc_errors_received``), every
  response word carries its CRC;
* settings in RAM (offset, altitude, ASC, ambient pressure), persist_settings to EEPROM (counted
  in ``eeprom_writes``), reinit reloads, factory reset restores the defaults;
* the physics the settings act on: the reported temperature is ambient + ``self_heating`` -
  offset (RH follows, via the Magnus formula), CO2 is read in proportion to the actual pressure
  over the pressure the chip compensates for (set, or derived from its altitude), plus the
  sensor's ``co2_error`` minus what forced recalibration corrected.

* sleep (SCD41/SCD43): power_down 0x36E0 (idle only) puts the chip to sleep, where it NACKs
  everything; wake_up 0x36F6 is never acknowledged but wakes it, idle 20 ms later (datasheet
  v1.3 table 31). The first single shot after power-up or wake-up "should be discarded": it is
  off by ``first_shot_error`` ppm (0 unless a test sets it);
* the ASC target (0x243A/0x233F, all variants) and the ASC initial and standard periods
  (0x2445/0x2340, 0x244E/0x234B, SCD41/SCD43 only) are settings like the others.

Switches: ``frc_fails`` (FRC answers 0xFFFF), ``self_test_result`` (the word self test answers).
Faults: ``stuck_busy`` = data never becomes ready; ``wrong_id`` replaces the get_sensor_variant
word (e.g. 0x3000, a variant no datasheet defines). Unplugged, NACK bursts and corrupted bytes
are the base class's.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

from companion_core.emulation import Nack, SensirionChip, wander
from companion_core.emulation.history import History
from companion_plugin_scd4x import driver as d

SEA_LEVEL_HPA = 1013.25


def pressure_at_altitude(metres: float) -> float:
    """International standard atmosphere pressure in hPa at ``metres`` above sea level."""
    return SEA_LEVEL_HPA * (1.0 - 2.25577e-5 * metres) ** 5.25588


def _saturation_hpa(celsius: float) -> float:
    """Water vapour saturation pressure over water (Magnus, Sonntag constants), hPa."""
    return 6.112 * math.exp(17.62 * celsius / (243.12 + celsius))


@dataclasses.dataclass(frozen=True)
class CommandRecord:
    """One command the emulator received: when, in which state, and whether it was accepted."""

    time: float
    command: int
    state: str
    accepted: bool
    reason: str = ""
    args: tuple[int, ...] = ()


@dataclasses.dataclass
class Settings:
    temperature_offset: int = 1498  # word; datasheet default 4 degC
    altitude: int = 0
    asc: int = 1
    asc_target: int = d.ASC_TARGET_DEFAULT_PPM
    asc_initial_period: int = d.ASC_INITIAL_PERIOD_DEFAULT_H
    asc_standard_period: int = d.ASC_STANDARD_PERIOD_DEFAULT_H


WAKE_UP_TIME_S = 0.02  # datasheet v1.3, table 31
ASC_PERIOD_COMMANDS = frozenset({
    d.SET_ASC_INITIAL_PERIOD.code, d.GET_ASC_INITIAL_PERIOD.code,
    d.SET_ASC_STANDARD_PERIOD.code, d.GET_ASC_STANDARD_PERIOD.code,
})


class SCD4xEmulator(SensirionChip):
    """An SCD4x. Physical values: ``co2`` (ppm, true concentration), ``temperature`` (degC,
    ambient), ``humidity`` (%RH, ambient) and ``pressure`` (hPa, actual ambient pressure)."""

    sensor: ClassVar[str] = "scd4x"
    address: ClassVar[int] = d.I2C_ADDRESS
    foreign_id: ClassVar[int] = 0x3000  # variant bits 15:12 = 3: no SCD4x has it
    volatile_state: ClassVar[frozenset[str]] = frozenset({"history"})  # the command log

    READY_STATUS: ClassVar[int] = 0x8006  # as seen on real chips: high bits set, low bits ready
    NOT_READY_STATUS: ClassVar[int] = 0x8000

    def __init__(
        self,
        co2: float = 600.0,
        temperature: float = 25.0,
        humidity: float = 50.0,
        pressure: float = SEA_LEVEL_HPA,
        *,
        variant: str = "SCD41",
        variant_low_bits: int = 0x0440,
        serial: int = 0xF8969F073BB6,
        self_heating: float = d.TEMPERATURE_OFFSET_DEFAULT_DEGC,
        co2_error: float = 0.0,
        **values: float,
    ) -> None:
        super().__init__(
            co2=co2, temperature=temperature, humidity=humidity, pressure=pressure, **values
        )
        self.variant = variant
        self.variant_word = d.variant_word(variant, variant_low_bits)
        if not 0 <= serial < 1 << 48:
            raise ValueError(f"an SCD4x serial number has 48 bits, {serial:#x} does not fit")
        self.serial = serial
        self.self_heating = self_heating
        self.co2_error = co2_error
        self.frc_fails = False
        self.self_test_result = 0
        self.first_shot_error = 0.0
        self.ready_status = self.READY_STATUS
        self.not_ready_status = self.NOT_READY_STATUS
        # Non-volatile: survive power cycles.
        self.eeprom = Settings()
        self.eeprom_writes = 0
        self.frc_correction = 0.0  # field-calibration history, kept in its own EEPROM

    @classmethod
    def simulated(cls, seed: int = 0) -> SCD4xEmulator:
        return cls(
            co2=wander(650.0 + 20 * seed, 180.0, period=900.0, seed=seed),
            temperature=wander(22.0 + seed, 2.0, period=300.0, seed=seed + 1),
            humidity=wander(45.0, 8.0, period=400.0, seed=seed + 2),
            serial=0xF8969F073BB6 + seed,
        )

    # --- power and state --------------------------------------------------------------------

    def power_on(self) -> None:
        super().power_on()
        self.settings = dataclasses.replace(self.eeprom)
        self.ambient_pressure = d.AMBIENT_PRESSURE_DEFAULT_HPA
        self.pressure_compensation = False  # True once set_ambient_pressure overrides altitude
        self.mode = "idle"  # idle | periodic | low_power
        self.history: History = History()
        self._boot_until = self.now() + d.POWER_UP_TIME_S
        self._busy_until = 0.0
        self._busy_with = 0
        self._started_at = 0.0
        self._produced = 0
        self._single_shot_at: float | None = None
        self._single_shot_rht_only = False
        self.sample: tuple[int, int, int] | None = None  # unread result (words)
        self.operated = False  # has measured since power-on: FRC needs it
        self.asleep = False
        self.fresh = True  # no single shot since power-up or wake-up
        self.shots = 0  # single shots produced since power-up

    @property
    def state(self) -> str:
        """``booting``, ``busy``, ``idle`` or ``measuring`` at the current simulated time."""
        now = self.now()
        if now < self._boot_until:
            return "booting"
        if now < self._busy_until:
            return "busy"
        return "idle" if self.mode == "idle" else "measuring"

    @property
    def measuring(self) -> bool:
        return self.mode != "idle"

    @property
    def interval(self) -> float:
        return d.PERIODIC_INTERVAL_S if self.mode == "periodic" else d.LOW_POWER_INTERVAL_S

    def _advance(self) -> None:
        """Produce every result due by now (only the newest is kept, as in the chip's buffer)."""
        now = self.now()
        if self._single_shot_at is not None and now >= self._single_shot_at:
            at, self._single_shot_at = self._single_shot_at, None
            if not self.faults.stuck_busy:
                self._produce(at, rht_only=self._single_shot_rht_only, shot=True)
        if self.mode == "idle" or self.faults.stuck_busy:
            return
        # 1e-9 absorbs float error from adding many small waits to the clock.
        due = math.floor((now - self._started_at) / self.interval + 1e-9)
        if due > self._produced:
            self._produced = due
            self._produce(self._started_at + due * self.interval)

    def _produce(self, at: float, rht_only: bool = False, shot: bool = False) -> None:
        ambient_t = self.value("temperature", at)
        offset = d.temperature_offset_from_word(self.settings.temperature_offset)
        reported_t = ambient_t + self.self_heating - offset
        rh = self.value("humidity", at) * _saturation_hpa(ambient_t) / _saturation_hpa(reported_t)
        co2 = 0 if rht_only else self._co2_word(at)
        if shot:
            if self.fresh and co2:
                co2 = min(max(round(co2 + self.first_shot_error), 1), d.CO2_MAX_PPM)
            self.fresh = False
            self.shots += 1
        self.sample = (co2, d.word_from_temperature(reported_t), d.word_from_humidity(rh))
        self.operated = True

    def _assumed_pressure(self) -> float:
        if self.pressure_compensation:
            return float(self.ambient_pressure)
        return pressure_at_altitude(self.settings.altitude)

    def _raw_co2(self, at: float) -> float:
        """CO2 as read before field calibration: scaled by actual over compensated pressure."""
        scale = self.value("pressure", at) / self._assumed_pressure()
        return self.value("co2", at) * scale + self.co2_error

    def _co2_word(self, at: float) -> int:
        ppm = self._raw_co2(at) + self.frc_correction
        return min(max(round(ppm), 0), d.CO2_MAX_PPM)

    # --- the wire ---------------------------------------------------------------------------

    def on_write(self, data: bytes) -> None:
        if len(data) >= 2 and int.from_bytes(data[:2], "big") == d.WAKE_UP.code:
            # never acknowledged; wakes a sleeping chip
            self.history.append(CommandRecord(self.now(), d.WAKE_UP.code, self.state, False,
                                              "wake_up is not acknowledged"))
            if self.asleep:
                self.asleep = False
                self.fresh = True
                self._boot_until = self.now() + WAKE_UP_TIME_S
            raise Nack("wake_up is never acknowledged")
        if self.asleep:
            raise Nack("asleep (power_down): only wake_up 0x36f6 is heard")
        if self.now() < self._boot_until:
            raise Nack("still powering up (1 s after power-on)")
        super().on_write(data)

    def on_read(self, length: int) -> bytes:
        if self.asleep:
            raise Nack("asleep (power_down)")
        if self.now() < self._boot_until:
            raise Nack("still powering up (1 s after power-on)")
        return super().on_read(length)

    def on_command(self, command: int, payload: bytes) -> None:
        self._advance()
        state = self.state
        args: tuple[int, ...] = ()
        try:
            if state == "busy":
                raise Nack(f"busy executing 0x{self._busy_with:04x}")
            info = d.COMMANDS.get(command)
            if info is None:
                raise Nack(f"unknown command 0x{command:04x}")
            if state == "measuring" and command not in d.ALLOWED_WHILE_MEASURING:
                raise Nack(f"{info.name} (0x{command:04x}) is not accepted while measuring")
            if command in ASC_PERIOD_COMMANDS and self.variant not in d.ASC_PERIOD_VARIANTS:
                raise Nack(f"{info.name} is not available on the {self.variant}")
            args = self._execute(command, payload)
        except Nack as exc:
            self.history.append(CommandRecord(self.now(), command, state, False, str(exc), args))
            raise
        self.history.append(CommandRecord(self.now(), command, state, True, "", args))

    def _busy(self, command: d.Command) -> None:
        self._busy_until = self.now() + command.execution_time
        self._busy_with = command.code

    def _reply(self, command: d.Command, words: list[int]) -> None:
        self.respond_words([w & 0xFFFF for w in words], command.execution_time)

    def _no_arguments(self, payload: bytes) -> None:
        if payload:
            raise Nack(f"this command takes no argument ({len(payload)} bytes sent)")

    def _execute(self, command: int, payload: bytes) -> tuple[int, ...]:
        """Run an accepted command; returns its argument words."""
        c = d.COMMANDS[command]
        if command == d.AMBIENT_PRESSURE.code:
            if not payload:
                self._reply(c, [self.ambient_pressure])
                return ()
            (hpa,) = self.arguments(payload, 1)
            low, high = d.AMBIENT_PRESSURE_RANGE_HPA
            if not low <= hpa <= high:
                raise Nack(f"ambient pressure {hpa} hPa outside {low:g} .. {high:g}")
            self.ambient_pressure = hpa
            self.pressure_compensation = True
            return (hpa,)
        setters = {
            d.SET_TEMPERATURE_OFFSET.code: "temperature_offset",
            d.SET_SENSOR_ALTITUDE.code: "altitude",
            d.SET_AUTOMATIC_SELF_CALIBRATION.code: "asc",
            d.SET_ASC_TARGET.code: "asc_target",
            d.SET_ASC_INITIAL_PERIOD.code: "asc_initial_period",
            d.SET_ASC_STANDARD_PERIOD.code: "asc_standard_period",
        }
        if command in setters:
            (word,) = self.arguments(payload, 1)
            if command == d.SET_SENSOR_ALTITUDE.code:
                self.pressure_compensation = False  # the altitude overrides a set pressure
            setattr(self.settings, setters[command], word)
            return (word,)
        if command == d.PERFORM_FORCED_RECALIBRATION.code:
            (target,) = self.arguments(payload, 1)
            self._forced_recalibration(c, target)
            return (target,)
        self._no_arguments(payload)
        self._execute_plain(c)
        return ()

    def _execute_plain(self, c: d.Command) -> None:
        getters = {
            d.GET_TEMPERATURE_OFFSET.code: lambda: self.settings.temperature_offset,
            d.GET_SENSOR_ALTITUDE.code: lambda: self.settings.altitude,
            d.GET_AUTOMATIC_SELF_CALIBRATION.code: lambda: self.settings.asc,
            d.GET_ASC_TARGET.code: lambda: self.settings.asc_target,
            d.GET_ASC_INITIAL_PERIOD.code: lambda: self.settings.asc_initial_period,
            d.GET_ASC_STANDARD_PERIOD.code: lambda: self.settings.asc_standard_period,
        }
        if c.code in getters:
            self._reply(c, [getters[c.code]()])
        elif c.code == d.GET_DATA_READY_STATUS.code:
            self._reply(c, [self.ready_status if self.sample else self.not_ready_status])
        elif c.code == d.READ_MEASUREMENT.code:
            if self.sample is not None:  # no result: nothing to read, the read NACKs
                self._reply(c, list(self.sample))
                self.sample = None
        elif c.code in (d.START_PERIODIC_MEASUREMENT.code,
                        d.START_LOW_POWER_PERIODIC_MEASUREMENT.code):
            self.mode = "periodic" if c is d.START_PERIODIC_MEASUREMENT else "low_power"
            self._started_at = self.now()
            self._produced = 0
        elif c.code == d.STOP_PERIODIC_MEASUREMENT.code:
            self.mode = "idle"
            self._busy(c)
        elif c.code == d.GET_SERIAL_NUMBER.code:
            self._reply(c, [(self.serial >> s) & 0xFFFF for s in (32, 16, 0)])
        elif c.code == d.GET_SENSOR_VARIANT.code:
            wrong = self.faults.wrong_id
            self._reply(c, [self.variant_word if wrong is None else wrong])
        elif c.code == d.PERSIST_SETTINGS.code:
            self.eeprom = dataclasses.replace(self.settings)
            self.eeprom_writes += 1
            self._busy(c)
        elif c.code == d.PERFORM_SELF_TEST.code:
            self._busy(c)
            self._reply(c, [self.self_test_result])
        elif c.code == d.PERFORM_FACTORY_RESET.code:
            self.eeprom = Settings()
            self.eeprom_writes += 1
            self.settings = Settings()
            self.frc_correction = 0.0
            self.ambient_pressure = d.AMBIENT_PRESSURE_DEFAULT_HPA
            self.pressure_compensation = False
            self._busy(c)
        elif c.code == d.REINIT.code:
            self.settings = dataclasses.replace(self.eeprom)
            self._busy(c)
        elif c.code == d.POWER_DOWN.code:
            if self.variant not in d.SINGLE_SHOT_VARIANTS:
                raise Nack(f"power_down is not available on the {self.variant}")
            self.asleep = True
            self.sample = None
        elif c.code in (d.MEASURE_SINGLE_SHOT.code, d.MEASURE_SINGLE_SHOT_RHT_ONLY.code):
            if self.variant not in d.SINGLE_SHOT_VARIANTS:
                raise Nack(f"{c.name} is not available on the {self.variant}")
            self._busy(c)
            self._single_shot_at = self.now() + c.execution_time
            self._single_shot_rht_only = c is d.MEASURE_SINGLE_SHOT_RHT_ONLY
        else:  # pragma: no cover - every table entry is handled above
            raise Nack(f"0x{c.code:04x} is not emulated")

    def _forced_recalibration(self, c: d.Command, target: int) -> None:
        self._busy(c)
        if self.frc_fails or not self.operated:
            self._reply(c, [d.FRC_FAILED])
            return
        correction = round(target - self._raw_co2(self.now()))
        correction = min(max(correction, -0x8000), 0x7FFE)  # 0x7FFF + 0x8000 would read "failed"
        self.frc_correction = float(correction)
        self._reply(c, [correction + d.FRC_ZERO])

    # --- test helpers -------------------------------------------------------------------------

    def start_measuring(self, low_power: bool = False) -> None:
        """Put the chip in periodic mode now, as a previous program would have left it."""
        self.mode = "low_power" if low_power else "periodic"
        self._started_at = self.now()
        self._produced = 0
