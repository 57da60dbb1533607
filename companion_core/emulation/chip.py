"""Base classes for byte-level chip emulators.

An emulator sees exactly what crosses the wire: the bytes of each write and the length of each
read. It keeps time on its bus's clock, so conversion times are honoured without sleeping, and
it carries a :class:`Faults` switchboard for the failures a vehicle meets.

* :class:`ChipEmulator`: transfers, faults, physical values.
* :class:`RegisterChip`: pointer-register chips (the first written byte selects a register).
* :class:`ByteRegisterChip`: 8-bit register files with auto-increment (BME280-like maps).
* :class:`CommandChip`: 16-bit command chips that leave a response to read (Sensirion style).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from companion_core.clock import Clock, SimClock
from companion_core.emulation.history import History
from companion_core.emulation.signals import Signal, as_signal


class Nack(Exception):
    """Raised by an emulator to not acknowledge a transfer; the bus turns it into EREMOTEIO."""


@dataclasses.dataclass
class Faults:
    """Fault injection, shared by every emulator.

    unplugged: every transfer NACKs, address probes included.
    nack_next: the next N transfers NACK (a burst), then the chip answers again.
    corrupt_next: the next N reads have ``corrupt_mask`` XORed into byte ``corrupt_index``.
    stuck_busy: the chip never finishes a conversion (each emulator applies it its own way).
    wrong_id: the chip answers with this ID instead of its own (each emulator applies it).
    """

    unplugged: bool = False
    nack_next: int = 0
    corrupt_next: int = 0
    corrupt_index: int = -1
    corrupt_mask: int = 0x01
    stuck_busy: bool = False
    wrong_id: int | None = None


class ChipEmulator:
    """Base of every chip emulator.

    Class attributes: ``sensor`` (the plugin sensor name it emulates) and ``address`` (default).
    Physical values are given as keyword arguments (numbers or signals of time) and read back
    with :meth:`value` at the current simulated time.
    """

    sensor: ClassVar[str] = ""
    address: ClassVar[int] = 0
    foreign_id: ClassVar[int] = 0x00
    """An ID value the chip's identification must reject, for ``Faults.wrong_id`` tests."""
    listens_elsewhere: ClassVar[bool] = False
    """True for chips that may also answer addresses besides the one they are attached at
    (:meth:`listening_at`), like the PCA9685's All Call address."""

    def __init__(self, **values: float | Signal) -> None:
        self.clock: Clock = SimClock()
        self.faults = Faults()
        self._values: dict[str, Signal] = {k: as_signal(v) for k, v in values.items()}
        self._epoch = 0.0
        self.powered = False

    @classmethod
    def simulated(cls, seed: int = 0) -> ChipEmulator:
        """An instance with plausible, slowly changing values, for `--sim`."""
        return cls()

    # --- time and values ------------------------------------------------------------------

    def attach(self, clock: Clock) -> None:
        """Called by the bus: adopt its clock and power up."""
        self.clock = clock
        self._epoch = clock.monotonic()
        self.power_on()

    def now(self) -> float:
        return self.clock.monotonic()

    def elapsed(self) -> float:
        """Seconds since the chip was attached (the time base of its signals)."""
        return self.clock.monotonic() - self._epoch

    def sync(self) -> None:
        """Bring time-dependent state up to now; emulators that update lazily override this."""

    def set_value(self, name: str, value: float | Signal) -> None:
        self._values[name] = as_signal(value)

    def value(self, name: str, at: float | None = None) -> float:
        """Physical value ``name`` at monotonic time ``at`` (default now)."""
        when = self.now() if at is None else at
        return float(self._values[name](when - self._epoch))

    # --- power ------------------------------------------------------------------------------

    def power_on(self) -> None:
        """Reset all state to power-on values (subclasses extend; call super)."""
        self.powered = True

    def unplug(self) -> None:
        self.faults.unplugged = True
        self.powered = False

    def replug(self) -> None:
        """Plug back in: the chip powers up afresh, as real hardware does."""
        self.faults.unplugged = False
        self.power_on()

    def nack_burst(self, count: int) -> None:
        self.faults.nack_next += count

    def corrupt(self, count: int = 1, index: int = -1, mask: int = 0x01) -> None:
        self.faults.corrupt_next += count
        self.faults.corrupt_index = index
        self.faults.corrupt_mask = mask

    def listening_at(self) -> tuple[int, ...]:
        """Further addresses the chip answers now (only asked when ``listens_elsewhere``)."""
        return ()

    # --- the wire (called by the bus) -------------------------------------------------------

    def _check_link(self) -> None:
        if self.faults.unplugged or not self.powered:
            raise Nack("unplugged")
        if self.faults.nack_next > 0:
            self.faults.nack_next -= 1
            raise Nack("injected NACK")

    def handle_write(self, data: bytes) -> None:
        self._check_link()
        self.on_write(data)

    def handle_read(self, length: int) -> bytes:
        self._check_link()
        data = bytearray(self.on_read(length))
        if len(data) != length:
            raise AssertionError(f"{type(self).__name__} returned {len(data)} of {length} bytes")
        if self.faults.corrupt_next > 0 and data:
            self.faults.corrupt_next -= 1
            data[self.faults.corrupt_index % len(data)] ^= self.faults.corrupt_mask
        return bytes(data)

    # --- chip behaviour (subclasses) ----------------------------------------------------------

    def on_write(self, data: bytes) -> None:
        """Bytes written in one message; ``b""`` is an address-only probe (ACK by default)."""

    def on_read(self, length: int) -> bytes:
        """Bytes for a read of ``length``; default: the bus floats high."""
        return b"\xff" * length


