"""Helpers shared by CLI commands: the conventions every command follows.

* Errors are one line on stderr, ``error: what is wrong, where, how to fix it`` (:func:`fail`),
  usage errors from the parser included (:class:`CompanionGroup`); warnings from the library
  are one ``warning:`` line each.
* Exit status: 0 done, 1 failed, 2 usage or configuration error, 3 a bus or link could not be
  used (where a command says so), 130 interrupted (Ctrl-C).
* An option renamed for one spelling everywhere keeps its old name as a hidden alias
  (:func:`renamed`).
* Sensor names match case-insensitively; a typo gets a suggestion, never install advice
  (:func:`sensor_class`, :mod:`companion_core.plugin_names`).
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, NoReturn, TypeVar

import typer
from typer.core import TyperCommand, TyperGroup

from companion_core.errors import CompanionError

if TYPE_CHECKING:
    from pydantic import ValidationError
    from rich.console import Console

    from companion_core.registry import Registry

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_UNAVAILABLE = 3
EXIT_INTERRUPTED = 130

# Options spelt the same in every command that has them
JsonOption = Annotated[bool, typer.Option("--json", help="One JSON document on stdout")]
VerboseOption = Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging")]
FrameOption = Annotated[str | None, typer.Option(
    "--frame", help="Stream profile: rover, plane, copter, custom (mavlink.frame)")]
"""128 + SIGINT, as shells report a command stopped with Ctrl-C."""



@functools.cache
def _stderr() -> Console:
    """The console of errors and warnings (rich, imported only when something is printed)."""
    from rich.console import Console

    return Console(stderr=True, highlight=False)


def __getattr__(name: str) -> Any:
    if name == "stderr":  # `from companion_core.cli.common import stderr`, made when first used
        return _stderr()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _labelled(label: str, style: str, message: str) -> Any:
    from rich.text import Text

    return Text.assemble((label, style), " ", message)

# The parser's exceptions live in click, or in typer's own copy of it (typer >= 0.20).
_parser_errors = sys.modules[typer.BadParameter.__module__]
UsageError: type[Exception] = _parser_errors.UsageError
ClickException: type[Exception] = _parser_errors.ClickException
_ABORTS: tuple[type[BaseException], ...] = tuple(
    {getattr(_parser_errors, "Abort", typer.Abort), typer.Abort, KeyboardInterrupt})

F = TypeVar("F", bound=Callable[..., Any])
ALIASES_ATTRIBUTE = "companion_renamed_options"


def registry() -> Registry:
    from companion_core.registry import load_registry

    return load_registry()


def one_line(message: str) -> str:
    """``message`` on one line: ``headline:\n  a\n  b`` becomes ``headline: a; b``."""
    parts = [" ".join(line.split()) for line in str(message).splitlines()]
    parts = [p for p in parts if p]
    if not parts:
        return ""
    text = parts[0]
    for part in parts[1:]:
        text += f" {part}" if text.endswith(":") else f"; {part}"
    return text


def fail(message: str, status: int = EXIT_ERROR) -> NoReturn:
    """Print ``message`` (plain text, never markup) as a one-line error and exit ``status``."""
    _stderr().print(_labelled("error:", "bold red", one_line(message)), soft_wrap=True)
    raise typer.Exit(status)


def warn(message: str) -> None:
    """Print ``message`` as a one-line warning on stderr."""
    _stderr().print(_labelled("warning:", "yellow", one_line(message)), soft_wrap=True)


@contextlib.contextmanager
def reported_elsewhere(*loggers: str) -> Iterator[None]:
    """Silence these library loggers while a command reports the same facts itself (a probe's
    MAVLink open error is in its report: printed once, not twice)."""
    # a level, unlike ``disabled``, also holds for the child loggers (companion.telemetry.*)
    previous = {name: logging.getLogger(name).level for name in loggers}
    for name in loggers:
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for name, level in previous.items():
            logging.getLogger(name).setLevel(level)


def print_json(document: Any) -> None:
    """One JSON document on stdout, indented, as every ``--json`` option prints it."""
    typer.echo(json.dumps(document, indent=2, ensure_ascii=False))


def sensor_class(reg: Registry, name: str) -> Any:
    """The sensor class ``name`` means (any case); a one-line usage error (exit 2) with the
    closest name, and install advice only for a plugin Companion publishes, otherwise."""
    try:
        return reg.sensor(name)
    except CompanionError as exc:
        fail(str(exc), EXIT_USAGE)


# --- renamed options ----------------------------------------------------------------------------


def renamed(aliases: dict[str, str]) -> Callable[[F], F]:
    """Keep old option names working, hidden from the help: ``{"--dir": "--log-dir"}``.

    Applied to a command function; :class:`CompanionGroup` rewrites the old names (also in
    ``--dir=PATH`` form) to the new ones before the command line is parsed, so the help, the
    errors and the reference show one spelling only.
    """

    def mark(function: F) -> F:
        setattr(function, ALIASES_ATTRIBUTE, {**getattr(function, ALIASES_ATTRIBUTE, {}),
                                              **aliases})
        return function

    return mark


def _aliases_of(command: Any) -> dict[str, str]:
    callback = getattr(command, "callback", None)
    while callback is not None:
        found = getattr(callback, ALIASES_ATTRIBUTE, None)
        if found:
            return found
        callback = getattr(callback, "__wrapped__", None)
    return {}


def command_at(root: Any, args: Sequence[str]) -> tuple[list[str], Any, int]:
    """The command ``args`` invoke: its path of names, the command, and the index of the first
    argument after its name."""
    command, path, position = root, [], 0
    while position < len(args):
        subcommands = getattr(command, "commands", None)
        token = args[position]
        if not subcommands or token == "--":
            break
        if not token.startswith("-"):
            load = getattr(command, "load", None)  # a command imported only when run
            child = load(token) if load is not None else subcommands.get(token)
            if child is None:
                break  # the parser reports the unknown command
            command = child
            path.append(token)
        position += 1
    return path, command, position


def rewrite_aliases(root: Any, args: Sequence[str]) -> list[str]:
    """``args`` with the renamed options of the command they invoke replaced by the new names."""
    args = list(args)
    _, command, position = command_at(root, args)
    aliases = _aliases_of(command)
    if not aliases or getattr(command, "commands", None):
        return args
    rewritten = args[:position]
    for index in range(position, len(args)):
        token = args[index]
        if token == "--":
            return rewritten + args[index:]
        name, equals, value = token.partition("=")
        rewritten.append(aliases[name] + equals + value if name in aliases else token)
    return rewritten


# --- the command group ----------------------------------------------------------------------------


class _WarningsToStderr(logging.Handler):
    """The library's warnings and errors as ``warning:`` / ``error:`` lines on the current
    stderr (commands other than `companion log`, which sets up its own logging)."""

    companion = True  # `companion log` replaces every handler marked so

    def __init__(self) -> None:
        super().__init__(logging.WARNING)

    def emit(self, record: logging.LogRecord) -> None:
        try:
            label = "error" if record.levelno >= logging.ERROR else "warning"
            _stderr().print(_labelled(f"{label}:", "yellow", one_line(record.getMessage())),
                            soft_wrap=True)
        except Exception:
            self.handleError(record)


def _usage_text(exc: Any, fallback: str) -> str:
    """The parser's message on one line, with the help to see: ``fallback`` is the command path
    when the parser did not say which command it was parsing."""
    message = one_line(exc.format_message())
    if len(message) > 1 and message[0].isupper() and not message[1].isupper():
        message = message[0].lower() + message[1:]
    context = getattr(exc, "ctx", None)
    where = context.command_path if context is not None else fallback
    return message.rstrip(".") + f" (see `{where} --help`)"


class LazyCommand(TyperCommand):
    """A command not imported yet: its name and short help, for the overall help only."""


class CompanionGroup(TyperGroup):
    """The `companion` group: one-line errors for bad command lines, exit 130 on Ctrl-C, the
    library's warnings as one line each, and renamed options' old names accepted.

    ``lazy`` (name -> (module:object, ``command`` or ``group``, short help)) lists commands
    that are imported only when run: until then a :class:`LazyCommand` stands in the help, and
    ``loader(name)`` makes the real one.
    """

    lazy: ClassVar[dict[str, tuple[str, str, str]]] = {}
    loader: ClassVar[Callable[[str], Any] | None] = None

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if not self.lazy:
            return
        real = dict(self.commands)
        stand_in = {name: LazyCommand(name=name, help=short)
                    for name, (_, _, short) in self.lazy.items() if name not in real}
        # the order of the help: commands, then groups, each the core's first
        ordered: dict[str, Any] = {}
        for group in (False, True):
            ordered.update({n: c for n, c in stand_in.items() if (self.lazy[n][1] == "group")
                            is group})
            ordered.update({n: c for n, c in real.items() if hasattr(c, "commands") is group})
        self.commands = ordered

    def load(self, name: str) -> Any:
        """The command ``name``, imported now if it was a stand-in (None: no such command)."""
        command = self.commands.get(name)
        if isinstance(command, LazyCommand) and self.loader is not None:
            command = self.commands[name] = self.loader(name)
        return command

    def load_all(self) -> None:
        """Import every command (the reference documentation walks them all)."""
        for name in list(self.commands):
            self.load(name)

    def resolve_command(self, ctx: Any, args: list[str]) -> Any:
        if args:
            self.load(args[0])
        return super().resolve_command(ctx, args)

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True,
             **extra: Any) -> Any:
        argv = list(sys.argv[1:] if args is None else args)
        first = next((token for token in argv if not token.startswith("-")), None)
        if first is not None:
            self.load(first)  # its renamed options are rewritten below
        argv = rewrite_aliases(self, argv)
        handler = _WarningsToStderr()
        library = logging.getLogger("companion")
        library.addHandler(handler)
        try:
            result = super().main(argv, prog_name, complete_var, standalone_mode=False,
                                  **extra)
            status = result if isinstance(result, int) and not isinstance(result, bool) else 0
        except UsageError as exc:
            if type(exc).__name__ == "NoArgsIsHelpError":  # a group given no command: its help
                exc.show()  # type: ignore[attr-defined]
            else:
                path, _, _ = command_at(self, argv)
                where = " ".join([prog_name or self.name or "companion", *path])
                _stderr().print(_labelled("error:", "bold red", _usage_text(exc, where)),
                                soft_wrap=True)
            status = getattr(exc, "exit_code", EXIT_USAGE)
        except ClickException as exc:
            _stderr().print(_labelled("error:", "bold red",
                                      one_line(exc.format_message())),  # type: ignore[attr-defined]
                            soft_wrap=True)
            status = getattr(exc, "exit_code", EXIT_ERROR)
        except _ABORTS:
            status = EXIT_INTERRUPTED
        finally:
            library.removeHandler(handler)
        if standalone_mode:
            sys.exit(status)
        return status


def parse_address(text: str) -> int:
    """``0x48``, ``72`` or ``0o110`` to an int; BadParameter for anything else."""
    try:
        value = int(text, 0)
    except ValueError:
        raise typer.BadParameter(f"{text!r} is not an address (use hex like 0x48)") from None
    if not 0x03 <= value <= 0x77:
        raise typer.BadParameter(f"0x{value:02x} is outside the 7-bit range 0x03..0x77")
    return value


def parse_settings(pairs: list[str]) -> dict[str, Any]:
    """``key=value`` pairs; values are JSON when they parse as JSON, else strings."""
    settings: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise typer.BadParameter(f"{pair!r}: expected option=value")
        try:
            settings[key.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            settings[key.strip()] = raw
    return settings


def validation_message(exc: ValidationError, prefix: str = "") -> str:
    """One line per problem: the field path, the bad value and what is allowed."""
    lines = []
    for error in exc.errors():
        path = ".".join(str(p) for p in (prefix, *error["loc"]) if p != "")
        value = error.get("input")
        shown = f" (got {value!r})" if not isinstance(value, dict) else ""
        lines.append(f"{path or '<root>'}: {error['msg']}{shown}")
    return "\n  ".join(lines)


def is_terminal() -> bool:
    return sys.stdout.isatty()
