"""Sensirion SCD4x driver: SCD40, SCD41, SCD42 and SCD43 photoacoustic CO2 sensors (datasheet
"SCD4x", with the execution times of Sensirion's own driver model).

The chip speaks Sensirion framing (16-bit commands, every data word followed by a CRC-8, see
:mod:`companion_core.bus.sensirion`). It has two states that matter to a driver:

* idle: every command is accepted; configuration happens here;
* measuring (periodic or low-power periodic): only read_measurement, get_data_ready_status,
  stop_periodic_measurement and set/get_ambient_pressure are accepted; anything else is NACKed.
  Leaving it takes stop_periodic_measurement and 500 ms.

A chip keeps measuring across a restart of the computer (it is powered by the vehicle), so the
driver never assumes the state it finds; see :meth:`SCD4x.identify`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator, Sequence
from typing import Any, ClassVar, Literal

from pydantic import Field, field_validator, model_validator

from companion_core import DeviceInfo, Precheck, Reading, Sensor, SensorOptions, quantity
from companion_core.bus.sensirion import SensirionDevice, command_bytes, refuses_plain_reads
from companion_core.clock import Clock, clock_of
from companion_core.errors import (
    ChipFaultError,
    CompanionError,
    CRCError,
    IdentityError,
    NackError,
    SensorError,
    SensorTimeoutError,
    StateLostError,
)

# --- command table (datasheet section 3, execution times as in Sensirion's driver model) -------


@dataclasses.dataclass(frozen=True)
class Command:
    """One SCD4x command: its 16-bit code, execution time in seconds, the number of words it
    returns and whether the chip accepts it while a periodic measurement runs."""

    code: int
    name: str
    execution_time: float
    response_words: int = 0
    while_measuring: bool = False


START_PERIODIC_MEASUREMENT = Command(0x21B1, "start_periodic_measurement", 0.0)
READ_MEASUREMENT = Command(0xEC05, "read_measurement", 0.001, 3, while_measuring=True)
STOP_PERIODIC_MEASUREMENT = Command(0x3F86, "stop_periodic_measurement", 0.5, while_measuring=True)
SET_TEMPERATURE_OFFSET = Command(0x241D, "set_temperature_offset", 0.001)
GET_TEMPERATURE_OFFSET = Command(0x2318, "get_temperature_offset", 0.001, 1)
SET_SENSOR_ALTITUDE = Command(0x2427, "set_sensor_altitude", 0.001)
GET_SENSOR_ALTITUDE = Command(0x2322, "get_sensor_altitude", 0.001, 1)
# set and get share the opcode: with an argument word it sets, without one it answers a word.
AMBIENT_PRESSURE = Command(0xE000, "set/get_ambient_pressure", 0.001, 1, while_measuring=True)
PERFORM_FORCED_RECALIBRATION = Command(0x362F, "perform_forced_recalibration", 0.4, 1)
SET_AUTOMATIC_SELF_CALIBRATION = Command(0x2416, "set_automatic_self_calibration_enabled", 0.001)
GET_AUTOMATIC_SELF_CALIBRATION = Command(
    0x2313, "get_automatic_self_calibration_enabled", 0.001, 1
)
START_LOW_POWER_PERIODIC_MEASUREMENT = Command(0x21AC, "start_low_power_periodic_measurement", 0.0)
GET_DATA_READY_STATUS = Command(0xE4B8, "get_data_ready_status", 0.001, 1, while_measuring=True)
PERSIST_SETTINGS = Command(0x3615, "persist_settings", 0.8)
GET_SERIAL_NUMBER = Command(0x3682, "get_serial_number", 0.001, 3)
PERFORM_SELF_TEST = Command(0x3639, "perform_self_test", 10.0, 1)
PERFORM_FACTORY_RESET = Command(0x3632, "perform_factory_reset", 1.2)
# 20 ms in older datasheets; 30 ms since v1.7 ("raised"), so the longer one is waited.
REINIT = Command(0x3646, "reinit", 0.03)
GET_SENSOR_VARIANT = Command(0x202F, "get_sensor_variant", 0.001, 1)
MEASURE_SINGLE_SHOT = Command(0x219D, "measure_single_shot", 5.0)
MEASURE_SINGLE_SHOT_RHT_ONLY = Command(0x2196, "measure_single_shot_rht_only", 0.05)
POWER_DOWN = Command(0x36E0, "power_down", 0.001)
# Never acknowledged; the datasheet (v1.3, table 31) gives 20 ms, Sensirion's driver model 30 ms:
# the longer is waited.
WAKE_UP = Command(0x36F6, "wake_up", 0.03)
SET_ASC_TARGET = Command(0x243A, "set_automatic_self_calibration_target", 0.001)
GET_ASC_TARGET = Command(0x233F, "get_automatic_self_calibration_target", 0.001, 1)
SET_ASC_INITIAL_PERIOD = Command(0x2445, "set_automatic_self_calibration_initial_period", 0.001)
GET_ASC_INITIAL_PERIOD = Command(0x2340, "get_automatic_self_calibration_initial_period", 0.001, 1)
SET_ASC_STANDARD_PERIOD = Command(0x244E, "set_automatic_self_calibration_standard_period", 0.001)
GET_ASC_STANDARD_PERIOD = Command(
    0x234B, "get_automatic_self_calibration_standard_period", 0.001, 1
)

COMMANDS: dict[int, Command] = {
    c.code: c
    for c in (
        START_PERIODIC_MEASUREMENT, READ_MEASUREMENT, STOP_PERIODIC_MEASUREMENT,
        SET_TEMPERATURE_OFFSET, GET_TEMPERATURE_OFFSET, SET_SENSOR_ALTITUDE, GET_SENSOR_ALTITUDE,
        AMBIENT_PRESSURE, PERFORM_FORCED_RECALIBRATION, SET_AUTOMATIC_SELF_CALIBRATION,
        GET_AUTOMATIC_SELF_CALIBRATION, START_LOW_POWER_PERIODIC_MEASUREMENT,
        GET_DATA_READY_STATUS, PERSIST_SETTINGS, GET_SERIAL_NUMBER, PERFORM_SELF_TEST,
        PERFORM_FACTORY_RESET, REINIT, GET_SENSOR_VARIANT, MEASURE_SINGLE_SHOT,
        MEASURE_SINGLE_SHOT_RHT_ONLY, POWER_DOWN, WAKE_UP, SET_ASC_TARGET, GET_ASC_TARGET,
        SET_ASC_INITIAL_PERIOD, GET_ASC_INITIAL_PERIOD, SET_ASC_STANDARD_PERIOD,
        GET_ASC_STANDARD_PERIOD,
    )
}
ALLOWED_WHILE_MEASURING = frozenset(c.code for c in COMMANDS.values() if c.while_measuring)

# --- timing and constants ----------------------------------------------------------------------

POWER_UP_TIME_S = 1.0  # from power-up until the chip answers its first command
PERIODIC_INTERVAL_S = 5.0  # signal update interval of start_periodic_measurement
LOW_POWER_INTERVAL_S = 30.0  # signal update interval of start_low_power_periodic_measurement
STALE_INTERVALS = 3  # read() reports a fault after this many intervals without data

I2C_ADDRESS = 0x62
DATA_READY_MASK = 0x07FF  # the 11 least significant bits; any set bit means data is ready
VARIANT_SHIFT = 12
VARIANTS: dict[int, str] = {0b0000: "SCD40", 0b0001: "SCD41", 0b0010: "SCD42", 0b0101: "SCD43"}
SINGLE_SHOT_VARIANTS = frozenset({"SCD41", "SCD43"})  # single shot and power_down/wake_up
ASC_PERIOD_VARIANTS = SINGLE_SHOT_VARIANTS  # the ASC initial and standard period commands
ASC_TARGET_DEFAULT_PPM = 400
ASC_INITIAL_PERIOD_DEFAULT_H = 44
ASC_STANDARD_PERIOD_DEFAULT_H = 156
ASC_PERIOD_STEP_H = 4  # the periods are whole multiples of 4 hours
ASC_SINGLE_SHOT_INTERVAL_S = 300.0  # single-shot ASC counts shots as 5-minute steps
SINGLE_SHOT_INTERVAL_MIN_S = 5.0  # "the fastest possible sampling interval"
SINGLE_SHOT_POLL_S = 0.1
SINGLE_SHOT_PATIENCE_S = 1.0  # after the 5 s, data ready is polled this long at most
FRC_FAILED = 0xFFFF
FRC_ZERO = 0x8000

CO2_MAX_PPM = 40000  # output range 0 .. 40000 ppm
TEMPERATURE_OFFSET_DEFAULT_DEGC = 4.0  # datasheet default, word 1498 = 0x05DA
TEMPERATURE_OFFSET_RANGE_DEGC = (0.0, 20.0)  # the datasheet's recommended range
ALTITUDE_RANGE_M = (0, 3000)
AMBIENT_PRESSURE_RANGE_HPA = (700.0, 1200.0)
AMBIENT_PRESSURE_DEFAULT_HPA = 1013


# --- conversions (datasheet section 3.6, "2^16 - 1" as the divisor) ------------------------------


def co2_from_word(word: int) -> int:
    """read_measurement word 0 to ppm: the word is the CO2 concentration (0x01F4 -> 500 ppm)."""
    return word


def temperature_from_word(word: int) -> float:
    """read_measurement word 1 to degC: T = -45 + 175 * word / 65535 (0x6667 -> 25.0 degC)."""
    return -45.0 + 175.0 * word / 0xFFFF


def humidity_from_word(word: int) -> float:
    """read_measurement word 2 to %RH: RH = 100 * word / 65535 (0x5EB9 -> 37.0 %RH)."""
    return 100.0 * word / 0xFFFF


def word_from_temperature(celsius: float) -> int:
    """The read_measurement word the chip sends for ``celsius``; clamped to -45 .. 130 degC."""
    return min(max(round((celsius + 45.0) * 0xFFFF / 175.0), 0), 0xFFFF)


def word_from_humidity(percent: float) -> int:
    """The read_measurement word the chip sends for ``percent`` %RH; clamped to 0 .. 100 %RH."""
    return min(max(round(percent * 0xFFFF / 100.0), 0), 0xFFFF)


def temperature_offset_word(offset: float) -> int:
    """Offset in degC to the set_temperature_offset word: round(offset * 65535 / 175).

    4 degC (the datasheet default) -> 1498 = 0x05DA; 5.4 degC -> 0x07E6. The word is unsigned,
    so a negative offset cannot be encoded.
    """
    if not math.isfinite(offset) or offset < 0:
        raise ValueError(f"temperature offset {offset} degC cannot be encoded: it must be >= 0")
    word = round(offset * 0xFFFF / 175.0)
    if word > 0xFFFF:
        raise ValueError(f"temperature offset {offset} degC exceeds the largest word (175 degC)")
    return word


def temperature_offset_from_word(word: int) -> float:
    """get_temperature_offset word to degC: 175 * word / 65535."""
    return 175.0 * word / 0xFFFF


def ambient_pressure_word(hpa: float) -> int:
    """Ambient pressure in hPa to the set_ambient_pressure word (hPa, rounded half up).

    Valid inputs are 700 .. 1200 hPa (datasheet); anything else raises ValueError.
    """
    low, high = AMBIENT_PRESSURE_RANGE_HPA
    if not (math.isfinite(hpa) and low <= hpa <= high):
        raise ValueError(
            f"ambient pressure {hpa} hPa is outside the {low:g} .. {high:g} hPa the SCD4x accepts "
            "(pass hPa, not Pa: 101325 Pa is 1013.25 hPa)"
        )
    # Half up, not Python's half-to-even: 986.5 hPa -> 987, as the C reference rounds.
    return math.floor(hpa + 0.5)


def asc_period_word(hours: int, shot_interval: float | None = None) -> int:
    """The word of set_automatic_self_calibration_initial/standard_period for ``hours`` of
    operation. In single-shot mode the chip counts shots as 5 minutes each, so the datasheet
    has the value scaled by 300 s / interval (a 10-minute interval halves it); the result is
    rounded (half up) to a multiple of 4 hours, as the chip requires."""
    scaled = hours if shot_interval is None else hours * ASC_SINGLE_SHOT_INTERVAL_S / shot_interval
    word = math.floor(scaled / ASC_PERIOD_STEP_H + 0.5) * ASC_PERIOD_STEP_H  # half up
    if not 0 <= word <= 0xFFFF - 3:
        raise ValueError(f"an ASC period of {hours} h ({word} after scaling) does not fit the "
                         "16-bit word")
    return word


def data_ready(status_word: int) -> bool:
    """get_data_ready_status: data is ready when any of the 11 least significant bits is set."""
    return status_word & DATA_READY_MASK != 0


def variant_from_word(word: int) -> str | None:
    """get_sensor_variant word to the part name from bits 15:12 (0 SCD40, 1 SCD41, 2 SCD42,
    5 SCD43); None for a code no datasheet defines."""
    return VARIANTS.get(word >> VARIANT_SHIFT)


def variant_word(name: str, low_bits: int = 0) -> int:
    """The get_sensor_variant word of variant ``name`` (inverse of :func:`variant_from_word`)."""
    for code, known in VARIANTS.items():
        if known == name:
            return (code << VARIANT_SHIFT) | (low_bits & 0x0FFF)
    raise ValueError(f"unknown SCD4x variant {name!r}: use one of {', '.join(VARIANTS.values())}")


def serial_from_words(words: Sequence[int]) -> int:
    """get_serial_number's three words to the 48-bit serial number (big endian)."""
    if len(words) != 3:
        raise ValueError(f"a serial number is 3 words, not {len(words)}")
    return (words[0] << 32) | (words[1] << 16) | words[2]


