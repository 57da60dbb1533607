"""ams CCS811 driver (datasheet DS000459).

The CCS811 is a metal-oxide gas sensor with its own microcontroller. Its registers are
*mailboxes*: each address holds a fixed number of bytes, and the bytes of one read or write all
belong to that mailbox (the address does not increment). After power-up the chip runs its boot
loader ("boot mode"), which offers only identification, status and firmware-update mailboxes;
a write of APP_START (0xF4, no data) starts the application ("app mode"), where the measurement
mailboxes exist. Every mailbox is read MSB first.

The chip stretches the I2C clock, which the Raspberry Pi's hardware I2C controller mishandles;
bus errors raised here carry the workaround in their message.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, ClassVar, Literal, NamedTuple

from pydantic import Field, field_validator, model_validator

from companion_core import DeviceInfo, Reading, Sensor, SensorOptions, quantity
from companion_core.bus.device import I2CDevice
from companion_core.clock import Clock
from companion_core.errors import (
    BusError,
    BusIOError,
    ChipFaultError,
    IdentityError,
    NackError,
    SensorTimeoutError,
    StateLostError,
)
from companion_core.state import SensorState
from companion_plugin_ccs811.baseline import BaselineKeeper, describe_saved

# --- mailbox map (datasheet figures "Application Register Map" and "Bootloader Register Map") -----
STATUS = 0x00
MEAS_MODE = 0x01
ALG_RESULT_DATA = 0x02
RAW_DATA = 0x03
ENV_DATA = 0x05
THRESHOLDS = 0x10
BASELINE = 0x11
HW_ID = 0x20
HW_VERSION = 0x21
FW_BOOT_VERSION = 0x23
FW_APP_VERSION = 0x24
ERROR_ID = 0xE0
APP_START = 0xF4
SW_RESET = 0xFF


@dataclasses.dataclass(frozen=True)
class Mailbox:
    """One mailbox: size in bytes (reads must not exceed it), access, the modes it exists in."""

    name: str
    address: int
    size: int
    access: Literal["r", "w", "rw"]
    boot: bool
    app: bool


# NTC (0x06) and the firmware-update mailboxes APP_ERASE/APP_DATA/APP_VERIFY (0xF1-0xF3) exist
# on the chip but are not used by this driver, so they are left out of the map.
MAILBOXES: tuple[Mailbox, ...] = (
    Mailbox("STATUS", STATUS, 1, "r", boot=True, app=True),
    Mailbox("MEAS_MODE", MEAS_MODE, 1, "rw", boot=False, app=True),
    Mailbox("ALG_RESULT_DATA", ALG_RESULT_DATA, 8, "r", boot=False, app=True),
    Mailbox("RAW_DATA", RAW_DATA, 2, "r", boot=False, app=True),
    Mailbox("ENV_DATA", ENV_DATA, 4, "w", boot=False, app=True),
    Mailbox("THRESHOLDS", THRESHOLDS, 5, "w", boot=False, app=True),
    Mailbox("BASELINE", BASELINE, 2, "rw", boot=False, app=True),
    Mailbox("HW_ID", HW_ID, 1, "r", boot=True, app=True),
    Mailbox("HW_VERSION", HW_VERSION, 1, "r", boot=True, app=True),
    Mailbox("FW_BOOT_VERSION", FW_BOOT_VERSION, 2, "r", boot=True, app=True),
    Mailbox("FW_APP_VERSION", FW_APP_VERSION, 2, "r", boot=True, app=True),
    Mailbox("ERROR_ID", ERROR_ID, 1, "r", boot=True, app=True),
    Mailbox("APP_START", APP_START, 0, "w", boot=True, app=False),
    Mailbox("SW_RESET", SW_RESET, 4, "w", boot=True, app=True),
)
MAILBOX_BY_ADDRESS: dict[int, Mailbox] = {m.address: m for m in MAILBOXES}

# --- STATUS bits (datasheet "Status Register") ----------------------------------------------------
FW_MODE = 1 << 7  # 1: application mode
APP_ERASE_DONE = 1 << 6  # boot mode only
APP_VERIFY_DONE = 1 << 5  # boot mode only
APP_VALID = 1 << 4  # a valid application firmware is loaded
DATA_READY = 1 << 3  # cleared by reading ALG_RESULT_DATA
ERROR = 1 << 0  # cleared only by reading ERROR_ID
# Bits that are always clear in application mode (6:5 are boot-only flags cleared by APP_START,
# 2:1 are reserved): a set one means the byte was corrupted on the wire.
STATUS_CLEAR_IN_APP = APP_ERASE_DONE | APP_VERIFY_DONE | 0b110

# --- MEAS_MODE fields (datasheet "Measurement and Conditions Register") ---------------------------
DRIVE_MODE_SHIFT = 4
DRIVE_MODE_MASK = 0b111 << DRIVE_MODE_SHIFT
INTERRUPT = 1 << 3  # nINT asserted when new data is ready
INT_THRESH = 1 << 2  # nINT only when eCO2 crosses a THRESHOLDS band
MEAS_MODE_RESERVED = 0b1000_0011

DRIVE_MODE_IDLE = 0
# Seconds between samples per drive mode; mode 4 updates RAW_DATA only (no eCO2/TVOC).
DRIVE_MODE_INTERVAL_S: dict[int, float] = {1: 1.0, 2: 10.0, 3: 60.0, 4: 0.25}
RAW_ONLY_DRIVE_MODE = 4
SUPPORTED_INTERVALS_S: dict[float, int] = {1.0: 1, 10.0: 2, 60.0: 3}

# --- ERROR_ID bits (datasheet "ERROR_ID Register Codes"): bit, name, meaning and remedy -----------
ERROR_BITS: tuple[tuple[int, str, str], ...] = (
    (0, "WRITE_REG_INVALID",
     "a write to a mailbox that does not exist in the current mode (another program on the bus, "
     "or a write in boot mode)"),
    (1, "READ_REG_INVALID",
     "a read from a mailbox that does not exist in the current mode, or longer than the mailbox"),
    (2, "MEASMODE_INVALID", "an unsupported drive mode was written to MEAS_MODE"),
    (3, "MAX_RESISTANCE",
     "the sensor resistance reached the top of its range: the gas concentration is extreme or "
     "the MOX element is damaged"),
    (4, "HEATER_FAULT",
     "the heater current is out of range: check the supply (1.8-3.6 V, at least 30 mA)"),
    (5, "HEATER_SUPPLY",
     "the heater voltage is not applied correctly: check VDD and its current capability"),
)

# --- values and encodings -------------------------------------------------------------------------
HW_ID_VALUE = 0x81  # the CCS81x family
HW_MAJOR_CCS811 = 1  # top nibble of HW_VERSION identifies the CCS811
SW_RESET_SEQUENCE = bytes((0x11, 0xE5, 0x72, 0x8A))

ECO2_MIN_PPM, ECO2_MAX_PPM = 400, 8192  # application firmware 1.x clips its output to these
TVOC_MAX_PPB = 1187
# Application firmware 2.0.0 (ams release notes): "Extend eCO2 maximum output value to 64000
# ppm", "Extend TVOC maximum output value to 64000"; 2.0.1 keeps them.
ECO2_MAX_PPM_V2, TVOC_MAX_PPB_V2 = 64000, 64000

THRESHOLD_DEFAULTS = (1500, 2500, 50)  # low-to-medium, medium-to-high (ppm), hysteresis (ppm)

RAW_CURRENT_SHIFT = 10  # RAW_DATA bits 15:10: current through the sensor, 0..63 uA
RAW_VOLTAGE_MASK = 0x03FF  # bits 9:0: voltage across the sensor, 1023 = 1.65 V
RAW_VOLTAGE_FULL_SCALE_V = 1.65
RAW_VOLTAGE_FULL_SCALE_CODE = 1023

ENV_SCALE = 512  # ENV_DATA counts per %RH and per degC
ENV_TEMPERATURE_OFFSET_C = 25.0  # a temperature count of 0 means -25 degC
ENV_HUMIDITY_MAX_RH = 100.0
ENV_TEMPERATURE_MIN_C = -40.0  # the chip's lowest storage temperature: colder is a bad input
ENV_TEMPERATURE_MAX_C = 0xFFFF / ENV_SCALE - ENV_TEMPERATURE_OFFSET_C  # 102.998 degC
DEFAULT_ENV_DATA = bytes((0x64, 0x00, 0x64, 0x00))  # 50 %RH, 25 degC

# --- timing ---------------------------------------------------------------------------------------
APP_START_TIME_S = 0.001  # APP_START to application mode (public drivers wait 1 ms)
RESET_TIME_S = 0.002  # SW_RESET to boot mode (public drivers wait 2 ms)
STARTUP_TIMEOUT_S = 0.1  # bound of the STATUS poll that follows either wait
STATUS_POLL_S = 0.005
CONDITIONING_S = 20 * 60.0  # after MEAS_MODE starts measuring, before accurate readings/BASELINE
DOWNSHIFT_IDLE_S = 10 * 60.0  # idle time the datasheet asks for before a slower drive mode
BURN_IN_S = 48 * 3600.0  # early-life burn-in of a new sensor

CLOCK_STRETCH_HINT = (
    "the CCS811 stretches the I2C clock, which the Raspberry Pi's hardware I2C mishandles: add "
    "`dtparam=i2c_arm_baudrate=10000` to /boot/firmware/config.txt and reboot, or put the sensor "
    "on a bit-banged bus (`dtoverlay=i2c-gpio,bus=3,i2c_gpio_sda=23,i2c_gpio_scl=24`, then use "
    "bus 3); also check that nWAKE is tied to GND (with nWAKE high the chip sleeps and does not "
    "answer)"
)


# --- conversions ----------------------------------------------------------------------------------


class AlgResultData(NamedTuple):
    """The 8 bytes of ALG_RESULT_DATA, decoded: eCO2 ppm, TVOC ppb, STATUS, ERROR_ID, RAW_DATA."""

    eco2: int
    tvoc: int
    status: int
    error_id: int
    raw: int


def decode_alg_result_data(data: bytes) -> AlgResultData:
    """ALG_RESULT_DATA (8 bytes, MSB first) to its fields."""
    if len(data) != 8:
        raise ValueError(f"ALG_RESULT_DATA is 8 bytes, got {len(data)}")
    return AlgResultData(
        eco2=int.from_bytes(data[0:2], "big"),
        tvoc=int.from_bytes(data[2:4], "big"),
        status=data[4],
        error_id=data[5],
        raw=int.from_bytes(data[6:8], "big"),
    )


def encode_alg_result_data(eco2: int, tvoc: int, status: int, error_id: int, raw: int) -> bytes:
    """The 8 bytes of ALG_RESULT_DATA for the given fields (the emulator's side)."""
    return (
        eco2.to_bytes(2, "big") + tvoc.to_bytes(2, "big") + bytes((status, error_id))
        + raw.to_bytes(2, "big")
    )


def decode_raw_data(raw: int) -> tuple[int, float]:
    """RAW_DATA word to (current in uA, voltage in V): 0xFFFF -> (63, 1.65)."""
    current = raw >> RAW_CURRENT_SHIFT
    voltage = (raw & RAW_VOLTAGE_MASK) * RAW_VOLTAGE_FULL_SCALE_V / RAW_VOLTAGE_FULL_SCALE_CODE
    return current, voltage


def encode_raw_data(current_ua: int, voltage_v: float) -> int:
    """(current in uA, voltage in V) to a RAW_DATA word; voltage rounded to 1.65 V / 1023."""
    if not 0 <= current_ua <= 63:
        raise ValueError(f"the raw sensor current is 0..63 uA, not {current_ua}")
    code = round(voltage_v / RAW_VOLTAGE_FULL_SCALE_V * RAW_VOLTAGE_FULL_SCALE_CODE)
    if not 0 <= code <= RAW_VOLTAGE_FULL_SCALE_CODE:
        raise ValueError(f"the raw sensor voltage is 0..1.65 V, not {voltage_v}")
    return (current_ua << RAW_CURRENT_SHIFT) | code


def encode_env_data(humidity_rh: float, temperature_c: float) -> bytes:
    """ENV_DATA bytes: RH and T+25 in 1/512 units, each uint16 big-endian.

    50 %RH, 25 degC -> ``64 00 64 00``; 48.5 %RH, 23.5 degC -> ``61 00 61 00`` (the
    datasheet's examples). Temperatures from -40 to -25 degC are written as zero counts, as the
    datasheet asks for anything below -25 degC. Raises ValueError outside 0..100 %RH or
    -40..102.998 degC.
    """
    if not (math.isfinite(humidity_rh) and 0.0 <= humidity_rh <= ENV_HUMIDITY_MAX_RH):
        raise ValueError(
            f"CCS811 ENV_DATA: humidity {humidity_rh!r} %RH is outside 0..100 %RH; pass the "
            "relative humidity in percent (clamp a humidity sensor's small overshoot first)"
        )
    if not (
        math.isfinite(temperature_c)
        and ENV_TEMPERATURE_MIN_C <= temperature_c <= ENV_TEMPERATURE_MAX_C
    ):
        raise ValueError(
            f"CCS811 ENV_DATA: temperature {temperature_c!r} degC is outside "
            f"{ENV_TEMPERATURE_MIN_C:g}..{ENV_TEMPERATURE_MAX_C:.3f} degC; pass degrees Celsius"
        )
    humidity = round(humidity_rh * ENV_SCALE)
    temperature = max(0, min(0xFFFF, round((temperature_c + ENV_TEMPERATURE_OFFSET_C) * ENV_SCALE)))
    return humidity.to_bytes(2, "big") + temperature.to_bytes(2, "big")


def decode_env_data(data: bytes) -> tuple[float, float]:
    """ENV_DATA bytes to (humidity in %RH, temperature in degC); ``64 00 64 00`` -> (50.0, 25.0)."""
    if len(data) != 4:
        raise ValueError(f"ENV_DATA is 4 bytes, got {len(data)}")
    humidity = int.from_bytes(data[0:2], "big") / ENV_SCALE
    temperature = int.from_bytes(data[2:4], "big") / ENV_SCALE - ENV_TEMPERATURE_OFFSET_C
    return humidity, temperature


def encode_meas_mode(drive_mode: int, interrupt: bool = False, thresholds: bool = False) -> int:
    """MEAS_MODE byte: DRIVE_MODE bits 6:4, INTERRUPT bit 3, INT_THRESH bit 2 (mode 1 -> 0x10)."""
    if drive_mode not in (DRIVE_MODE_IDLE, *DRIVE_MODE_INTERVAL_S):
        raise ValueError(f"the CCS811 drive modes are 0..4, not {drive_mode}")
    return (
        (drive_mode << DRIVE_MODE_SHIFT) | (INTERRUPT if interrupt else 0)
        | (INT_THRESH if thresholds else 0)
    )


def decode_meas_mode(value: int) -> int:
    """The drive mode in a MEAS_MODE byte."""
    return (value & DRIVE_MODE_MASK) >> DRIVE_MODE_SHIFT


def decode_version(data: bytes) -> str:
    """FW_BOOT_VERSION / FW_APP_VERSION bytes to "major.minor.trivial": ``20 01`` -> "2.0.1"."""
    if len(data) != 2:
        raise ValueError(f"a firmware version is 2 bytes, got {len(data)}")
    return f"{data[0] >> 4}.{data[0] & 0x0F}.{data[1]}"


def decode_error_id(error_id: int) -> tuple[str, ...]:
    """Names of the bits set in ERROR_ID, lowest first (0x11 -> WRITE_REG_INVALID, HEATER_FAULT).

    Bits 7:6 are reserved; if set they are named ``RESERVED_B6``/``RESERVED_B7``.
    """
    names = [name for bit, name, _ in ERROR_BITS if error_id & (1 << bit)]
    names += [f"RESERVED_B{bit}" for bit in (6, 7) if error_id & (1 << bit)]
    return tuple(names)


def describe_error_id(error_id: int) -> str:
    """A sentence per ERROR_ID bit set: name, bit number and what it means."""
    parts = [
        f"{name} (bit {bit}): {meaning}"
        for bit, name, meaning in ERROR_BITS if error_id & (1 << bit)
    ]
    parts += [f"RESERVED_B{bit} (bit {bit}): reserved" for bit in (6, 7) if error_id & (1 << bit)]
    return "; ".join(parts) or "no error bit set"


class OutputLimits(NamedTuple):
    """The largest eCO2 (ppm) and TVOC (ppb) an application firmware outputs."""

    eco2: int
    tvoc: int


def output_limits(fw_app_version: str | None) -> OutputLimits:
    """The output limits of application firmware ``fw_app_version`` ("2.0.0"): 8192 ppm /
    1187 ppb for 1.x (the datasheet's figures), 64000 / 64000 from 2.0.0 on. An unknown
    version gets the wider limits, so no valid reading of a newer firmware is thrown away."""
    try:
        major = int(str(fw_app_version).split(".")[0])
    except ValueError:
        return OutputLimits(ECO2_MAX_PPM_V2, TVOC_MAX_PPB_V2)
    if major <= 1:
        return OutputLimits(ECO2_MAX_PPM, TVOC_MAX_PPB)
    return OutputLimits(ECO2_MAX_PPM_V2, TVOC_MAX_PPB_V2)


def encode_thresholds(low_medium: int, medium_high: int, hysteresis: int) -> bytes:
    """THRESHOLDS bytes: low-to-medium and medium-to-high eCO2 in ppm (uint16, MSB first), then
    the hysteresis (1 byte). (1500, 2500, 50), the datasheet defaults, is ``05 DC 09 C4 32``."""
    if not 0 <= low_medium < medium_high <= 0xFFFF:
        raise ValueError(f"thresholds must be 0 <= low_medium < medium_high <= 65535 ppm, not "
                         f"{low_medium}, {medium_high}")
    if not 0 <= hysteresis <= 0xFF:
        raise ValueError(f"the threshold hysteresis is one byte (0..255 ppm), not {hysteresis}")
    return low_medium.to_bytes(2, "big") + medium_high.to_bytes(2, "big") + bytes([hysteresis])


def decode_thresholds(data: bytes) -> tuple[int, int, int]:
    """The inverse of :func:`encode_thresholds`."""
    if len(data) != 5:
        raise ValueError(f"THRESHOLDS is 5 bytes, got {len(data)}")
    return int.from_bytes(data[0:2], "big"), int.from_bytes(data[2:4], "big"), data[4]


FIRMWARE_1_LIMITS = OutputLimits(ECO2_MAX_PPM, TVOC_MAX_PPB)


def result_problem(result: AlgResultData, limits: OutputLimits = FIRMWARE_1_LIMITS) -> str | None:
    """Why an ALG_RESULT_DATA frame cannot be what the chip sent, or None if it is plausible.

    The chip has no checksum, but its algorithm clips eCO2 to 400 ppm .. ``limits.eco2`` and
    TVOC to 0 .. ``limits.tvoc`` ppb (by firmware: :func:`output_limits`), and the frame repeats
    STATUS, whose application-mode bits are known. The all-zero output the algorithm gives
    before its first result is plausible (not an error).
    """
    if result.status & (FW_MODE | APP_VALID) != FW_MODE | APP_VALID:
        return f"its STATUS byte 0x{result.status:02x} lacks FW_MODE/APP_VALID"
    if result.status & STATUS_CLEAR_IN_APP:
        return f"its STATUS byte 0x{result.status:02x} has bits set that are clear in app mode"
    if bool(result.error_id) != bool(result.status & ERROR):
        return (f"its ERROR_ID byte 0x{result.error_id:02x} disagrees with the STATUS byte's "
                f"ERROR bit (0x{result.status:02x})")
    if result.eco2 == 0 and result.tvoc == 0:
        return None
    if not ECO2_MIN_PPM <= result.eco2 <= limits.eco2:
        return (f"eCO2 {result.eco2} ppm is outside the firmware's {ECO2_MIN_PPM}.."
                f"{limits.eco2} ppm output range")
    if result.tvoc > limits.tvoc:
        return f"TVOC {result.tvoc} ppb is above the firmware's {limits.tvoc} ppb output limit"
    return None


# --- the bus --------------------------------------------------------------------------------------


def with_clock_stretch_hint(exc: BusError) -> BusError:
    """The same kind of bus error, its message extended with the clock-stretching workaround."""
    return type(exc)(
        f"{exc}; {CLOCK_STRETCH_HINT}",
        bus=exc.bus, address=exc.address, operation=exc.operation, errno_=exc.errno,
    )


class CCS811Device(I2CDevice):
    """An I2CDevice whose NACK and I/O errors explain the CCS811's clock-stretching needs."""

    def _hinted(self, call: Callable[[], Any]) -> Any:
        try:
            return call()
        except (NackError, BusIOError) as exc:
            raise with_clock_stretch_hint(exc) from exc

    def write(self, data: bytes, operation: str = "write") -> None:
        self._hinted(lambda: I2CDevice.write(self, data, operation))

    def read(self, length: int, operation: str = "read") -> bytes:
        result: bytes = self._hinted(lambda: I2CDevice.read(self, length, operation))
        return result

    def write_read(self, data: bytes, length: int, operation: str = "write-read") -> bytes:
        result: bytes = self._hinted(lambda: I2CDevice.write_read(self, data, length, operation))
        return result


# --- the driver -----------------------------------------------------------------------------------


class CCS811FaultError(ChipFaultError):
    """The CCS811 set STATUS.ERROR; ``error_id`` is the ERROR_ID byte, ``names`` its bits."""

    def __init__(self, message: str, *, error_id: int) -> None:
        super().__init__(message)
        self.error_id = error_id
        self.names = decode_error_id(error_id)


class CCS811Reading(Reading):
    eco2: int = quantity("ppm", "Equivalent CO2 from the chip's algorithm, 400..8192 ppm "
                         "(application firmware 1.x) or 400..64000 ppm (2.0)")
    tvoc: int = quantity("ppb", "Total volatile organic compounds, 0..1187 ppb (firmware 1.x) "
                         "or 0..64000 ppb (2.0)")
    raw_current: int = quantity("uA", "Current through the MOX sensor, 0..63 uA (RAW_DATA)")
    raw_voltage: float = quantity("V", "Voltage across the MOX sensor, 0..1.65 V (RAW_DATA)")


class CCS811Options(SensorOptions):
    measurement_interval: float = Field(
        1.0,
        description="Seconds between measurements: 1 (drive mode 1, constant heating), 10 "
        "(mode 2, pulse heating) or 60 (mode 3, low-power pulse heating)",
    )
    idle_on_close: bool = Field(
        True,
        description="close() puts the chip in idle mode 0 (heater off); the 20-minute "
        "conditioning then starts over at the next open()",
    )
    interrupt: Literal["off", "data_ready", "thresholds"] = Field(
        "off",
        description="The nINT pin: off; data_ready (asserted at every new result, MEAS_MODE "
        "INTERRUPT); thresholds (only when eCO2 moves into another band of the thresholds, "
        "INTERRUPT + INT_THRESH)",
    )
    threshold_low_medium: int = Field(
        THRESHOLD_DEFAULTS[0], ge=ECO2_MIN_PPM, le=ECO2_MAX_PPM_V2,
        description="eCO2 boundary between the low and medium bands, ppm (THRESHOLDS bytes 0-1)",
    )
    threshold_medium_high: int = Field(
        THRESHOLD_DEFAULTS[1], ge=ECO2_MIN_PPM, le=ECO2_MAX_PPM_V2,
        description="eCO2 boundary between the medium and high bands, ppm (THRESHOLDS bytes 2-3)",
    )
    threshold_hysteresis: int = Field(
        THRESHOLD_DEFAULTS[2], ge=0, le=255,
        description="How far eCO2 must cross a boundary before the band changes, ppm "
        "(THRESHOLDS byte 4)",
    )

    @field_validator("measurement_interval")
    @classmethod
    def _known_interval(cls, value: float) -> float:
        for interval in SUPPORTED_INTERVALS_S:
            if abs(value - interval) < 1e-9:
                return interval
        if abs(value - DRIVE_MODE_INTERVAL_S[RAW_ONLY_DRIVE_MODE]) < 1e-9:
            raise ValueError(
                "0.25 s is drive mode 4, which updates only RAW_DATA (no eCO2/TVOC: the host "
                "would have to run its own gas algorithm); use 1, 10 or 60 seconds"
            )
        raise ValueError("measurement_interval must be 1, 10 or 60 seconds (drive modes 1-3)")

    @model_validator(mode="after")
    def _thresholds_in_order(self) -> CCS811Options:
        if self.threshold_low_medium >= self.threshold_medium_high:
            raise ValueError(
                f"threshold_low_medium ({self.threshold_low_medium} ppm) must be below "
                f"threshold_medium_high ({self.threshold_medium_high} ppm)"
            )
        return self

    @property
    def drive_mode(self) -> int:
        """The MEAS_MODE drive mode for the interval."""
        return SUPPORTED_INTERVALS_S[self.measurement_interval]

    @property
    def meas_mode(self) -> int:
        """The MEAS_MODE byte: drive mode and the interrupt bits."""
        return encode_meas_mode(self.drive_mode, interrupt=self.interrupt != "off",
                                thresholds=self.interrupt == "thresholds")

    @property
    def thresholds(self) -> bytes:
        return encode_thresholds(self.threshold_low_medium, self.threshold_medium_high,
                                 self.threshold_hysteresis)


class CCS811(Sensor):
    """ams CCS811 eCO2/TVOC gas sensor at 0x5A (ADDR low) or 0x5B (ADDR high)."""

    name: ClassVar[str] = "ccs811"
    chip: ClassVar[str] = "CCS811"
    addresses: ClassVar[tuple[int, ...]] = (0x5A, 0x5B)
    Reading = CCS811Reading
    Options = CCS811Options
    default_period: ClassVar[float] = 1.0  # drive mode 1, the default measurement_interval
    clock_stretching: ClassVar[bool] = True
    identify_writes: ClassVar[bool] = False  # register pointers only (HW_ID, versions)
    options: CCS811Options

    def __init__(
        self, bus: Any, address: int | None = None,
        options: CCS811Options | dict[str, Any] | None = None, *, clock: Clock | None = None,
    ) -> None:
        super().__init__(bus, address, options, clock=clock)
        self.device: CCS811Device = CCS811Device(bus, self.address)
        self._configured = False
        self._measuring_since: float | None = None
        self._switch_at: float | None = None  # when a deferred switch to a slower mode is due
        self.keeper: BaselineKeeper | None = None  # made at open() when self.state is set
        self.started_application = False  # the last bring-up had to send APP_START

    # --- identification --------------------------------------------------------------------

    @classmethod
    def identify(cls, bus: Any, address: int) -> DeviceInfo | None:
        """Check HW_ID == 0x81, then read HW_VERSION and both firmware versions.

        Only reads identification mailboxes, which exist in boot and app mode, so a pending
        result (DATA_READY) or error (ERROR_ID) is left untouched.
        """
        device = CCS811Device(bus, address)
        hw_id = device.read_register(HW_ID, 1)[0]
        if hw_id != HW_ID_VALUE:
            return None
        hw_version = device.read_register(HW_VERSION, 1)[0]
        boot_version = decode_version(device.read_register(FW_BOOT_VERSION, 2))
        app_version = decode_version(device.read_register(FW_APP_VERSION, 2))
        major = hw_version >> 4
        variant = "CCS811" if major == HW_MAJOR_CCS811 else f"CCS81x hardware major {major}"
        return cls.device_info(
            bus, address, revision=hw_version, variant=variant,
            details={
                "hw_version": f"0x{hw_version:02x}",
                "fw_boot_version": boot_version,
                "fw_app_version": app_version,
            },
        )

    # --- life cycle ------------------------------------------------------------------------

    def open(self) -> DeviceInfo:
        """Identify, start the application if needed and set the drive mode; returns the info.

        Raises IdentityError (not a CCS811), ChipFaultError (no valid application firmware, or
        the chip reports an error), SensorTimeoutError (it never entered application mode).
        """
        super().open()
        assert self.info is not None  # set by super().open()
        if self.state is not None:
            self.keeper = BaselineKeeper(self.state, self.options.drive_mode)
        return self.info

    @property
    def limits(self) -> OutputLimits:
        """eCO2/TVOC output limits of the identified chip's application firmware."""
        details = self.info.details if self.info is not None else {}
        version = details.get("fw_app_version")
        return output_limits(str(version) if version is not None else None)

    def recover(self) -> DeviceInfo:
        """Re-initialise after failures without switching the heater off.

        A chip still in application mode, measuring in the configured mode, is left exactly as
        it is (its 20-minute conditioning goes on); one found in boot mode (it browned out) or
        in another mode is brought up again as by open().
        """
        info = self.identify(self.bus, self.address)
        if info is None:
            raise IdentityError(
                f"the device at {self.device.where} is no longer a CCS811 (HW_ID changed). "
                "Check the wiring, or run `companion probe`."
            )
        status = self._status()
        if (status & FW_MODE and not status & ERROR and self._configured
                and self.device.read_register(MEAS_MODE, 1)[0] == self._expected_meas_mode):
            return self.info or info
        self.info = info
        self.configure()
        assert self.info is not None
        return self.info

    @property
    def _expected_meas_mode(self) -> int:
        """The MEAS_MODE byte configure() left: idle while a switch to a slower mode waits out
        its 10 minutes, else the options' mode."""
        if self._switch_at is not None:
            return encode_meas_mode(DRIVE_MODE_IDLE)
        return self.options.meas_mode

    @classmethod
    def describe_state(cls, state: SensorState) -> list[str]:
        """What the service keeps for a CCS811 (`companion read ccs811 --baseline`)."""
        return describe_saved(state)

    def check_state(self) -> str | None:
        """STATUS in application mode and MEAS_MODE as configured (two 1-byte reads that clear
        nothing)."""
        status = self._status()
        if not status & FW_MODE:
            return (f"STATUS 0x{status:02x}: back in boot mode (the power-on state), no longer "
                    "measuring")
        running = self.device.read_register(MEAS_MODE, 1)[0]
        expected = self._expected_meas_mode
        if running != expected:
            return f"MEAS_MODE is 0x{running:02x}, not 0x{expected:02x}"
        return None

    def configure(self) -> None:
        """Bring-up after identification: STATUS, APP_START if in boot mode, MEAS_MODE."""
        self._configured = False
        self._switch_at = None
        status = self._status()
        stale = 0
        if status & ERROR:
            # An error latched before this open (e.g. by another program): reading ERROR_ID
            # clears it, so a fault that persists shows up again at the next measurement.
            stale = self._read_error_id()
            status = self._status()
        if not status & APP_VALID:
            raise ChipFaultError(
                f"CCS811 at {self.device.where} has no valid application firmware (STATUS "
                f"0x{status:02x}, APP_VALID clear): it can only run its boot loader. Flash the "
                "application firmware (ams application note AN000371) or replace the part"
            )
        started = not status & FW_MODE
        self.started_application = started
        if started and self.keeper is not None:
            self.keeper.restored = False  # the power cycle took the baseline: restore it again
        if started:
            self.device.write(bytes([APP_START]), "APP_START (0xF4)")
            self.clock.sleep(APP_START_TIME_S)
            status = self._poll_status(lambda s: bool(s & FW_MODE), "APP_START")
            if not status & FW_MODE:
                self._fault_from_status(status, "after APP_START")
                raise SensorTimeoutError(
                    f"CCS811 at {self.device.where} did not enter application mode within "
                    f"{STARTUP_TIMEOUT_S * 1000:.0f} ms of APP_START (STATUS 0x{status:02x}): "
                    "power-cycle the sensor; if it persists, re-flash the application firmware"
                )
        if status & ERROR:
            self._fault_from_status(status, "after starting the application")
        self._apply_drive_mode()
        self._fault_from_status(self._status(), "after writing MEAS_MODE")
        self._configured = True
        details = dict(self.info.details) if self.info else {}
        details["application"] = "started" if started else "already running"
        if stale:
            details["stale_error"] = ",".join(decode_error_id(stale))
        if self._switch_at is not None:
            details["slower_mode_in_s"] = DOWNSHIFT_IDLE_S
        if self.info is not None:
            self.info = self.info.model_copy(update={"details": details})

    def _apply_drive_mode(self) -> None:
        if self.options.interrupt == "thresholds":
            # THRESHOLDS is write-only; written before INT_THRESH is enabled
            self.device.write_register(THRESHOLDS, self.options.thresholds)
        current = self.device.read_register(MEAS_MODE, 1)[0]
        running = decode_meas_mode(current)
        now = self.clock.monotonic()
        interval = DRIVE_MODE_INTERVAL_S.get(running)
        if interval is not None and interval < self.options.measurement_interval:
            # The datasheet asks for 10 minutes in idle before a slower mode; read() switches
            # once they have passed, so open() never blocks for them.
            self._write_meas_mode(DRIVE_MODE_IDLE)
            self._switch_at = now + DOWNSHIFT_IDLE_S
            self._measuring_since = None
            return
        if current != self.options.meas_mode:
            self.device.write_register(MEAS_MODE, bytes([self.options.meas_mode]))
        # When the chip was already measuring in this mode its start is unknown; counting the
        # conditioning from now errs on the safe side.
        self._measuring_since = now

    def _write_meas_mode(self, drive_mode: int) -> None:
        self.device.write_register(MEAS_MODE, bytes([encode_meas_mode(drive_mode)]))

    def close(self) -> None:
        """Save the baseline when it is due (see :class:`BaselineKeeper`), then put the chip in
        idle mode 0 (heater off), unless ``idle_on_close`` is False."""
        if self.keeper is not None and self._configured:
            self.keeper.close(self)
        if self._configured and self.options.idle_on_close:
            self._write_meas_mode(DRIVE_MODE_IDLE)
        self._configured = False
        self._switch_at = None
        self._measuring_since = None

    def reset(self) -> None:
        """SW_RESET (back to boot mode, baseline and settings lost), then the bring-up again."""
        self.device.write_register(SW_RESET, SW_RESET_SEQUENCE)
        self._configured = False
        self.clock.sleep(RESET_TIME_S)
        self._poll_status(lambda s: not s & FW_MODE, "SW_RESET")
        self.configure()

    # --- measurements ------------------------------------------------------------------------

    @property
    def result_interval(self) -> float:
        """Seconds between results in the configured drive mode."""
        return self.options.measurement_interval

    @classmethod
    def period_for(cls, options: SensorOptions) -> float:
        assert isinstance(options, CCS811Options)
        return options.measurement_interval

    @property
    def conditioning_remaining(self) -> float:
        """Seconds left of the 20-minute conditioning period (0 when over).

        Counted from when this driver started measuring (or found the chip measuring); the
        datasheet gives accurate readings and BASELINE writes only after it.
        """
        if not self._configured:
            return CONDITIONING_S
        now = self.clock.monotonic()
        if self._switch_at is not None:
            return CONDITIONING_S + max(0.0, self._switch_at - now)
        since = self._measuring_since if self._measuring_since is not None else now
        return max(0.0, CONDITIONING_S - (now - since))

    def read(self) -> CCS811Reading | None:
        """The newest eCO2/TVOC result, or None when no new one is ready. Never waits.

        Raises CCS811FaultError when the chip reports an error (the bits named), ChipFaultError
        when it was reset and left application mode, BusIOError when a frame was corrupted.
        """
        if self._switch_at is not None:
            now = self.clock.monotonic()
            if now < self._switch_at:
                return None
            self.device.write_register(MEAS_MODE, bytes([self.options.meas_mode]))
            self._switch_at = None
            self._measuring_since = now
            return None
        status = self._checked_status()
        if not status & DATA_READY:
            return None
        result = decode_alg_result_data(self.device.read_register(ALG_RESULT_DATA, 8))
        if result.status & ERROR:
            error_id = self._read_error_id() | result.error_id
            raise self._fault(error_id, "with a measurement")
        problem = result_problem(result, self.limits)
        if problem is not None:
            raise self._corrupted(f"ALG_RESULT_DATA {result!r}: {problem}")
        if result.eco2 == 0 and result.tvoc == 0:
            return None  # the algorithm has not produced its first output yet
        if self.keeper is not None:
            self.keeper.tick(self)
        current, voltage = decode_raw_data(result.raw)
        return CCS811Reading(
            eco2=result.eco2, tvoc=result.tvoc, raw_current=current, raw_voltage=voltage
        )

    # --- compensation and baseline ------------------------------------------------------------

    def set_environment(self, humidity_rh: float, temperature_c: float) -> None:
        """Write ENV_DATA so the algorithm compensates for humidity (%RH) and temperature (degC).

        Feed it from a humidity/temperature sensor near the CCS811 (SHTC3, BME280, ...) as often
        as those readings change. Raises ValueError outside 0..100 %RH or -40..102.998 degC.
        """
        data = encode_env_data(humidity_rh, temperature_c)
        self._require_open("set_environment")
        self.device.write_register(ENV_DATA, data)

    def baseline(self) -> bytes:
        """The chip's current BASELINE (2 opaque bytes) to save for :meth:`restore_baseline`."""
        self._require_open("baseline")
        return self.device.read_register(BASELINE, 2)

    def restore_baseline(self, baseline: bytes, *, force: bool = False) -> None:
        """Write a BASELINE saved by :meth:`baseline` (after a reboot, a power cycle).

        The datasheet allows it only after the 20-minute conditioning period; before that this
        raises RuntimeError unless ``force`` is True. Raises ValueError unless 2 bytes.
        """
        data = bytes(baseline)
        if len(data) != 2:
            raise ValueError(
                f"a CCS811 baseline is the 2 bytes returned by baseline(), got {len(data)} "
                f"bytes ({data.hex() or 'empty'})"
            )
        self._require_open("restore_baseline")
        remaining = self.conditioning_remaining
        if remaining > 0 and not force:
            raise RuntimeError(
                f"CCS811 at {self.device.where}: the datasheet allows BASELINE writes only after "
                f"the 20-minute conditioning period; {remaining:.0f} s remain. Restore it later "
                "(or pass force=True)"
            )
        self.device.write_register(BASELINE, data)

    # --- helpers --------------------------------------------------------------------------------

    def _require_open(self, what: str) -> None:
        if not self._configured:
            raise RuntimeError(
                f"CCS811 at {self.device.where}: open() the sensor before {what}(); the mailbox "
                "exists only in application mode, which open() starts"
            )

    def _status(self) -> int:
        return self.device.read_register(STATUS, 1)[0]

    def _read_error_id(self) -> int:
        return self.device.read_register(ERROR_ID, 1)[0]

    def _poll_status(self, done: Callable[[int], bool], after: str) -> int:
        """STATUS once ``done`` holds, or the last STATUS after STARTUP_TIMEOUT_S.

        The chip may not answer while it switches firmware, so NACKs are tolerated until the
        deadline; the last one is raised if it never answered.
        """
        deadline = self.clock.monotonic() + STARTUP_TIMEOUT_S
        while True:
            nack: NackError | None = None
            try:
                status: int | None = self._status()
            except NackError as exc:
                status, nack = None, exc
            if status is not None and done(status):
                return status
            if self.clock.monotonic() >= deadline:
                if status is None:
                    assert nack is not None
                    raise type(nack)(
                        f"{nack} (no answer for {STARTUP_TIMEOUT_S * 1000:.0f} ms after {after})",
                        bus=nack.bus, address=nack.address, operation=nack.operation,
                        errno_=nack.errno,
                    ) from nack
                return status
            self.clock.sleep(STATUS_POLL_S)

    def _checked_status(self) -> int:
        """STATUS in application mode; raises on an error, a reset or a corrupted byte."""
        status = self._status()
        if status & STATUS_CLEAR_IN_APP:
            raise self._corrupted(f"STATUS 0x{status:02x} has bits set that are clear in app mode")
        if not status & FW_MODE:
            again = self._status()
            if again & FW_MODE:
                raise self._corrupted(f"STATUS read 0x{status:02x}, then 0x{again:02x}")
            raise StateLostError(
                f"CCS811 at {self.device.where} is in boot mode (STATUS 0x{again:02x}): it was "
                "reset (power glitch, brown-out or nRESET) and stopped measuring. open() or "
                "recover() it again; the 20-minute conditioning starts over"
            )
        self._fault_from_status(status, "")
        return status

    def _fault_from_status(self, status: int, context: str) -> None:
        """Raise the chip's fault when STATUS.ERROR is set (reading ERROR_ID clears it)."""
        if not status & ERROR:
            return
        error_id = self._read_error_id()
        if error_id == 0:
            raise self._corrupted(
                f"STATUS 0x{status:02x} reports an error but ERROR_ID is empty"
            )
        raise self._fault(error_id, context)

    def _fault(self, error_id: int, context: str) -> CCS811FaultError:
        where = f" {context}" if context else ""
        return CCS811FaultError(
            f"CCS811 at {self.device.where} reports an error{where}: ERROR_ID 0x{error_id:02x} = "
            f"{describe_error_id(error_id)}",
            error_id=error_id,
        )

    def _corrupted(self, what: str) -> BusIOError:
        return BusIOError(
            f"CCS811 at {self.device.where}: corrupted transfer, {what}; the data is discarded. "
            f"Corruption like this usually means {CLOCK_STRETCH_HINT}",
            bus=self.device.bus_number, address=self.address, operation="read",
        )
