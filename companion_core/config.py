"""The service's configuration: one pydantic model, four sources.

Precedence, lowest first: the defaults below < a TOML file < environment variables
``COMPANION_<SECTION>__<KEY>`` < command-line flags. The file is ``--config PATH``, else
``$COMPANION_CONFIG``, else ``/etc/companion/companion.toml``, else
``~/.config/companion/companion.toml`` (the first that exists; none is fine).

    [log]
    rate = 10            # COMPANION_LOG__RATE=10, or `companion log --rate 10`

Every problem is reported as a :class:`ConfigError` holding one line per field: the dotted path,
the bad value, what is allowed and where the value came from, so the CLI can print it and exit
with status 2 instead of a traceback.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import os
import textwrap
import tomllib
import types
import typing
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ByteSize,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from companion_core import plugin_names
from companion_core.telemetry.mavlink import MavlinkOptions, MavlinkSource

# The mavlink section is the MAVLink source's own options model, not a copy of it.
assert MavlinkSource.Options is MavlinkOptions

ENV_PREFIX = "COMPANION_"
ENV_NESTED = "__"
ENV_CONFIG_FILE = "COMPANION_CONFIG"
SYSTEM_CONFIG = Path("/etc/companion/companion.toml")


def user_config_path(environ: Mapping[str, str] | None = None) -> Path:
    """``$XDG_CONFIG_HOME/companion/companion.toml`` (default ``~/.config/...``)."""
    env = os.environ if environ is None else environ
    base = env.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "companion" / "companion.toml"


def default_log_directory() -> Path:
    """Where logs go unless configured.

    ``$STATE_DIRECTORY/logs`` under systemd's ``StateDirectory=``, ``/var/lib/companion/logs``
    for root, else ``$XDG_DATA_HOME/companion/logs`` (``~/.local/share/companion/logs``).
    """
    state = os.environ.get("STATE_DIRECTORY")
    if state:
        return Path(state.split(":")[0]) / "logs"
    if os.geteuid() == 0:
        return Path("/var/lib/companion/logs")
    data = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data) / "companion" / "logs"


# --- the mavlink section ----------------------------------------------------------------------


# --- small value types ------------------------------------------------------------------------


def _address(value: Any) -> Any:
    """Accept ``0x48`` written as a string (environment, JSON) as well as a TOML integer."""
    if isinstance(value, str):
        try:
            return int(value, 0)
        except ValueError:
            raise ValueError(f"{value!r} is not an I2C address: write it like 0x48") from None
    return value


Address = Annotated[int, BeforeValidator(_address), Field(ge=0x03, le=0x77)]
BusNumber = Annotated[int, Field(ge=0, le=255)]
MAX_SECONDS = 1_000_000.0
"""No wait is longer than this (11.6 days): longer ones overflow the timers they end up in."""
Seconds = Annotated[float, Field(gt=0, le=MAX_SECONDS)]


class Section(BaseModel):
    """A config section: unknown keys are errors (a typo must not be silently ignored)."""

    model_config = ConfigDict(extra="forbid", validate_default=True)


def _distinct_list(values: list[Any], empty: str, what: str) -> list[Any]:
    """``values`` if it is not empty and none repeats, else a ValueError (``empty``, or
    ``<what> must not repeat``)."""
    if not values:
        raise ValueError(empty)
    if len(set(values)) != len(values):
        raise ValueError(f"{what} must not repeat: {values}")
    return values


# --- i2c --------------------------------------------------------------------------------------


class I2CSettings(Section):
    buses: list[BusNumber] = Field(
        default_factory=lambda: [1],
        description="I2C bus numbers (/dev/i2c-N) to use. 1 is the Raspberry Pi's ARM bus; "
        "bit-banged buses from `dtoverlay=i2c-gpio` (e.g. 3 and 4) suit clock-stretching chips",
    )

    @field_validator("buses")
    @classmethod
    def _distinct(cls, buses: list[int]) -> list[int]:
        return _distinct_list(buses, "at least one bus is needed, e.g. [1]", "bus numbers")


# --- sensors ----------------------------------------------------------------------------------


class SensorEntry(Section):
    plugin: str = Field(description="Sensor plugin name, as listed by `companion plugins`")
    bus: BusNumber | None = Field(None, description="Bus number; default: the first of i2c.buses")
    address: Address | None = Field(None, description="7-bit address; default: the chip's first")
    period: Seconds | None = Field(None, description="Seconds between reads; default: the chip's")
    stale_after: Seconds | None = Field(
        None, description="A value older than this many seconds is written empty; default: "
        "3 periods"
    )
    options: dict[str, Any] = Field(
        default_factory=dict, description="Chip settings (see `companion plugins`)"
    )


class SensorsSettings(Section):
    auto_detect: bool = Field(
        True,
        description="Probe the configured buses for every installed plugin's chips at start, "
        "and again every rescan_interval for chips plugged in later. Listed devices are used "
        "with their settings either way",
    )
    devices: list[SensorEntry] = Field(
        default_factory=list, description="Sensors with explicit settings (see the example)"
    )
    rescan_interval: Seconds = Field(10.0, description="Seconds between hot-plug scans")
    rescan: Literal["disarmed", "always", "never"] = Field(
        "disarmed",
        description="When hot-plug scans run: disarmed (while the autopilot reports the "
        "vehicle disarmed, before it is first heard, or always without an autopilot link; a "
        "lost link keeps the last state), always (in flight too), never (only the start-up "
        "scan). Scans never write to kernel-owned or foreign devices either way (see the plugin "
        "guide's scan rules)",
    )
    reinit_after: int = Field(
        3, ge=1,
        description="Failed reads in a row before a sensor counts as failing and is "
        "re-initialised; fewer are glitches, retried at the next period without touching the "
        "chip",
    )
    state_check_interval: Seconds = Field(
        10.0,
        description="Seconds between checks that each chip still holds its configuration "
        "(found lost after a brown-out, it is reconfigured)",
    )
    state_directory: Path | None = Field(
        None,
        description="Where sensor state that must survive a restart is kept (the CCS811's "
        "baseline); default: $STATE_DIRECTORY, /var/lib/companion for root, else "
        "~/.local/state/companion",
    )
    retry_initial: Seconds = Field(1.0, description="First retry of a failing sensor, seconds")
    retry_max: Seconds = Field(30.0, description="Longest wait between retries, seconds")
    compensation: bool = Field(
        True,
        description="Feed humidity and temperature to chips that use them (CCS811) and "
        "pressure to chips that use it (SCD4x), from the other sensors on board",
    )
    compensation_interval: Seconds = Field(
        10.0, description="At most one compensation update per chip per this many seconds"
    )

    @model_validator(mode="after")
    def _retry_order(self) -> SensorsSettings:
        if self.retry_max < self.retry_initial:
            raise ValueError(
                f"retry_max ({self.retry_max}) must be at least retry_initial "
                f"({self.retry_initial})"
            )
        return self


# --- log --------------------------------------------------------------------------------------

FORBIDDEN_DELIMITERS = set('."\r\n0123456789+-eE')


class LogSettings(Section):
    directory: Path = Field(
        default_factory=default_log_directory, description="Where the CSV files and sidecars go"
    )
    rate: Annotated[float, Field(ge=0.001, le=100)] = Field(
        5.0, description="Rows per second (Hz), 0.001 (a row every 1000 s) <= rate <= 100"
    )
    when: Literal["armed", "always"] = Field(
        "armed",
        description="armed: one file per arming, nothing while the autopilot is connected and "
        "disarmed (with no autopilot, log as though armed); always: one file per run",
    )
    disarm_grace: Annotated[float, Field(ge=0, le=MAX_SECONDS)] = Field(
        1.0, description="Seconds after a disarm before the file closes; re-arming within it "
        "continues the same file"
    )
    connect_grace: Annotated[float, Field(ge=0, le=600)] = Field(
        30.0, description="Seconds to wait for an autopilot at start before logging without "
        "one. The rows of the wait are held in memory: written from the start if none comes, "
        "dropped if one appears disarmed (a slow-booting autopilot leaves no file)"
    )
    delimiter: str = Field(";", description="CSV delimiter (decimals are always '.')")
    fsync_interval: Annotated[float, Field(ge=0, le=MAX_SECONDS)] = Field(
        1.0, description="At most this many seconds between fsyncs: what a power cut can cost"
    )
    min_free: ByteSize = Field(
        ByteSize(200_000_000),
        description="Free space to keep on the log file system (bytes, or '200MB', '1GiB'); "
        "oldest finished logs are deleted to keep it",
    )
    max_total: ByteSize | None = Field(
        None, description="Largest total size of all logs (bytes or '10GB'); unset: no limit"
    )
    max_files: Annotated[int, Field(ge=1)] | None = Field(
        None, description="Most log files to keep; unset: no limit"
    )
    retry_interval: Seconds = Field(
        10.0, description="Seconds between attempts to start a file when the disk is full"
    )
    telemetry_stale_after: Seconds = Field(
        3.0, description="A MAVLink value is written empty once older than three of its "
        "message's intervals (requested or measured), and never before this many seconds"
    )
    status_interval: Seconds = Field(
        30.0, description="Seconds between one-line status messages when not on a terminal"
    )
    sinks: list[str] = Field(
        default_factory=lambda: ["csv"],
        description="Sink plugins that receive the rows, the primary record first (its files "
        "are the logs); each other sink runs in its own thread, is handed a row only after the "
        "primary stored it, and never delays it. Their options are in [sinks.<name>]",
    )

    @field_validator("sinks")
    @classmethod
    def _sink_list(cls, sinks: list[str]) -> list[str]:
        return _distinct_list(
            sinks, 'at least one sink is needed: the primary record, e.g. ["csv"]', "sink names")

    @field_validator("directory", mode="before")
    @classmethod
    def _not_empty(cls, value: Any) -> Any:
        # Path("") is the current directory: an empty setting would log wherever the service
        # happens to be started (under systemd, /)
        if isinstance(value, str) and not value.strip():
            raise ValueError("the log directory is empty: give a path, e.g. "
                             "/var/lib/companion/logs")
        return value

    @field_validator("directory")
    @classmethod
    def _expand(cls, value: Path) -> Path:
        value = value.expanduser()
        try:
            str(value).encode("utf-8")
        except UnicodeEncodeError:
            # a name made of bytes that are not UTF-8 (from a flag, the environment or $HOME):
            # neither the sidecar (JSON) nor `companion logs` could name it
            raise ValueError(
                f"the path {os.fsencode(value)!r} is not valid UTF-8; rename the directory or "
                "choose another one") from None
        return value

    @field_validator("delimiter")
    @classmethod
    def _delimiter(cls, value: str) -> str:
        if len(value) != 1 or value in FORBIDDEN_DELIMITERS:
            raise ValueError(
                "the delimiter must be one character other than a digit, '.', '+', '-', 'e', "
                "a quote or a newline; ';' (the default), ',' or a tab are usual"
            )
        return value


class SinksSettings(BaseModel):
    """Each table is checked against the options model of the sink of that name when the
    service starts; a table for a sink that is not installed is an error. The MQTT sink's
    options are in [mqtt.md](mqtt.md#configuration)."""

    model_config = ConfigDict(extra="allow")
    __pydantic_extra__: dict[str, dict[str, Any]]

    def table(self, name: str) -> dict[str, Any]:
        """The options table of the sink ``name`` (empty when the file has none)."""
        return dict((self.model_extra or {}).get(name) or {})

    def tables(self) -> dict[str, dict[str, Any]]:
        return {name: dict(value or {}) for name, value in (self.model_extra or {}).items()}


# --- the whole model --------------------------------------------------------------------------


class Settings(Section):
    """The effective configuration of `companion log` (:func:`load_config` builds it)."""

    mavlink: MavlinkOptions = Field(default_factory=MavlinkOptions)
    i2c: I2CSettings = Field(default_factory=I2CSettings)
    sensors: SensorsSettings = Field(default_factory=SensorsSettings)
    log: LogSettings = Field(default_factory=LogSettings)
    sinks: SinksSettings = Field(default_factory=lambda: SinksSettings())


# --- errors -----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Problem:
    """One bad setting: dotted ``path``, what is wrong, the bad value, where it came from."""

    path: str
    message: str
    value: Any = None
    has_value: bool = False
    origin: str = ""

    def __str__(self) -> str:
        details = [f"got {self.value!r}"] if self.has_value else []
        if self.origin:
            details.append(f"from {self.origin}")
        tail = f" ({'; '.join(details)})" if details else ""
        return f"{self.path}: {self.message}{tail}" if self.path else f"{self.message}{tail}"


class ConfigError(Exception):
    """The configuration is invalid; ``problems`` has one entry per bad field."""

    def __init__(self, problems: list[Problem], headline: str = "invalid configuration") -> None:
        self.problems = problems
        self.headline = headline
        super().__init__(self.text())

    def text(self) -> str:
        return "\n  ".join([f"{self.headline}:", *(str(p) for p in self.problems)])


# --- where values come from -------------------------------------------------------------------


@dataclasses.dataclass
class Origins:
    """Which source set each dotted path, for messages and `config show`."""

    file: Path | None = None
    file_paths: set[str] = dataclasses.field(default_factory=set)
    env_names: dict[str, str] = dataclasses.field(default_factory=dict)
    flag_names: dict[str, str] = dataclasses.field(default_factory=dict)

    def of(self, path: str) -> str:
        """The source that set ``path`` or one of its parents (the highest priority wins)."""
        for table, label in (
            (self.flag_names, "{}"),
            (self.env_names, "environment {}"),
        ):
            for candidate in _prefixes(path):
                if candidate in table:
                    return label.format(table[candidate])
        for candidate in _prefixes(path):
            if candidate in self.file_paths:
                return f"file {self.file}"
        return ""


def _prefixes(path: str) -> Iterator[str]:
    parts = path.split(".")
    for end in range(len(parts), 0, -1):
        yield ".".join(parts[:end])


def _flatten(data: Mapping[str, Any], prefix: str = "") -> Iterator[str]:
    """The dotted paths of the values a file sets: leaves and lists (tables only contain)."""
    for key, value in data.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping):
            yield from _flatten(value, f"{path}.")
        else:
            yield path


