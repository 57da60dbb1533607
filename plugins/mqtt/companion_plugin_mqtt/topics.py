"""The topic tree and the vehicle id.

    <prefix>/<vehicle>/status                  retained: online, or the last will "offline"
    <prefix>/<vehicle>/<log>/meta              retained: the log's sidecar, byte for byte
    <prefix>/<vehicle>/<log>/rows/<first>      the header line, then rows first, first+1, ...

``<log>`` is the CSV file's name without ``.csv`` (``00001_20261213-103005``); ``<first>`` is
the 0-based index of the message's first row in that file, so (vehicle, log, row index) names
every row exactly and a subscriber drops duplicates by it (delivery is at least once).
"""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import re
import secrets
from pathlib import Path

from companion_core.sinks.files import FileOps, fsync_directory, write_atomic
from companion_plugin_mqtt.options import TOPIC_WORD

MACHINE_ID_FILES = (Path("/etc/machine-id"), Path("/var/lib/dbus/machine-id"))
APP_KEY = b"companion-plugin-mqtt vehicle id"
"""systemd asks that the machine id itself never leaves the machine: what is published is an
HMAC of it under this application key (as ``sd_id128_get_machine_app_specific`` does)."""
GENERATED_ID_FILE = ".vehicle-id"
LOG_STEM = re.compile(r"^\d{5,}_\d{8}-\d{6}$")


@dataclasses.dataclass(frozen=True)
class Topics:
    prefix: str
    vehicle: str

    @property
    def status(self) -> str:
        return f"{self.prefix}/{self.vehicle}/status"

    def meta(self, stem: str) -> str:
        return f"{self.prefix}/{self.vehicle}/{stem}/meta"

    def rows(self, stem: str, first: int) -> str:
        return f"{self.prefix}/{self.vehicle}/{stem}/rows/{first}"


@dataclasses.dataclass(frozen=True)
class Parsed:
    """A topic of the tree taken apart: ``kind`` is status, meta or rows."""

    vehicle: str
    kind: str
    stem: str = ""
    first: int = 0


def parse(topic: str, prefix: str) -> Parsed | None:
    """The parts of one of our topics, or None for anything else (never trusted blindly: the
    names become file names on the ground)."""
    if not topic.startswith(prefix + "/"):
        return None
    parts = topic[len(prefix) + 1:].split("/")
    if not TOPIC_WORD.fullmatch(parts[0]) or parts[0] in (".", ".."):
        return None
    if len(parts) == 2 and parts[1] == "status":
        return Parsed(parts[0], "status")
    if len(parts) >= 3 and LOG_STEM.fullmatch(parts[1]):
        if len(parts) == 3 and parts[2] == "meta":
            return Parsed(parts[0], "meta", parts[1])
        if len(parts) == 4 and parts[2] == "rows" and parts[3].isdigit():
            return Parsed(parts[0], "rows", parts[1], int(parts[3]))
    return None


def default_vehicle_id(directory: Path) -> str:
    """A stable id for this computer: ``cm-`` and 12 hex digits of an HMAC of its machine id.

    Stable across reboots, host name changes and reinstalls of Companion; two Pis cloned from
    one SD card image share a machine id only if the image was made wrongly (systemd makes a new
    one on first boot when /etc/machine-id is empty). Without a machine id, a random id is made
    once and kept in the log directory.
    """
    for path in MACHINE_ID_FILES:
        try:
            machine = path.read_text(encoding="ascii").strip()
        except (OSError, UnicodeDecodeError):
            continue
        if re.fullmatch(r"[0-9a-f]{32}", machine):
            digest = hmac.new(APP_KEY, machine.encode(), hashlib.sha256).hexdigest()
            return f"cm-{digest[:12]}"
    kept = directory / GENERATED_ID_FILE
    try:
        text = kept.read_text(encoding="ascii").strip()
        if re.fullmatch(r"cm-[0-9a-f]{12}", text):
            return text
    except (OSError, UnicodeDecodeError):
        pass
    made = f"cm-{secrets.token_hex(6)}"
    directory.mkdir(parents=True, exist_ok=True)
    # atomic and synced: a power cut right after the first start must not leave an empty file
    # (the vehicle would come back under another id)
    write_atomic(kept, f"{made}\n".encode(), FileOps(), 0o644, directory / f"{kept.name}.tmp")
    fsync_directory(directory)
    return made
