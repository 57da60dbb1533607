"""The publisher: the logs on disk are the queue, the broker's PUBACKs move the cursor.

One thread does everything (connects, runs paho's network loop, reads the files, publishes,
takes the acknowledgements, syncs the state), so nothing here is shared with the row loop or
the CSV writer but the files themselves and :meth:`Publisher.pinned`.

For each log not yet delivered there is a :class:`Track`: rows ``0..acked`` are acknowledged,
``acked..sent`` are in flight, the rest are only in the file. Messages go out in file order;
the cursor moves over a message only when it and every message before it in that file were
acknowledged. The memory used is the in-flight window (``max_inflight`` messages of at most
``batch_bytes``), however long the backlog on disk is.

Which rows go first: the live log (the newest unfinished one), then the older logs, oldest
first. All rows share a budget of ``log.rate + catchup_rate`` rows per second: the live log
may borrow up to a second of it ahead, the others only spend what is there, so a catch-up
never holds live rows back and never floods the link.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import errno
import json
import logging
import os
import random
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt
from paho.mqtt.enums import MQTTErrorCode

from companion_core.sinks.files import LogFile, list_logs
from companion_plugin_mqtt.connection import authenticate, make_client, refusal_text
from companion_plugin_mqtt.options import MqttOptions
from companion_plugin_mqtt.records import count_records, finished_rows, header_of, read_records
from companion_plugin_mqtt.state import DeliveryState, Progress
from companion_plugin_mqtt.topics import Topics

log = logging.getLogger("companion.mqtt")

RESCAN_INTERVAL = 10.0
"""Seconds between listings of the log directory when nothing announced a new file."""
PUBLISH_RETRY = 30.0
"""Seconds before rows the broker refused (a PUBACK with an error) are sent again."""


@dataclasses.dataclass
class Batch:
    first: int
    rows: int
    end: int  # file offset after the batch
    acked: bool = False


@dataclasses.dataclass
class Track:
    """One log on its way to the broker."""

    logfile: LogFile
    progress: Progress
    fd: int | None = None
    header: bytes | None = None
    sent_rows: int = 0
    sent_offset: int = 0
    batches: collections.deque[Batch] = dataclasses.field(default_factory=collections.deque)
    finished_rows: int | None = None  # from a finished sidecar
    meta_sig: tuple[int, int] | None = None  # the sidecar version seen last
    meta_payload: bytes | None = None  # its bytes, until the broker acknowledged them
    meta_inflight: tuple[int, int] | None = None
    next_try: float = 0.0  # nothing to send before this (new rows are looked for then)
    retry_at: float = 0.0
    checked: bool = False  # the stored cursor was checked against the file

    @property
    def name(self) -> str:
        return self.logfile.path.name

    @property
    def stem(self) -> str:
        return self.logfile.path.stem

    def close(self) -> None:
        if self.fd is not None:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = None


class Publisher:
    """Publishes every log in ``directory`` to the broker of ``options``; see the module."""

    def __init__(
        self,
        directory: Path,
        options: MqttOptions,
        *,
        vehicle: str,
        rate: float,
        sync_interval: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        software: dict[str, Any] | None = None,
    ) -> None:
        self.directory = directory
        self.options = options
        self.topics = Topics(options.prefix, vehicle)
        self.vehicle = vehicle
        self.clock = clock
        self.sync_interval = max(0.2, sync_interval)
        self.budget = rate + options.catchup_rate if options.catchup_rate > 0 else 0.0
        self.software = software or {}
        self.client_id = options.client_id or f"companion-{vehicle}"
        self.client = make_client(options, self.client_id)
        self.client.max_inflight_messages_set(options.max_inflight + 4)  # + meta and status
        self.client.will_set(self.topics.status, self._status("offline"), qos=1, retain=True)
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = self._on_disconnect
        self.client.on_publish = self._on_publish
        self.state = DeliveryState.load(directory, f"{options.where} {options.prefix}/{vehicle}")
        self.tracks: dict[str, Track] = {}
        self.inflight: dict[int, tuple[Track | None, Batch | tuple[int, int] | None]] = {}
        self.connected = False
        self.socket_open = False
        self.last_error: str | None = None
        self.refusals = 0
        self.attempts = 0
        # counters for tests, benchmarks and the status topic
        self.rows_sent = 0
        self.rows_acked = 0
        self.messages_sent = 0
        self._acks: list[tuple[int, bool, str]] = []
        self._tokens = self.budget
        self._tokens_at = clock()
        self._delay = options.reconnect_min
        self._next_attempt = 0.0
        self._rescan_at = 0.0
        self._dirty = False
        self._saved_at = clock()
        self._pinned: frozenset[str] = frozenset()
        self._lost_reported: set[str] = set()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._backfill_checked = False
        self._nudged = False
        self._refused_now = False
        self._backlog = False  # rows left to send when the last round stopped
        self._drain_for = 0.0
        self._up = False  # a CONNACK accepted this connection

    # --- the outside ------------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="companion-mqtt", daemon=True)
        self._thread.start()

    def nudge(self, rescan: bool = False) -> None:
        """Something changed in the directory (a file started or finished)."""
        if rescan:
            self._rescan_at = 0.0
        self._nudged = True
        self._wake.set()

    def pinned(self) -> frozenset[str]:
        """The logs not yet delivered completely (any thread)."""
        return self._pinned

    def stop(self, timeout: float = 1.0) -> None:
        """Send what the last moments wrote (the finished sidecar), say offline, sync the
        state, disconnect; within about ``timeout`` seconds."""
        self._drain_for = max(0.0, timeout - 0.3)
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout + 0.5)

    # --- the thread -------------------------------------------------------------------------------

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._step()
        except Exception:
            log.exception("the MQTT publisher failed; the logs are not affected")
        finally:
            self._shutdown()

    def _step(self) -> None:
        now = self.clock()
        if not self.socket_open:
            if now >= self._next_attempt:
                self._connect()
            if not self.socket_open:
                self._refresh(self.clock())
                self._save_if_due(self.clock())
                wait = max(0.0, min(self._next_attempt - self.clock(), 1.0))
                self._wake.wait(wait)
                self._wake.clear()
                return
        try:
            rc = self.client.loop(timeout=self._idle_time(now))
        except Exception as exc:  # a TLS error mid-stream, a socket torn down
            rc, why = MQTTErrorCode.MQTT_ERR_CONN_LOST, _exc_text(exc)
        else:
            why = mqtt.error_string(rc)
        self._take_acks()
        if rc != MQTTErrorCode.MQTT_ERR_SUCCESS:
            self._lost(f"connection lost ({why})")
            return
        if self.connected:
            self._refresh(self.clock())
            self._publish(self.clock())
        self._save_if_due(self.clock())
        if self._wake.is_set():
            self._wake.clear()

    def _idle_time(self, now: float) -> float:
        """How long paho may wait for the socket before there is something to do."""
        if not self.connected:
            return 0.2
        if self._wake.is_set():
            return 0.0
        if self._backlog and self._has_room():
            if not self.budget or self._tokens > 0:
                return 0.0
            return min(1.0, -self._tokens / self.budget + 0.001)
        due = now + 1.0
        for track in self.tracks.values():
            due = min(due, max(track.next_try, track.retry_at))
        return max(0.0, min(due - now, 1.0))

    # --- connecting -------------------------------------------------------------------------------

    def _connect(self) -> None:
        self.attempts += 1
        try:
            authenticate(self.client, self.options)
            self.client.connect(self.options.host, self.options.effective_port,
                                keepalive=self.options.keepalive, clean_start=True)
        except Exception as exc:  # DNS, refused, TLS verification, unreadable secret
            self._lost(f"cannot connect to the MQTT broker {self.options.where}: "
                       f"{_exc_text(exc)}")
            return
        self.socket_open = True

    def _on_connect(self, client: Any, userdata: Any, flags: Any, reason: Any,
                    properties: Any) -> None:
        if reason.is_failure:
            self.refusals += 1
            self._refused_now = True
            self._report(refusal_text(reason, self.options))
            return
        self.connected = self._up = True
        self._delay = self.options.reconnect_min
        if self.last_error is not None:
            log.info("connected to the MQTT broker %s again", self.options.where)
        else:
            log.info("connected to the MQTT broker %s as %s", self.options.where, self.client_id)
        self.last_error = None
        self.client.publish(self.topics.status, self._status("online"), qos=1, retain=True)
        self._rescan_at = 0.0

    def _on_disconnect(self, client: Any, userdata: Any, flags: Any, reason: Any,
                       properties: Any) -> None:
        self.connected = False

    def _lost(self, why: str) -> None:
        """The connection failed or dropped: report once, retry with a growing wait."""
        was_connected, self._up = self._up, False
        self.connected = False
        if self.socket_open:
            with contextlib.suppress(Exception):
                self.client.disconnect()
            self.socket_open = False
        if was_connected:
            why = f"lost the MQTT broker {self.options.where} ({why}); the rows wait in the logs"
        if not self._refused_now:  # a refusal was reported as such
            self._report(why)
        self._refused_now = False
        jitter = random.uniform(0.8, 1.2)
        self._next_attempt = self.clock() + self._delay * jitter
        self._delay = min(self._delay * 2, self.options.reconnect_max)

    def _report(self, text: str) -> None:
        if text != self.last_error:
            log.error("%s; retrying with backoff up to %g s, logging goes on", text,
                      self.options.reconnect_max)
        else:
            log.debug("%s", text)
        self.last_error = text

    def _status(self, state: str) -> bytes:
        body = {"state": state, "vehicle": self.vehicle, "client_id": self.client_id,
                **({"software": self.software} if state == "online" else {})}
        return json.dumps(body, separators=(",", ":")).encode()

    # --- acknowledgements -------------------------------------------------------------------------

    def _on_publish(self, client: Any, userdata: Any, mid: int, reason: Any,
                    properties: Any) -> None:
        failed = bool(getattr(reason, "is_failure", False))
        self._acks.append((mid, failed, str(reason)))

    def _take_acks(self) -> None:
        acks, self._acks = self._acks, []
        for mid, failed, reason in acks:
            track, item = self.inflight.pop(mid, (None, None))
            if track is None:
                continue
            if failed:
                self._refused(track, reason)
            elif isinstance(item, Batch):
                item.acked = True
                self.rows_acked += item.rows
            else:
                if track.meta_inflight == item:
                    track.progress.meta = item
                    track.meta_inflight = None
                    self._dirty = True
                    if item == track.meta_sig:
                        track.meta_payload = None
            while track.batches and track.batches[0].acked:
                batch = track.batches.popleft()
                track.progress.rows = batch.first + batch.rows
                track.progress.offset = batch.end
                self._dirty = True

    def _refused(self, track: Track, reason: str) -> None:
        """The broker said no to a message (MQTT 5: not authorized, too large...)."""
        log.error("the MQTT broker refused a message for %s: %s (check its ACL for %s); sent "
                  "again in %.0f s", track.name, reason, self.topics.meta(track.stem),
                  PUBLISH_RETRY)
        track.retry_at = self.clock() + PUBLISH_RETRY
        # forget what is in flight for this log: it is sent again from the cursor
        for mid in [m for m, (t, _) in self.inflight.items() if t is track]:
            del self.inflight[mid]
        track.batches.clear()
        track.meta_inflight = None
        self._rewind(track)

    def _rewind(self, track: Track) -> None:
        track.sent_rows = track.progress.rows
        track.sent_offset = max(track.progress.offset, len(track.header or b""))

    # --- the logs ---------------------------------------------------------------------------------

    def _refresh(self, now: float) -> None:
        """Find new logs, notice deleted ones, read finished sidecars."""
        if now >= self._rescan_at:
            self._rescan_at = now + RESCAN_INTERVAL
            self._scan()
        for track in list(self.tracks.values()):
            if track.finished_rows is None:  # a finished sidecar is never written again
                self._read_sidecar(track)

    def _scan(self) -> None:
        logs = list_logs(self.directory)
        present = {f.path.name for f in logs}
        if not self._backfill_checked:
            self._backfill_checked = True
            if not self.state.existed and not self.options.backfill:
                finished = [f.index for f in logs if f.finished]
                self.state.done_through = max(finished, default=0)
                self._dirty = True
        for name in [n for n in self.tracks if n not in present]:
            self._vanished(self.tracks.pop(name))
        for logfile in logs:
            name = logfile.path.name
            if name in self.tracks or logfile.index <= self.state.done_through:
                continue
            progress = self.state.files.get(name)
            if progress is not None and progress.done:
                continue
            if progress is None:
                progress = self.state.files[name] = Progress()
            self.tracks[name] = Track(logfile, progress)
        for name in [n for n in self.state.files if n not in present]:
            del self.state.files[name]
            self._dirty = True
        self._update_pinned()

    def _update_pinned(self) -> None:
        self._pinned = frozenset(self.tracks)

    def _vanished(self, track: Track) -> None:
        track.close()
        for mid in [m for m, (t, _) in self.inflight.items() if t is track]:
            del self.inflight[mid]
        if track.name not in self._lost_reported:
            self._lost_reported.add(track.name)
            total = track.finished_rows
            of = f" of {total}" if total is not None else ""
            log.warning("%s was deleted (disk budget?) before all its rows reached the MQTT "
                        "broker: %d%s rows were delivered; the rest is skipped", track.name,
                        track.progress.rows, of)
        self.state.files.pop(track.name, None)
        self._dirty = True

    def _read_sidecar(self, track: Track) -> None:
        try:
            st = os.stat(track.logfile.sidecar)
        except FileNotFoundError:
            return
        sig = (st.st_mtime_ns, st.st_size)
        if sig == track.meta_sig:
            return
        try:
            payload = track.logfile.sidecar.read_bytes()
            data = json.loads(payload)
        except (OSError, ValueError):
            return  # being replaced: read again next time
        if not isinstance(data, dict):
            return
        track.meta_sig = sig
        track.meta_payload = None if sig == track.progress.meta else payload
        track.finished_rows = finished_rows(data)

    def _open(self, track: Track) -> bool:
        """Open the log and check the stored cursor against it; False when it is gone."""
        if track.fd is None:
            try:
                track.fd = os.open(track.logfile.path, os.O_RDONLY | os.O_CLOEXEC)
            except FileNotFoundError:
                self.tracks.pop(track.name, None)
                self._vanished(track)
                self._update_pinned()
                return False
        if track.header is None:
            track.header = header_of(track.fd)
            if track.header is None:
                return False
        if not track.checked:
            track.checked = True
            self._check_cursor(track)
            self._rewind(track)
        return True

    def _check_cursor(self, track: Track) -> None:
        """A cursor beyond the file's end, or not at a row's end, was stored before a power
        cut cut the file shorter (or the file was replaced): count the rows again."""
        assert track.fd is not None and track.header is not None
        progress = track.progress
        size = os.fstat(track.fd).st_size
        offset = progress.offset
        fine = progress.rows == 0 and offset in (0, len(track.header))
        if not fine and len(track.header) <= offset <= size:
            fine = os.pread(track.fd, 1, offset - 1) == b"\n"
        if not fine:
            rows, end = count_records(track.fd, len(track.header), min(max(offset, 0), size))
            log.warning("%s: the MQTT cursor (%d rows) did not match the file; %d rows counted "
                        "again", track.name, progress.rows, rows)
            progress.rows, progress.offset = rows, end
            self._dirty = True
        if progress.offset < len(track.header):
            progress.offset = len(track.header)

    # --- publishing -------------------------------------------------------------------------------

    def _has_room(self) -> bool:
        return len(self.inflight) < self.options.max_inflight

    def _live(self) -> Track | None:
        unfinished = [t for t in self.tracks.values() if t.finished_rows is None]
        return max(unfinished, key=lambda t: t.logfile.index, default=None)

    def _refill(self, now: float) -> None:
        if self.budget:
            self._tokens = min(self.budget, self._tokens + (now - self._tokens_at) * self.budget)
        self._tokens_at = now

    def _publish(self, now: float) -> None:
        self._refill(now)
        if self._nudged:
            self._nudged = False
            for track in self.tracks.values():
                track.next_try = 0.0
        live = self._live()
        order = sorted(self.tracks.values(), key=lambda t: (t is not live, t.logfile.index))
        self._backlog = False
        for track in order:
            if track is not live and not (self._has_room() and self._may_spend(False)):
                # the older logs wait their turn unopened: a backfill of a thousand logs must
                # not hold a thousand descriptors (or queue a thousand sidecars) at once
                self._backlog = True
                break
            if track.retry_at > now or not self._open(track):
                continue
            self._publish_meta(track)
            if now < track.next_try:
                continue
            while True:
                if not self._has_room() or not self._may_spend(track is live):
                    self._backlog = True
                    break
                if not self._publish_rows(track, now, live):
                    break
            self._finish_if_done(track)
        self._update_pinned()

    def _may_spend(self, live: bool) -> bool:
        return not self.budget or self._tokens > (-self.budget if live else 0.0)

    def _publish_meta(self, track: Track) -> None:
        sig = track.meta_sig
        payload = track.meta_payload
        if payload is None or sig is None or sig in (track.progress.meta, track.meta_inflight):
            return
        info = self.client.publish(self.topics.meta(track.stem), payload, qos=1, retain=True)
        self.inflight[info.mid] = (track, sig)
        track.meta_inflight = sig
        self.messages_sent += 1

    def _publish_rows(self, track: Track, now: float, live: Track | None) -> bool:
        assert track.fd is not None and track.header is not None
        try:
            data, rows = read_records(track.fd, track.sent_offset, self.options.batch_rows,
                                      int(self.options.batch_bytes))
        except OSError as exc:
            if exc.errno != errno.EINTR:
                log.warning("cannot read %s: %s", track.name, exc.strerror or exc)
            return False
        interval = self.options.batch_interval if track is live else 0.0
        if not rows:
            # nothing new: look again after a batch interval (live) or when nudged
            track.next_try = now + (max(interval, 0.2) if track is live else 1.0)
            return False
        first = track.sent_rows
        info = self.client.publish(self.topics.rows(track.stem, first), track.header + data,
                                   qos=1)
        batch = Batch(first, rows, track.sent_offset + len(data))
        self.inflight[info.mid] = (track, batch)
        track.batches.append(batch)
        track.sent_rows += rows
        track.sent_offset = batch.end
        # a full batch is a backlog being caught up: no waiting for the next interval then
        full = rows >= self.options.batch_rows or len(data) >= int(self.options.batch_bytes) // 2
        if interval and not full:
            track.next_try = now + interval
        self.rows_sent += rows
        self.messages_sent += 1
        if self.budget:
            self._tokens -= rows
        return full or not interval

    def _finish_if_done(self, track: Track) -> None:
        total = track.finished_rows
        if total is None or track.batches or track.meta_inflight is not None:
            return
        if track.progress.meta != track.meta_sig or track.progress.rows < total:
            return
        # everything up to the end of the file too (a repaired file may hold fewer rows than
        # were once acknowledged: the sidecar's count is what the file has)
        track.progress.done = True
        track.close()
        del self.tracks[track.name]
        self._dirty = True
        self._compact()
        log.debug("%s delivered: %d rows", track.name, track.progress.rows)

    def _compact(self) -> None:
        """Raise done_through over the delivered logs at the bottom; forget their entries."""
        waiting = [t.logfile.index for t in self.tracks.values()]
        floor = min(waiting, default=None)
        done = [n for n, p in self.state.files.items() if p.done]
        for name in done:
            index = int(name.split("_", 1)[0])
            if floor is None or index < floor:
                self.state.done_through = max(self.state.done_through, index)
                del self.state.files[name]

    # --- the state file ---------------------------------------------------------------------------

    def _save_if_due(self, now: float, force: bool = False) -> None:
        if not self._dirty or (not force and now - self._saved_at < self.sync_interval):
            return
        try:
            self.state.save()
        except OSError as exc:
            log.warning("cannot save the MQTT delivery state: %s", exc.strerror or exc)
            return
        self._dirty = False
        self._saved_at = now

    def _drain(self) -> None:
        """A last round: what is new in the files, then the acknowledgements, for a while."""
        deadline = self.clock() + self._drain_for
        self._rescan_at = 0.0
        self._nudged = True
        while self.connected and self.clock() < deadline:
            self._refresh(self.clock())
            self._publish(self.clock())
            if not self.inflight and not self._backlog:
                return
            try:
                rc = self.client.loop(timeout=0.05)
            except Exception:
                return
            self._take_acks()
            if rc != MQTTErrorCode.MQTT_ERR_SUCCESS:
                return

    def _shutdown(self) -> None:
        with contextlib.suppress(Exception):
            self._drain()
        if self.connected:
            with contextlib.suppress(Exception):
                info = self.client.publish(self.topics.status, self._status("offline"), qos=1,
                                           retain=True)
                deadline = self.clock() + 0.5
                while not info.is_published() and self.clock() < deadline:
                    self.client.loop(timeout=0.05)
                self._take_acks()
        if self.socket_open:
            with contextlib.suppress(Exception):
                self.client.disconnect()
        self.connected = self.socket_open = False
        self._save_if_due(self.clock(), force=True)
        for track in self.tracks.values():
            track.close()


def _exc_text(exc: BaseException) -> str:
    return str(exc) or type(exc).__name__
