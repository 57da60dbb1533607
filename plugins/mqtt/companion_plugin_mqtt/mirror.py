"""The ground side: rebuild every vehicle's logs from the broker, byte for byte.

    DIR/<vehicle>/00001_20261213-103005.csv     the rows, appended in order
    DIR/<vehicle>/00001_20261213-103005.json    the sidecar, as the vehicle last published it

Rows arrive at least once, each message naming its first row's index: a row the mirror already
has is dropped (counted as a duplicate), a message beyond a gap waits in memory until the gap
fills. When the sidecar says the log is finished with N rows and N rows are here, the file is
complete: cut to exactly N rows (a vehicle that lost power may have published rows its card
never kept), synced and made read-only, as the vehicle's own finished files are.

The session is persistent (MQTT 5, ``session_expiry``): while the mirror is stopped the broker
keeps the messages for it, and a restarted mirror continues where its files end.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import socket
import threading
import time
from pathlib import Path
from typing import Any

from paho.mqtt.enums import MQTTErrorCode
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from companion_core.sinks.files import FileOps, fsync_directory, write_all, write_atomic
from companion_plugin_mqtt.connection import authenticate, make_client, refusal_text
from companion_plugin_mqtt.options import BrokerOptions
from companion_plugin_mqtt.records import (
    complete_records,
    count_records,
    finished_rows,
    header_of,
)
from companion_plugin_mqtt.topics import parse

log = logging.getLogger("companion.mirror")

READ_ONLY = 0o444
SYNC_INTERVAL = 1.0
MAX_PENDING_BYTES = 256 << 20
"""Rows waiting behind a gap, at most (all logs together); beyond it they are dropped and the
gap is reported: the broker resends nothing it has delivered."""


@dataclasses.dataclass
class MirrorFile:
    csv: Path
    header: bytes | None = None
    rows: int = 0
    fd: int | None = None
    pending: dict[int, bytes] = dataclasses.field(default_factory=dict)
    finished_rows: int | None = None
    sidecar: bytes | None = None
    complete: bool = False
    unsynced: bool = False

    @property
    def sidecar_path(self) -> Path:
        return self.csv.with_suffix(".json")


@dataclasses.dataclass
class MirrorStats:
    messages: int = 0
    rows: int = 0
    duplicates: int = 0
    completed: int = 0
    conflicts: int = 0


class Mirror:
    """Subscribes to ``<prefix>/#`` and keeps ``directory`` identical to the vehicles' logs."""

    def __init__(self, directory: Path, options: BrokerOptions, *, prefix: str = "companion",
                 client_id: str | None = None, session_expiry: int = 30 * 86400) -> None:
        self.directory = directory
        self.options = options
        self.prefix = prefix
        self.client_id = (client_id or options.client_id
                          or f"companion-mirror-{socket.gethostname()}")
        self.session_expiry = session_expiry
        self.files: dict[tuple[str, str], MirrorFile] = {}
        self.stats = MirrorStats()
        self.online: dict[str, str] = {}
        self.connected = threading.Event()
        self._pending_bytes = 0
        self._synced_at = time.monotonic()
        self._last_error: str | None = None
        self._lock = threading.Lock()
        self.client = make_client(options, self.client_id, reconnect=True)
        self.client.reconnect_delay_set(max(1, int(options.reconnect_min)),
                                        max(1, int(options.reconnect_max)))
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = self._on_disconnect
        self.client.on_message = self._on_message
        self._running = False

    # --- running ----------------------------------------------------------------------------------

    def _connect_properties(self) -> Properties:
        properties = Properties(PacketTypes.CONNECT)
        properties.SessionExpiryInterval = self.session_expiry
        return properties

    def start(self) -> None:
        """Connect and run paho's network thread (returns at once)."""
        self.directory.mkdir(parents=True, exist_ok=True)
        authenticate(self.client, self.options)
        self.client.connect_async(self.options.host, self.options.effective_port,
                                  keepalive=self.options.keepalive, clean_start=False,
                                  properties=self._connect_properties())
        self.client.loop_start()
        self._running = True

    def stop(self) -> None:
        if self._running:
            with contextlib.suppress(Exception):
                self.client.disconnect()
            self.client.loop_stop()
            self._running = False
        with self._lock:
            for file in self.files.values():
                self._sync(file)
                if file.fd is not None:
                    os.close(file.fd)
                    file.fd = None

    def _on_connect(self, client: Any, userdata: Any, flags: Any, reason: Any,
                    properties: Any) -> None:
        if reason.is_failure:
            text = refusal_text(reason, self.options)
            if text != self._last_error:
                log.error("%s; retrying", text)
            self._last_error = text
            return
        self._last_error = None
        log.info("mirroring %s/# from %s into %s (session %s)", self.prefix, self.options.where,
                 self.directory, "resumed" if flags.session_present else "new")
        client.subscribe(f"{self.prefix}/#", qos=1)
        self.connected.set()

    def _on_disconnect(self, client: Any, userdata: Any, flags: Any, reason: Any,
                       properties: Any) -> None:
        self.connected.clear()
        if reason != MQTTErrorCode.MQTT_ERR_SUCCESS and str(reason) != "Normal disconnection":
            log.warning("disconnected from %s (%s); reconnecting", self.options.where, reason)

    # --- messages ---------------------------------------------------------------------------------

    def _on_message(self, client: Any, userdata: Any, message: Any) -> None:
        topic = parse(message.topic, self.prefix)
        if topic is None:
            return
        with self._lock:
            self.stats.messages += 1
            try:
                if topic.kind == "rows":
                    self._rows(self._file(topic.vehicle, topic.stem), topic.first,
                               bytes(message.payload))
                elif topic.kind == "meta":
                    self._meta(self._file(topic.vehicle, topic.stem), bytes(message.payload))
                else:
                    self._status(topic.vehicle, bytes(message.payload))
            except OSError as exc:
                log.error("cannot write the mirror of %s: %s", message.topic,
                          exc.strerror or exc)
            now = time.monotonic()
            if now - self._synced_at >= SYNC_INTERVAL:
                self._synced_at = now
                for file in self.files.values():
                    self._sync(file)

    def _status(self, vehicle: str, payload: bytes) -> None:
        try:
            state = str(json.loads(payload).get("state"))
        except (ValueError, AttributeError):
            return
        if self.online.get(vehicle) != state:
            log.info("vehicle %s is %s", vehicle, state)
        self.online[vehicle] = state

    def _file(self, vehicle: str, stem: str) -> MirrorFile:
        key = (vehicle, stem)
        file = self.files.get(key)
        if file is None:
            folder = self.directory / vehicle
            folder.mkdir(parents=True, exist_ok=True)
            file = self.files[key] = self._load(MirrorFile(folder / f"{stem}.csv"))
        return file

    def _load(self, file: MirrorFile) -> MirrorFile:
        """Continue a file this mirror wrote before it was stopped (or killed)."""
        if file.sidecar_path.exists():
            file.sidecar = file.sidecar_path.read_bytes()
            file.finished_rows = _finished_rows(file.sidecar)
        if not file.csv.exists():
            return file
        fd = os.open(file.csv, os.O_RDONLY | os.O_CLOEXEC)
        try:
            file.header = header_of(fd)
            size = os.fstat(fd).st_size
            if file.header is not None:
                file.rows, end = count_records(fd, len(file.header), size)
            else:
                end = 0
        finally:
            os.close(fd)
        if end < size:  # a torn last row of a killed mirror: it comes again
            os.chmod(file.csv, 0o644)
            os.truncate(file.csv, end)
        file.complete = (file.finished_rows is not None and file.rows == file.finished_rows
                         and not os.access(file.csv, os.W_OK))
        return file

    def _rows(self, file: MirrorFile, first: int, payload: bytes) -> None:
        count, header_end = complete_records(payload, 1)
        if not count:
            return
        header, body = payload[:header_end], payload[header_end:]
        rows, body_end = complete_records(body, 1 << 62)
        body = body[:body_end]
        if file.complete or first + rows <= file.rows:
            self.stats.duplicates += rows
            return
        if file.header is None:
            file.header = header
        elif header != file.header:
            self.stats.conflicts += 1
            log.error("%s: a message's header differs from the file's; dropped", file.csv.name)
            return
        if first > file.rows:
            if first not in file.pending:
                if self._pending_bytes + len(body) > MAX_PENDING_BYTES:
                    log.error("%s: rows %d.. wait behind a gap at row %d and the memory for "
                              "waiting rows is full: dropped", file.csv.name, first, file.rows)
                    return
                file.pending[first] = body
                self._pending_bytes += len(body)
            return
        self._append(file, first, rows, body)
        while file.pending:
            start = min(file.pending)
            if start > file.rows:
                break
            waiting = file.pending.pop(start)
            self._pending_bytes -= len(waiting)
            count, _ = complete_records(waiting, 1 << 62)
            if start + count > file.rows:
                self._append(file, start, count, waiting)
        self._finish_if_complete(file)

    def _append(self, file: MirrorFile, first: int, rows: int, body: bytes) -> None:
        skip = file.rows - first
        if skip:
            self.stats.duplicates += skip
            _, offset = complete_records(body, skip)
            body = body[offset:]
        if file.fd is None:
            new = not file.csv.exists()
            file.fd = os.open(file.csv, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC,
                              0o644)
            if new:
                assert file.header is not None
                write_all(FileOps(), file.fd, file.header)
                fsync_directory(file.csv.parent)
        write_all(FileOps(), file.fd, body)
        file.rows += rows - skip
        self.stats.rows += rows - skip
        file.unsynced = True

    def _meta(self, file: MirrorFile, payload: bytes) -> None:
        if file.complete or payload == file.sidecar:
            return
        file.sidecar = payload
        file.finished_rows = _finished_rows(payload)
        _replace(file.sidecar_path, payload)
        self._finish_if_complete(file)

    def _finish_if_complete(self, file: MirrorFile) -> None:
        total = file.finished_rows
        if file.complete or total is None or file.rows < total or file.header is None:
            return
        if file.rows > total:  # the vehicle's card kept fewer rows than it had published
            self._sync(file)
            fd = os.open(file.csv, os.O_RDONLY | os.O_CLOEXEC)
            try:
                _, end = _nth_record_end(fd, len(file.header), total)
            finally:
                os.close(fd)
            os.truncate(file.csv, end)
            log.warning("%s: cut to the %d rows the vehicle kept (it had published %d)",
                        file.csv.name, total, file.rows)
            file.rows = total
        self._sync(file)
        if file.fd is not None:
            os.close(file.fd)
            file.fd = None
        os.chmod(file.csv, READ_ONLY)
        os.chmod(file.sidecar_path, READ_ONLY)
        fsync_directory(file.csv.parent)
        file.complete = True
        self.stats.completed += 1
        self._pending_bytes -= sum(len(waiting) for waiting in file.pending.values())
        file.pending.clear()
        log.info("%s/%s complete: %d rows", file.csv.parent.name, file.csv.name, total)

    def _sync(self, file: MirrorFile) -> None:
        if file.unsynced and file.fd is not None:
            os.fdatasync(file.fd)
            file.unsynced = False


def _nth_record_end(fd: int, start: int, rows: int) -> tuple[int, int]:
    """Where the ``rows``-th record after ``start`` ends."""
    offset, counted = start, 0
    while counted < rows:
        data = os.pread(fd, 1 << 20, offset)
        count, end = complete_records(data, rows - counted)
        if not count:
            break
        counted += count
        offset += end
    return counted, offset


def _finished_rows(sidecar: bytes) -> int | None:
    try:
        return finished_rows(json.loads(sidecar))
    except ValueError:
        return None


def _replace(path: Path, payload: bytes) -> None:
    """Replace ``path`` with exactly ``payload``, atomically (a crash leaves one version)."""
    write_atomic(path, payload, FileOps(), 0o644, path.with_name(f".{path.name}.tmp"))