def _misspelt_env(environ: Mapping[str, str]) -> list[Problem]:
    """``COMPANION_LOG_RATE`` (one underscore) or ``COMPANION_LGO__RATE`` (no such section)
    would be silently ignored: say so instead."""
    problems = []
    sections = list(Settings.model_fields)
    for name in environ:
        rest = name.upper().removeprefix(ENV_PREFIX)
        if rest == name.upper():
            continue
        head, nested, key = rest.partition(ENV_NESTED)
        if nested and head.lower() not in sections:
            hint = difflib.get_close_matches(head.lower(), sections, n=1)
            maybe = (f"; did you mean {ENV_PREFIX}{hint[0].upper()}{ENV_NESTED}{key}?" if hint
                     else "")
            problems.append(Problem(
                head.lower() or "<root>",
                f"the environment variable {name} names no section of the configuration "
                f"(sections: {', '.join(sections)}){maybe}",
                origin=f"environment {name}",
            ))
            continue
        for section in Settings.model_fields:
            head = section.upper() + "_"
            if rest.startswith(head) and not rest.startswith(head + "_") and rest != head:
                key = rest[len(head):]
                problems.append(Problem(
                    f"{section}.{key.lower()}",
                    f"the environment variable {name} is not read: the section and the key are "
                    f"joined by two underscores, {ENV_PREFIX}{section.upper()}{ENV_NESTED}{key}",
                    origin=f"environment {name}",
                ))
    return problems


