"""The command reference (docs/cli-reference.md), generated from the `companion` command itself.

Every command the typer app has, at any depth, in the order of ``companion --help``: its
usage line, its help text and a table of its arguments and options (value, default, meaning).
Nothing is listed by hand, so a new command appears when the reference is regenerated
(``python -m companion_core.docs_gen``) and a test fails until then. Hidden options (renamed
options' old names, test hooks) are left out. The output depends only on the code: no default
is taken from the machine it runs on.
"""

from __future__ import annotations

import enum
import inspect
import types
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer

GENERATOR = "python -m companion_core.docs_gen"
PROGRAM = "companion"

_NAMES = {int: "integer", float: "number", str: "text", Path: "path", bool: ""}


def command_tree(app: typer.Typer | None = None) -> Any:
    """The click command of the `companion` app (or of ``app``)."""
    if app is None:
        from companion_core.cli import app as companion_app

        app = companion_app
    tree = typer.main.get_command(app)
    load_all = getattr(tree, "load_all", None)  # the commands imported only when run
    if load_all is not None:
        load_all()
    return tree


def walk(command: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any]]:
    """Every visible command below ``command`` (itself first), depth first, in help order."""
    yield path, command
    for name, child in (getattr(command, "commands", None) or {}).items():
        if not getattr(child, "hidden", False):
            yield from walk(child, (*path, name))


def _function(command: Any) -> Any:
    callback = getattr(command, "callback", None)
    while callback is not None and hasattr(callback, "__wrapped__"):
        callback = callback.__wrapped__
    return callback


def _annotations(command: Any) -> dict[str, Any]:
    """Parameter name -> its bare type, from the command function's signature."""
    function = _function(command)
    if function is None:
        return {}
    try:
        hints = typing.get_type_hints(function, include_extras=True)
    except (NameError, TypeError):
        return {}
    found = {}
    for name, hint in hints.items():
        if typing.get_origin(hint) is typing.Annotated:
            hint = typing.get_args(hint)[0]
        found[name] = hint
    return found


def _bare(annotation: Any) -> tuple[Any, bool]:
    """The type inside ``X | None`` and ``list[X]``; whether it was a list."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        present = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(present) == 1:
            return _bare(present[0])
    if origin is list:
        return typing.get_args(annotation)[0], True
    return annotation, False


def _bounds(param: Any) -> str:
    kind = getattr(param, "type", None)
    low = getattr(param, "min", None)
    high = getattr(param, "max", None)
    low = getattr(kind, "min", None) if low is None else low
    high = getattr(kind, "max", None) if high is None else high
    if low is not None and high is not None:
        return f", {low:g} to {high:g}"
    if low is not None:
        return f", ≥ {low:g}"
    if high is not None:
        return f", ≤ {high:g}"
    return ""


def value_text(param: Any, annotation: Any) -> str:
    """What the option takes: ``integer, ≥ 0``, ```unit` or `group```; empty for a flag."""
    if getattr(param, "is_flag", False):
        return ""
    bare, _ = _bare(annotation)
    if isinstance(bare, type) and issubclass(bare, enum.Enum):
        return " or ".join(f"`{member.value}`" for member in bare)
    name = _NAMES.get(bare) if isinstance(bare, type) else None
    if name is None:
        name = getattr(getattr(param, "type", None), "name", "") or "text"
    repeat = ", repeatable" if getattr(param, "multiple", False) else ""
    return f"{name}{_bounds(param) if bare in (int, float) else ''}{repeat}"


def default_text(param: Any) -> str:
    """The default as the command line would take it; ``-`` when there is none."""
    if getattr(param, "required", False):
        return "required"
    value = getattr(param, "default", None)
    if getattr(param, "is_flag", False):
        return "off" if not value else "on"
    if value is None or value in ([], (), ""):
        return "-"
    if isinstance(value, enum.Enum):
        value = value.value
    if isinstance(value, float):
        return f"`{value:g}`"
    return f"`{value}`"


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _names(param: Any) -> str:
    if getattr(param, "param_type_name", "") == "argument" or not getattr(param, "opts", None) \
            or not str(param.opts[0]).startswith("-"):
        return f"`{(getattr(param, 'metavar', None) or param.name).upper()}`"
    names = [*param.opts, *getattr(param, "secondary_opts", [])]
    names.sort(key=lambda n: (not n.startswith("--"), n))
    return ", ".join(f"`{n}`" for n in names)


def _is_argument(param: Any) -> bool:
    opts = getattr(param, "opts", None) or []
    return getattr(param, "param_type_name", "") == "argument" or (
        bool(opts) and not str(opts[0]).startswith("-"))


def _help(command: Any) -> list[str]:
    """The command's help text as Markdown paragraphs."""
    text = inspect.cleandoc(getattr(command, "help", None) or "")
    return [" ".join(p.split()) for p in text.split("\n\n") if p.strip()]


