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
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType
from typing import TypeVar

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

T = TypeVar("T")


def xml_path(dialect: ModuleType) -> Path:
    """The XML file a generated dialect module was made from (next to it, same name)."""
    return Path(dialect.__file__ or "").with_suffix(".xml")


@functools.cache
def field_definitions(dialect: ModuleType) -> Definitions:
    """Every message field of ``dialect`` as its XML defines it, includes followed.

    Empty (with one warning) when the XML is not installed: the values are then written as
    they come, without the "unknown" rules that only the XML declares. Kept once read (the
    descriptions of every field: a few MiB); the service reads :func:`iter_derived` once
    instead and keeps only what it derives.
    """
    found: Definitions = {}
    for definition in iter_definitions(dialect):
        found.setdefault(definition.message, {})[definition.name] = definition
    return found


def iter_definitions(dialect: ModuleType) -> Iterator[FieldDefinition]:
    """The fields of every message of ``dialect``'s XML, includes followed (see
    :func:`iter_derived`)."""
    return iter_derived(dialect, lambda definition: definition)


def iter_derived(dialect: ModuleType, derive: Callable[[FieldDefinition], T | None]
                 ) -> Iterator[T]:
    """What ``derive`` makes of each field of every message of ``dialect``'s XML, includes
    followed (its None results dropped), read as a stream: each message's and enum entry's
    elements are dropped once read, so a whole tree is never in memory.

    A file is all or nothing: one that cannot be read to its end gives nothing (and a warning).
    So what is derived of a file is held until the file is read, and only that: the service
    derives a few hundred "unknown" rules while reading, instead of holding the definitions
    and descriptions of a few thousand fields per file (which made the peak of reading them).
    """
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
            derived = [item for item in map(derive, _read_file(path, pending))
                       if item is not None]
        except (OSError, ET.ParseError) as exc:
            log.warning("cannot read the MAVLink definitions %s: %s", path, exc)
            continue
        yield from derived


def _read_file(path: Path, includes: list[Path]) -> Iterator[FieldDefinition]:
    """The fields of one XML file; its ``<include>`` files are appended to ``includes``."""
    for _, element in ET.iterparse(path):  # each element once complete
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
        elif element.tag in ("enum", "entry"):
            # enums are not needed here: each entry dropped as soon as read (MAV_CMD alone
            # holds hundreds, each with its parameters' descriptions)
            element.clear()
