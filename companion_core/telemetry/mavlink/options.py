"""The ``mavlink`` section of the service configuration."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from companion_core.telemetry.base import TelemetryOptions
from companion_core.telemetry.mavlink.columns import (
    dialect_module,
    field_type,
    instance_field,
    message_class,
)
from companion_core.telemetry.mavlink.link import baud_constant, parse_connection
from companion_core.telemetry.mavlink.named_values import derive_name, validate_name
from companion_core.telemetry.mavlink.profiles import Frame, stream_plan

MAX_RATE_HZ = 100.0
MAX_INSTANCES = 16
"""Instances of one message given columns at most; more are reported once and not logged (a
misbehaving sender cycling ids must not grow the file without bound)."""


class NamedValueOptions(BaseModel):
    """Forwarding of sensor channels to the ground station as NAMED_VALUE_FLOAT."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(False, description="Send the chosen channels as NAMED_VALUE_FLOAT")
    channels: list[str] | dict[str, str] = Field(
        default_factory=list,
        description=(
            "Channels as 'group.field' (e.g. 'tmp117.temperature'): a list (each named after "
            "its field, cut to 10 characters) or a mapping channel -> name of at most 10 "
            "characters. Empty: every value the logger passes, under its derived name."
        ),
    )
    rate_hz: float = Field(
        1.0, gt=0, le=10, description="Highest rate per name, in Hz (0 < rate <= 10)"
    )

    @model_validator(mode="after")
    def _check_names(self) -> NamedValueOptions:
        self.names()
        return self

    def names(self) -> dict[str, str]:
        """Channel -> NAMED_VALUE_FLOAT name; ValueError on a bad or ambiguous name."""
        if isinstance(self.channels, dict):
            mapping = {key: validate_name(name, f"named_values.channels[{key!r}]")
                       for key, name in self.channels.items()}
        else:
            mapping = {key: derive_name(key) for key in self.channels}
        by_name: dict[str, str] = {}
        for key, name in mapping.items():
            if name in by_name:
                raise ValueError(
                    f"named_values.channels: {by_name[name]!r} and {key!r} would both be sent as "
                    f"{name!r}; name them explicitly, e.g. {{'{key}': 'T2'}}"
                )
            by_name[name] = key
        return mapping


