"""The MQTT sink: a secondary sink that publishes the primary's CSV logs.

It keeps no copy of any row: the runner hands it each row only after the CSV sink wrote it, and
the sink only takes that as a sign that the log grew; the :class:`Publisher` thread reads the
rows from the file. So a broker that is slow, unreachable or refusing never delays the row
loop or the CSV writer, and a row the sink's own queue dropped is still sent from the file.
"""

from __future__ import annotations

import importlib.metadata
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from companion_core.sinks.base import Row, Session, Sink, SinkError, SinkFile, StatusNotifier
from companion_core.sinks.files import list_logs
from companion_plugin_mqtt.options import MqttOptions
from companion_plugin_mqtt.topics import default_vehicle_id

if TYPE_CHECKING:
    from companion_plugin_mqtt.delivery import Publisher

log = logging.getLogger("companion.mqtt")


def _version(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


class MqttSink(Sink):
    """``log.sinks = ["csv", "mqtt"]`` with ``[sinks.mqtt] host = ...``; see docs/mqtt.md."""

    name: ClassVar[str] = "mqtt"
    Options: ClassVar[type[MqttOptions]] = MqttOptions

    def __init__(self, settings: Any, *, notify: StatusNotifier | None = None,
                 options: MqttOptions | None = None) -> None:
        super().__init__(settings, notify=notify, options=options)
        if options is None:
            raise SinkError("the mqtt sink needs its options: [sinks.mqtt] with at least host")
        self.directory = Path(settings.directory)
        self.vehicle = options.vehicle or default_vehicle_id(self.directory)
        self.publisher: Publisher | None = None
        self._file: SinkFile | None = None

    def start(self) -> None:
        # paho and the delivery thread only for a run that publishes (not every `companion log`)
        from companion_plugin_mqtt.delivery import Publisher

        self.directory.mkdir(parents=True, exist_ok=True)
        self.publisher = Publisher(
            self.directory, self.options, vehicle=self.vehicle, rate=self.settings.rate,
            sync_interval=self.settings.fsync_interval,
            software={"companion_core": _version("companion-core"),
                      "companion_plugin_mqtt": _version("companion-plugin-mqtt")},
        )
        log.info("publishing the logs to %s as vehicle %s", self.options.where, self.vehicle)
        self.publisher.start()

    def stop(self, timeout: float = 1.0) -> None:
        if self.publisher is not None:
            self.publisher.stop(timeout)

    def pinned(self) -> frozenset[str]:
        return self.publisher.pinned() if self.publisher is not None else frozenset()

    # --- the writer's calls: each one only says the log changed --------------------------------

    @property
    def current(self) -> SinkFile | None:
        return self._file

    def open(self, session: Session, first: Row) -> SinkFile:
        logs = list_logs(self.directory)
        self._file = SinkFile(logs[-1].path if logs else self.directory, 1)
        if self.publisher is not None:
            self.publisher.nudge(rescan=True)
        return self._file

    def write(self, row: Row) -> None:
        if self._file is not None:
            self._file = SinkFile(self._file.path, self._file.rows + 1)
        if self.publisher is not None and self.options.batch_interval == 0:
            self.publisher.nudge()

    def close(self, reason: str, metadata: dict[str, Any] | None = None) -> None:
        self._file = None
        if self.publisher is not None:
            self.publisher.nudge()
