"""`companion convert`: ground-station telemetry logs (.tlog) to per-arming CSV files.

Exit status: 0 every log converted (a log without an arming writes no file and says so), 1 a
log could not be read or written, 2 a usage or configuration error.
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from companion_core.cli.common import (
    EXIT_ERROR,
    EXIT_USAGE,
    FrameOption,
    JsonOption,
    VerboseOption,
    fail,
    registry,
)
from companion_core.config import ConfigError, load_config
from companion_core.errors import CompanionError

FLAG_PATHS = {
    "--log-dir": "log.directory",
    "--frame": "mavlink.frame",
    "--rate": "log.rate",
    "--when": "log.when",
}


def convert(
    tlogs: Annotated[list[Path], typer.Argument(
        help="Telemetry logs (.tlog) as ground stations write them (Mission Planner, "
        "QGroundControl, MAVProxy, mavlink-router)", show_default=False)],
    log_dir: Annotated[Path, typer.Option(
        "--log-dir", help="Directory for the CSV files and sidecars (created if missing)")],
    config: Annotated[Path | None, typer.Option(
        "--config", help="Configuration file: its mavlink and log sections apply (messages, "
        "instances, components, rate, when...)")] = None,
    frame: FrameOption = None,
    rate: Annotated[float | None, typer.Option(
        "--rate", help="Rows per second, Hz (log.rate)")] = None,
    when: Annotated[str | None, typer.Option(
        "--when", help="armed: a file per arming (default); always: one file per log")] = None,
    as_json: JsonOption = False,
    verbose: VerboseOption = False,
) -> None:
    """Convert .tlog files into the CSV files and sidecars `companion log` would have written."""
    from companion_core.convert import convert_tlog, describe

    given: dict[str, Any] = {"--log-dir": str(log_dir), "--frame": frame, "--rate": rate,
                             "--when": when}
    overrides = {FLAG_PATHS[f]: v for f, v in given.items() if v is not None}
    flag_names = {FLAG_PATHS[f]: f for f, v in given.items() if v is not None}
    try:
        settings = load_config(config, overrides, flag_names).settings
    except ConfigError as exc:
        fail(exc.text(), EXIT_USAGE)
    for tlog in tlogs:
        if not tlog.is_file():
            fail(f"{tlog}: no such file", EXIT_USAGE)
        if tlog.suffix.lower() != ".tlog":
            fail(f"{tlog}: not a telemetry log (.tlog); autopilot logs (.bin, .ulg) are not "
                 "MAVLink telemetry", EXIT_USAGE)
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    reg = registry()
    results = []
    for tlog in tlogs:
        try:
            result = convert_tlog(tlog, settings, reg)
        except (CompanionError, OSError, ValueError) as exc:
            fail(f"{tlog}: {exc}", EXIT_ERROR)
        results.append(result)
        if not as_json:
            typer.echo(describe(result))
    if as_json:
        typer.echo(json.dumps({"schema": 1, "directory": str(log_dir),
                               "conversions": [r.as_dict() for r in results]}, indent=2))