def usage(path: tuple[str, ...], command: Any) -> str:
    params = [p for p in getattr(command, "params", []) if not getattr(p, "hidden", False)]
    arguments = [
        (f"{_names(p).strip('`')}" if getattr(p, "required", False)
         else f"[{_names(p).strip('`')}]") + ("..." if getattr(p, "nargs", 1) == -1 else "")
        for p in params if _is_argument(p)]
    words = [PROGRAM, *path]
    if getattr(command, "commands", None):
        return " ".join([*words, "[OPTIONS]", "COMMAND", "[ARGS]..."])
    return " ".join([*words, "[OPTIONS]", *arguments])


def _section(path: tuple[str, ...], command: Any) -> list[str]:
    title = " ".join((PROGRAM, *path))
    lines = [f"## `{title}`", ""]
    for paragraph in _help(command):
        lines += [paragraph, ""]
    lines += ["```", usage(path, command), "```", ""]
    children = [(n, c) for n, c in (getattr(command, "commands", None) or {}).items()
                if not getattr(c, "hidden", False)]
    if children:
        lines += ["| command | what it does |", "|---|---|"]
        for name, child in children:
            summary = (_help(child) or [""])[0]
            anchor = "".join(ch for ch in f"{title} {name}".replace(" ", "-")
                             if ch.isalnum() or ch == "-")
            lines.append(f"| [`{title} {name}`](#{anchor}) | {_cell(summary)} |")
        lines.append("")
    params = [p for p in getattr(command, "params", []) if not getattr(p, "hidden", False)]
    if params:
        annotations = _annotations(command)
        lines += ["| argument or option | value | default | meaning |", "|---|---|---|---|"]
        for param in params:
            lines.append(
                f"| {_names(param)} | {_cell(value_text(param, annotations.get(param.name)))} "
                f"| {_cell(default_text(param))} | {_cell(getattr(param, 'help', '') or '')} |")
        lines.append("")
    if not path:
        lines += ["`-h` and `--help` show the help of any command.", ""]
    return lines


def render(app: typer.Typer | None = None) -> str:
    """The whole reference as Markdown."""
    tree = command_tree(app)
    lines = [
        "# Command reference",
        "",
        f"<!-- Generated from the `companion` command by `{GENERATOR}`.",
        "     Edit the commands' help texts, not this file: a test fails if they differ. -->",
        "",
        "Every command and option of `companion`, as `--help` shows them. What each command is "
        "for, its",
        "exit statuses and its output formats are described in [cli.md](cli.md).",
        "",
    ]
    commands = list(walk(tree))
    lines += [f"- [`{' '.join((PROGRAM, *p))}`](#{'-'.join((PROGRAM, *p))})"
              for p, _ in commands]
    lines.append("")
    for path, command in commands:
        lines += _section(path, command)
    return "\n".join(lines).rstrip("\n") + "\n"
