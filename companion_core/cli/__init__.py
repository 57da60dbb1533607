"""The `companion` command line (typer). Each command lives in its own module.

The conventions every command follows (one-line errors, exit statuses, renamed options, name
matching) live in :mod:`companion_core.cli.common`; :class:`common.CompanionGroup` applies
them to the whole tree, so a new command gets them by being added here (a plugin's command
group too).

Plugins may add command groups: an entry point in the ``companion.commands`` group names a
typer app, added under the entry point's name (``fleet = "companion_plugin_mqtt.cli:app"``
gives ``companion fleet ...``). They are loaded only when the command line asks for a command
the core does not have (or for the overall help), so the core's commands start no slower, and
``COMPANION_LOAD_PLUGINS``/``COMPANION_DISABLE_PLUGINS`` filter them as they filter plugins.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import platform
import sys
from collections.abc import Sequence
from typing import Annotated, Any

import typer

from companion_core.cli import common

# The core's commands, imported only when one is run (``companion log`` never imports the
# others, nor their libraries), in the order of ``companion --help``: name -> (module:object,
# a command function or a typer app, the short help the overall help shows without importing
# it; tests/core/test_cli_lazy.py checks each against the command itself).
COMMANDS: dict[str, tuple[str, str, str]] = {
    "log": ("companion_core.cli.log:log_command", "command",
            "Log every sensor and the autopilot's telemetry to one CSV per arming."),
    "convert": ("companion_core.cli.convert:convert", "command",
                "Convert .tlog files into the CSV files and sidecars `companion log` would "
                "have written."),
    "plugins": ("companion_core.cli.plugins:plugins", "command",
                "List installed plugins: version, sensors with addresses and columns, load "
                "errors."),
    "read": ("companion_core.cli.read:read", "command",
             "Open one sensor and print readings with units, for bench tests."),
    "probe": ("companion_core.cli.probe:probe", "command",
              "Find the sensors on the I2C buses and the autopilot on the MAVLink link."),
    "sim-vehicle": ("companion_core.cli.sim_vehicle:sim_vehicle", "command",
                    "Run a simulated MAVLink flight controller until Ctrl-C (or record a "
                    "synthetic tlog)."),
    "web": ("companion_core.cli.web:web_command", "command",
            "Serve the live page and the flights (read-only) to a browser."),
    "logs": ("companion_core.cli.logs:app", "group",
             "Look at recorded logs: list them, summarize one, plot it, export it."),
    "config": ("companion_core.cli.config:app", "group",
               "The configuration file: write a commented default, show the effective "
               "settings."),
    "plugin": ("companion_core.cli.plugin_new:app", "group", "Plugin authoring."),
    "service": ("companion_core.cli.service:app", "group",
                "Run `companion log` as a systemd service: install, uninstall, status."),
}


def load_command(name: str) -> Any:
    """The click command of the core's command ``name`` (importing its module)."""
    target, kind, _ = COMMANDS[name]
    module, _, attribute = target.partition(":")
    obj = getattr(importlib.import_module(module), attribute)
    if kind == "group":
        group = typer.main.get_group(obj)
        group.name = name
        return group
    single = typer.Typer(add_completion=False)
    single.command(name)(obj)
    return typer.main.get_command(single)


class RootGroup(common.CompanionGroup):
    """`companion`: the core's commands as :class:`common.LazyCommand` placeholders until one
    is run (see ``COMMANDS``)."""

    lazy = COMMANDS
    loader = staticmethod(load_command)


app = typer.Typer(
    name="companion",
    cls=RootGroup,
    help="Companion computer for MAVLink vehicles: I2C sensors and telemetry, logged per arming.",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def version_info() -> dict[str, Any]:
    """What `companion version --json` prints."""
    from companion_core import PLUGIN_API_VERSION, __version__

    return {"schema": 1, "distribution": "companion-core", "version": __version__,
            "plugin_api": PLUGIN_API_VERSION, "python": platform.python_version(),
            "machine": platform.machine()}


def version_text() -> str:
    info = version_info()
    return f"companion-core {info['version']} (plugin API {info['plugin_api']})"


def _print_version(value: bool) -> None:
    if value:
        typer.echo(version_text())
        raise typer.Exit()


@app.callback()
def companion(
    show_version: Annotated[bool, typer.Option(
        "--version", "-V", is_eager=True, callback=_print_version,
        help="Print the companion-core version and exit")] = False,
) -> None:
    """Companion computer for MAVLink vehicles: I2C sensors and telemetry, logged per arming."""


@app.command("version")
def version(
    as_json: common.JsonOption = False,
) -> None:
    """Print the companion-core version and plugin API version."""
    if as_json:
        common.print_json(version_info())
        return
    typer.echo(version_text())


COMMANDS_GROUP = "companion.commands"


def _core_commands() -> set[str]:
    names = {c.name or (c.callback.__name__ if c.callback else "") for c in
             app.registered_commands}
    return names | {g.name or "" for g in app.registered_groups} | set(COMMANDS)


def add_plugin_commands(argv: Sequence[str], environ: dict[str, str] | None = None) -> None:
    """Add the plugins' command groups to ``app`` when ``argv`` may need one."""
    if argv and not argv[0].startswith("-") and argv[0] in _core_commands():
        return
    env = os.environ if environ is None else environ
    only = {p.strip() for p in env.get("COMPANION_LOAD_PLUGINS", "").split(",") if p.strip()}
    blocked = {p.strip() for p in env.get("COMPANION_DISABLE_PLUGINS", "").split(",")
               if p.strip()}
    taken = _core_commands()
    for point in sorted(importlib.metadata.entry_points(group=COMMANDS_GROUP),
                        key=lambda e: e.name):
        names = {point.name, point.dist.name if point.dist else point.name}
        if point.name in taken or (only and not names & only) or names & blocked:
            continue
        try:
            group = point.load()
        except Exception as exc:  # a broken plugin must not take the command line down
            print(f"warning: the command group {point.name!r} ({point.value}) failed to "
                  f"load: {type(exc).__name__}: {exc}", file=sys.stderr)
            continue
        app.add_typer(group, name=point.name)
        taken.add(point.name)


def main() -> None:
    add_plugin_commands(sys.argv[1:])
    app()