class MavlinkOptions(TelemetryOptions):
    """How to reach the autopilot and what to log from it."""

    connection: str = Field(
        "/dev/serial0",
        description=(
            "pymavlink connection string: a serial device, udpin:HOST:PORT, udpout:HOST:PORT, "
            "tcp:HOST:PORT, or a .tlog file to replay"
        ),
    )
    baud: int = Field(115200, description="Serial baud rate (standard rates, e.g. 57600, 921600)")
    frame: Frame = Field(
        "rover", description="Stream profile: rover, plane, copter, or custom (messages only)"
    )
    messages: dict[str, float] = Field(
        default_factory=dict,
        description=(
            "Extra messages (or profile overrides): name -> rate in Hz, 0..100; 0 logs the "
            "message without requesting a rate"
        ),
    )
    heartbeat_timeout: float = Field(
        3.0, gt=0.1, le=60,
        description="Seconds without any message from the autopilot before the link is "
        "'lost' (a radio may hold back its heartbeats while the other messages flow)",
    )
    source_system: int | None = Field(
        None, ge=1, le=255,
        description="Our MAVLink system id (default: the vehicle's, once known; 1 before)",
    )
    source_component: int = Field(
        191, ge=1, le=255, description="Our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)"
    )
    target_system: int | None = Field(
        None, ge=1, le=255,
        description="Lock onto this vehicle system id only (default: the first autopilot seen)",
    )
    dialect: str = Field("ardupilotmega", description="pymavlink dialect of the messages")
    mavlink_version: Literal[1, 2] = Field(
        2, description="Protocol we send (we receive both); 1 only for very old autopilots"
    )
    status_text: bool = Field(
        True, description="Send a periodic STATUSTEXT (NOTICE) telling the GCS our state"
    )
    status_text_interval: float = Field(
        5.0, ge=0.5, le=3600, description="Seconds between status STATUSTEXTs"
    )
    named_values: NamedValueOptions = Field(default_factory=NamedValueOptions)
    replay: Literal["recorded", "fast"] = Field(
        "recorded", description="Pace of a .tlog replay: as recorded, or as fast as possible"
    )
    request_streams: bool = Field(
        True,
        description="Ask the autopilot for the profile's rates (off if other software sets them)",
    )
    stream_timeout: float = Field(
        30.0, ge=0, le=3600,
        description="Request an accepted stream again after this many silent seconds (0: never)",
    )
    reconnect_min: float = Field(
        0.5, gt=0, le=60, description="First wait before reopening a failed link, in seconds"
    )
    reconnect_max: float = Field(
        10.0, gt=0, le=600,
        description="Longest wait between reopen attempts (doubling backoff); a serial device "
        "that reappears (an autopilot rebooting over USB) is reopened at once",
    )
    instances: dict[str, list[int] | list[str]] = Field(
        default_factory=dict,
        description=(
            "Instances to give columns from the start, per message with an instance field "
            "(e.g. {BATTERY_STATUS = [0, 1]}): each gets its group, BATTERY_STATUS[1]. "
            "Default: instance 0 of every such message whose instance field is a number"
        ),
    )
    discover_instances: bool = Field(
        True,
        description=(
            "An instance not listed (a second battery) gets its own columns when it first "
            "arrives: the current file ends and a new one continues it; false: only the listed "
            f"instances are logged. At most {MAX_INSTANCES} per message"
        ),
    )
    components: dict[str, list[int]] = Field(
        default_factory=dict,
        description=(
            "Components of the locked system to take a message from (e.g. {DISTANCE_SENSOR = "
            "[1, 194]}); default: the autopilot (component 1) only"
        ),
    )

    @field_validator("connection")
    @classmethod
    def _check_connection(cls, value: str) -> str:
        parse_connection(value)
        return value.strip()

    @field_validator("baud")
    @classmethod
    def _check_baud(cls, value: int) -> int:
        baud_constant(value)
        return value

    @model_validator(mode="after")
    def _check_consistency(self) -> MavlinkOptions:
        dialect = dialect_module(self.dialect, 2)
        if self.mavlink_version == 1:
            dialect_module(self.dialect, 1)
        for name, rate in self.messages.items():
            try:
                message_class(dialect, name)
            except ValueError as exc:  # name the setting: the message alone does not say where
                raise ValueError(f"messages[{name!r}]: {exc}") from None
            if not 0 <= rate <= MAX_RATE_HZ:
                raise ValueError(
                    f"messages[{name!r}]: rate {rate} Hz is outside 0..{MAX_RATE_HZ:g} "
                    "(0 = log without requesting a rate)"
                )
        plan = stream_plan(self.frame, self.messages)
        for setting, names in (("instances", self.instances), ("components", self.components)):
            for name in names:
                try:
                    message_class(dialect, name)
                except ValueError as exc:
                    raise ValueError(f"{setting}[{name!r}]: {exc}") from None
                if name not in plan:
                    raise ValueError(
                        f"{setting}[{name!r}]: {name} is not logged with frame {self.frame!r}; "
                        f"add it to mavlink.messages (e.g. {name} = 0)"
                    )
        for name, wanted in self.instances.items():
            cls = message_class(dialect, name)
            if instance_field(cls) is None:
                raise ValueError(
                    f"instances[{name!r}]: {name} has no instance field, so it has one group "
                    "only; remove it from mavlink.instances"
                )
            if len(wanted) > MAX_INSTANCES:
                raise ValueError(f"instances[{name!r}]: at most {MAX_INSTANCES} instances")
            field = instance_field(cls)
            numeric = field_type(cls, field) != "char"
            for item in wanted:
                if numeric and (isinstance(item, bool) or not isinstance(item, int)):
                    raise ValueError(
                        f"instances[{name!r}]: {item!r} is not a number; {name}.{field} is a "
                        "number (e.g. [0, 1])")
        for name, ids in self.components.items():
            if not ids or any(not 0 < c < 256 for c in ids):
                raise ValueError(
                    f"components[{name!r}]: give component ids in 1..255, e.g. [1, 194]")
        if self.reconnect_min > self.reconnect_max:
            raise ValueError(
                f"reconnect_min ({self.reconnect_min} s) must not exceed reconnect_max "
                f"({self.reconnect_max} s)"
            )
        return self
