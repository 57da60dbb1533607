"""What the operator sees: a live rich view on a terminal, a periodic status line otherwise.

Both read :meth:`Runner.status` snapshots; neither runs in the row loop's critical path (the
live view refreshes from rich's own thread, the status line formats only every
``status_interval`` seconds).
"""

from __future__ import annotations

from typing import Any

from rich.console import Console, Group, RenderableType
from rich.live import Live
from rich.table import Table
from rich.text import Text

from companion_core.runner.core import Runner, RunnerStatus
from companion_core.runner.status_line import StatusLogger, status_line

__all__ = ["HEALTH_STYLE", "STATE_STYLE", "LiveView", "StatusLogger", "render", "status_line"]

HEALTH_STYLE = {"ok": "green", "starting": "yellow", "failing": "red", "missing": "red"}
STATE_STYLE = {"armed": "bold green", "disarmed": "yellow", "link_lost": "bold red",
               "no_autopilot": "cyan", "connecting": "yellow"}


def _number(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "" if value is None else str(value)


def _age(age: float | None) -> str:
    return "-" if age is None else f"{age:.1f} s"


def render(status: RunnerStatus, source: Any = None) -> RenderableType:
    """The live view of one status snapshot."""
    head = Text()
    head.append(f"{status.state}", style=STATE_STYLE.get(status.state, "bold"))
    if status.file:
        head.append(f"   {status.file.path}  ")
        head.append(f"{status.file.rows} rows", style="bold")
    else:
        head.append("   no file open")
    head.append(f"   files this run: {status.files}   up {status.uptime:.0f} s")
    if status.rows_dropped:
        head.append(f"   rows dropped: {status.rows_dropped}", style="red")
    if status.missed_ticks:
        head.append(f"   late ticks: {status.missed_ticks}", style="yellow")
    parts: list[RenderableType] = [head]
    if status.trouble:
        parts.append(Text(f"NOT LOGGING: {status.trouble}", style="bold red"))

    sensors = Table(title="sensors", expand=False, title_justify="left")
    for header in ("sensor", "chip", "where", "health", "age", "values"):
        sensors.add_column(header)
    for sensor in status.sensors:
        values = "  ".join(
            f"{c.field}={_number(v)}{(' ' + c.unit) if c.unit and v is not None else ''}"
            for c, v in sensor.values
        )
        sensors.add_row(
            sensor.group, sensor.chip, sensor.where,
            Text(sensor.health, style=HEALTH_STYLE.get(sensor.health, "")),
            _age(sensor.age), values or sensor.error,
        )
    parts.append(sensors)

    if status.link is not None:
        link = status.link
        text = Text("autopilot: ")
        text.append(str(link.state), style="green" if link.state == "connected" else "red")
        if link.armed is not None:
            text.append(f", {'armed' if link.armed else 'disarmed'}")
        details = {k: v for k, v in link.vehicle.items()
                   if k in ("system_id", "autopilot", "vehicle_type", "firmware_version")}
        if details:
            text.append("  " + ", ".join(f"{k} {v}" for k, v in details.items()))
        if link.problem:
            text.append(f"  ({link.problem})", style="red")
        parts.append(text)
        # rates come from the source's arrival counts: every message, also between two rows
        messages = Table(title="MAVLink messages", title_justify="left")
        for header in ("message", "age", "seen rate"):
            messages.add_column(header)
        for group, age, rate in status.telemetry:
            messages.add_row(group, _age(age), f"{rate:.1f} Hz" if age is not None else "-")
        parts.append(messages)
    return Group(*parts)


class LiveView:
    """A rich Live display of the runner, refreshed twice a second from rich's own thread."""

    def __init__(self, runner: Runner, console: Console) -> None:
        self.runner = runner
        self.console = console
        self.live = Live(
            console=console, refresh_per_second=2, transient=False, redirect_stderr=False,
            get_renderable=lambda: render(self.runner.status(), self.runner.source),
        )

    def __enter__(self) -> LiveView:
        self.live.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.live.stop()