class RegisterChip(ChipEmulator):
    """A pointer-register chip: a write's first byte selects a register; the rest goes there."""

    def power_on(self) -> None:
        super().power_on()
        self.pointer = 0

    def on_write(self, data: bytes) -> None:
        if not data:
            return
        self.pointer = data[0]
        if len(data) > 1:
            self.write_register(self.pointer, bytes(data[1:]))

    def on_read(self, length: int) -> bytes:
        return self.read_register(self.pointer, length)

    def read_register(self, register: int, length: int) -> bytes:
        raise Nack(f"register 0x{register:02x} cannot be read")

    def write_register(self, register: int, data: bytes) -> None:
        raise Nack(f"register 0x{register:02x} cannot be written")


class ByteRegisterChip(RegisterChip):
    """256 8-bit registers with auto-increment on reads and writes.

    Subclasses fill ``self.regs`` in ``power_on`` and override :meth:`before_read` (refresh
    derived registers) and :meth:`register_written` (side effects of a write). Registers in
    ``read_only`` ignore writes, as such registers do on real chips.
    """

    read_only: ClassVar[frozenset[int]] = frozenset()

    def power_on(self) -> None:
        super().power_on()
        self.regs = bytearray(256)

    def read_register(self, register: int, length: int) -> bytes:
        self.before_read(register, length)
        return bytes(self.regs[(register + i) & 0xFF] for i in range(length))

    def write_register(self, register: int, data: bytes) -> None:
        for offset, value in enumerate(data):
            reg = (register + offset) & 0xFF
            if reg in self.read_only:
                continue
            self.regs[reg] = value
            self.register_written(reg, value)

    def before_read(self, register: int, length: int) -> None:
        """Hook: update registers about to be read."""

    def register_written(self, register: int, value: int) -> None:
        """Hook: react to a register write."""


class CommandChip(ChipEmulator):
    """A chip driven by 16-bit big-endian commands that leaves a response for the next read.

    A read before the response is ready NACKs, as a chip in no-clock-stretching mode does while
    it converts. Subclasses implement :meth:`on_command`.
    """

    def power_on(self) -> None:
        super().power_on()
        self._response: bytes | None = None
        self._ready_at = 0.0
        self.command_log: History = History()  # the command words written, accepted or not

    def on_write(self, data: bytes) -> None:
        if not data:
            return
        if len(data) < 2:
            raise Nack("incomplete command word")
        command = int.from_bytes(data[:2], "big")
        self.command_log.append(command)
        self._response = None
        self.on_command(command, bytes(data[2:]))

    def on_read(self, length: int) -> bytes:
        if self._response is None:
            raise Nack("no response pending")
        if self.now() < self._ready_at:
            raise Nack("still executing")
        return self._response[:length].ljust(length, b"\xff")

    def respond(self, data: bytes, ready_in: float = 0.0) -> None:
        """Leave ``data`` to be read, available ``ready_in`` seconds from now."""
        self._response = bytes(data)
        self._ready_at = self.now() + ready_in

    def on_command(self, command: int, payload: bytes) -> None:
        raise Nack(f"unknown command 0x{command:04x}")
