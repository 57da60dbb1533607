"""Values that mean "unknown": which field holds which, from the MAVLink definitions.

A battery monitor without a temperature sensor sends ``BATTERY_STATUS.temperature = 32767``
(INT16_MAX), unused cells ``65535`` mV, an autopilot that does not estimate the charge
``battery_remaining = -1``. Written as numbers they would be plotted as 327 degC, 65 V cells and
-1 %. The definitions say which values mean "unknown", and those cells are written empty:

1. the field's ``invalid`` attribute in the message XML:

   * ``invalid="X"`` on a scalar field: the value X;
   * ``invalid="[X]"`` on an array: each element equal to X (cells beyond the cell count),
     except ``[0]`` on a float array (a quaternion, a vector), where zero is an ordinary
     component: there the array is unknown only when every element is 0;
   * ``invalid="[X:]"``: the whole array, when its first element is X (``[NaN:]`` covariances).

   X is a number, a C limit (``UINT16_MAX``, ``INT8_MIN``...), ``NaN`` or an enum entry name;

2. where a field has no attribute, its description, when it says so in one of a few fixed
   phrasings (``255: invalid/unknown``, ``-1: field not provided``, ``0: autopilot does not
   provide ...``, ``If unknown, set to: UINT16_MAX``, ``Use 0 if not known``, ``A value of
   INT16_MAX indicates that this axis is invalid``, ``zero indicates not supported`` for the
   elements of an array...). Nothing else in a description counts: a value that is a real
   reading in some state (``BATTERY_STATUS.mode`` 0, "not supported or normal use") stays.

NaN and infinities are always empty cells (the sink writes no non-finite number).
:func:`markdown_table` lists the rules for documentation; docs/csv-format.md holds its output
for the built-in stream profiles (a test keeps the two equal).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
from collections.abc import Iterable
from types import ModuleType
from typing import Literal

from companion_core.telemetry.mavlink.definitions import FieldDefinition, iter_derived

Scope = Literal["value", "each", "all", "first"]
"""``value``: a scalar equals it; ``each``: an array element equals it (that element only);
``all``: every element of the array equals it (the whole array); ``first``: the first element
equals it (the whole array)."""

LIMITS: dict[str, int] = {
    "INT8_MIN": -(2**7), "INT8_MAX": 2**7 - 1, "UINT8_MAX": 2**8 - 1,
    "INT16_MIN": -(2**15), "INT16_MAX": 2**15 - 1, "UINT16_MAX": 2**16 - 1,
    "INT32_MIN": -(2**31), "INT32_MAX": 2**31 - 1, "UINT32_MAX": 2**32 - 1,
    "INT64_MIN": -(2**63), "INT64_MAX": 2**63 - 1, "UINT64_MAX": 2**64 - 1,
    "UINT8_MIN": 0, "UINT16_MIN": 0, "UINT32_MIN": 0, "UINT64_MIN": 0,
}
_RANGES: dict[str, tuple[int, int]] = {
    f"{sign}int{bits}_t": ((0, 2**bits - 1) if sign else (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1))
    for sign in ("u", "") for bits in (8, 16, 32, 64)
}
_FLOATS = frozenset({"float", "double"})


@dataclasses.dataclass(frozen=True)
class Sentinel:
    """One "unknown" rule: ``field`` holds ``value`` (NaN allowed) in ``scope``; ``origin`` is
    ``attribute`` or ``description``; ``text`` is the value as the definition writes it."""

    field: str
    value: float
    scope: Scope
    origin: Literal["attribute", "description"]
    text: str

    def matches(self, item: object) -> bool:
        if isinstance(item, bool) or not isinstance(item, int | float):
            return False
        if math.isnan(self.value):
            return isinstance(item, float) and math.isnan(item)
        return item == self.value

    def describe(self) -> str:
        """``32767``, ``65535 in each element``... for people."""
        shown = _shown(self.value)
        return {
            "value": shown,
            "each": f"{shown} in an element (that element)",
            "all": f"{shown} in every element (the whole array)",
            "first": f"{shown} in the first element (the whole array)",
        }[self.scope]


def _shown(value: float) -> str:
    if math.isnan(value):
        return "NaN"
    return str(int(value)) if float(value).is_integer() else repr(value)


# --- the attribute ---------------------------------------------------------------------------


@functools.cache
def _enum_values(dialect: ModuleType) -> dict[str, int]:
    return {entry.name: value for enum in dialect.enums.values()
            for value, entry in enum.items()}


def parse_value(text: str, dialect: ModuleType | None = None) -> float | None:
    """The number ``text`` stands for (``-1``, ``0xFFFF``, ``UINT16_MAX``, ``NaN``, an enum
    entry of ``dialect``), None if it is none of those."""
    text = text.strip()
    if text.upper() in LIMITS:
        return LIMITS[text.upper()]
    if text.lower() == "nan":
        return math.nan
    try:
        return int(text, 0)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        pass
    if dialect is not None:
        return _enum_values(dialect).get(text)
    return None


def from_attribute(definition: FieldDefinition, dialect: ModuleType) -> Sentinel | None:
    """The rule of an ``invalid="..."`` attribute, None without one (or an unreadable one)."""
    text = definition.invalid
    if text is None or not text.strip():
        return None
    text = text.strip()
    is_array = definition.array_length > 0
    if text.startswith("[") and text.endswith("]"):
        inner = text[1:-1].strip()
        scope: Scope = "each"
        if inner.endswith(":"):
            inner, scope = inner[:-1].strip(), "first"
        value = parse_value(inner, dialect)
        if value is None or not is_array:
            return None
        if scope == "each" and value == 0 and definition.base_type in _FLOATS:
            scope = "all"
        return Sentinel(definition.name, value, scope, "attribute", text)
    value = parse_value(text, dialect)
    if value is None or is_array:
        return None
    return Sentinel(definition.name, value, "value", "attribute", text)


# --- the description -------------------------------------------------------------------------

_VALUE = r"(?P<v>-?\d+(?:\.\d+)?|U?INT(?:8|16|32|64)_(?:MAX|MIN)|NaN|zero)"
_NOT = r"not (?:sent|provided|available|supported|known|measured|supplied)"
_SCALAR_PHRASES = [
    # "255: invalid/unknown", "-1: field not provided", "0: autopilot does not provide ..."
    rf"(?<![\w.-]){_VALUE}\s*:\s*(?:field |value )?(?:{_NOT}|invalid|unknown|(?:the )?"
    r"autopilot does not (?:provide|measure|estimate))",
    # "If unknown, set to: UINT16_MAX", "If not supplied set to UINT16_MAX value"
    rf"if (?:unknown|{_NOT}),? set (?:it )?to:?\s*(?:the )?{_VALUE}\b",
    # "Use 0 if not known", "Use UINT16_MAX if object ID is unknown" (not "set to 0 if
    # invalid": MANUAL_CONTROL says that of an axis whose centre is 0)
    rf"use {_VALUE} if (?:[\w ]{{0,30}} is )?(?:unknown|{_NOT})",
    # "A value of INT16_MAX indicates that this axis is invalid", "... implies ... unused"
    rf"a value of {_VALUE} (?:indicates|means|implies) (?:that )?(?:[\w ]{{0,30}} )?is "
    r"(?:invalid|unknown|unused)",
    # "Zero in this value means "unknown""
    rf"(?<![\w.-]){_VALUE} in this value means \W?unknown",
]
_ARRAY_PHRASES = [
    # BATTERY_STATUS.voltages_ext: "... should have a value of 0, where zero indicates not
    # supported"
    rf"(?<![\w.-]){_VALUE} indicates not supported",
]
_SCALAR_RE = [re.compile(p, re.IGNORECASE) for p in _SCALAR_PHRASES]
_ARRAY_RE = [re.compile(p, re.IGNORECASE) for p in _ARRAY_PHRASES]


def _fits(value: float, mavlink_type: str) -> bool:
    if math.isnan(value):
        return mavlink_type in _FLOATS
    if mavlink_type in _FLOATS:
        return True
    bounds = _RANGES.get(mavlink_type)
    return bounds is not None and float(value).is_integer() and bounds[0] <= value <= bounds[1]


def from_description(definition: FieldDefinition) -> Sentinel | None:
    """The rule a field's description states in one of the fixed phrasings, else None."""
    kind = definition.base_type
    if kind == "char" or not definition.description:
        return None
    is_array = definition.array_length > 0
    for pattern in _ARRAY_RE if is_array else _SCALAR_RE:
        found = pattern.search(definition.description)
        if found is None:
            continue
        token = found.group("v")
        value = 0 if token.lower() == "zero" else parse_value(token)
        if value is None or not _fits(value, kind):
            continue
        scope: Scope = "each" if is_array else "value"
        return Sentinel(definition.name, value, scope, "description", found.group(0))
    return None


