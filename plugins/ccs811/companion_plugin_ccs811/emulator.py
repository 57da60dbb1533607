"""Byte-level CCS811 emulator: boot/app mode, the mailboxes, drive-mode cadence and errors.

Faithful to the datasheet where it speaks: the chip powers up in boot mode, where only STATUS,
the identification mailboxes, ERROR_ID, APP_START and SW_RESET exist; APP_START (0xF4 with no
data) starts the application when APP_VALID is set; SW_RESET with the four-byte key 11 E5 72 8A
returns to boot mode. Mailboxes do not auto-increment. DATA_READY is set at every sample of the
drive mode (1, 10, 60 s, or 0.25 s for mode 4) and cleared by reading ALG_RESULT_DATA. An
access to a mailbox that does not exist in the current mode, a read longer than the mailbox, a
write to a read-only one and an unsupported MEAS_MODE set STATUS.ERROR and the matching
ERROR_ID bit; reading ERROR_ID clears both. Outputs are clipped to the application firmware's
limits: 400..8192 ppm / 0..1187 ppb for 1.x, 400..64000 / 0..64000 for 2.0 (the default
``fw_app_version`` is 2.0.0). The nINT pin is counted in ``interrupts``: at every sample with
MEAS_MODE.INTERRUPT, or with INT_THRESH only when eCO2 moves into another band of THRESHOLDS
(low / medium / high, a boundary crossed by more than the hysteresis).

Modelling choices where the datasheet is silent: transfers are NACKed for 1 ms after APP_START
and 2 ms after SW_RESET (the times drivers wait); humidity and temperature ENV_DATA that differ
from the true ambient bias the output by a simple linear law (an illustration, not ams's
algorithm); the baseline is stored, not used. Firmware update (0xF1-0xF3) and NTC (0x06) are
not emulated: they count as invalid mailboxes.
"""

from __future__ import annotations

import math
from typing import ClassVar

from companion_core.emulation import Nack, RegisterChip, wander
from companion_core.emulation.history import History
from companion_plugin_ccs811 import driver as d

APP_START_BUSY_S = d.APP_START_TIME_S
RESET_BUSY_S = d.RESET_TIME_S
# Illustrative compensation error: output change per %RH and per degC that ENV_DATA is off by.
HUMIDITY_BIAS_PER_RH = 0.005
TEMPERATURE_BIAS_PER_C = 0.01

WRITE_REG_INVALID = 1 << 0
READ_REG_INVALID = 1 << 1
MEASMODE_INVALID = 1 << 2
MAX_RESISTANCE = 1 << 3
HEATER_FAULT = 1 << 4
HEATER_SUPPLY = 1 << 5


