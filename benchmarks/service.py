"""`companion log` with emulated sensors and an autopilot that is *not* in the same process.

``companion log --sim`` runs the simulated flight controller inside the service's process, so
the process's CPU time would include the simulator's. This launcher runs the very same command
(``companion log --sim ...``: the same CLI, runner, MAVLink source and CSV sink) but hands the
runner another autopilot connection, typically the pty of a ``companion sim-vehicle --pty``
running as its own process:

    python -m benchmarks.service --autopilot /tmp/companion-sim-x/ttySIM0 -- --duration 30
    python -m benchmarks.service --autopilot none --sensors 24 -- --log-dir /tmp/logs

``--autopilot none`` runs without any MAVLink source (no link at all); ``--sensors`` is 0 (a
bus with no chip on it: MAVLink only), 1 (a TMP117 alone), 6 (one emulated bus with every
installed plugin's chip, as ``--sim`` has) or 24
(four such buses, one bus worker each). ``--no-power-up-wait`` skips the 1.1 s ``--sim`` waits
for its freshly powered emulated chips (real chips have been powered since boot); the SCD4x is
then found by the first rescan instead of at start, so use it only to time the start-up.
Everything after ``--`` is passed to ``companion log``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

SENSOR_BUSES = {0: [1], 1: [1], 6: [1], 24: [1, 2, 3, 4]}


class ExternalAutopilot:
    """Stands where ``--sim`` puts its simulated vehicle: only the connection is used."""

    def __init__(self, connection: str) -> None:
        self.connection = connection

    def stop(self) -> None:
        """The autopilot belongs to another process: nothing to stop here."""


def install(autopilot: str, sensors: int, power_up: bool) -> None:
    """Make ``companion log --sim`` use ``autopilot`` and ``sensors`` emulated chips."""
    import companion_core.runner.build as build_module
    from companion_core.emulation.bus import EmulatedBus

    original = build_module.build

    def vehicle(settings: Any, seed: int, schedule: str) -> ExternalAutopilot | None:
        return None if autopilot == "none" else ExternalAutopilot(autopilot)

    def build(settings: Any, registry: Any, **kwargs: Any) -> Any:
        kwargs["vehicle_factory"] = vehicle
        return original(settings, registry, **kwargs)

    def single_chip_bus(registry: Any, number: int = 1, clock: Any = None,
                        seed: int = 0) -> EmulatedBus:
        bus = EmulatedBus(number=number, clock=clock)
        emulator = next(e for e in registry.emulators.values() if e.sensor == "tmp117")
        bus.attach(emulator.simulated(seed=seed))
        return bus

    def empty_bus(registry: Any, number: int = 1, clock: Any = None, seed: int = 0
                  ) -> EmulatedBus:
        return EmulatedBus(number=number, clock=clock)

    build_module.build = build
    if sensors == 1:
        build_module.simulated_bus = single_chip_bus
    elif sensors == 0:
        build_module.simulated_bus = empty_bus
    if not power_up:
        build_module.SIM_POWER_UP_S = 0.0


def apply_patch(text: str) -> None:
    """``module:NAME=VALUE``: set a numeric module constant (for what-if measurements)."""
    import importlib

    target, sep, value = text.partition("=")
    module_name, colon, name = target.partition(":")
    if not (sep and colon and name):
        raise SystemExit(f"--patch {text!r}: expected MODULE:NAME=VALUE")
    module = importlib.import_module(module_name)
    if not hasattr(module, name):
        raise SystemExit(f"--patch {text!r}: {module_name} has no {name}")
    setattr(module, name, type(getattr(module, name))(value))


def name_threads() -> None:
    """Give every Python thread its name in the kernel too (``/proc/<pid>/task/*/comm``), so the
    benchmarks can tell the bus, MAVLink, writer and status threads apart."""
    import ctypes
    import threading

    libc = ctypes.CDLL(None, use_errno=True)
    pr_set_name = 15
    bootstrap = threading.Thread._bootstrap_inner  # type: ignore[attr-defined]

    def named(self: threading.Thread) -> None:
        libc.prctl(pr_set_name, self.name.encode()[:15], 0, 0, 0)
        bootstrap(self)

    threading.Thread._bootstrap_inner = named  # type: ignore[attr-defined]
    libc.prctl(pr_set_name, b"row-loop", 0, 0, 0)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--autopilot", required=True,
                        help="MAVLink connection of the autopilot, or 'none' for no source")
    parser.add_argument("--sensors", type=int, choices=sorted(SENSOR_BUSES), default=6)
    parser.add_argument("--no-power-up-wait", action="store_true")
    parser.add_argument("--patch", action="append", default=[], metavar="MODULE:NAME=VALUE",
                        help="what-if experiments: set a module constant before starting, e.g. "
                        "companion_core.telemetry.mavlink.source:BATCH_WAIT=0.05")
    parser.add_argument("rest", nargs=argparse.REMAINDER,
                        help="arguments for companion log (after --)")
    args = parser.parse_args(argv)
    rest = list(args.rest)
    if rest[:1] == ["--"]:
        rest = rest[1:]
    name_threads()
    install(args.autopilot, args.sensors, power_up=not args.no_power_up_wait)
    for patch in args.patch:
        apply_patch(patch)
    buses = [f"--bus={n}" for n in SENSOR_BUSES[args.sensors]]
    from companion_core.cli import app

    app(["log", "--sim", *buses, *rest], prog_name="companion")


if __name__ == "__main__":
    sys.exit(main())