# --- per message -----------------------------------------------------------------------------


def message_sentinels(dialect: ModuleType, message: str) -> tuple[Sentinel, ...]:
    """The "unknown" rules of ``message``'s fields, in definition order."""
    return dialect_sentinels(dialect).get(message, ())


@functools.cache
def dialect_sentinels(dialect: ModuleType) -> dict[str, tuple[Sentinel, ...]]:
    """Message -> the "unknown" rules of its fields, for every message of ``dialect``: one
    streaming pass over its XML that keeps the rules only (not the definitions)."""

    def rule_of(definition: FieldDefinition) -> tuple[str, Sentinel] | None:
        rule = from_attribute(definition, dialect)
        if rule is None and definition.invalid is None:
            rule = from_description(definition)
        return None if rule is None else (definition.message, rule)

    rules: dict[str, list[Sentinel]] = {}
    for message, rule in iter_derived(dialect, rule_of):
        rules.setdefault(message, []).append(rule)
    return {message: tuple(found) for message, found in rules.items()}


def markdown_table(dialect: ModuleType, messages: Iterable[str]) -> str:
    """A Markdown table of the rules of ``messages``, one row per field (for the docs)."""
    lines = ["| message | field | written empty when it holds | from |",
             "|---|---|---|---|"]
    for message in messages:
        for rule in message_sentinels(dialect, message):
            origin = f"`invalid=\"{rule.text}\"`" if rule.origin == "attribute" else "description"
            lines.append(f"| {message} | `{rule.field}` | {rule.describe()} | {origin} |")
    return "\n".join(lines) + "\n"
