"""`companion logs`: what was recorded, without writing code.

    companion logs list                       # every log: start, duration, rows, vehicle, sensors
    companion logs show 7                     # per-column min/max/mean/missing, and the gaps
    companion logs plot 7 -o flight.png --columns 'bme280.*,VFR_HUD.*'
    companion logs export 7 --format parquet  # or csv-comma

A log is named by its index (the 5-digit prefix of its file name: ``7`` or ``00007``) or by a
path. The directory is ``--log-dir`` (as for `companion log`; ``--dir`` still works), else
``log.directory`` of the configuration (``--config``, ``$COMPANION_CONFIG``, the system or user
file, ``COMPANION_LOG__DIRECTORY``).

Exit status: 0 done; 1 a log or output could not be read or written, or an optional
dependency is missing (``pip install 'companion-core[plot]'`` / ``[parquet]``); 2 usage error
(no such log, a pattern that matches nothing, an output that exists, a bad configuration).

matplotlib and pyarrow are imported only by the command that needs them: plot, export, and
show for a log worth reading with pyarrow when the parquet extra is installed (see
:data:`companion_core.logs.stats.ARROW_MIN_BYTES`).
"""

from __future__ import annotations

import enum
import json
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

from companion_core.cli.common import (
    EXIT_ERROR,
    EXIT_USAGE,
    JsonOption,
    fail,
    renamed,
    stderr,
)
from companion_core.logs.catalog import list_directory, open_log, service_directories
from companion_core.logs.model import LogError, LogInfo, LogUsageError
from companion_core.sinks.files import LogFile

app = typer.Typer(
    help="Look at recorded logs: list them, summarize one, plot it, export it.",
    no_args_is_help=True,
)

SHOWN_PER_OWNER = 5
"""Spans listed per sensor, group or column in the text of `show` (the JSON has more)."""

DirOption = Annotated[Path | None, typer.Option(
    "--log-dir", "-d", help="Log directory (default: log.directory of the configuration)")]
OLD_NAMES = renamed({"--dir": "--log-dir"})
ConfigOption = Annotated[Path | None, typer.Option(
    "--config", help="Configuration file that sets log.directory (default: $COMPANION_CONFIG, "
    "/etc/companion/companion.toml, ~/.config/companion/companion.toml)")]
LogArgument = Annotated[str, typer.Argument(
    metavar="LOG", help="The log's index (7 or 00007, see `companion logs list`) or its path")]


class PlotLayout(enum.StrEnum):
    unit = "unit"
    group = "group"


class ExportFormat(enum.StrEnum):
    parquet = "parquet"
    csv_comma = "csv-comma"


# --- helpers ------------------------------------------------------------------------------------


def log_directory(directory: Path | None, config: Path | None) -> Path:
    """``--log-dir``, else the configured log directory; exits 2 on a bad configuration."""
    if directory is not None:
        return directory.expanduser()
    from companion_core.config import ConfigError, load_config

    try:
        return load_config(config).settings.log.directory
    except ConfigError as exc:
        fail(f"{exc.text()}\n  or pass the log directory with --log-dir", EXIT_USAGE)


def _fail_for(exc: LogError) -> NoReturn:
    fail(str(exc), EXIT_USAGE if isinstance(exc, LogUsageError) else EXIT_ERROR)


def _open(ref: str, directory: Path | None, config: Path | None) -> LogInfo:
    # A path needs no directory, so a broken configuration does not stand in its way.
    given = Path(ref).expanduser()
    where = (Path.cwd() if not ref.strip().isdigit() and given.exists()
             else log_directory(directory, config))
    try:
        return open_log(ref, where)
    except LogError as exc:
        _fail_for(exc)


def _elsewhere(directory: Path) -> str:
    """A hint naming another directory with logs, when this one has none."""
    for candidate in service_directories():
        if candidate == directory or not candidate.is_dir():
            continue
        try:
            count = sum(1 for _ in candidate.glob("*.csv"))
        except OSError:
            continue
        if count:
            return f"; {candidate} has {count}: pass --log-dir {candidate}"
    return ""


