"""`companion log`: the service. Sensors and telemetry in one CSV per arming.

Exit status: 0 after a clean stop (SIGTERM, ``--duration`` or the end of a replayed ``.tlog``),
1 when the service cannot run (log directory not writable) or could not store a single row it
had to (a disk budget larger than the disk), 2 for a configuration or usage error, or another
``companion log`` writing to the same log directory, 130 after Ctrl-C (SIGINT: the file is
closed cleanly first).

``--sim``, ``--sim-sensors`` and ``--sim-vehicle`` write to the ``sim`` subdirectory of
the configured log directory unless ``--log-dir`` names one: simulated files never mix
with a vehicle's.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Annotated, Any

import typer

from companion_core.cli.common import (
    EXIT_ERROR,
    EXIT_INTERRUPTED,
    EXIT_USAGE,
    FrameOption,
    VerboseOption,
    fail,
    registry,
)
from companion_core.config import ConfigError, check_plugins, load_config
from companion_core.errors import CompanionError
from companion_core.stopflag import StopFlag, StopSignal

if TYPE_CHECKING:
    from rich.console import Console

log = logging.getLogger("companion")

# flag -> dotted configuration path, for overrides and for naming the flag in errors
SIM_SUBDIRECTORY = "sim"

FLAG_PATHS = {
    "--connection": "mavlink.connection",
    "--baud": "mavlink.baud",
    "--frame": "mavlink.frame",
    "--bus": "i2c.buses",
    "--log-dir": "log.directory",
    "--rate": "log.rate",
    "--when": "log.when",
}


def setup_logging(verbose: bool, console: Console | None) -> logging.Handler:
    """Logs to stderr: through rich above the live view, plain otherwise.

    Under systemd (``JOURNAL_STREAM`` set) journald adds the time stamps itself.
    """
    root = logging.getLogger()
    for logger in (root, logging.getLogger("companion")):  # the CLI's default warning lines too
        for old in [h for h in logger.handlers if getattr(h, "companion", False)]:
            logger.removeHandler(old)
    handler: logging.Handler
    if console is not None:
        from rich.logging import RichHandler  # the live view's terminal only

        handler = RichHandler(console=console, show_path=False, markup=False,
                              rich_tracebacks=False)
        handler.setFormatter(logging.Formatter("%(message)s"))
    else:
        handler = logging.StreamHandler(sys.stderr)
        fmt = "%(levelname)s %(name)s: %(message)s"
        if not os.environ.get("JOURNAL_STREAM"):
            fmt = "%(asctime)s " + fmt
        handler.setFormatter(logging.Formatter(fmt))
    handler.companion = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    return handler


def install_signal_handlers(stop: StopSignal,
                            received: list[int] | None = None) -> dict[int, Any]:
    """SIGTERM and SIGINT stop the loop (the file is closed cleanly); a second one aborts.

    Each signal is appended to ``received``. Returns the previous handlers, to be restored when
    the service ends.
    """

    def handler(signum: int, frame: FrameType | None) -> None:
        if received is not None:
            received.append(signum)
        if stop.is_set():
            raise KeyboardInterrupt
        log.info("%s received: closing the log", signal.Signals(signum).name)
        stop.set()

    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    for sig in previous:
        signal.signal(sig, handler)
    return previous


def refuse_a_second_writer(directory: Path) -> None:
    """Exit 2 at once when another `companion log` writes to ``directory`` (the lock itself is
    taken later, before the repair, and settles a race of two starting together)."""
    from companion_core.sinks.lock import holder, locked

    writer = holder(directory)
    if writer is not None:
        fail(str(locked(directory, writer.pid)), EXIT_USAGE)


def log_command(
    config: Annotated[Path | None, typer.Option(
        "--config", help="Configuration file (default: $COMPANION_CONFIG, "
        "/etc/companion/companion.toml, ~/.config/companion/companion.toml)")] = None,
    connection: Annotated[str | None, typer.Option(
        "--connection", help="MAVLink connection: /dev/serial0, udpin:0.0.0.0:14550, "
        "tcp:HOST:PORT (mavlink.connection)")] = None,
    baud: Annotated[int | None, typer.Option(
        "--baud", help="Serial baud rate (mavlink.baud)")] = None,
    frame: FrameOption = None,
    bus: Annotated[list[int] | None, typer.Option(
        "--bus", help="I2C bus number; repeat for several (i2c.buses)")] = None,
    log_dir: Annotated[Path | None, typer.Option(
        "--log-dir", help="Directory for the CSV files (log.directory)")] = None,
    rate: Annotated[float | None, typer.Option(
        "--rate", help="Rows per second, Hz (log.rate)")] = None,
    when: Annotated[str | None, typer.Option(
        "--when", help="armed: a file per arming; always: one file per run (log.when)")] = None,
    duration: Annotated[float | None, typer.Option(
        "--duration", min=0.0, help="Stop after this many seconds (default: run until "
        "stopped)")] = None,
    sim: Annotated[bool, typer.Option(
        "--sim", help="Simulated sensors on every configured bus and a simulated flight "
        "controller that arms and disarms on a schedule; the files go to the 'sim' "
        "subdirectory of the log directory unless --log-dir is given")] = False,
    sim_sensors: Annotated[bool, typer.Option(
        "--sim-sensors", help="Simulated sensors only: every installed plugin's emulated chip "
        "on each configured bus, with the real autopilot link (--connection)")] = False,
    sim_vehicle: Annotated[bool, typer.Option(
        "--sim-vehicle", help="The simulated flight controller only, with the real I2C "
        "buses")] = False,
    sim_schedule: Annotated[str | None, typer.Option(
        "--sim-schedule", help="With --sim or --sim-vehicle: the vehicle's arming script, "
        "repeating, e.g. 'disarmed:5,armed:15' (the default)")] = None,
    verbose: VerboseOption = False,
) -> None:
    """Log every sensor and the autopilot's telemetry to one CSV per arming."""
    given: dict[str, Any] = {
        "--connection": connection, "--baud": baud, "--frame": frame,
        "--bus": list(bus) if bus else None,
        "--log-dir": str(log_dir) if log_dir is not None else None,
        "--rate": rate, "--when": when,
    }
    overrides = {FLAG_PATHS[f]: v for f, v in given.items() if v is not None}
    flag_names = {FLAG_PATHS[f]: f for f, v in given.items() if v is not None}
    try:
        loaded = load_config(config, overrides, flag_names)
    except ConfigError as exc:
        fail(exc.text(), EXIT_USAGE)
    if (sim or sim_sensors or sim_vehicle) and log_dir is None:
        # simulated data must never pass for a flight: not in the vehicle's log directory
        settings = loaded.settings
        directory = settings.log.directory / SIM_SUBDIRECTORY
        loaded.settings = settings.model_copy(update={
            "log": settings.log.model_copy(update={"directory": directory})})
    refuse_a_second_writer(loaded.settings.log.directory)
    try:
        reg = registry()
        check_plugins(loaded.settings, reg, loaded.origins)
    except ConfigError as exc:
        fail(exc.text(), EXIT_USAGE)
    if sim_schedule is not None:
        from companion_core.sim.schedule import ArmedSchedule

        if not (sim or sim_vehicle):
            fail("--sim-schedule needs --sim or --sim-vehicle", EXIT_USAGE)
        try:
            ArmedSchedule.parse(sim_schedule)
        except ValueError as exc:
            fail(f"--sim-schedule: {exc}", EXIT_USAGE)

    live = sys.stdout.isatty()
    console = None
    if live:  # a terminal: the live view (rich); a service's stdout is never one
        from rich.console import Console

        console = Console()
    handler = setup_logging(verbose, console if live and sys.stderr.isatty() else None)
    stop = StopFlag()
    received: list[int] = []
    previous = install_signal_handlers(stop, received)
    try:
        for record in reg.errors:
            log.warning("plugin %s failed to load: %s", record.name, record.error)
        if loaded.origins.file:
            log.info("configuration from %s", loaded.origins.file)
        serve(loaded.settings, reg, stop, sim=sim, schedule=sim_schedule, duration=duration,
              console=console, sim_sensors=sim or sim_sensors, sim_vehicle=sim or sim_vehicle)
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        logging.getLogger().removeHandler(handler)
    if signal.SIGINT in received:
        raise typer.Exit(EXIT_INTERRUPTED)