def _env_paths(environ: Mapping[str, str]) -> dict[str, str]:
    found = {}
    for name in environ:
        upper = name.upper()
        if not upper.startswith(ENV_PREFIX):
            continue
        parts = upper[len(ENV_PREFIX):].lower().split(ENV_NESTED)
        if parts[0] in Settings.model_fields:
            found[".".join(parts)] = name
    return found


# --- loading ----------------------------------------------------------------------------------


def find_config_file(
    explicit: Path | None, environ: Mapping[str, str] | None = None
) -> Path | None:
    """The file to read: ``explicit``, ``$COMPANION_CONFIG``, the system file, the user file.

    An explicit or environment path that does not exist is an error (a typo must not fall back
    to defaults silently); the two standard places are optional.
    """
    env = os.environ if environ is None else environ
    for path, origin in ((explicit, "--config"), (env.get(ENV_CONFIG_FILE), ENV_CONFIG_FILE)):
        if path:
            given = Path(path).expanduser()
            try:
                found = given.is_file()
            except OSError as exc:  # a directory on the way this user may not enter
                raise ConfigError(
                    [Problem("", f"cannot read config file {given}: {exc.strerror or exc}",
                             origin=origin)],
                    headline="cannot read the configuration",
                ) from None
            if not found and given.is_dir():
                raise ConfigError(
                    [Problem("", f"{given} is a directory, not a configuration file: name the "
                             f"file, e.g. {given / 'companion.toml'}", origin=origin)],
                    headline="cannot read the configuration",
                )
            if not found:
                raise ConfigError(
                    [Problem("", f"config file {given} does not exist (create one with "
                             f"`companion config init {given}`)", origin=origin)],
                    headline="cannot read the configuration",
                )
            return given
    for candidate in (SYSTEM_CONFIG, user_config_path(env)):
        try:
            if candidate.is_file():
                return candidate
        except OSError:
            # an optional place this user cannot look into (a home hidden by systemd's
            # ProtectHome=, a HOME of another user): there is no file of ours there
            continue
    return None