def _simulated_elsewhere(directory: Path) -> str:
    """Where `companion log --sim` wrote beside this directory, when it did."""
    from companion_core.cli.log import SIM_SUBDIRECTORY

    sim = directory / SIM_SUBDIRECTORY
    try:
        count = sum(1 for _ in sim.glob("*.csv")) if sim.is_dir() else 0
    except OSError:
        return ""
    return (f" (and {count} simulated in {sim}: companion logs list --log-dir {sim})" if count
            else "")


def _size(count: int | None) -> str:
    if count is None:
        return "-"
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if count >= size:
            return f"{count / size:.1f} {unit}"
    return f"{count} B"


def _when(utc: str | None) -> str:
    return utc.replace("T", " ").rstrip("Z") if utc else "-"


def _moment(utc: str | None, reason: str | None) -> str:
    """``2026-12-13 10:30:00.001 UTC (armed)``."""
    when = f"{_when(utc)} UTC" if utc else "unknown"
    return f"{when} ({reason})" if reason else when


def _number(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    return f"{value:.6g}"


def _table(headers: list[str], rows: list[list[str]]) -> list[str]:
    """Plain aligned columns (no colours, no wrapping), easy to pipe into grep or less."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(headers)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)).rstrip()]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
              for r in rows]
    return lines


def _short_clock(info: LogInfo) -> str:
    if info.source == "csv":
        return "unknown"
    synced = {True: "synced", False: "NOT synced", None: "sync unknown"}
    return f"{info.clock_source.split(',')[0]}, {synced[info.clock_synchronized]}"


def _short_notes(info: LogInfo) -> str:
    notes = []
    if info.sidecar_problem is not None:
        notes.append(f"sidecar {info.sidecar_problem.split(':')[0]}: read from the CSV")
    elif info.sidecar is not None and info.sidecar.get("note"):
        notes.append("sidecar rebuilt from the header")
    if info.status == "unfinished":
        notes.append("being written, or not repaired yet")
    if info.status == "live":
        notes.append("being written now")
    if info.repaired is not None:
        cut = info.repaired.get("truncated_bytes")
        notes.append(f"torn line of {cut} bytes cut" if cut else "no torn line")
    return "; ".join(notes)


def _sensor_list(info: LogInfo) -> str:
    return ", ".join(s.group if s.health in (None, "ok") else f"{s.group} ({s.health})"
                     for s in info.sensors) or "none"


def _error_entry(logfile: LogFile, error: LogError) -> dict[str, Any]:
    return {"index": logfile.index, "file": logfile.path.name, "path": str(logfile.path),
            "status": "unreadable", "error": str(error)}


# --- list -----------------------------------------------------------------------------------------


@app.command("list")
@OLD_NAMES
def list_command(
    directory: DirOption = None, config: ConfigOption = None, as_json: JsonOption = False,
) -> None:
    """Every log: start, clock, duration, rows, size, status, vehicle and sensors.

    From the sidecars; a log whose sidecar is missing or unreadable is described from its CSV,
    and its row says so.
    """
    where = log_directory(directory, config)
    try:
        found = list_directory(where)
    except LogError as exc:
        fail(f"{exc}{_elsewhere(where)}", EXIT_ERROR)
    if as_json:
        entries = [{**info.to_json(), "error": None} if isinstance(info, LogInfo)
                   else _error_entry(logfile, info) for logfile, info in found]
        typer.echo(json.dumps({"schema": 1, "directory": str(where), "logs": entries}, indent=2))
        return
    if not found:
        typer.echo(f"no logs in {where}{_elsewhere(where)}{_simulated_elsewhere(where)}")
        return
    rows = []
    for logfile, info in found:
        if not isinstance(info, LogInfo):
            rows.append([f"{logfile.index}", "-", "-", "-", "-", _size(logfile.size),
                         "unreadable", "-", "-", str(info)])
            continue
        rows.append([
            f"{info.index}", _when(info.started_utc), _short_clock(info),
            f"{info.duration_s:.1f} s" if info.duration_s is not None else "-",
            f"{info.rows}" if info.rows is not None else "-", _size(info.size), info.status,
            f"SIMULATED: {info.vehicle_text}" if info.simulated else info.vehicle_text,
            _sensor_list(info), _short_notes(info),
        ])
    headers = ["#", "start (UTC)", "clock", "duration", "rows", "size", "status", "vehicle",
               "sensors", "notes"]
    typer.echo(f"{len(found)} log{'s' if len(found) != 1 else ''} in {where}"
               f"{_simulated_elsewhere(where)}")
    for line in _table(headers, rows):
        typer.echo(line)


# --- show -----------------------------------------------------------------------------------------


def _show_text(summary: Any) -> list[str]:
    from companion_core.logs.stats import first_per_owner

    info: LogInfo = summary.info
    lines = [f"{info.name} ({info.status})"]
    facts = [
        ("path", str(info.path)),
        ("started", f"{_moment(info.started_utc, info.start_reason)}; clock: "
                    f"{info.clock_source}"),
        ("ended", _moment(info.ended_utc, info.end_reason)),
        ("duration", (f"{summary.duration_s:g} s" if summary.duration_s is not None else "-")
                     + f", {summary.rows} rows"
                     + (f" at {info.rate_hz:g} Hz" if info.rate_hz else "")
                     + f", {_size(info.size)}"),
        ("vehicle", info.vehicle_text),
        ("sensors", ", ".join(s.text() for s in info.sensors) or "none"),
        ("faults", "; ".join(f"{s.group}: {s.faults_text()}" for s in info.sensors
                             if s.faults_text() is not None) or "not recorded"),
        ("states", ", ".join(f"{s} {n} rows ({100 * n / summary.rows:.1f}%)"
                             for s, n in summary.states) or "-"),
    ]
    facts += [("note", note) for note in info.notes]
    facts += [("problem", message) for message in summary.messages()]
    lines += [f"  {k:<9} {v}" for k, v in facts]
    lines.append("")
    rows = []
    for column in summary.columns:
        rows.append([
            column.column.name, column.column.type or "?", _number(column.minimum),
            _number(column.maximum), _number(column.mean),
            f"{100 * column.missing_share:.1f}%", str(len(column.gaps)),
            f"{column.longest_gap_s:.1f} s" if column.longest_gap_s is not None else "-",
        ])
    lines += _table(["column", "type", "min", "max", "mean", "missing", "gaps", "longest gap"],
                    rows)
    lines.append("")
    lines.append("gaps")
    sections: list[tuple[str, list[Any], Any]] = [
        ("sensor start-up", summary.start_up, lambda f: f.group),
        ("link lost", summary.link_lost, lambda s: "the log"),
        ("sensor faults", summary.sensor_faults, lambda f: f.group),
        ("stale", summary.stale, lambda s: s.column or s.group),
        ("missing rows", summary.missing_rows, lambda g: "the log"),
    ]
    for title, items, owner in sections:
        if not items:
            lines.append(f"  {title}: none")
            continue
        lines.append(f"  {title}: {len(items)}")
        shown, counts = first_per_owner(items, owner, SHOWN_PER_OWNER)
        lines += [f"    {item.text()}" for item in shown]
        for who, count in counts.items():
            if count > SHOWN_PER_OWNER:
                lines.append(f"    ... and {count - SHOWN_PER_OWNER} more for {who} "
                             "(--json lists more)")
    return lines


@app.command("show")
@OLD_NAMES
def show_command(
    log: LogArgument, directory: DirOption = None, config: ConfigOption = None,
    as_json: JsonOption = False,
) -> None:
    """Per-column min, max, mean and missing share, and the gaps in the log.

    Gaps: link losses (state link_lost), sensor faults (every cell of a sensor empty), stale
    spans (other empty cells) and missing rows (more than 1.5 periods between rows).
    """
    from companion_core.logs.stats import summarize

    info = _open(log, directory, config)
    try:
        summary = summarize(info)
    except LogError as exc:
        _fail_for(exc)
    if as_json:
        typer.echo(json.dumps(summary.to_json(), indent=2, ensure_ascii=False))
        return
    for line in _show_text(summary):
        typer.echo(line)


# --- plot -----------------------------------------------------------------------------------------


@app.command("plot")
@OLD_NAMES
def plot_command(
    log: LogArgument,
    output: Annotated[Path | None, typer.Option(
        "--output", "-o", help="PNG file to write (default: <log name>.png in the current "
        "directory)")] = None,
    columns: Annotated[list[str] | None, typer.Option(
        "--columns", help="These columns instead of the sensors and the flight essentials: "
        "shell patterns on the header, group.field or the group, comma-separated or repeated "
        "(e.g. 'bme280.*,VFR_HUD.alt')")] = None,
    by: Annotated[PlotLayout, typer.Option(
        "--by", help="One panel per unit (the same quantity of every chip together) or per "
        "sensor or message group", case_sensitive=False)] = PlotLayout.unit,
    directory: DirOption = None, config: ConfigOption = None,
    dpi: Annotated[int, typer.Option("--dpi", min=30, max=300, help="Pixels per inch")] = 100,
) -> None:
    """A PNG of the sensors and the flight essentials against time (plot extra).

    By default every sensor column, ground speed, height above home and the battery, one
    panel per unit; --columns picks any numeric columns instead. Legends sit beside the
    curves; empty cells break the lines, link-lost spans are shaded red and spans without data
    grey.
    """
    from companion_core.logs.plot import plot_log, require_matplotlib

    try:
        require_matplotlib()
    except LogError as exc:
        _fail_for(exc)
    info = _open(log, directory, config)
    target = (output or Path.cwd() / f"{info.path.stem}.png").expanduser()
    if target.suffix.lower() != ".png":
        fail(f"-o {target}: the plot is a PNG; name the file *.png", EXIT_USAGE)
    try:
        plot = plot_log(info, target, columns, dpi=dpi, by=by.value)  # type: ignore[arg-type]
    except LogError as exc:
        _fail_for(exc)
    strips = sum(len(p.units) for p in plot.panels)
    typer.echo(f"wrote {target}: {len(plot.panels)} panel{'s' if len(plot.panels) != 1 else ''}"
               f" ({strips} strips), {plot.width_px}x{plot.height_px} px")


# --- export ---------------------------------------------------------------------------------------


@app.command("export")
@OLD_NAMES
def export_command(
    log: LogArgument,
    fmt: Annotated[ExportFormat, typer.Option(
        "--format", "-f", help="parquet (typed, units in the metadata) or csv-comma (',' "
        "delimiter, same headers)", case_sensitive=False)],
    output: Annotated[Path | None, typer.Option(
        "--output", "-o", help="File to write (default: <log name>.parquet or "
        "<log name>-comma.csv in the current directory)")] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing output")] = False,
    directory: DirOption = None, config: ConfigOption = None,
) -> None:
    """Export a log as Parquet (parquet extra) or comma-separated CSV, types and units kept.
    """
    from companion_core.logs.export import default_output, export_log, require_pyarrow

    if fmt == ExportFormat.parquet:
        try:
            require_pyarrow()
        except LogError as exc:
            _fail_for(exc)
    info = _open(log, directory, config)
    target = output if output is not None else default_output(info, fmt.value)
    try:
        result = export_log(info, fmt.value, target, overwrite=force)
    except LogError as exc:
        _fail_for(exc)
    for message in result.messages():
        stderr.print(f"warning: {message}", markup=False, highlight=False, soft_wrap=True)
    typer.echo(f"wrote {result.path}: {result.rows} rows, {result.columns} columns "
               f"({result.format})")