def frc_correction_from_word(word: int) -> int | None:
    """perform_forced_recalibration's answer to the correction in ppm (word - 0x8000).

    Returns None for 0xFFFF, the chip's "recalibration failed" answer.
    """
    return None if word == FRC_FAILED else word - FRC_ZERO


# --- identification ---------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Examination:
    """What :func:`examine` learnt: ``state`` is ``idle`` or ``measuring`` when the chip looks like
    an SCD4x, ``info`` the device info (None when it is not one) and ``reason`` why not."""

    info: DeviceInfo | None
    state: Literal["idle", "measuring", "unknown"]
    reason: str = ""


def _query(device: SensirionDevice, command: Command, args: Sequence[int] = ()) -> list[int]:
    return device.query(command.code, command.response_words, command.execution_time, args)


def examine(sensor: type[SCD4x], bus: Any, address: int) -> Examination:
    """Identify what answers at ``address`` without changing its state.

    1. get_data_ready_status (accepted idle or measuring, clears nothing): a CRC-valid word says
       a Sensirion-framed chip answers, nothing about which one.
    2. get_serial_number (idle only). Refused (NACK) while a periodic measurement runs: after a
       second CRC-valid get_data_ready_status this is reported as a *weak* identification and the
       measurement is left running. Accepted: three CRC-checked words, the 48-bit serial.
    3. get_sensor_variant: bits 15:12 must name a known variant. Serial + variant, all CRCs valid,
       is the positive identification.

    A NACK of the very first command (nothing there, unplugged, still powering up) raises
    NackError; a CRC mismatch means the device is not an SCD4x (or a transfer was corrupted).
    """
    device = SensirionDevice(bus, address, clock_of(bus))
    where = device.where
    try:
        status = _query(device, GET_DATA_READY_STATUS)[0]
    except CRCError as exc:
        return Examination(
            None, "unknown", f"its answer to get_data_ready_status failed the Sensirion CRC "
            f"({exc}); it is not an SCD4x, or the bus is corrupting data",
        )
    try:
        device.send(GET_SERIAL_NUMBER.code, wait=GET_SERIAL_NUMBER.execution_time)
    except NackError:
        # Measuring chips refuse idle-only commands; confirm it still answers an allowed one, so a
        # one-off NACK is not mistaken for the measuring state.
        try:
            status = _query(device, GET_DATA_READY_STATUS)[0]
        except CRCError as exc:
            return Examination(None, "unknown", f"second get_data_ready_status failed CRC ({exc})")
        info = sensor.device_info(
            bus, address, chip="SCD4x",
            details={
                "identification": "weak",
                "state": "measuring",
                "data_ready": data_ready(status),
                "evidence": "CRC-valid get_data_ready_status at 0x62, get_serial_number refused "
                            "(NACK) as an SCD4x does while measuring; serial and variant can only "
                            "be read after stop_periodic_measurement",
            },
        )
        return Examination(info, "measuring")
    try:
        serial = serial_from_words(
            device.read_words(GET_SERIAL_NUMBER.response_words, "get_serial_number response")
        )
        variant_raw = _query(device, GET_SENSOR_VARIANT)[0]
    except CRCError as exc:
        return Examination(None, "unknown", f"its serial number or variant failed CRC ({exc})")
    variant = variant_from_word(variant_raw)
    if variant is None:
        known = ", ".join(f"{code} {name}" for code, name in VARIANTS.items())
        return Examination(
            None, "idle",
            f"{where} answered get_sensor_variant with 0x{variant_raw:04x}: bits 15:12 = "
            f"{variant_raw >> VARIANT_SHIFT} is no SCD4x variant ({known}). If it is a newer "
            f"SCD4x part, this driver needs an update",
        )
    info = sensor.device_info(
        bus, address, chip=variant, variant=variant, serial=f"{serial:012x}",
        details={
            "identification": "positive",
            "state": "idle",
            "variant_word": f"0x{variant_raw:04x}",
            "data_ready": data_ready(status),
        },
    )
    return Examination(info, "idle")