def read_toml(path: Path) -> dict[str, Any]:
    """Parse ``path``; syntax errors become a ConfigError naming the file and line."""
    try:
        data = path.read_bytes()
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ConfigError(
            [Problem("", f"not UTF-8: byte 0x{data[exc.start]:02x} on line {line} is not valid "
                     "UTF-8 (TOML files are UTF-8: save it as UTF-8)", origin=f"file {path}")],
            headline="cannot read the configuration",
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(
            [Problem("", f"not valid TOML: {exc}", origin=f"file {path}")],
            headline="cannot read the configuration",
        ) from None
    except OSError as exc:
        raise ConfigError(
            [Problem("", f"cannot read {path}: {exc.strerror or exc}", origin=f"file {path}")],
            headline="cannot read the configuration",
        ) from None


@dataclasses.dataclass
class LoadedConfig:
    settings: Settings
    origins: Origins


def load_config(
    config_file: Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    flag_names: Mapping[str, str] | None = None,
    environ: Mapping[str, str] | None = None,
) -> LoadedConfig:
    """Build the effective configuration.

    ``overrides`` maps dotted paths (``"log.rate"``) to values from command-line flags;
    ``flag_names`` maps the same paths to the flag's spelling for messages (``"--rate"``).
    ``environ`` defaults to ``os.environ``. Raises :class:`ConfigError`.
    """
    env = dict(os.environ if environ is None else environ)
    misspelt = _misspelt_env(env)
    if misspelt:
        raise ConfigError(misspelt)
    path = find_config_file(config_file, env)
    file_data = read_toml(path) if path else {}
    origins = Origins(
        file=path,
        file_paths=set(_flatten(file_data)),
        env_names=_env_paths(env),
    )
    nested: dict[str, Any] = {}
    for dotted, value in (overrides or {}).items():
        target = nested
        *parents, leaf = dotted.split(".")
        for part in parents:
            target = target.setdefault(part, {})
        target[leaf] = value
    # flags are named as typed (``flag --rate``); other overrides by their path
    origins.flag_names = {
        dotted: (f"flag {flag_names[dotted]}" if flag_names and dotted in flag_names
                 else f"override {dotted}")
        for dotted in (overrides or {})
    }

    typed = [dataclasses.replace(p, origin=origins.of(p.path))
             for data in (file_data, nested) for p in _bools_for_numbers(Settings, data)]
    if typed:
        raise ConfigError(typed)
    env_data, bad_env = environment_values(env)
    if bad_env:
        raise ConfigError(bad_env)
    try:
        settings = Settings.model_validate(deep_update(file_data, env_data, nested))
    except ValidationError as exc:
        raise ConfigError(problems_of(exc, origins=origins)) from None
    infinite = [dataclasses.replace(p, origin=origins.of(p.path))
                for p in _non_finite(settings)]
    if infinite:
        raise ConfigError(infinite)
    return LoadedConfig(settings, origins)


def _scalar_kind(annotation: Any) -> str | None:
    """``number`` for an int or float field (not bool), ``model`` / ``list`` / ``dict`` for
    containers to walk into, else None. Optional and Annotated are looked through."""
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _scalar_kind(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        kinds = {_scalar_kind(a) for a in typing.get_args(annotation) if a is not type(None)}
        return kinds.pop() if len(kinds) == 1 else None
    if origin in (list, tuple, set, frozenset):
        return "list"
    if origin is dict:
        return "dict"
    if isinstance(annotation, type):
        if issubclass(annotation, bool):
            return None
        if issubclass(annotation, int | float):
            return "number"
        if issubclass(annotation, BaseModel):
            return "model"
    return None


def _inner(annotation: Any, index: int = 0) -> Any:
    """The item type of a list (``index`` 0) or the value type of a dict (1), or the model."""
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _inner(typing.get_args(annotation)[0], index)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            if arg is not type(None):
                return _inner(arg, index)
    if origin is dict:
        return typing.get_args(annotation)[1]
    if origin in (list, tuple, set, frozenset):
        return typing.get_args(annotation)[0]
    return annotation


def _bools_for_numbers(model: type[BaseModel], data: Any, prefix: str = "") -> list[Problem]:
    """``rate = true`` is a mistake, not 1 Hz: a boolean where a number belongs, anywhere."""
    if not isinstance(data, Mapping):
        return []
    problems = []
    for name, field in model.model_fields.items():
        if name not in data:
            continue
        path = f"{prefix}{name}"
        value, annotation = data[name], field.annotation
        problems += _bools_in(annotation, value, path)
    return problems


def _bools_in(annotation: Any, value: Any, path: str) -> list[Problem]:
    kind = _scalar_kind(annotation)
    if kind == "number" and isinstance(value, bool):
        return [Problem(path, "a number is needed here, not a boolean", value, True)]
    if kind == "model" and isinstance(value, Mapping):
        return _bools_for_numbers(_inner(annotation), value, f"{path}.")
    if kind == "list" and isinstance(value, list):
        return [p for i, item in enumerate(value)
                for p in _bools_in(_inner(annotation), item, f"{path}.{i}")]
    if kind == "dict" and isinstance(value, Mapping):
        return [p for key, item in value.items()
                for p in _bools_in(_inner(annotation, 1), item, f"{path}.{key}")]
    return []


def _non_finite(model: BaseModel, prefix: str = "") -> list[Problem]:
    """Infinity (``1e400`` in TOML, ``inf`` in the environment) or NaN in any number."""
    problems = []
    for name in type(model).model_fields:
        problems += _non_finite_in(getattr(model, name), f"{prefix}{name}")
    return problems


def _non_finite_in(value: Any, path: str) -> list[Problem]:
    if isinstance(value, float) and not math.isfinite(value):
        return [Problem(path, "must be a finite number", value, True)]
    if isinstance(value, BaseModel):
        return _non_finite(value, f"{path}.")
    if isinstance(value, list | tuple):
        return [p for i, item in enumerate(value) for p in _non_finite_in(item, f"{path}.{i}")]
    if isinstance(value, dict):
        return [p for key, item in value.items() for p in _non_finite_in(item, f"{path}.{key}")]
    return []


def environment_values(environ: Mapping[str, str]) -> tuple[dict[str, Any], list[Problem]]:
    """The settings ``COMPANION_<SECTION>__<KEY>`` variables give, as nested tables (names in
    any case, keys lower case), and one problem per value that could not be read.

    A value goes to the field its name leads to: a number or a text stays text (the model
    converts it); a list, table or section is JSON (``[1, 3]``, ``{"KEY": VALUE}``), and a list
    may also be written plainly, comma-separated (``1,3``). Keys under a table or an unknown
    key are kept as they are named, for the model to accept or explain. A whole section
    (``COMPANION_LOG='{"rate": 5}'``) is overridden by its own keys' variables.
    """
    sections: dict[str, Any] = {}
    nested: dict[str, Any] = {}
    problems: list[Problem] = []
    for name, raw in sorted(environ.items()):
        upper = name.upper()
        if not upper.startswith(ENV_PREFIX) or upper == ENV_CONFIG_FILE:
            continue
        path = upper[len(ENV_PREFIX):].lower().split(ENV_NESTED)
        if path[0] not in Settings.model_fields or not all(path):
            continue
        annotation: Any = Settings
        for key in path:
            annotation = _field_annotation(annotation, key)
        try:
            value = _decoded(raw, annotation)
        except ValueError as exc:
            problems.append(Problem(
                ".".join(path), f"not valid JSON ({exc}): write a list as [1, 3] or 1,3 and a "
                'table as {"KEY": VALUE}', raw, True, f"environment {name}"))
            continue
        if len(path) == 1:
            sections[path[0]] = value
            continue
        target = nested
        for key in path[:-1]:
            child = target.setdefault(key, {})
            if not isinstance(child, dict):  # a key below a plain value: the model says so
                child = target[key] = {}
            target = child
        target[path[-1]] = value
    merged = deep_update({k: v for k, v in sections.items() if isinstance(v, dict)}, nested)
    merged.update({k: v for k, v in sections.items() if not isinstance(v, dict)})
    return merged, problems


def deep_update(base: Mapping[str, Any], *updates: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with each of ``updates`` laid over it in turn, tables merged key by key."""
    merged = dict(base)
    for update in updates:
        for key, value in update.items():
            below = merged.get(key)
            if isinstance(below, Mapping) and isinstance(value, Mapping):
                merged[key] = deep_update(below, value)
            else:
                merged[key] = value
    return merged


def _field_annotation(annotation: Any, key: str) -> Any:
    """The type of ``key`` inside ``annotation`` (a model's field, a table's value), or None
    when the name leads nowhere known (then the value stays text)."""
    inner = _inner(annotation) if annotation is not None else None
    if isinstance(inner, type) and issubclass(inner, BaseModel):
        field = inner.model_fields.get(key)
        return field.annotation if field is not None else None
    if _scalar_kind(annotation) == "dict":
        return _inner(annotation, 1)
    return None


def _decoded(raw: str, annotation: Any) -> Any:
    """``raw`` as the field of ``annotation`` takes it from the environment (see above)."""
    if not raw or annotation is None:
        return raw
    kind = _scalar_kind(annotation)
    if kind == "list" and not raw.lstrip().startswith("["):  # `1,3`, `1, 3` or a single `1`
        return [item.strip() for item in raw.split(",") if item.strip()]
    if kind in ("list", "dict", "model"):
        try:
            return json.loads(raw)
        except json.JSONDecodeError as exc:
            raise ValueError(str(exc)) from None
    if kind is None and _may_be_container(annotation):
        # a union such as `list[str] | dict[str, str]`: JSON when it is JSON, else the text
        # for the model to take or explain
        try:
            return json.loads(raw)
        except json.JSONDecodeError:
            return raw
    return raw


def _may_be_container(annotation: Any) -> bool:
    """True for a union with a list, table or model among its members."""
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _may_be_container(typing.get_args(annotation)[0])
    return origin in (typing.Union, types.UnionType) and any(
        _scalar_kind(a) in ("list", "dict", "model") for a in typing.get_args(annotation))


# --- turning pydantic errors into problems ----------------------------------------------------


def problems_of(
    exc: ValidationError, prefix: str = "", origins: Origins | None = None,
    model: type[BaseModel] | None = None,
) -> list[Problem]:
    """One Problem per pydantic error, with unknown keys explained and near misses suggested."""
    problems = []
    for error in exc.errors():
        loc = [str(p) for p in error["loc"]]
        path = ".".join(p for p in (prefix, *loc) if p)
        message = error["msg"]
        if error["type"] == "extra_forbidden":
            message = _unknown_key_message(loc, model or Settings)
        elif message.startswith("Value error, "):
            message = message.removeprefix("Value error, ")
        value = error.get("input")
        show = error["type"] != "missing" and not isinstance(value, dict)
        problems.append(
            Problem(path, message, value, show, origins.of(path) if origins else "")
        )
    return problems


def _unknown_key_message(loc: list[str], model: type[BaseModel]) -> str:
    known = _known_keys(model, loc[:-1])
    if known is None:
        return "unknown setting"
    hint = difflib.get_close_matches(loc[-1], known, n=1)
    maybe = f"; did you mean {hint[0]!r}?" if hint else ""
    return f"unknown setting (allowed here: {', '.join(known)}){maybe}"


def _known_keys(model: type[BaseModel], parents: list[str]) -> list[str] | None:
    current: Any = model
    for part in parents:
        if part.isdigit():
            continue
        fields = getattr(current, "model_fields", None)
        if fields is None or part not in fields:
            return None
        current = _model_of(fields[part].annotation, part)
    fields = getattr(current, "model_fields", None)
    return sorted(fields) if fields else None


def _model_of(annotation: Any, name: str) -> Any:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            return arg
    return None


# --- checks that need the installed plugins ---------------------------------------------------


def check_plugins(settings: Settings, registry: Any, origins: Origins | None = None) -> None:
    """Check sensor plugin names, their options, addresses and buses, and the sink name.

    ``registry`` is a :class:`companion_core.registry.Registry`. Raises ConfigError.
    """
    problems: list[Problem] = []

    def origin(path: str) -> str:
        return origins.of(path) if origins else ""

    seen: dict[tuple[int, int], str] = {}
    for index, entry in enumerate(settings.sensors.devices):
        base = f"sensors.devices.{index}"
        # matched as the runner matches it (any case): `TMP117` is the installed tmp117
        found = plugin_names.match(entry.plugin, registry.sensors)
        cls = registry.sensors[found] if found is not None else None
        if cls is None:
            problems.append(Problem(
                f"{base}.plugin", plugin_names.unknown_sensor_text(entry.plugin, registry.sensors,
                                                          named=False),
                entry.plugin, True, origin(f"{base}.plugin"),
            ))
            continue
        if entry.address is not None and entry.address not in (*cls.addresses,
                                                                 *cls.extra_addresses):
            allowed = ", ".join(f"0x{a:02x}" for a in (*cls.addresses, *cls.extra_addresses))
            problems.append(Problem(
                f"{base}.address", f"a {cls.chip} can only be at {allowed}",
                f"0x{entry.address:02x}", True, origin(f"{base}.address"),
            ))
        bus = settings.i2c.buses[0] if entry.bus is None else entry.bus
        if bus not in settings.i2c.buses:
            problems.append(Problem(
                f"{base}.bus", f"not one of i2c.buses {settings.i2c.buses}: add it there",
                bus, True, origin(f"{base}.bus"),
            ))
        address = cls.addresses[0] if entry.address is None else entry.address
        key = (bus, address)
        if key in seen:
            problems.append(Problem(
                f"{base}", f"bus {bus} address 0x{address:02x} is already used by {seen[key]}",
                origin=origin(base),
            ))
        seen[key] = f"{base} ({entry.plugin})"
        try:
            cls.Options.model_validate(entry.options)
        except ValidationError as exc:
            for problem in problems_of(exc, f"{base}.options", model=cls.Options):
                problems.append(dataclasses.replace(problem, origin=origin(problem.path)))
    problems += _sink_problems(settings, registry, origin)
    if problems:
        raise ConfigError(problems)


def _sink_problems(settings: Settings, registry: Any, origin: Any) -> list[Problem]:
    """Every sink of ``log.sinks`` installed; every ``[sinks.<name>]`` table valid for its sink."""
    problems: list[Problem] = []
    sinks: dict[str, Any] = dict(registry.sinks)
    sinks.setdefault("csv", None)  # the built-in sink is always available
    installed = ", ".join(sorted(sinks))
    for index, name in enumerate(settings.log.sinks):
        if name not in sinks:
            problems.append(Problem(
                f"log.sinks.{index}", f"no sink of that name is installed (installed: "
                f"{installed})", name, True, origin("log.sinks"),
            ))
    for name, options in settings.sinks.tables().items():
        base = f"sinks.{name}"
        if name not in sinks:
            problems.append(Problem(
                base, f"options for a sink that is not installed (installed: {installed})",
                origin=origin(base),
            ))
            continue
        model = getattr(sinks[name], "Options", None)
        if model is None:
            if options:
                problems.append(Problem(base, f"the sink {name!r} takes no options",
                                        origin=origin(base)))
            continue
        try:
            model.model_validate(options)
        except ValidationError as exc:
            for problem in problems_of(exc, base, model=model):
                problems.append(dataclasses.replace(problem, origin=origin(problem.path)))
    return problems


# --- TOML output ------------------------------------------------------------------------------

SECTION_HELP = {
    "mavlink": "The autopilot link (MAVLink).",
    "i2c": "I2C buses.",
    "sensors": "Sensors: auto-detected on the buses, and/or listed with explicit settings.",
    "log": "Logging: when, where, how often, and the disk budget.",
    "sinks": "Options of sink plugins: one table per sink, e.g. [sinks.mqtt].",
}

SENSOR_EXAMPLE = """\
# An explicitly configured sensor (repeat the block for more):
# [[sensors.devices]]
# plugin = "tmp117"       # see `companion plugins`
# bus = 1
# address = 0x48
# period = 1.0            # seconds between reads; default: the chip's cadence
# stale_after = 3.0       # seconds; older values are written empty
# options = { averaging = 8 }
"""


def toml_value(value: Any) -> str:
    """``value`` as a TOML literal (strings quoted, paths as strings, lists and inline tables)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, Path):
        return toml_value(str(value))
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
        escaped = escaped.replace("\t", "\\t")
        # TOML strings cannot hold other control characters as they are
        escaped = "".join(f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F else c
                          for c in escaped)
        return f'"{escaped}"'
    if isinstance(value, BaseModel):
        return toml_value(value.model_dump(mode="json"))
    if isinstance(value, Mapping):
        inner = ", ".join(f"{_key(k)} = {toml_value(v)}" for k, v in value.items() if v is not None)
        return "{ " + inner + " }" if inner else "{}"
    if isinstance(value, list | tuple | set):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return toml_value(str(value))


def _comment(text: str) -> list[str]:
    return textwrap.wrap(text, width=96, initial_indent="# ", subsequent_indent="# ")


def _key(name: str) -> str:
    return name if name.replace("_", "").replace("-", "").isalnum() else toml_value(name)


def render_toml(
    settings: Settings, *, comments: bool = True, origins: Origins | None = None
) -> str:
    """The configuration as a TOML document.

    With ``comments``, each key is preceded by its description (the `config init` file); with
    ``origins``, a key not at its default says where its value came from (`config show`).
    Unset optional keys are written commented out, since TOML has no null.
    """
    lines: list[str] = []
    if comments:
        lines += [
            "# Companion configuration. Precedence: this file < environment variables",
            "# COMPANION_<SECTION>__<KEY> (e.g. COMPANION_LOG__RATE=10) < command-line flags.",
            "# `companion config show` prints the effective configuration.",
            "",
        ]
    for section in type(settings).model_fields:
        if comments:
            lines.append(f"# {SECTION_HELP.get(section, section)}")
        item = getattr(settings, section)
        if isinstance(item, SinksSettings):
            _render_options(lines, section, item.tables(), origins)
        else:
            _render_table(lines, section, item, comments, origins)
    return "\n".join(lines)


def _render_table(
    lines: list[str], path: str, model: BaseModel, comments: bool, origins: Origins | None
) -> None:
    lines.append(f"[{path}]")
    tables: list[tuple[str, BaseModel]] = []
    for name, info in type(model).model_fields.items():
        item = getattr(model, name)
        if isinstance(item, BaseModel):
            tables.append((name, item))
            continue
        if path == "sensors" and name == "devices":
            continue
        if comments and info.description:
            lines += _comment(info.description)
        where = origins.of(f"{path}.{name}") if origins else ""
        note = f"  # from {where}" if where else ""
        if isinstance(item, ByteSize):
            lines.append(f"{name} = {int(item)}  # {item.human_readable(decimal=True)}{note}")
        elif item is None:
            lines.append(f"# {name} =   (unset){note}")
        else:
            lines.append(f"{name} = {toml_value(item)}{note}")
    lines.append("")
    for name, item in tables:
        _render_table(lines, f"{path}.{name}", item, comments, origins)
    if path == "sensors":
        _render_devices(lines, model, comments)


def _render_options(
    lines: list[str], path: str, tables: Mapping[str, Any], origins: Origins | None
) -> None:
    """A section of free-form tables (``[sinks.mqtt]``), each key with its origin."""
    if not tables:
        lines += [f"# [{path}.<name>]   (none)", ""]
    for name, table in tables.items():
        lines.append(f"[{path}.{_key(name)}]")
        for key, value in (table or {}).items():
            where = origins.of(f"{path}.{name}.{key}") if origins else ""
            note = f"  # from {where}" if where else ""
            lines.append(f"{_key(key)} = {toml_value(value)}{note}")
        lines.append("")


def _render_devices(lines: list[str], sensors: Any, comments: bool) -> None:
    devices = sensors.devices
    if comments and not devices:
        lines += [SENSOR_EXAMPLE.rstrip(), ""]
    for device in devices:
        lines.append("[[sensors.devices]]")
        for name, item in device.model_dump().items():
            if item is None:
                continue
            if name == "address":
                lines.append(f"address = 0x{item:02x}")
            else:
                lines.append(f"{name} = {toml_value(item)}")
        lines.append("")
