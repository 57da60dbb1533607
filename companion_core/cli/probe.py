"""`companion probe`: what is on the I2C buses and at the end of the MAVLink link.

Exit status (documented in the help and docs/cli.md): it says what was asked.

* 0: at least one device was found (an I2C device of any kind, or an autopilot), and every
  bus and link asked for could be used;
* 1: nothing was found;
* 2: a usage or configuration error;
* 3: a bus or link asked for could not be used (missing /dev/i2c-N, permission denied, a stuck
  bus, a MAVLink device that cannot be opened), even when other buses had devices.

Asked for: the buses of ``--bus``, else of ``i2c.buses`` when the configuration sets it, else
every /dev/i2c-* present (``--no-i2c``: none); the connection of ``--connection``, else the
configured ``mavlink.connection`` (``--no-mavlink``: none). When the buses are "every one
present" and there is none, that is an error only if I2C is all that is probed; beside an
autopilot check it is a note.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from companion_core import plugin_names
from companion_core import probe as probing
from companion_core.cli.common import (
    EXIT_UNAVAILABLE,
    EXIT_USAGE,
    fail,
    registry,
    renamed,
    reported_elsewhere,
    validation_message,
)
from companion_core.registry import Registry

EXIT_FOUND = 0
EXIT_NOTHING = 1
EXIT_BUS = EXIT_UNAVAILABLE
JSON_SCHEMA_VERSION = 1
DEFAULT_HEARTBEAT_WAIT_S = 5.0
DEFAULT_MEASURE_S = 2.0
SIM_BUS = 1



@contextlib.contextmanager
def _spinner(console: Console, enabled: bool) -> Iterator[probing.Progress]:
    """A rich spinner on a terminal; a silent progress callback otherwise."""
    if not enabled or not console.is_terminal:
        yield lambda _text: None
        return
    with console.status("probing…", spinner="dots") as status:
        yield lambda text: status.update(text)


def _config_defaults(config: Path | None) -> tuple[list[int] | None, Any, Any]:
    """The buses (when the configuration sets ``i2c.buses``), the MAVLink options when it sets
    a connection, and the settings."""
    from companion_core.config import ConfigError, find_config_file, load_config

    try:
        path = find_config_file(config)
        if path is None:
            return None, None, None
        loaded = load_config(path)
    except ConfigError as exc:
        fail(exc.text(), EXIT_USAGE)
    settings = loaded.settings
    buses = list(settings.i2c.buses) if loaded.origins.of("i2c.buses") else None
    configured = bool(loaded.origins.of("mavlink.connection"))
    return buses, settings.mavlink if configured else None, settings


def configured_devices(settings: Any, reg: Registry) -> dict[int, dict[int, list[str]]]:
    """bus -> address -> sensor names listed in ``sensors.devices``: the user says they are
    there, so their identification is sent without the read-only precheck."""
    found: dict[int, dict[int, list[str]]] = {}
    if settings is None:
        return found
    for entry in settings.sensors.devices:
        name = plugin_names.match(entry.plugin, reg.sensors)  # any case, as the runner
        if name is None:
            continue
        cls = reg.sensors[name]
        bus = settings.i2c.buses[0] if entry.bus is None else entry.bus
        address = cls.addresses[0] if entry.address is None else entry.address
        found.setdefault(bus, {}).setdefault(address, []).append(cls.name)
    return found


def _probe_sim(reg: Registry, progress: probing.Progress, force: bool) -> probing.BusReport:
    from companion_core.clock import SimClock
    from companion_core.emulation.simulated import simulated_bus

    # Simulated time: identification waits cost nothing, and the chips have been powered
    # long enough to have finished their start-up.
    clock = SimClock()
    bus = simulated_bus(reg, SIM_BUS, clock=clock)
    clock.advance(5.0)
    return probing.probe_bus(reg, bus, path=f"simulated bus {SIM_BUS}", progress=progress,
                             simulated=True, force=force)


@renamed({"--mavlink": "--connection"})
def probe(
    buses: Annotated[list[int] | None, typer.Option(
        "--bus", min=0, help="I2C bus number to scan (repeatable); default: the configured "
        "buses, else every /dev/i2c-* present")] = None,
    no_i2c: Annotated[bool, typer.Option("--no-i2c", help="Skip the I2C buses")] = False,
    mavlink: Annotated[str | None, typer.Option(
        "--connection", help="MAVLink connection to check, e.g. /dev/serial0 or "
        "udpin:0.0.0.0:14550 (default: the configured one)")] = None,
    no_mavlink: Annotated[bool, typer.Option("--no-mavlink", help="Skip the flight "
                                             "controller")] = False,
    baud: Annotated[int | None, typer.Option("--baud", min=1, help="Serial baud rate "
                                              "(default: the configured one, else 115200)")] = None,
    wait: Annotated[float, typer.Option("--wait", min=0.1, help="Seconds to wait for an "
                                        "autopilot heartbeat")] = DEFAULT_HEARTBEAT_WAIT_S,
    measure: Annotated[float, typer.Option("--measure", min=0.1, help="Seconds to measure the "
                                           "stream rates for")] = DEFAULT_MEASURE_S,
    config: Annotated[Path | None, typer.Option("--config", help="Configuration file for the "
                                                "default buses and connection")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Machine-readable output")] = False,
    sim: Annotated[bool, typer.Option("--sim", help="Probe the emulated bus and the simulated "
                                      "vehicle instead of hardware")] = False,
    force: Annotated[bool, typer.Option(
        "--force", help="Also send the identification to devices the scan rules leave alone "
        "(addresses shared with multiplexers, PCA9685 All Call, DACs, EEPROMs, RTCs, where the "
        "read-only check did not find a plausible chip); it may write to them")] = False,
    sysfs_root: Annotated[Path, typer.Option("--sysfs-root", hidden=True)] = probing.SYSFS_ROOT,
) -> None:
    """Find the sensors on the I2C buses and the autopilot on the MAVLink link.

    Each bus (--bus N, repeatable; default: the configured buses, else every
    /dev/i2c-* present) is scanned with read-only probes, as i2cdetect does by
    default; then every installed plugin that uses a responding address checks
    whether its chip is there. Addresses a kernel driver owns show as UU and
    are not touched. Where an address is shared with multiplexers, servo
    drivers, DACs, EEPROMs or RTCs, or a plugin's identification writes
    commands, a read-only check comes first; a device it does not admit is
    listed as not probed, with the reason (--force probes it anyway; devices
    listed in the configuration are probed).

    Exit status: 0 something was found; 1 nothing was found; 2 usage or
    configuration error; 3 a bus or the MAVLink link asked for could not be
    used (even if other buses had devices). Without --bus or configured
    buses, no I2C bus at all is a note beside an autopilot check.
    """
    if mavlink is not None and no_mavlink:
        fail("--connection and --no-mavlink exclude each other", EXIT_USAGE)
    if buses and no_i2c:
        fail("--bus and --no-i2c exclude each other", EXIT_USAGE)
    if no_i2c and no_mavlink:
        fail("--no-i2c and --no-mavlink leave nothing to probe", EXIT_USAGE)
    if sim and buses:
        fail("--sim probes the emulated bus; it cannot be combined with --bus", EXIT_USAGE)
    wants_i2c = not no_i2c
    needs_config = not sim and ((wants_i2c and not buses)
                                or (mavlink is None and not no_mavlink) or config is not None)
    configured_buses, configured_fc, settings = (
        _config_defaults(config) if needs_config else (None, None, None))
    reg = registry()
    console = Console(stderr=True)
    simulated_fc = sim and not no_mavlink and mavlink is None
    wants_fc = not no_mavlink and (mavlink is not None or configured_fc is not None)
    fc_options = _fc_options(mavlink, baud, configured_fc) if wants_fc or simulated_fc else None
    notes: list[str] = []
    with _spinner(console, not as_json) as progress:
        reports: list[probing.BusReport] = []
        if wants_i2c and sim:
            reports = [_probe_sim(reg, progress, force)]
        elif wants_i2c:
            numbers = list(dict.fromkeys(buses or configured_buses or _present_buses()))
            if numbers:
                reports = probing.probe_buses(reg, numbers, sysfs_root=sysfs_root,
                                              progress=progress, force=force,
                                              configured=configured_devices(settings, reg))
            elif fc_options is not None:  # buses not asked for by name: absence is a fact
                notes.append(_no_buses_report().error or "")
            else:
                reports = [_no_buses_report()]
        with reported_elsewhere("companion.telemetry"):  # its errors are in the report
            fc = (_probe_fc(fc_options, wait, measure, simulated_fc, progress)
                  if fc_options else None)
    found = sum(len(r.devices) for r in reports) + (1 if fc and fc.get("found") else 0)
    bus_error = any(r.error for r in reports) or bool(fc and fc.get("link_error"))
    status = EXIT_BUS if bus_error else (EXIT_FOUND if found else EXIT_NOTHING)
    doc = {
        "schema": JSON_SCHEMA_VERSION,
        "i2c": [r.as_dict() for r in reports],
        "flight_controller": fc,
        "plugin_errors": probing.plugin_problems(reg),
        "notes": notes,
        "found": found,
        "exit_status": status,
    }
    if as_json:
        typer.echo(json.dumps(doc, indent=2))
    else:
        _print_human(doc, reports)
    raise typer.Exit(status)


def _present_buses() -> list[int]:
    from companion_core.bus.linux import available_buses

    return available_buses()


def _no_buses_report() -> probing.BusReport:
    from companion_core.bus.linux import missing_bus_hint

    return probing.BusReport(None, None, error=f"no I2C bus is present (no /dev/i2c-*): "
                                                f"{missing_bus_hint(1)}")


def _fc_options(mavlink: str | None, baud: int | None, configured: Any) -> Any:
    """The MAVLink options to probe with: the configured ones, with --mavlink and --baud."""
    from pydantic import ValidationError

    from companion_core.probe_mavlink import probe_options

    changes: dict[str, Any] = {}
    if mavlink is not None:
        changes["connection"] = mavlink
    if baud is not None:
        changes["baud"] = baud
    try:
        return probe_options(configured, **changes)
    except ValidationError as exc:
        fail(f"invalid MAVLink connection:\n  {validation_message(exc, 'mavlink')}", EXIT_USAGE)


def _probe_fc(
    options: Any, wait: float, measure: float, simulated: bool, progress: probing.Progress
) -> dict[str, Any]:
    from companion_core import probe_mavlink

    if simulated:
        report = probe_mavlink.probe_simulated_vehicle(options, wait=wait, measure=measure,
                                                       progress=progress)
    else:
        report = probe_mavlink.probe_flight_controller(options, wait=wait, measure=measure,
                                                       progress=progress)
    return report.as_dict()


# --- the human-readable form ------------------------------------------------------------------

_STYLE = {
    "identified": "green", "not_identified": "yellow", "unknown": "cyan",
    "kernel_driver": "magenta", "not_probed": "yellow", "error": "red",
}


def _identity_text(device: dict[str, Any]) -> str:
    parts = []
    for key in ("serial", "revision", "variant"):
        if device.get(key) is not None:
            parts.append(f"{key} {device[key]}")
    parts += [f"{k} {v}" for k, v in device.get("details", {}).items()]
    return ", ".join(parts)


def _result_text(device: dict[str, Any]) -> str:
    lines = [f"[{_STYLE.get(device['status'], 'white')}]{device['summary']}[/]"]
    if device["status"] != "identified":
        lines += [f"  {c['sensor']}: {c['detail']}" for c in device["claims"] if c["detail"]]
    return "\n".join(lines)


def _print_human(doc: dict[str, Any], reports: list[probing.BusReport]) -> None:
    out = Console(highlight=False)
    err = Console(stderr=True, highlight=False)
    for report in doc["i2c"]:
        label = report["path"] or (f"bus {report['bus']}" if report["bus"] is not None
                                   else "I2C")
        if report["error"]:
            err.print(f"[bold red]error:[/] {report['error']}", soft_wrap=True)
            continue
        if not report["devices"]:
            out.print(f"{label}: no device answered "
                      f"({report['scanned'][0]}-{report['scanned'][1]} scanned)")
            continue
        table = Table(title=label, title_justify="left")
        for header in ("address", "result", "identity", "hint"):
            table.add_column(header, overflow="fold")
        for device in report["devices"]:
            address = "UU " + device["address"] if device["status"] == "kernel_driver" \
                else device["address"]
            table.add_row(address, _result_text(device), _identity_text(device),
                          "\n".join(device["hints"]))
        out.print(table)
    fc = doc["flight_controller"]
    if fc is not None:
        _print_fc(out, err, fc)
    for problem in doc["plugin_errors"]:
        err.print(f"[yellow]warning:[/] plugin {problem['plugin']} failed to load: "
                  f"{problem['error']}", soft_wrap=True)
    for note in doc["notes"]:
        err.print(f"note: {note}", soft_wrap=True, markup=False)
    link_error = bool(fc and fc.get("link_error"))
    if not doc["found"] and not any(r.error for r in reports) and not link_error:
        out.print("Nothing found. Check the wiring and power, and `companion plugins` for the "
                  "installed plugins.")


def _print_fc(out: Console, err: Console, fc: dict[str, Any]) -> None:
    if fc.get("error"):
        err.print(f"[bold red]error:[/] MAVLink {fc['connection']}: {fc['error']}", soft_wrap=True)
        return
    if not fc.get("found"):
        out.print(f"MAVLink {fc['connection']}: no autopilot heartbeat within "
                  f"{fc['waited_s']:.1f} s")
        return
    table = Table(title=f"flight controller on {fc['connection']}", title_justify="left",
                  show_header=False)
    table.add_column("key")
    table.add_column("value", overflow="fold")
    armed = {True: "[red]armed[/]", False: "disarmed", None: "unknown"}[fc.get("armed")]
    table.add_row("system id", f"{fc['system_id']} (component {fc['component_id']})")
    table.add_row("autopilot", str(fc.get("autopilot") or "?"))
    table.add_row("vehicle type", str(fc.get("vehicle_type") or "?"))
    firmware = fc.get("firmware_version")
    if firmware:
        kind = f" {fc['firmware_type']}" if fc.get("firmware_type") else ""
        git = f" (git {fc['firmware_git']})" if fc.get("firmware_git") else ""
        firmware = f"{firmware}{kind}{git}"
    table.add_row("firmware", firmware or "not reported (no AUTOPILOT_VERSION)")
    table.add_row("state", armed)
    for stream in fc.get("streams", []):
        rate = stream["rate_hz"]
        shown = f"{rate:.1f} Hz" if rate is not None else "[yellow]not received[/]"
        notes = []
        if stream.get("requested_hz"):
            notes.append(f"configured {stream['requested_hz']:g} Hz")
        if stream["request"] not in ("accepted", "not requested"):
            notes.append(f"request {stream['request']}")
        table.add_row(f"stream {stream['message']}",
                      shown + (f" ({', '.join(notes)})" if notes else ""))
    out.print(table)
    out.print(f"rates measured over {fc.get('measured_s') or 0:.1f} s")