# --- the driver -------------------------------------------------------------------------------


class SCD4xReading(Reading):
    co2: int | None = quantity("ppm", "CO2 concentration, output range 0 .. 40000 ppm; empty "
                               "when the chip marks the sample invalid (CO2 word 0)")
    temperature: float = quantity("degC", "Temperature (after the chip's temperature offset)")
    humidity: float = quantity("%RH", "Relative humidity")


class SCD4xOptions(SensorOptions):
    mode: Literal["periodic", "low_power", "single_shot"] = Field(
        "periodic",
        description="periodic: new data every 5 s; low_power: every 30 s, at a fraction of the "
        "average supply current; single_shot (SCD41/SCD43): one measurement per read, every "
        "single_shot_interval, idle (or powered down) in between",
    )
    single_shot_interval: float = Field(
        ASC_SINGLE_SHOT_INTERVAL_S, ge=SINGLE_SHOT_INTERVAL_MIN_S,
        description="single_shot mode: seconds between measurements (at least 5; the ASC is "
        "tuned for 300)",
    )
    power_down: bool = Field(
        False,
        description="single_shot mode: power the chip down between measurements (power_down "
        "0x36E0, wake_up 0x36F6); the first measurement after each wake-up is discarded, as "
        "the datasheet asks, so each reading takes two (10 s)",
    )
    asc_target: int = Field(
        ASC_TARGET_DEFAULT_PPM, ge=0, le=CO2_MAX_PPM,
        description="ASC baseline target: the CO2 ppm the sensor is assumed to see at least "
        "once per ASC period (factory 400)",
    )
    asc_initial_period: int = Field(
        ASC_INITIAL_PERIOD_DEFAULT_H, ge=0, le=0xFFFC, multiple_of=ASC_PERIOD_STEP_H,
        description="Hours of operation before the first ASC correction, a multiple of 4 "
        "(factory 44; SCD41/SCD43)",
    )
    asc_standard_period: int = Field(
        ASC_STANDARD_PERIOD_DEFAULT_H, ge=0, le=0xFFFC, multiple_of=ASC_PERIOD_STEP_H,
        description="Hours of operation between later ASC corrections, a multiple of 4 "
        "(factory 156; SCD41/SCD43)",
    )
    temperature_offset: float = Field(
        TEMPERATURE_OFFSET_DEFAULT_DEGC,
        description="degC the chip subtracts from its temperature for self-heating, 0 .. 20 "
        "(datasheet default 4); it also corrects the humidity, never the CO2",
    )
    altitude: int = Field(
        0, description="Sensor altitude in m above sea level, 0 .. 3000, for CO2 pressure "
        "compensation until set_ambient_pressure() is called"
    )
    automatic_self_calibration: bool = Field(
        True, description="ASC: assumes fresh air (400 ppm) at least once a week of operation"
    )

    @field_validator("temperature_offset")
    @classmethod
    def _offset_in_range(cls, value: float) -> float:
        low, high = TEMPERATURE_OFFSET_RANGE_DEGC
        if not (math.isfinite(value) and low <= value <= high):
            raise ValueError(
                f"temperature_offset must be {low:g} .. {high:g} degC (the datasheet's range; "
                "measure it as T_reported - T_reference + current offset)"
            )
        return value

    @field_validator("altitude")
    @classmethod
    def _altitude_in_range(cls, value: int) -> int:
        low, high = ALTITUDE_RANGE_M
        if not low <= value <= high:
            raise ValueError(
                f"altitude must be {low} .. {high} m above sea level; higher up, feed the "
                "pressure instead with set_ambient_pressure()"
            )
        return value

    @model_validator(mode="after")
    def _power_down_needs_single_shot(self) -> SCD4xOptions:
        if self.power_down and self.mode != "single_shot":
            raise ValueError("power_down applies to mode = \"single_shot\" only (a periodic "
                             "measurement keeps the chip awake)")
        return self

    @property
    def interval(self) -> float:
        """Seconds between new results in this mode."""
        if self.mode == "single_shot":
            return self.single_shot_interval
        return PERIODIC_INTERVAL_S if self.mode == "periodic" else LOW_POWER_INTERVAL_S

    @property
    def periodic(self) -> bool:
        return self.mode != "single_shot"

    @property
    def asc_periods_default(self) -> bool:
        return (self.asc_initial_period, self.asc_standard_period) == (
            ASC_INITIAL_PERIOD_DEFAULT_H, ASC_STANDARD_PERIOD_DEFAULT_H)


