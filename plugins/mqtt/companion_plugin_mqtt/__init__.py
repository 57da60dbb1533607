"""Companion's MQTT sink: every row of every log to an MQTT broker, and the ground mirror.

The CSV files are the queue: the sink publishes each log's rows from the file itself, remembers
per file how far the broker has acknowledged them (QoS 1), and after an outage, a restart or a
crash resumes from there. ``companion fleet mirror`` rebuilds the files on the ground.
See docs/mqtt.md.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from companion_plugin_mqtt.options import MqttOptions
    from companion_plugin_mqtt.sink import MqttSink

__all__ = ["MqttOptions", "MqttSink"]
_MODULES = {"MqttOptions": "companion_plugin_mqtt.options",
            "MqttSink": "companion_plugin_mqtt.sink"}


def __getattr__(name: str) -> Any:
    # imported when used: `companion fleet --help` and `companion log` need neither
    if name not in _MODULES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_MODULES[name]), name)