class CCS811Emulator(RegisterChip):
    """A CCS811; physical values ``eco2`` (ppm), ``tvoc`` (ppb), ambient ``humidity`` (%RH)
    and ``temperature`` (degC), each a number or a signal of time.

    ``app_valid`` False models a part without application firmware. ``zero_samples`` makes
    the first N samples after a drive-mode start read 0 ppm / 0 ppb, as parts do before the
    algorithm's first output. ``sensor_faults`` is an ERROR_ID mask (MAX_RESISTANCE,
    HEATER_FAULT, HEATER_SUPPLY) raised at every sample while set; ``heater_fault`` switches
    HEATER_FAULT. ``log`` records each mailbox access ("read STATUS", "APP_START", ...).
    """

    sensor: ClassVar[str] = "ccs811"
    address: ClassVar[int] = 0x5A
    foreign_id: ClassVar[int] = 0x80  # next to the CCS81x family's 0x81: must be rejected
    volatile_state: ClassVar[frozenset[str]] = frozenset({"log"})  # the access record

    def __init__(
        self, eco2: float = 450.0, tvoc: float = 10.0, humidity: float = 50.0,
        temperature: float = 25.0, *, app_valid: bool = True, hw_version: int = 0x12,
        fw_boot_version: bytes = b"\x10\x00", fw_app_version: bytes = b"\x20\x00",
        startup_baseline: bytes = b"\xa4\x7f", zero_samples: int = 0, **values: float,
    ) -> None:
        self.app_valid = app_valid
        self.hw_version = hw_version
        self.fw_boot_version = bytes(fw_boot_version)
        self.fw_app_version = bytes(fw_app_version)
        self.startup_baseline = bytes(startup_baseline)
        self.zero_samples = zero_samples
        self.sensor_faults = 0
        self.log: History = History()
        super().__init__(
            eco2=eco2, tvoc=tvoc, humidity=humidity, temperature=temperature, **values
        )

    @classmethod
    def simulated(cls, seed: int = 0) -> CCS811Emulator:
        return cls(
            eco2=wander(650.0 + 40 * seed, 180.0, period=600.0, seed=seed),
            tvoc=wander(60.0 + 5 * seed, 45.0, period=300.0, seed=seed + 1),
            humidity=wander(45.0, 10.0, period=1200.0, seed=seed + 2),
            temperature=wander(22.0, 3.0, period=1500.0, seed=seed + 3),
        )

    def power_on(self) -> None:
        super().power_on()
        self.app_mode = False
        self.meas_mode = 0
        self.error_id = 0
        self.data_ready = False
        self.result = d.encode_alg_result_data(0, 0, 0, 0, 0)
        self.raw = 0
        self.env = d.DEFAULT_ENV_DATA
        self.thresholds = d.encode_thresholds(*d.THRESHOLD_DEFAULTS)  # datasheet defaults
        self.baseline = self.startup_baseline
        self.samples = 0
        self.interrupts = 0  # times nINT was asserted
        self.band = 0  # eCO2 band of the threshold interrupt: 0 low, 1 medium, 2 high
        self._busy_until = self.now()
        self._next_sample: float | None = None

    # --- faults --------------------------------------------------------------------------------

    @property
    def heater_fault(self) -> bool:
        return bool(self.sensor_faults & HEATER_FAULT)

    @heater_fault.setter
    def heater_fault(self, on: bool) -> None:
        self.sensor_faults = (self.sensor_faults | HEATER_FAULT) if on else (
            self.sensor_faults & ~HEATER_FAULT)

    # --- state -----------------------------------------------------------------------------------

    @property
    def drive_mode(self) -> int:
        return d.decode_meas_mode(self.meas_mode)

    @property
    def status(self) -> int:
        value = d.APP_VALID if self.app_valid else 0
        if self.app_mode:
            value |= d.FW_MODE
            if self.data_ready:
                value |= d.DATA_READY
        if self.error_id:
            value |= d.ERROR
        return value

    def _flag(self, bits: int) -> None:
        self.error_id |= bits

    def _busy(self) -> None:
        if self.now() < self._busy_until:
            raise Nack("switching firmware")

    # --- measurement cadence --------------------------------------------------------------------

    def sync(self) -> None:
        self._advance()

    def _advance(self) -> None:
        """Apply the samples the drive mode has taken by now (only the newest is kept)."""
        if self._next_sample is None or self.faults.stuck_busy:
            return
        interval = d.DRIVE_MODE_INTERVAL_S[self.drive_mode]
        now = self.now()
        if now < self._next_sample:
            return
        count = math.floor((now - self._next_sample) / interval) + 1
        last = self._next_sample + (count - 1) * interval
        self._next_sample += count * interval
        self.samples += count
        self._sample(last)

    def _sample(self, at: float) -> None:
        if self.sensor_faults:
            self._flag(self.sensor_faults)
        env_rh, env_t = d.decode_env_data(self.env)
        bias = (
            1.0 + HUMIDITY_BIAS_PER_RH * (self.value("humidity", at) - env_rh)
            + TEMPERATURE_BIAS_PER_C * (self.value("temperature", at) - env_t)
        )
        true_eco2, true_tvoc = self.value("eco2", at), self.value("tvoc", at)
        eco2 = round(d.ECO2_MIN_PPM + (true_eco2 - d.ECO2_MIN_PPM) * bias)
        tvoc = round(true_tvoc * bias)
        limits = d.output_limits(d.decode_version(self.fw_app_version))
        eco2 = max(d.ECO2_MIN_PPM, min(limits.eco2, eco2))
        tvoc = max(0, min(limits.tvoc, tvoc))
        # A MOX sensor's resistance falls as VOCs rise: less voltage at a constant current.
        voltage = max(0.1, 1.2 - 0.0008 * tvoc)
        self.raw = d.encode_raw_data(32, voltage)
        if self.samples <= self.zero_samples:
            eco2, tvoc = 0, 0
        if self.drive_mode != d.RAW_ONLY_DRIVE_MODE:
            self.result = d.encode_alg_result_data(eco2, tvoc, 0, 0, self.raw)
        self.data_ready = True
        self._interrupt(eco2)

    def _interrupt(self, eco2: int) -> None:
        """nINT: every sample, or (INT_THRESH) a change of band with hysteresis."""
        if not self.meas_mode & d.INTERRUPT:
            return
        if not self.meas_mode & d.INT_THRESH:
            self.interrupts += 1
            return
        low_medium, medium_high, hysteresis = d.decode_thresholds(self.thresholds)
        band = self.band
        if band == 0 and eco2 > low_medium + hysteresis:
            band = 2 if eco2 > medium_high + hysteresis else 1
        elif band == 1 and eco2 > medium_high + hysteresis:
            band = 2
        elif band == 1 and eco2 < low_medium - hysteresis:
            band = 0
        elif band == 2 and eco2 < medium_high - hysteresis:
            band = 0 if eco2 < low_medium - hysteresis else 1
        if band != self.band:
            self.band = band
            self.interrupts += 1

    def _set_meas_mode(self, value: int) -> None:
        drive = d.decode_meas_mode(value)
        if value & d.MEAS_MODE_RESERVED or drive > d.RAW_ONLY_DRIVE_MODE:
            self._flag(MEASMODE_INVALID)
            return
        if drive != self.drive_mode:
            self.samples = 0
            self._next_sample = (
                None if drive == d.DRIVE_MODE_IDLE
                else self.now() + d.DRIVE_MODE_INTERVAL_S[drive]
            )
        self.meas_mode = value

    # --- the wire ---------------------------------------------------------------------------------

    def _mailbox(self, register: int) -> d.Mailbox | None:
        box = d.MAILBOX_BY_ADDRESS.get(register)
        if box is None or not (box.app if self.app_mode else box.boot):
            return None
        return box

    def on_write(self, data: bytes) -> None:
        self._busy()
        if not data:
            return
        self._advance()
        self.pointer = data[0]
        if self.pointer == d.APP_START and not self.app_mode:
            self.log.append("APP_START")
            if self.app_valid:
                self.app_mode = True
                self._busy_until = self.now() + APP_START_BUSY_S
            return
        if len(data) > 1:
            self.write_register(self.pointer, bytes(data[1:]))

    def write_register(self, register: int, data: bytes) -> None:
        box = self._mailbox(register)
        name = box.name if box else f"0x{register:02x}"
        self.log.append(f"write {name}")
        if box is None or "w" not in box.access or len(data) > box.size:
            self._flag(WRITE_REG_INVALID)
            return
        if register == d.SW_RESET:
            if data == d.SW_RESET_SEQUENCE:
                self.log.append("SW_RESET")
                self.power_on()
                self._busy_until = self.now() + RESET_BUSY_S
            return  # any other four bytes are ignored: the key guards against accidents
        if register == d.MEAS_MODE:
            self._set_meas_mode(data[0])
        elif register == d.ENV_DATA:
            self.env = data + self.env[len(data):]
        elif register == d.THRESHOLDS:
            self.thresholds = data + self.thresholds[len(data):]
        elif register == d.BASELINE:
            if len(data) != 2:
                self._flag(WRITE_REG_INVALID)
                return
            self.baseline = data

    def on_read(self, length: int) -> bytes:
        self._busy()
        return self.read_register(self.pointer, length)

    def read_register(self, register: int, length: int) -> bytes:
        self._advance()
        box = self._mailbox(register)
        self.log.append(f"read {box.name if box else f'0x{register:02x}'}")
        if box is None or "r" not in box.access or length > box.size:
            self._flag(READ_REG_INVALID)
            if box is None or "r" not in box.access:
                return bytes(length)
        if register == d.STATUS:
            value = bytes([self.status])
        elif register == d.ALG_RESULT_DATA:
            frame = bytearray(self.result)
            frame[4], frame[5] = self.status, self.error_id
            value = bytes(frame)
            self.data_ready = False
        elif register == d.ERROR_ID:
            value = bytes([self.error_id])
            self.error_id = 0
        else:
            hw_id = d.HW_ID_VALUE if self.faults.wrong_id is None else self.faults.wrong_id
            value = {
                d.MEAS_MODE: bytes([self.meas_mode]),
                d.RAW_DATA: self.raw.to_bytes(2, "big"),
                d.BASELINE: self.baseline,
                d.HW_ID: bytes([hw_id & 0xFF]),
                d.HW_VERSION: bytes([self.hw_version]),
                d.FW_BOOT_VERSION: self.fw_boot_version,
                d.FW_APP_VERSION: self.fw_app_version,
            }[register]
        return value[:length].ljust(length, b"\x00")
