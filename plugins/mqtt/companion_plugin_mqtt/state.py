"""How far the broker has acknowledged each log: a small JSON file beside the logs.

    {"format": "companion-mqtt-delivery", "format_version": 1,
     "target": "mqtt://broker:1883 companion/cm-1a2b3c4d5e6f",
     "done_through": 41,
     "files": {"00042_20261213-103005.csv": {"rows": 1200, "offset": 981233,
                                             "meta": [1765621805123456789, 5120],
                                             "done": false}}}

``rows``/``offset``: rows 0..rows-1 (bytes up to ``offset``) are acknowledged; ``meta``: the
sidecar version (mtime in ns, size) whose publication was acknowledged. Every log with an index
up to ``done_through`` is delivered completely, or was deleted before it could be. Replaced
atomically and synced (like the logs, at most every ``log.fsync_interval``), so after a power
cut or kill -9 delivery resumes from the last synced point: what was acknowledged after it is
sent again, which at-least-once delivery allows and the row keys let subscribers drop.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
from pathlib import Path
from typing import Any

from companion_core.sinks.files import FileOps, fsync_directory, write_json_atomic

log = logging.getLogger("companion.mqtt")

STATE_FILE = ".mqtt-delivery.json"
FORMAT = "companion-mqtt-delivery"
VERSION = 1


@dataclasses.dataclass
class Progress:
    rows: int = 0
    offset: int = 0
    meta: tuple[int, int] | None = None
    done: bool = False  # delivered completely (or deleted first), above done_through


@dataclasses.dataclass
class DeliveryState:
    path: Path
    target: str
    done_through: int = 0
    files: dict[str, Progress] = dataclasses.field(default_factory=dict)
    existed: bool = False  # loaded from disk (False: the first start for this target)

    @classmethod
    def load(cls, directory: Path, target: str) -> DeliveryState:
        path = directory / STATE_FILE
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return cls(path, target)
        except (OSError, ValueError) as exc:
            log.warning("the MQTT delivery state %s is unreadable (%s): every log still in the "
                        "directory is sent again", path, exc)
            return cls(path, target, existed=True)
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            log.warning("%s is not an MQTT delivery state: it is replaced", path)
            return cls(path, target, existed=True)
        if data.get("target") != target:
            log.info("the MQTT delivery state is for %s, not %s: every log still in the "
                     "directory is sent to the new broker", data.get("target"), target)
            return cls(path, target, existed=True)
        files = {}
        for name, entry in (data.get("files") or {}).items():
            with contextlib.suppress(AttributeError, TypeError, ValueError, KeyError):
                meta = entry.get("meta")
                files[str(name)] = Progress(int(entry["rows"]), int(entry["offset"]),
                                            (int(meta[0]), int(meta[1])) if meta else None,
                                            bool(entry.get("done")))
        return cls(path, target, int(data.get("done_through") or 0), files, existed=True)

    def save(self, ops: FileOps | None = None) -> None:
        data: dict[str, Any] = {
            "format": FORMAT, "format_version": VERSION, "target": self.target,
            "done_through": self.done_through,
            "files": {name: {"rows": p.rows, "offset": p.offset,
                             "meta": list(p.meta) if p.meta else None, "done": p.done}
                      for name, p in sorted(self.files.items())},
        }
        write_json_atomic(self.path, data, ops or FileOps(), 0o644)
        fsync_directory(self.path.parent)
