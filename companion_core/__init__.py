"""Companion: a companion computer for MAVLink vehicles, logging I2C sensors and telemetry.

The public names a plugin or another project needs are importable from here. They are imported
when first used (``from companion_core import Reading`` imports the reading model, pydantic with
it), so a command that needs none of them, ``companion --help``, does not pay for them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from companion_core.clock import SYSTEM_CLOCK, Clock, SimClock
    from companion_core.errors import (
        BusError,
        BusIOError,
        BusUnavailableError,
        ChipFaultError,
        CompanionError,
        CRCError,
        IdentityError,
        NackError,
        PluginError,
        SensorError,
        SensorTimeoutError,
        StateLostError,
    )
    from companion_core.hookspecs import PLUGIN_API_VERSION, hookimpl
    from companion_core.readings import Column, Reading, columns_of, quantity
    from companion_core.sensor import DeviceInfo, Precheck, Sensor, SensorOptions, instance_group

_WHERE = {
    "companion_core.clock": ("SYSTEM_CLOCK", "Clock", "SimClock"),
    "companion_core.errors": (
        "BusError", "BusIOError", "BusUnavailableError", "ChipFaultError", "CompanionError",
        "CRCError", "IdentityError", "NackError", "PluginError", "SensorError",
        "SensorTimeoutError", "StateLostError"),
    "companion_core.hookspecs": ("PLUGIN_API_VERSION", "hookimpl"),
    "companion_core.readings": ("Column", "Reading", "columns_of", "quantity"),
    "companion_core.sensor": ("DeviceInfo", "Precheck", "Sensor", "SensorOptions",
                              "instance_group"),
}
_MODULE_OF = {name: module for module, names in _WHERE.items() for name in names}


def __getattr__(name: str) -> Any:
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version

        try:
            value = version("companion-core")
        except PackageNotFoundError:  # running from a source tree that is not installed
            value = "0.0.0"
    elif name in _MODULE_OF:
        value = getattr(importlib.import_module(_MODULE_OF[name]), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value

__all__ = [
    "PLUGIN_API_VERSION",
    "SYSTEM_CLOCK",
    "BusError",
    "BusIOError",
    "BusUnavailableError",
    "CRCError",
    "ChipFaultError",
    "Clock",
    "Column",
    "CompanionError",
    "DeviceInfo",
    "IdentityError",
    "NackError",
    "PluginError",
    "Precheck",
    "Reading",
    "Sensor",
    "SensorError",
    "SensorOptions",
    "SensorTimeoutError",
    "SimClock",
    "StateLostError",
    "__version__",
    "columns_of",
    "hookimpl",
    "instance_group",
    "quantity",
]
