"""The MAVLink message definitions (XML) behind a pymavlink dialect module.

pymavlink's generated modules carry names, types, units and enums, but not everything the
definitions say: the ``invalid="..."`` attribute (the value a field holds when it is unknown) and
the field descriptions exist only in the XML. pymavlink ships the XML of every dialect beside
its generated module (``pymavlink/dialects/v20/ardupilotmega.xml``), with the files it includes
(``common.xml``, ``standard.xml``, ``minimal.xml``...); this module reads them with the standard
library's parser, once per dialect (about 20 ms for ardupilotmega).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

log = logging.getLogger("companion.telemetry.mavlink")

MAX_INCLUDES = 32
"""More included files than this means an include loop the generator would also refuse."""


@dataclasses.dataclass(frozen=True)
class FieldDefinition:
    """One ``<field>`` of a message: ``type`` as written (``uint16_t[10]``), ``invalid`` the
    attribute's text (None without one), ``description`` the element's text, whitespace folded."""

    message: str
    name: str
    type: str
    invalid: str | None
    description: str

    @property
    def array_length(self) -> int:
        """The array length of ``uint16_t[10]``, 0 for a scalar."""
        if "[" not in self.type:
            return 0
        return int(self.type[self.type.index("[") + 1 : -1])

    @property
    def base_type(self) -> str:
        """``uint16_t`` of ``uint16_t[10]``."""
        return self.type.split("[", 1)[0]


Definitions = dict[str, dict[str, FieldDefinition]]
"""Message name -> field name -> definition."""


def xml_path(dialect: ModuleType) -> Path:
    """The XML file a generated dialect module was made from (next to it, same name)."""
    return Path(dialect.__file__ or "").with_suffix(".xml")


@functools.cache
def field_definitions(dialect: ModuleType) -> Definitions:
    """Every message field of ``dialect`` as its XML defines it, includes followed.

    Empty (with one warning) when the XML is not installed: the values are then written as
    they come, without the "unknown" rules that only the XML declares. Kept once read (the
    descriptions of every field: a few MiB); the service reads :func:`iter_definitions` once
    instead and keeps only what it derives.
    """
    found: Definitions = {}
    for definition in iter_definitions(dialect):
        found.setdefault(definition.message, {})[definition.name] = definition
    return found


def iter_definitions(dialect: ModuleType) -> Iterator[FieldDefinition]:
    """The fields of every message of ``dialect``'s XML, includes followed, read as a stream
    (each message's elements dropped once read, so a whole tree is never in memory)."""
    start = xml_path(dialect)
    if not start.is_file():
        log.warning("the MAVLink definitions %s are not installed with pymavlink: values that "
                    "mean 'unknown' (UINT16_MAX, -1...) are written as numbers", start)
        return
    pending, seen = [start], set()
    while pending:
        path = pending.pop(0)
        if path in seen:
            continue
        seen.add(path)
        if len(seen) > MAX_INCLUDES:
            raise ValueError(f"{start}: more than {MAX_INCLUDES} included files (an include loop?)")
        try:
            fields = list(_read_file(path, pending))
        except (OSError, ET.ParseError) as exc:
            log.warning("cannot read the MAVLink definitions %s: %s", path, exc)
            continue
        yield from fields


def _read_file(path: Path, includes: list[Path]) -> Iterator[FieldDefinition]:
    """The fields of one XML file; its ``<include>`` files are appended to ``includes``."""
    depth = 0
    for event, element in ET.iterparse(path, events=("start", "end")):
        if event == "start":
            depth += 1
            continue
        depth -= 1
        if element.tag == "include":
            includes.append(path.parent / (element.text or "").strip())
        elif element.tag == "message":
            name = element.get("name", "")
            for field in element.iter("field"):
                yield FieldDefinition(
                    message=name, name=field.get("name", ""), type=field.get("type", ""),
                    invalid=field.get("invalid"),
                    description=" ".join("".join(field.itertext()).split()),
                )
            element.clear()
        elif element.tag in ("enum", "entry", "param") and depth <= 2:
            element.clear()  # enums are not needed here: dropped as soon as read
