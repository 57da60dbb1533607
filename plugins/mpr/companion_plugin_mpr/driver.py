"""Honeywell MicroPressure MPR series driver, I2C parts (datasheet 32332628).

The MPR has no registers and no identification register. The host writes the output
measurement command ``AA 00 00``; the chip converts with its busy flag set; then a 4-byte read
returns the status byte followed by the 24-bit pressure output, MSB first. A 1-byte read returns
the status byte alone, at any time, command or not. The output maps linearly to pressure through
one of three transfer functions (A, B or C). The transfer function, the pressure range and the
I2C address are all fixed by the part number (MPRLS0025PA00001A: A, 0 to 25 psi absolute, 0x18),
so they are options here: the chip cannot report them.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal, NamedTuple

from pydantic import Field, model_validator

from companion_core import DeviceInfo, Precheck, Reading, Sensor, SensorOptions, quantity
from companion_core.bus.device import I2CDevice
from companion_core.clock import Clock, clock_of
from companion_core.errors import ChipFaultError, IdentityError, SensorError, SensorTimeoutError

# --- commands and transfers (datasheet, I2C communication) ------------------------------------
OUTPUT_MEASUREMENT_COMMAND = bytes([0xAA, 0x00, 0x00])  # the only I2C command: start a conversion
STATUS_LENGTH = 1  # a 1-byte read returns the status byte
DATA_LENGTH = 4  # status, output[23:16], output[15:8], output[7:0]

# --- status byte (datasheet status byte table) --------------------------------------------------
POWER_INDICATION = 0x40  # bit 6: 1 = the device is powered
BUSY = 0x20  # bit 5: 1 = the device is busy converting
MEMORY_INTEGRITY_ERROR = 0x04  # bit 2: 1 = the integrity test of the calibration memory failed
MATH_SATURATION = 0x01  # bit 0: 1 = internal math saturation has occurred
ALWAYS_ZERO = 0x9A  # bits 7, 4, 3 and 1 are specified as 0
IDLE_STATUS = POWER_INDICATION  # a powered, healthy, idle part reads exactly 0x40

# --- I2C addresses ------------------------------------------------------------------------------
# The address is ordered with the part number: 0x18 is the standard one (MPRLS0025PA00001A); the
# datasheet also offers 0x08, 0x28, 0x38, 0x48, 0x58, 0x68 and 0x78. 0x78 is left out: 0x78-0x7B
# are the I2C 10-bit address prefix, and Companion's buses accept 7-bit addresses 0x03..0x77 only.
# Only 0x18 is probed: identification writes a measurement command, and the other addresses are
# shared with common chips (0x48 TMP117/ADS1115, 0x68 IMUs and RTCs) that must never receive it.
ADDRESSES = (0x18,)
EXTRA_ADDRESSES = (0x08, 0x28, 0x38, 0x48, 0x58, 0x68)

# --- timing ---------------------------------------------------------------------------------
# The datasheet gives the conversion time as "wait at least 5 ms" and no maximum, so the driver
# waits 5 ms, then polls the busy flag, and gives up after a bound of its own.
CONVERSION_TIME_TYP_S = 0.005
POLL_INTERVAL_S = 0.001  # a status poll is a 1-byte read (~30 us at 400 kHz): cheap
DEFAULT_BUSY_TIMEOUT_S = 0.05  # 10x the typical conversion time

# --- transfer functions (datasheet, pressure output transfer function) ---------------------------
OUTPUT_COUNTS = 1 << 24  # the output is 24 bits: 0 .. 2^24 - 1
PA_PER_PSI = 6894.757293168361  # exact by definition: 0.45359237 kg x 9.80665 m/s^2 / (0.0254 m)^2

TransferName = Literal["A", "B", "C"]


class TransferFunction(NamedTuple):
    """Output counts at the two ends of the pressure range (``psi_min`` and ``psi_max``)."""

    name: str
    output_min: int
    output_max: int


TRANSFER_FUNCTIONS: dict[str, TransferFunction] = {
    "A": TransferFunction("A", 0x19999A, 0xE66666),  # 10 % to 90 % of 2^24
    "B": TransferFunction("B", 0x066666, 0x39999A),  # 2.5 % to 22.5 % of 2^24
    "C": TransferFunction("C", 0x333333, 0xCCCCCD),  # 20 % to 80 % of 2^24
}


def transfer_function(name: str) -> TransferFunction:
    """The transfer function called ``name`` (the last letter of the part number: A, B or C)."""
    try:
        return TRANSFER_FUNCTIONS[name]
    except KeyError:
        raise ValueError(
            f"unknown MPR transfer function {name!r}: use 'A', 'B' or 'C', the last letter of "
            "the part number (MPRLS0025PA00001A uses 'A')"
        ) from None


# --- conversions -------------------------------------------------------------------------------


def psi_from_counts(
    counts: int, psi_min: float = 0.0, psi_max: float = 25.0, transfer: str = "A"
) -> float:
    """The datasheet's transfer function: 24-bit output counts to pressure in psi.

    ``psi = (counts - output_min) * (psi_max - psi_min) / (output_max - output_min) + psi_min``.
    Function A, 0..25 psi: 0x19999A -> 0 psi, 0x800000 -> 12.5 psi, 0xE66666 -> 25 psi. Counts
    outside output_min..output_max extrapolate linearly (the caller decides whether to trust them).
    """
    tf = transfer_function(transfer)
    span = tf.output_max - tf.output_min
    return (counts - tf.output_min) * (psi_max - psi_min) / span + psi_min


def counts_from_psi(
    psi: float, psi_min: float = 0.0, psi_max: float = 25.0, transfer: str = "A"
) -> int:
    """The inverse transfer function: psi to the nearest output count, not clamped to 24 bits."""
    tf = transfer_function(transfer)
    span = tf.output_max - tf.output_min
    return round((psi - psi_min) * span / (psi_max - psi_min) + tf.output_min)


def pascal_from_psi(psi: float) -> float:
    """psi to Pa (1 psi = 6894.757293168 Pa)."""
    return psi * PA_PER_PSI


def psi_from_pascal(pascal: float) -> float:
    """Pa to psi."""
    return pascal / PA_PER_PSI


# --- errors ---------------------------------------------------------------------------------------


class MPRStatusError(ChipFaultError):
    """The status byte reports a fault, or is not a valid MPR status byte.

    ``status`` is the byte as read; ``flag`` names the offending bit as the datasheet does.
    """

    def __init__(self, message: str, *, status: int, flag: str) -> None:
        super().__init__(message)
        self.status = status
        self.flag = flag


class PowerIndicationError(MPRStatusError):
    """Bit 6 (power indication, 0x40) is clear: the part reports that it is not powered."""


class MemoryIntegrityError(MPRStatusError):
    """Bit 2 (memory integrity, 0x04) is set: the calibration memory failed its integrity test."""


class MathSaturationError(MPRStatusError):
    """Bit 0 (math saturation, 0x01) is set: the internal calculation saturated."""


class CountsOutOfRangeError(SensorError):
    """The output counts lie outside the transfer function's calibrated output range.

    ``counts`` is the output read; ``output_min``/``output_max`` the range of the function.
    """

    def __init__(self, message: str, *, counts: int, output_min: int, output_max: int) -> None:
        super().__init__(message)
        self.counts = counts
        self.output_min = output_min
        self.output_max = output_max


def check_status(status: int, where: str, *, with_data: bool) -> None:
    """Raise the typed error for the first fault in ``status``; return if the byte is healthy.

    ``with_data`` is True for the status byte that arrives with the output counts: then busy and
    math saturation also fail (the counts belong to no finished, valid conversion).
    """
    if status & ALWAYS_ZERO:
        raise MPRStatusError(
            f"MPR at {where}: status byte 0x{status:02x} has bits the datasheet specifies as 0 "
            f"set (0x{status & ALWAYS_ZERO:02x}): the byte was corrupted on the bus, or the device "
            "at this address is not an MPR. Check the wiring and run `companion probe`.",
            status=status, flag="always-zero bits",
        )
    if not status & POWER_INDICATION:
        raise PowerIndicationError(
            f"MPR at {where}: status byte 0x{status:02x} has the power indication bit (0x40) "
            "clear: the part reports that it is not powered. Check its VDD and GND; a part fed "
            "only through the I2C pull-ups answers like this.",
            status=status, flag="power indication",
        )
    if status & MEMORY_INTEGRITY_ERROR:
        raise MemoryIntegrityError(
            f"MPR at {where}: status byte 0x{status:02x} reports a memory integrity error "
            "(0x04): its calibration memory is corrupt and its output cannot be trusted. "
            "Power-cycle it; replace the part if the error persists.",
            status=status, flag="memory integrity",
        )
    if not with_data:
        return
    if status & BUSY:
        raise MPRStatusError(
            f"MPR at {where}: the busy flag (0x20) is set in the data read although the status "
            "poll had reported the conversion finished: another bus master may have started a "
            "conversion, or the byte was corrupted. The counts were discarded.",
            status=status, flag="busy",
        )
    if status & MATH_SATURATION:
        raise MathSaturationError(
            f"MPR at {where}: status byte 0x{status:02x} reports internal math saturation "
            "(0x01): the pressure is too far outside the part's range to be represented. "
            "Check that the part's range suits the application (psi_min/psi_max options).",
            status=status, flag="math saturation",
        )


def identity_problem(status: int) -> str | None:
    """Why ``status`` is not the status byte of a working MPR, or None if it could be one."""
    if status & ALWAYS_ZERO:
        return f"status byte 0x{status:02x} has bits the datasheet specifies as 0 set"
    if not status & POWER_INDICATION:
        return f"status byte 0x{status:02x} has the power indication bit (0x40) clear"
    if status & MEMORY_INTEGRITY_ERROR:
        return f"status byte 0x{status:02x} reports a memory integrity error (0x04)"
    return None


def wait_until_idle(
    device: I2CDevice, clock: Clock, *, first_wait: float, timeout: float
) -> int:
    """Wait ``first_wait`` s, then poll the status byte until busy clears; return that byte.

    Also returns at once a byte that cannot be a working MPR's (the caller judges it). Raises
    SensorTimeoutError when the busy flag is still set ``timeout`` s after the call: the final
    poll happens at the deadline, so the bound is exact on a simulated clock.
    """
    deadline = clock.monotonic() + timeout
    clock.sleep(min(first_wait, timeout))
    while True:
        status = device.read(STATUS_LENGTH, "read of the status byte")[0]
        if not status & BUSY or identity_problem(status):
            return status
        remaining = deadline - clock.monotonic()
        if remaining <= 1e-9:
            raise SensorTimeoutError(
                f"MPR at {device.where}: the busy flag (0x20) is still set {timeout * 1e3:.1f} ms "
                f"after the output measurement command (typical conversion "
                f"{CONVERSION_TIME_TYP_S * 1e3:.0f} ms): the chip is stuck. Power-cycle it or "
                "pulse its RESET pin; raise the busy_timeout option only for a slow part."
            )
        clock.sleep(min(POLL_INTERVAL_S, remaining))


# --- the driver ---------------------------------------------------------------------------------

IDENTIFICATION_CAVEAT = (
    "the MPR has no ID register: identification only checks that the status byte has the "
    "shape of an MPR's (power bit set, no integrity error, reserved bits 0) before and after an "
    "output measurement command, which is weaker than a chip ID"
)


class MPRReading(Reading):
    pressure: float = quantity(
        "Pa", "Pressure: absolute for ...PA parts such as the MPRLS0025PA00001A, gauge for ...PG"
    )
    pressure_psi: float = quantity("psi", "The same pressure in psi, the unit of the part's range")


class MPROptions(SensorOptions):
    transfer_function: TransferName = Field(
        "A",
        description="Transfer function of the part, the last letter of its part number: A = 10 "
        "to 90 %, B = 2.5 to 22.5 %, C = 20 to 80 % of 2^24 counts",
    )
    psi_min: float = Field(
        0.0, allow_inf_nan=False,
        description="Pressure at the lower end of the part's range, psi (0 for 0025PA)",
    )
    psi_max: float = Field(
        25.0, allow_inf_nan=False,
        description="Pressure at the upper end of the part's range, psi (25 for 0025PA)",
    )
    busy_timeout: float = Field(
        DEFAULT_BUSY_TIMEOUT_S, ge=CONVERSION_TIME_TYP_S, le=1.0,
        description="Seconds after the measurement command before a still-busy chip is an error "
        "(the typical conversion takes 0.005 s)",
    )
    allow_out_of_range: bool = Field(
        False,
        description="Convert counts outside the transfer function's output range by linear "
        "extrapolation instead of raising CountsOutOfRangeError",
    )

    @model_validator(mode="after")
    def _range_is_ordered(self) -> MPROptions:
        if not self.psi_max > self.psi_min:
            raise ValueError(
                f"psi_max ({self.psi_max}) must be greater than psi_min ({self.psi_min}): they "
                "are the pressure range of the part number, e.g. 0 and 25 for "
                "MPRLS0025PA00001A (convert mbar/kPa/bar ranges to psi)"
            )
        return self


class Identification(NamedTuple):
    """What :meth:`MPR.examine` found: the device info, or why the device is not an MPR."""

    info: DeviceInfo | None
    status: int
    problem: str | None


class MPR(Sensor):
    """Honeywell MPR series pressure sensor, I2C variant, at 0x18 (or the address of its part)."""

    name: ClassVar[str] = "mpr"
    chip: ClassVar[str] = "MPR"
    addresses: ClassVar[tuple[int, ...]] = ADDRESSES
    extra_addresses: ClassVar[tuple[int, ...]] = EXTRA_ADDRESSES
    Reading = MPRReading
    Options = MPROptions
    # The chip converts on demand in ~5 ms, so any period works; 1 s, as for the other
    # environmental chips, keeps its conversion wait inside their shared wake-up (10 Hz, the
    # former default, read it twice per 5 Hz row: one reading in two was never written, and it
    # alone cost a third of the service's wake-ups). Set `period` per device for faster rows.
    default_period: ClassVar[float] = 1.0
    clock_stretching: ClassVar[bool] = False
    # identification sends the output measurement command AA 00 00, after the precheck
    identify_writes: ClassVar[bool] = True
    options: MPROptions

    # --- identification -------------------------------------------------------------------

    @classmethod
    def precheck(cls, bus: Any, address: int) -> Precheck:
        """One plain 1-byte read (no command): the status byte must have an MPR's shape (the
        always-zero bits clear, the power bit set, no integrity error) before the measurement
        command of :meth:`examine` is sent."""
        status = I2CDevice(bus, address).read(STATUS_LENGTH, "read of the status byte "
                                              "(read-only check)")[0]
        problem = identity_problem(status)
        if problem:
            return Precheck(False, problem)
        return Precheck(True, f"status byte 0x{status:02x} has an MPR's shape")

    @classmethod
    def identify(cls, bus: Any, address: int) -> DeviceInfo | None:
        """Status-byte identification; see :meth:`examine`."""
        return cls.examine(bus, address).info

    @classmethod
    def examine(cls, bus: Any, address: int) -> Identification:
        """Identify an MPR by its status byte, as far as a chip without an ID allows.

        1. Read the status byte alone, with no command (a plain 1-byte read, no side effect). Stop
           here, with nothing written, unless it has an MPR's shape: the always-zero bits 0, the
           power bit set, no integrity error. A floating bus (0xFF) or an unpowered part fails.
        2. Only then send the output measurement command and wait for busy to clear, then check
           the status byte again. This is not strictly side-effect free: it triggers a
           conversion, which for this chip only replaces the output it holds (the driver always
           starts a fresh conversion before reading counts, so nothing is lost).

        Neither step is as strong as a chip ID: another device that answers 0x40 to a read and
        ACKs the command would pass. A stuck busy flag raises SensorTimeoutError and a NACK
        raises NackError: the device looked like an MPR, so that is a fault, not a mismatch.
        """
        device = I2CDevice(bus, address)
        clock = clock_of(bus)
        before = device.read(STATUS_LENGTH, "read of the status byte (identification)")[0]
        if before & BUSY and not identity_problem(before):
            # A conversion someone else started: let it finish rather than interrupt it.
            before = wait_until_idle(device, clock, first_wait=0.0, timeout=DEFAULT_BUSY_TIMEOUT_S)
        problem = identity_problem(before)
        if problem:
            return Identification(None, before, problem)
        device.write(OUTPUT_MEASUREMENT_COMMAND, "output measurement command AA 00 00")
        after = wait_until_idle(
            device, clock, first_wait=CONVERSION_TIME_TYP_S, timeout=DEFAULT_BUSY_TIMEOUT_S
        )
        problem = identity_problem(after)
        if problem:
            return Identification(None, after, f"after a measurement command, {problem}")
        info = cls.device_info(
            bus, address,
            details={
                "identification": "status byte",
                "status_before_command": f"0x{before:02x}",
                "status_after_command": f"0x{after:02x}",
                "caveat": IDENTIFICATION_CAVEAT,
            },
        )
        return Identification(info, after, None)

    # --- life cycle -----------------------------------------------------------------------

    def open(self) -> DeviceInfo:
        """Identify the chip (see :meth:`examine`); the part has nothing to configure.

        Raises MemoryIntegrityError for an MPR whose memory check failed, IdentityError when
        the status byte is not an MPR's (including a part that reports it is not powered).
        """
        found = self.examine(self.bus, self.address)
        if found.info is None:
            where = self.device.where
            healthy_shape = found.status & POWER_INDICATION and not found.status & ALWAYS_ZERO
            if healthy_shape and found.status & MEMORY_INTEGRITY_ERROR:
                # It is an MPR, but a broken one: say so rather than "not an MPR".
                check_status(found.status, where, with_data=False)
            raise IdentityError(
                f"the device at {where} is not a working MPR: {found.problem}. A powered, idle "
                f"MPR reads 0x{IDLE_STATUS:02x}. Check VDD, the wiring and the address (the "
                "part number fixes it; MPRLS0025PA00001A is at 0x18), or run `companion probe`."
            )
        self.info = found.info
        self.configure()
        return found.info

    def configure(self) -> None:
        """Nothing to write: range, transfer function and address are fixed by the part number."""

    # --- measurement ----------------------------------------------------------------------

    def read(self) -> MPRReading:
        """Trigger one conversion, wait for it (about 5 ms) and return the pressure.

        Raises SensorTimeoutError (stuck busy), an MPRStatusError subclass (status fault),
        CountsOutOfRangeError (output outside the transfer function) or a BusError.
        """
        return self.reading_from_counts(self.measure_counts())

    def measure_counts(self) -> int:
        """Command a conversion, wait for it, and return the raw 24-bit output counts."""
        self.device.write(OUTPUT_MEASUREMENT_COMMAND, "output measurement command AA 00 00")
        status = wait_until_idle(
            self.device, self.clock, first_wait=CONVERSION_TIME_TYP_S,
            timeout=self.options.busy_timeout,
        )
        check_status(status, self.device.where, with_data=False)
        data = self.device.read(DATA_LENGTH, "read of the status byte and pressure output")
        check_status(data[0], self.device.where, with_data=True)
        return int.from_bytes(data[1:DATA_LENGTH], "big")

    def reading_from_counts(self, counts: int) -> MPRReading:
        """Convert output counts with this part's transfer function and range."""
        opts = self.options
        tf = transfer_function(opts.transfer_function)
        if not tf.output_min <= counts <= tf.output_max and not opts.allow_out_of_range:
            raise CountsOutOfRangeError(
                f"MPR at {self.device.where}: output 0x{counts:06x} is outside transfer function "
                f"{tf.name}'s range 0x{tf.output_min:06x}..0x{tf.output_max:06x} "
                f"({opts.psi_min:g}..{opts.psi_max:g} psi): the pressure is beyond the part's "
                "calibrated range, or transfer_function/psi_min/psi_max do not match the part "
                "number. Set allow_out_of_range=true to extrapolate.",
                counts=counts, output_min=tf.output_min, output_max=tf.output_max,
            )
        psi = psi_from_counts(counts, opts.psi_min, opts.psi_max, tf.name)
        return MPRReading(pressure=pascal_from_psi(psi), pressure_psi=psi)