def serve(
    settings: Any, reg: Any, stop: StopSignal, *, sim: bool, schedule: str | None,
    duration: float | None, console: Console | None, sim_sensors: bool | None = None,
    sim_vehicle: bool | None = None,
) -> None:
    """Build the runner and run it until ``stop``, the duration, or an error."""
    from companion_core.runner.build import SIM_SCHEDULE, build
    from companion_core.sinks.lock import DirectoryLockedError
    from companion_core.status.publisher import attach_status_publisher
    from companion_core.systemd.notify import attach_notifier

    try:
        runner, world = build(settings, reg, sim=sim, schedule=schedule or SIM_SCHEDULE,
                              sim_sensors=sim_sensors, sim_vehicle=sim_vehicle)
    except (CompanionError, ValueError, OSError) as exc:
        fail(f"cannot start: {exc}", EXIT_ERROR)
    runner.stop_event = stop
    try:
        runner.setup()
    except CompanionError as exc:
        if world is not None:
            world.close()
        fail(str(exc), EXIT_USAGE if isinstance(exc, DirectoryLockedError) else EXIT_ERROR)
    simulated = [part for part, on in (("sensors", sim_sensors), ("vehicle", sim_vehicle)) if on]
    log.info("logging to %s at %g Hz, when %s%s", settings.log.directory, settings.log.rate,
             settings.log.when, f" (simulated {' and '.join(simulated)})" if simulated else "")
    # systemd: READY=1 on the first row-loop tick, WATCHDOG=1 from each later one (so a hung loop
    # is restarted), STATUS= with the state and file; does nothing without NOTIFY_SOCKET.
    notify = attach_notifier()
    runner.on_tick.append(notify.on_tick)
    # status.json in the runtime directory, about once a second, for `companion web`
    # simulated as the files' sidecars are: sensors or vehicle (or both) simulated
    publisher = attach_status_publisher(runner, simulated=sim or bool(simulated))
    reason = "stopped"
    try:
        if console is not None:
            from companion_core.runner.view import LiveView

            with LiveView(runner, console):
                reason = runner.run(duration, stop)
        else:
            from companion_core.runner.status_line import StatusLogger

            runner.on_tick.append(StatusLogger(runner, settings.log.status_interval))
            reason = runner.run(duration, stop)
    except KeyboardInterrupt:
        reason = "interrupted"
    finally:
        notify.stopping()
        publisher.close(reason)
        if world is not None:
            world.close()
    files = runner.writer.files
    directory = getattr(runner.sink, "directory", settings.log.directory)
    log.info("%s; %d file%s written this run in %s%s", reason, len(files),
             "" if len(files) == 1 else "s", directory, f": {', '.join(files)}" if files else "")
    if files:
        log.info("see them with `companion logs list --log-dir %s`", directory)
    if not files:
        writer = runner.writer
        lost = writer.dropped_disk + writer.dropped_queue
        check = getattr(runner.sink, "cannot_write", None)
        why = runner.cannot_write or (check() if check else None) or writer.trouble
        if why and lost:
            fail(f"NOTHING WAS LOGGED: {lost} rows could not be stored: {why}", EXIT_ERROR)
        if runner.cannot_write:
            log.error("NOTHING COULD BE LOGGED in this run: %s", runner.cannot_write)
