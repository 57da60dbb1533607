"""`companion sim-vehicle`: a simulated flight controller on a pseudo-terminal or UDP.

For trying Companion (or a ground station) without a vehicle: it prints the device path (or
the UDP port) to connect to, then runs until Ctrl-C (exit status 130) or SIGTERM (exit status 0;
either way its pseudo-terminal and temporary folder are removed), printing what happens
(arming, interval requests, STATUSTEXTs received). With ``--record FLIGHT.tlog --seconds S`` it
writes a synthetic telemetry log of S seconds instead, on simulated time (for `companion
convert`).
"""

from __future__ import annotations

import signal
import threading
from datetime import datetime
from pathlib import Path
from typing import Annotated

import typer

from companion_core.cli.common import EXIT_USAGE, fail, renamed


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise typer.BadParameter(f"{text!r}: expected HOST:PORT, e.g. 127.0.0.1:14550")
    return host or "127.0.0.1", int(port)


def wait_for_a_stop() -> None:
    """Return on SIGTERM (a supervisor's or a test's stop: status 0); Ctrl-C raises
    KeyboardInterrupt out of the wait (status 130)."""
    terminated = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: terminated.set())
    try:
        while not terminated.wait(0.5):
            pass
    finally:
        signal.signal(signal.SIGTERM, previous)


def _print_event(text: str) -> None:
    typer.echo(f"{datetime.now().strftime('%H:%M:%S.%f')[:-3]}  {text}")


@renamed({"--armed-schedule": "--sim-schedule"})  # one spelling with `companion log`
def sim_vehicle(
    pty: Annotated[bool, typer.Option("--pty", help="Serve a pseudo-terminal (default)")] = True,
    udp: Annotated[
        str | None,
        typer.Option("--udp", help="Send UDP to HOST:PORT instead (listen there with udpin:)"),
    ] = None,
    armed_schedule: Annotated[
        str,
        typer.Option("--sim-schedule",
                     help="Armed script, repeating: e.g. 'disarmed:10,armed:30'; 'armed' holds"),
    ] = "disarmed:10,armed:30",
    frame: Annotated[str, typer.Option("--frame", help="rover, plane or copter")] = "rover",
    system_id: Annotated[int, typer.Option("--system-id", min=1, max=255,
                                           help="MAVLink system id of the vehicle")] = 1,
    component: Annotated[
        list[str] | None,
        typer.Option("--component",
                     help="Extra component on the link: gcs, gimbal, radio, vehicle2 (repeatable)"),
    ] = None,
    baud: Annotated[int, typer.Option("--baud", min=1200, help="Simulated pty baud rate")] = 115200,
    heartbeat_hz: Annotated[float, typer.Option("--heartbeat-hz", min=0.1, max=50.0,
                                                help="HEARTBEAT messages per second")] = 1.0,
    garbage: Annotated[
        float, typer.Option("--garbage", min=0.0, help="Random bytes per second between packets")
    ] = 0.0,
    unsupported: Annotated[
        list[str] | None,
        typer.Option("--unsupported", help="Answer UNSUPPORTED for this message (repeatable)"),
    ] = None,
    tlog: Annotated[
        Path | None, typer.Option("--tlog", help="Also write everything sent to this .tlog")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Noise seed (reproducible runs)")] = 0,
    batteries: Annotated[int, typer.Option(
        "--batteries", min=1, max=4, help="BATTERY_STATUS instances (ids 0..N-1)")] = 1,
    gps_time_after: Annotated[float | None, typer.Option(
        "--gps-time-after", min=0.0, help="Seconds after boot before SYSTEM_TIME has GPS "
        "time")] = 0.0,
    no_gps_time: Annotated[bool, typer.Option(
        "--no-gps-time", help="SYSTEM_TIME never has GPS time (time_unix_usec 0)")] = False,
    line_baud: Annotated[int | None, typer.Option(
        "--line-baud", min=1200, help="The autopilot port's baud rate when it differs from "
        "--baud: the reader gets what a UART at the wrong speed decodes")] = None,
    record: Annotated[Path | None, typer.Option(
        "--record", help="Write a synthetic .tlog of --seconds on simulated time, then "
        "exit")] = None,
    seconds: Annotated[float, typer.Option(
        "--seconds", min=0.1, help="With --record: the flight's length")] = 60.0,
    quiet: Annotated[bool, typer.Option("--quiet", help="Do not print events")] = False,
) -> None:
    """Run a simulated MAVLink flight controller until Ctrl-C (or record a synthetic tlog)."""
    from companion_core.sim import SimulatedVehicle

    target = _host_port(udp) if udp else None
    options = dict(
        frame=frame, system_id=system_id, armed_schedule=armed_schedule,
        components=component or [], unsupported=unsupported or [], heartbeat_hz=heartbeat_hz,
        garbage_rate=garbage, seed=seed, batteries=batteries,
        gps_time_after=None if no_gps_time else gps_time_after,
    )
    if record is not None:
        from companion_core.sim.recording import record_tlog

        try:
            record_tlog(record, seconds, **options)  # type: ignore[arg-type]
        except (ValueError, OSError) as exc:
            fail(str(exc), EXIT_USAGE)
        typer.echo(f"wrote {record}: {seconds:g} s of a simulated {frame} "
                   f"({record.stat().st_size} bytes)")
        return
    try:
        sim = SimulatedVehicle(
            transport="udp" if target else "pty", udp=target,  # type: ignore[arg-type]
            baud=baud, tlog=tlog, line_baud=line_baud,
            on_event=None if quiet else _print_event, **options,  # type: ignore[arg-type]
        )
    except ValueError as exc:
        fail(str(exc), EXIT_USAGE)
    sim.start()
    try:
        if target:
            port = sim.address[1]
            typer.echo(f"simulated {frame} (system {system_id}) sending UDP to "
                       f"{target[0]}:{target[1]} from port {port}")
        else:
            typer.echo(f"simulated {frame} (system {system_id}) on {sim.device} at {baud} baud")
        typer.echo(f'connect with: connection = "{sim.connection}"   (Ctrl-C to stop)')
        wait_for_a_stop()
    finally:
        sim.stop()  # removes the pseudo-terminal's folder