class SCD4x(Sensor):
    """Sensirion SCD40/SCD41/SCD42/SCD43 at 0x62 (fixed)."""

    name: ClassVar[str] = "scd4x"
    chip: ClassVar[str] = "SCD4x"
    addresses: ClassVar[tuple[int, ...]] = (I2C_ADDRESS,)
    Reading = SCD4xReading
    Options = SCD4xOptions
    default_period: ClassVar[float] = PERIODIC_INTERVAL_S
    clock_stretching: ClassVar[bool] = False
    # get_data_ready_status E4B8 and get_serial_number 3682 are commands: at 0x62, where an
    # MCP4725 DAC takes 36 82 as a fast write (output powered down), so they follow a precheck.
    identify_writes: ClassVar[bool] = True
    options: SCD4xOptions

    def __init__(
        self,
        bus: Any,
        address: int | None = None,
        options: SensorOptions | dict[str, Any] | None = None,
        *,
        clock: Clock | None = None,
    ) -> None:
        super().__init__(bus, address, options, clock=clock)
        self.device: SensirionDevice = SensirionDevice(bus, self.address, self.clock)
        self._measuring: bool | None = None  # None: not known yet (not opened)
        self._data_since: float | None = None  # when data was last read or measurement started
        self._asleep = False  # powered down (single_shot with power_down)
        self._discard_next_shot = True  # the first single shot after power-up or wake-up

    # --- identification ---------------------------------------------------------------------

    @classmethod
    def period_for(cls, options: SensorOptions) -> float:
        """5 s in periodic mode, 30 s in low-power periodic mode."""
        assert isinstance(options, SCD4xOptions)
        return options.interval

    @classmethod
    def precheck(cls, bus: Any, address: int) -> Precheck:
        """Plain reads only: an SCD4x with no response waiting does not acknowledge a read
        header; an MCP4725 DAC (or a PCA9685) at 0x62 answers every read (see
        :func:`companion_core.bus.sensirion.refuses_plain_reads`)."""
        return refuses_plain_reads(bus, address, cls.chip)

    @classmethod
    def identify(cls, bus: Any, address: int) -> DeviceInfo | None:
        """Identify the SCD4x at ``address``, idle or measuring, without stopping it.

        Idle: positive identification (serial number and variant, every CRC checked), chip is
        the variant name. Measuring: a weak identification (chip ``"SCD4x"``, no serial, details
        say why); see :func:`examine`. None when something else answers.
        """
        return examine(cls, bus, address).info

    # --- life cycle --------------------------------------------------------------------------

    def open(self) -> DeviceInfo:
        """Identify (stopping a running measurement to read serial and variant), configure from
        the options and start the periodic measurement; returns the positive device info.

        A chip that has just been powered NACKs for up to 1 s, so a NACK on the first command is
        waited out once. Raises IdentityError if the address holds another chip.
        """
        if self.options.power_down:
            self._wake_up()  # left powered down by an earlier run, perhaps
        try:
            exam = examine(type(self), self.bus, self.address)
        except NackError:
            self.clock.sleep(POWER_UP_TIME_S)
            exam = examine(type(self), self.bus, self.address)
        if exam.state == "measuring":
            self._measuring = True
            self._stop_measurement()
            exam = examine(type(self), self.bus, self.address)
        if exam.info is None or exam.state != "idle":
            reason = exam.reason or "it still refuses idle-only commands after a stop"
            raise IdentityError(
                f"the device at {self.device.where} is not a usable SCD4x: {reason}. Check the "
                "wiring (0x62 is fixed) or run `companion probe`."
            )
        self._measuring = False
        self.info = exam.info
        self.configure()
        return exam.info

    def configure(self) -> None:
        """Write the options (only those that differ from the chip's), then start measuring (in
        single_shot mode, measurements start with each read)."""
        self._check_variant()
        self._ensure_idle()
        self._apply_settings()
        self._discard_next_shot = True
        if self.options.periodic:
            self._start_measurement()
        elif self.options.power_down:
            self._power_down()

    def _check_variant(self) -> None:
        variant = self.variant
        if not self.options.periodic and variant not in SINGLE_SHOT_VARIANTS:
            raise SensorError(
                f"single_shot mode needs an SCD41 or SCD43; the chip at {self.device.where} is "
                f"an {variant}: use mode = \"periodic\" or \"low_power\""
            )
        if not self.options.asc_periods_default and variant not in ASC_PERIOD_VARIANTS:
            raise SensorError(
                f"the {variant} at {self.device.where} has no ASC period commands (SCD41/SCD43 "
                "only): leave asc_initial_period and asc_standard_period at 44 and 156 h"
            )

    def close(self) -> None:
        """Stop the periodic measurement and wait the 500 ms until the chip is idle again (a
        powered-down single-shot chip is left asleep)."""
        if self._measuring:
            self._stop_measurement()

    def check_state(self) -> str | None:
        """Periodic modes: the chip must still refuse an idle-only command (get_serial_number
        is NACKed while measuring); answering it means it fell back to idle, the state of a
        chip after power-up. Single shot: the temperature offset word must be the configured
        one (a power cycle reloads it from EEPROM). One 1 ms command either way."""
        if self.options.periodic:
            if self._measuring is False or self._still_measuring():
                return None
            return "idle instead of measuring (the power-on state): its RAM settings are lost too"
        if self._asleep:
            return None
        word = self._query(GET_TEMPERATURE_OFFSET)[0]
        wanted = temperature_offset_word(self.options.temperature_offset)
        if word != wanted:
            return f"temperature offset word 0x{word:04x}, not 0x{wanted:04x}: settings reloaded"
        return None

    def recover(self) -> DeviceInfo:
        """Re-initialise without a stop/start: a chip still measuring is left measuring (its
        identity was established by open(), and a measuring SCD4x cannot tell its serial);
        a chip found idle (powered up anew) is configured and started as by open()."""
        if self.options.power_down:
            self._wake_up()
        exam = examine(type(self), self.bus, self.address)
        if exam.info is None:
            raise IdentityError(
                f"the device at {self.device.where} is no longer an SCD4x: {exam.reason}"
            )
        if exam.state == "measuring" and self.options.periodic:
            self._measuring = True
            self._data_since = self.clock.monotonic()
            return self.info or exam.info
        if exam.state == "measuring":
            self._measuring = True  # single shot expected: stop what someone else started
        else:
            self._measuring = False
            self.info = exam.info
        self.configure()
        return self.info or exam.info

    @property
    def result_interval(self) -> float:
        """Seconds between new results in the configured mode (5 s or 30 s)."""
        return self.options.interval

    @property
    def variant(self) -> str | None:
        """The variant found by ``open()`` (``"SCD41"`` ...), None before."""
        return self.info.variant if self.info else None

    # --- reading ------------------------------------------------------------------------------

    def read(self) -> SCD4xReading | None:
        """The newest result, or None when the chip has none since the last read.

        Costs two 1 ms commands, never waits for the chip's 5 s cycle. When no data has come for
        three intervals it raises SensorTimeoutError (still measuring, never ready) or
        ChipFaultError (the chip fell back to idle: power loss or another process stopped it).
        """
        if not self.options.periodic:
            return self._read_single_shot()
        status = self._query(GET_DATA_READY_STATUS)[0]
        now = self.clock.monotonic()
        if self._data_since is None:
            self._data_since = now
        if not data_ready(status):
            if self._measuring is not False:
                self._check_stale(now)
            return None
        self._data_since = now
        return self._read_measurement()

    def _read_measurement(self) -> SCD4xReading:
        co2, temperature, humidity = self._query(READ_MEASUREMENT)
        # A CO2 word of 0 is the chip's marker of an invalid CO2 value (an RHT-only shot, a
        # sample the CO2 path could not complete): temperature and humidity are still measured.
        return SCD4xReading(
            co2=co2_from_word(co2) if co2 else None,
            temperature=temperature_from_word(temperature),
            humidity=humidity_from_word(humidity),
        )

    def _read_single_shot(self) -> SCD4xReading:
        """One measure_single_shot: wake the chip when powered down, discard the first shot after
        power-up or wake-up, power it down again. Waits the 5 s (10 s with a discarded shot) on
        the driver's clock, which in the service lets the bus's other sensors run."""
        if self._asleep:
            self._wake_up()
        if self._discard_next_shot:
            self._single_shot()
            self._discard_next_shot = False
        reading = self._single_shot()
        if self.options.power_down:
            self._power_down()
        return reading

    def _single_shot(self) -> SCD4xReading:
        self._send(MEASURE_SINGLE_SHOT)
        deadline = self.clock.monotonic() + SINGLE_SHOT_PATIENCE_S
        while not data_ready(self._query(GET_DATA_READY_STATUS)[0]):
            if self.clock.monotonic() >= deadline:
                raise SensorTimeoutError(
                    f"SCD4x at {self.device.where}: single-shot result not ready "
                    f"{MEASURE_SINGLE_SHOT.execution_time + SINGLE_SHOT_PATIENCE_S:g} s after "
                    "measure_single_shot; power-cycle it if this persists"
                )
            self.clock.sleep(SINGLE_SHOT_POLL_S)
        return self._read_measurement()

    def _power_down(self) -> None:
        self._send(POWER_DOWN)
        self._asleep = True

    def _wake_up(self) -> None:
        """wake_up is never acknowledged: the NACK is expected; then the 30 ms are waited."""
        with contextlib.suppress(NackError):
            self.device.write(command_bytes(WAKE_UP.code), "command 0x36f6 (wake_up)")
        self.clock.sleep(WAKE_UP.execution_time)
        self._asleep = False
        self._discard_next_shot = True

    def _check_stale(self, now: float) -> None:
        assert self._data_since is not None
        waited = now - self._data_since
        interval = self.options.interval
        if waited <= STALE_INTERVALS * interval:
            return
        if self._still_measuring():
            # Still in periodic mode, but the chip never sets data-ready.
            raise SensorTimeoutError(
                f"SCD4x at {self.device.where} measures every {interval:g} s but has reported no "
                f"new data for {waited:.1f} s; power-cycle it if this persists"
            )
        raise StateLostError(
            f"SCD4x at {self.device.where} is idle although it was measuring (it lost power or "
            "another program stopped it): its RAM settings are lost too; reopen the sensor"
        )

    def _still_measuring(self) -> bool:
        """Send get_serial_number, an idle-only command: a NACK means a periodic measurement
        still runs; an answer (read out) means the chip is idle, and ``_measuring`` is cleared."""
        try:
            self.device.send(GET_SERIAL_NUMBER.code, wait=GET_SERIAL_NUMBER.execution_time)
        except NackError:
            return True
        self.device.read_words(GET_SERIAL_NUMBER.response_words, "get_serial_number response")
        self._measuring = False
        return False

    # --- compensation and calibration -------------------------------------------------------

    def set_ambient_pressure(self, hpa: float) -> None:
        """Compensate CO2 for ambient pressure ``hpa`` (700 .. 1200 hPa); works while measuring.

        Overrides the altitude compensation until the next open(). Feed it from a barometer on
        the same vehicle as the altitude changes; the chip keeps the value in RAM only.
        """
        word = ambient_pressure_word(hpa)
        self._send(AMBIENT_PRESSURE, (word,))

    def get_ambient_pressure(self) -> int:
        """The ambient pressure in hPa the chip compensates for (default 1013); works measuring."""
        return self._query(AMBIENT_PRESSURE)[0]

    def persist_settings(self) -> None:
        """Store offset, altitude and ASC in the chip's EEPROM (800 ms).

        Only on an explicit call: the EEPROM is specified for 2000 write cycles.
        """
        with self._idle():
            self._send(PERSIST_SETTINGS)

    def forced_recalibration(self, target_ppm: int) -> int:
        """Recalibrate to a known reference ``target_ppm``; returns the correction in ppm.

        The chip must have measured in its usual mode for at least 3 minutes in a stable
        atmosphere first. Raises ChipFaultError when the chip answers 0xFFFF (failed).
        """
        if isinstance(target_ppm, bool) or not isinstance(target_ppm, int):
            raise TypeError(f"target_ppm must be an integer ppm, not {target_ppm!r}")
        if not 0 < target_ppm <= CO2_MAX_PPM:
            raise ValueError(
                f"target_ppm {target_ppm} is outside the SCD4x output range 1 .. {CO2_MAX_PPM} ppm"
                " (outdoor air is about 420 ppm)"
            )
        with self._idle():
            word = self._query(PERFORM_FORCED_RECALIBRATION, (target_ppm,))[0]
        correction = frc_correction_from_word(word)
        if correction is None:
            raise ChipFaultError(
                f"SCD4x at {self.device.where}: forced recalibration failed (answer 0xFFFF); let "
                "it measure for at least 3 minutes in a stable atmosphere, then try again"
            )
        return correction

    def self_test(self) -> None:
        """Run the chip's self test (10 s); raises ChipFaultError on a non-zero result."""
        with self._idle():
            result = self._query(PERFORM_SELF_TEST)[0]
        if result != 0:
            raise ChipFaultError(
                f"SCD4x at {self.device.where}: self test reported malfunction 0x{result:04x}; "
                "check the supply voltage, then replace the sensor"
            )

    def factory_reset(self) -> None:
        """Erase EEPROM settings and FRC/ASC history (1.2 s), then re-apply the options."""
        with self._idle():
            self._send(PERFORM_FACTORY_RESET)
            self._apply_settings()

    def reinit(self) -> None:
        """Reload the settings from EEPROM (30 ms), then re-apply the options."""
        with self._idle():
            self._send(REINIT)
            self._apply_settings()

    def measure_single_shot(self) -> SCD4xReading:
        """One on-demand measurement (SCD41/SCD43 only); blocks 5 s, then returns it.

        ``co2`` is None when the chip flags the CO2 value invalid (word 0); temperature and
        humidity are kept. Stops a running periodic measurement first and restarts it
        afterwards.
        """
        if self.info is None or self.info.variant is None:
            raise SensorError("measure_single_shot() needs the variant: call open() first")
        if self.info.variant not in SINGLE_SHOT_VARIANTS:
            raise SensorError(
                f"single-shot measurement is not available on the {self.info.variant} (only "
                f"{' and '.join(sorted(SINGLE_SHOT_VARIANTS))}); use the periodic modes"
            )
        with self._idle():
            if self._asleep:
                self._wake_up()
            reading = self._single_shot()
            self._discard_next_shot = False
            return reading

    # --- state handling -----------------------------------------------------------------------

    def _send(self, command: Command, args: Sequence[int] = ()) -> None:
        self.device.send(command.code, args, command.execution_time)

    def _query(self, command: Command, args: Sequence[int] = ()) -> list[int]:
        return _query(self.device, command, args)

    def _apply_settings(self) -> None:
        """Write each option only when the chip's value differs (the chip must be idle)."""
        opts = self.options
        offset = temperature_offset_word(opts.temperature_offset)
        if self._query(GET_TEMPERATURE_OFFSET)[0] != offset:
            self._send(SET_TEMPERATURE_OFFSET, (offset,))
        # A pressure set earlier (by this or another program) overrides the altitude until the
        # altitude is written again, so a non-default pressure forces the write.
        altitude_differs = self._query(GET_SENSOR_ALTITUDE)[0] != opts.altitude
        if altitude_differs or self._query(AMBIENT_PRESSURE)[0] != AMBIENT_PRESSURE_DEFAULT_HPA:
            self._send(SET_SENSOR_ALTITUDE, (opts.altitude,))
        asc = int(opts.automatic_self_calibration)
        if self._query(GET_AUTOMATIC_SELF_CALIBRATION)[0] != asc:
            self._send(SET_AUTOMATIC_SELF_CALIBRATION, (asc,))
        if self._query(GET_ASC_TARGET)[0] != opts.asc_target:
            self._send(SET_ASC_TARGET, (opts.asc_target,))
        if self.variant in ASC_PERIOD_VARIANTS:
            shots = None if opts.periodic else opts.single_shot_interval
            for getter, setter, hours in (
                (GET_ASC_INITIAL_PERIOD, SET_ASC_INITIAL_PERIOD, opts.asc_initial_period),
                (GET_ASC_STANDARD_PERIOD, SET_ASC_STANDARD_PERIOD, opts.asc_standard_period),
            ):
                word = asc_period_word(hours, shots)
                if self._query(getter)[0] != word:
                    self._send(setter, (word,))

    def _start_measurement(self) -> None:
        if not self.options.periodic:
            return  # single shot: each read measures
        start = (START_PERIODIC_MEASUREMENT if self.options.mode == "periodic"
                 else START_LOW_POWER_PERIODIC_MEASUREMENT)
        self._send(start)
        self._measuring = True
        self._data_since = self.clock.monotonic()

    def _stop_measurement(self) -> None:
        self._send(STOP_PERIODIC_MEASUREMENT)  # waits the 500 ms the chip needs
        self._measuring = False

    def _ensure_idle(self) -> bool:
        """Bring the chip to idle; True if a running measurement had to be stopped."""
        if self._asleep:
            self._wake_up()
        if self._measuring is None:
            self._measuring = examine(type(self), self.bus, self.address).state == "measuring"
        if self._measuring:
            self._stop_measurement()
            return True
        return False

    @contextlib.contextmanager
    def _idle(self) -> Iterator[None]:
        """Run an idle-only operation: stop first if measuring, restart afterwards."""
        was_measuring = self._ensure_idle()
        try:
            yield
        except BaseException:
            if was_measuring:
                # Keep the original error; a failing restart would only hide it.
                with contextlib.suppress(CompanionError):
                    self._start_measurement()
            raise
        if was_measuring:
            self._start_measurement()
