"""Byte-level emulator of a Honeywell MPR series pressure sensor (I2C variant).

What crosses the wire is what the datasheet draws: the 3-byte output measurement command
``AA 00 00`` starts a conversion that keeps the busy flag set for the conversion time (5 ms
typical) on the bus's clock; a 1-byte read returns the status byte; a 4-byte read returns the
status byte and the 24-bit output of the last finished conversion, MSB first. The output comes
from a physical pressure in Pa through the inverse transfer function, sampled when the conversion
ends. An output beyond 24 bits is clamped and sets math saturation (0x01).

Not specified by the datasheet, chosen here: the output reads 0 before the first conversion; a
command during a conversion restarts it; any write other than ``AA 00 00`` is NACKed, so a driver
that sends something else fails loudly (the real part's reaction to it is undocumented).

Switches: ``integrity_error`` sets bit 2 (0x04); ``power_indication = False`` clears bit 6 (a part
fed only through the I2C pull-ups). Shared faults: ``stuck_busy`` keeps a started conversion busy
forever; ``wrong_id`` replaces the status byte with that value (0x00 = power bit clear, 0xFF = a
floating bus).
"""

from __future__ import annotations

from typing import ClassVar

from companion_core.emulation import ChipEmulator, Nack, wander
from companion_core.emulation.history import History
from companion_core.emulation.signals import Signal
from companion_plugin_mpr import driver as d


class MPREmulator(ChipEmulator):
    """An MPR; physical value ``pressure`` in Pa (a number or a signal of time).

    ``transfer_function``, ``psi_min`` and ``psi_max`` describe the emulated part (default the
    MPRLS0025PA00001A: A, 0..25 psi). ``conversion_time`` is seconds of busy per conversion.
    ``forced_counts``, when set, replaces the output of every later conversion (tests of exact
    counts). ``command_log`` and ``read_log`` record ``(time, bytes)`` and ``(time, length)``.
    """

    # A measurement command is this chip's only identification, so identify() starts one
    # conversion: new counts and a logged read are expected (and documented) side effects.
    volatile_state: ClassVar[frozenset[str]] = frozenset({"counts", "read_log"})
    sensor: ClassVar[str] = "mpr"
    address: ClassVar[int] = 0x18

    def __init__(
        self,
        pressure: float | Signal = 101325.0,
        *,
        transfer_function: str = "A",
        psi_min: float = 0.0,
        psi_max: float = 25.0,
        conversion_time: float = d.CONVERSION_TIME_TYP_S,
        **values: float | Signal,
    ) -> None:
        self.transfer = d.transfer_function(transfer_function)
        if not psi_max > psi_min:
            raise ValueError(f"psi_max ({psi_max}) must be greater than psi_min ({psi_min})")
        if conversion_time < 0:
            raise ValueError(f"conversion_time must be >= 0 s, not {conversion_time}")
        super().__init__(pressure=pressure, **values)
        self.psi_min = psi_min
        self.psi_max = psi_max
        self.conversion_time = conversion_time
        # Hardware conditions, not state: they survive a power cycle.
        self.integrity_error = False
        self.power_indication = True
        self.forced_counts: int | None = None

    @classmethod
    def simulated(cls, seed: int = 0) -> MPREmulator:
        """Weather drifting slowly around sea-level pressure, plus a vehicle climbing and
        descending some 50 m (about 12 Pa per metre near sea level)."""
        weather = wander(101325.0 - 150.0 * (seed % 5), 200.0, period=1800.0, seed=seed)
        altitude = wander(0.0, 600.0, period=240.0, seed=seed + 1)
        return cls(pressure=lambda t: weather(t) + altitude(t))

    def power_on(self) -> None:
        super().power_on()
        self.counts = 0
        self.saturated = False
        self._busy_until: float | None = None  # end time of the running conversion
        self.command_log: History = History()
        self.read_log: History = History()

    # --- conversion --------------------------------------------------------------------------

    def _finish(self) -> None:
        """Latch the result of a conversion that has ended by now."""
        if self._busy_until is None or self.faults.stuck_busy or self.now() < self._busy_until:
            return
        ended, self._busy_until = self._busy_until, None
        if self.forced_counts is not None:
            counts = self.forced_counts
        else:
            psi = d.psi_from_pascal(self.value("pressure", ended))
            counts = d.counts_from_psi(psi, self.psi_min, self.psi_max, self.transfer.name)
        self.saturated = not 0 <= counts < d.OUTPUT_COUNTS
        self.counts = min(max(counts, 0), d.OUTPUT_COUNTS - 1)

    @property
    def busy(self) -> bool:
        self._finish()
        return self._busy_until is not None

    def status_byte(self) -> int:
        """The status byte the chip would send now."""
        busy = self.busy
        if self.faults.wrong_id is not None:
            return self.faults.wrong_id & 0xFF
        status = d.POWER_INDICATION if self.power_indication else 0
        if busy:
            status |= d.BUSY
        if self.integrity_error:
            status |= d.MEMORY_INTEGRITY_ERROR
        if self.saturated:
            status |= d.MATH_SATURATION
        return status

    # --- the wire ----------------------------------------------------------------------------

    def on_write(self, data: bytes) -> None:
        if not data:
            return  # an address-only probe is ACKed
        self.command_log.append((self.now(), bytes(data)))
        if bytes(data) != d.OUTPUT_MEASUREMENT_COMMAND:
            raise Nack(f"MPR: {data.hex(' ')} is not the output measurement command aa 00 00")
        self._finish()
        self._busy_until = self.now() + self.conversion_time

    def on_read(self, length: int) -> bytes:
        self.read_log.append((self.now(), length))
        frame = bytes([self.status_byte()]) + self.counts.to_bytes(3, "big")
        return frame[:length].ljust(length, b"\xff")
