"""Columns and value extraction derived from pymavlink's message definitions.

Nothing here is typed by hand: a message's columns are its fields in definition order (the order
of the XML, MAVLink 2 extension fields last), each array expanded to indexed columns
(``voltages[0]`` .. ``voltages[9]``) except ``char`` arrays, which are one text column, with the
unit the definition gives (``BATTERY_STATUS.voltages[0] (mV)``).

A message with an instance field (``BATTERY_STATUS.id``, ``DISTANCE_SENSOR.id``: pymavlink's
``instance_field``, the definitions' ``instance="true"``) gets one column group per instance,
named as mavutil keys them: ``BATTERY_STATUS[1].voltages[0] (mV)``.

Values are written as the autopilot meant them: a value the definitions declare "unknown" is
None (see :mod:`~companion_core.telemetry.mavlink.sentinels`), and a float32 field is the
shortest decimal that reads back as the same float32 (``0.1``, not ``0.09999999404``).

Caution with pymavlink's class attributes: ``fieldnames`` and ``fieldtypes`` are in definition
order, but ``array_lengths`` follows ``ordered_fieldnames`` (wire order, sorted by type size), so
lengths are looked up by name.
"""

from __future__ import annotations

import difflib
import functools
import importlib
import math
import operator
import pkgutil
import re
import struct
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any

from companion_core.readings import Column, ColumnType
from companion_core.telemetry.mavlink.sentinels import Sentinel

SOURCE = "mavlink"
"""The ``Column.source`` of every MAVLink column."""

_FLOAT_TYPES = frozenset({"float", "double"})

Extractor = Callable[[Any], tuple[Any, ...]]


def available_dialects(version: int = 2) -> list[str]:
    """Names of the dialects pymavlink ships for MAVLink ``version`` (1 or 2)."""
    package = importlib.import_module(f"pymavlink.dialects.v{version}0")
    return sorted(m.name for m in pkgutil.iter_modules(package.__path__) if not m.ispkg)


@functools.cache
def dialect_module(name: str, version: int = 2) -> ModuleType:
    """The generated pymavlink module of dialect ``name`` for MAVLink ``version``.

    Imported directly (not through ``mavutil``), so the process-wide ``MAVLINK_DIALECT`` and
    ``MAVLINK20`` environment variables play no part. Raises ValueError naming the dialects
    that exist.
    """
    if version not in (1, 2):
        raise ValueError(f"MAVLink version must be 1 or 2, not {version!r}")
    if not name.isidentifier():
        raise ValueError(f"{name!r} is not a MAVLink dialect name (e.g. 'ardupilotmega', 'common')")
    try:
        return importlib.import_module(f"pymavlink.dialects.v{version}0.{name}")
    except ModuleNotFoundError:
        known = ", ".join(available_dialects(version))
        raise ValueError(
            f"pymavlink has no MAVLink {version} dialect {name!r}; available: {known}"
        ) from None


@functools.cache
def message_classes(dialect: ModuleType) -> dict[str, type]:
    """Message name -> pymavlink message class for every message of ``dialect``."""
    return {cls.msgname: cls for cls in dialect.mavlink_map.values()}


def message_class(dialect: ModuleType, name: str) -> type:
    """The class of message ``name``; ValueError with close matches if the dialect lacks it."""
    classes = message_classes(dialect)
    try:
        return classes[name]
    except KeyError:
        close = difflib.get_close_matches(name.upper(), classes, n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        dialect_name = dialect.__name__.rsplit(".", 1)[-1]
        raise ValueError(
            f"{name!r} is not a message of the MAVLink dialect {dialect_name!r}{hint} "
            "(names are upper case, e.g. VFR_HUD)"
        ) from None


def array_lengths(cls: type) -> dict[str, int]:
    """Field name -> array length (0 for a scalar), keyed by name because pymavlink orders
    ``array_lengths`` like ``ordered_fieldnames``."""
    return dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))


def column_type(mavlink_type: str) -> ColumnType:
    """``float``/``double`` -> float, ``char`` -> str, every integer type -> int."""
    if mavlink_type in _FLOAT_TYPES:
        return "float"
    if mavlink_type == "char":
        return "str"
    return "int"


def _description(cls: type, field: str, mavlink_type: str, length: int) -> str:
    kind = f"{mavlink_type}[{length}]" if length else mavlink_type
    parts = [f"MAVLink {kind}"]
    enum = cls.fieldenums_by_name.get(field)
    if enum:
        display = cls.fielddisplays_by_name.get(field)
        parts.append(f"{'bitmask' if display == 'bitmask' else 'enum'} {enum}")
    return ", ".join(parts)


def instance_field(cls: type) -> str | None:
    """The field that tells instances of ``cls`` apart (``BATTERY_STATUS.id``), None if none."""
    return getattr(cls, "instance_field", None) or None


def field_type(cls: type, field: str) -> str:
    """The MAVLink type of ``field`` of ``cls`` without its array length (``uint8_t``)."""
    return cls.fieldtypes[cls.fieldnames.index(field)]


_UNSAFE = re.compile(r"[^A-Za-z0-9_-]")


def instance_key(value: Any) -> str:
    """The text of an instance in a group name: ``1`` (an id), or a name (``NAMED_VALUE_FLOAT
    [T_air]``) with characters other than letters, digits, ``_`` and ``-`` replaced by ``_``."""
    if isinstance(value, bytes | bytearray):
        value = value.decode("ascii", errors="replace").rstrip("\x00")
    if isinstance(value, bool) or not isinstance(value, int | str):
        value = str(value)
    return str(value) if isinstance(value, int) else (_UNSAFE.sub("_", value) or "_")


def group_name(message: str, instance: str | None = None) -> str:
    """``BATTERY_STATUS`` or, for an instance, ``BATTERY_STATUS[1]``."""
    return message if instance is None else f"{message}[{instance}]"


def message_columns(cls: type, group: str | None = None) -> list[Column]:
    """The columns of message class ``cls`` in definition order; ``group`` defaults to the
    message name (an instance's group is ``BATTERY_STATUS[1]``)."""
    lengths = array_lengths(cls)
    columns: list[Column] = []
    for field, mavlink_type in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        length = lengths[field]
        kind = column_type(mavlink_type)
        unit = cls.fieldunits_by_name.get(field, "")
        description = _description(cls, field, mavlink_type, length)
        names = [f"{field}[{i}]" for i in range(length)] if length and kind != "str" else [field]
        for name in names:
            columns.append(
                Column(group=group or cls.msgname, field=name, unit=unit, type=kind,
                       description=description, source=SOURCE)
            )
    return columns


_FLOAT32 = struct.Struct("<f")
_SHORT_FORMATS = (".6g", ".7g", ".8g")


def shortest_float32(value: float) -> float:
    """The float nearest to the shortest decimal that reads back as the float32 ``value`` (as
    decoded from a message): 0.1 for 0.100000001490116, 9 significant digits at most, 7 or
    fewer for most values. Non-finite values are returned as they are.

    Six digits are tried first: a float32 holds 24 bits, so any decimal of six digits or fewer
    that reads back as it is found by rounding to six (and %g drops the trailing zeros).
    """
    if not math.isfinite(value):
        return value
    pack, unpack = _FLOAT32.pack, _FLOAT32.unpack
    try:
        for fmt in _SHORT_FORMATS:
            short = float(format(value, fmt))
            if unpack(pack(short))[0] == value:
                return short
    except (OverflowError, struct.error):  # rounded past FLT_MAX, or not a float32 at all
        return value
    return float(format(value, ".9g"))


def _field_spans(cls: type) -> list[tuple[str, str, int, int]]:
    """(field, MAVLink type, first column index, number of columns) in column order."""
    lengths = array_lengths(cls)
    spans, index = [], 0
    for field, mavlink_type in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        count = lengths[field] if lengths[field] and mavlink_type != "char" else 1
        spans.append((field, mavlink_type, index, count))
        index += count
    return spans


def value_cleaner(
    cls: type, sentinels: Sequence[Sentinel] = (), *, float32: bool = True
) -> Callable[[list[Any]], None] | None:
    """A function blanking the "unknown" values of ``cls`` (``sentinels``) and shortening its
    float32 values, in place on a list in column order; None when there is nothing to do."""
    spans = {field: (kind, start, count) for field, kind, start, count in _field_spans(cls)}
    # this runs once per new message per group: the rules are sorted into plain comparisons
    equal: list[tuple[int, float]] = []  # (column, value): that column is unknown
    whole: list[tuple[int, int, Sentinel]] = []  # arrays blanked as a whole
    for rule in sentinels:
        if rule.field not in spans:
            continue
        _kind, start, count = spans[rule.field]
        if rule.scope in ("value", "each"):
            columns = range(start, start + (count if rule.scope == "each" else 1))
            if not math.isnan(rule.value):  # NaN is written empty anyway (not finite)
                equal.extend((i, rule.value) for i in columns)
        else:
            whole.append((start, count, rule))
    floats = [i for kind, start, count in spans.values() if kind == "float" and float32
              for i in range(start, start + count)]
    if not equal and not whole and not floats:
        return None

    def clean(values: list[Any]) -> None:
        for start, count, rule in whole:
            if (rule.matches(values[start]) if rule.scope == "first"
                    else all(rule.matches(values[i]) for i in range(start, start + count))):
                values[start:start + count] = [None] * count
        for i, value in equal:
            if values[i] == value:
                values[i] = None
        for i in floats:
            value = values[i]
            if value is not None:
                values[i] = shortest_float32(value)

    return clean


def _text(value: Any) -> str:
    if isinstance(value, bytes | bytearray):
        return value.decode("utf-8", errors="replace").rstrip("\x00")
    return str(value)


def value_extractor(
    cls: type, sentinels: Sequence[Sentinel] = (), *, float32: bool = True
) -> Extractor:
    """A function turning a decoded message of ``cls`` into a tuple in ``message_columns`` order,
    with "unknown" values (``sentinels``) as None and float32 values shortened (``float32``).

    Messages without arrays, text, floats or sentinels take the fast path: one ``attrgetter``.
    """
    raw = _raw_extractor(cls)
    clean = value_cleaner(cls, sentinels, float32=float32)
    if clean is None:
        return raw

    def extract(msg: Any) -> tuple[Any, ...]:
        values = list(raw(msg))
        clean(values)
        return tuple(values)

    return extract


def _raw_extractor(cls: type) -> Extractor:
    """The values of a decoded message of ``cls`` as sent, in ``message_columns`` order."""
    fields = list(cls.fieldnames)
    lengths = array_lengths(cls)
    kinds = [column_type(t) for t in cls.fieldtypes]
    getter = operator.attrgetter(*fields)
    special = [(i, lengths[f], kinds[i]) for i, f in enumerate(fields)
               if lengths[f] or kinds[i] == "str"]
    if len(fields) == 1:
        kind = kinds[0]
        length = lengths[fields[0]]
        if kind == "str":
            return lambda msg: (_text(getter(msg)),)
        if length:
            return lambda msg: _padded(getter(msg), length)
        return lambda msg: (getter(msg),)
    if not special:
        return getter  # type: ignore[return-value]

    plan = {i: (length, kind) for i, length, kind in special}

    def extract(msg: Any) -> tuple[Any, ...]:
        out: list[Any] = []
        for i, value in enumerate(getter(msg)):
            spec = plan.get(i)
            if spec is None:
                out.append(value)
            elif spec[1] == "str":
                out.append(_text(value))
            else:
                out.extend(_padded(value, spec[0]))
        return tuple(out)

    return extract


def _padded(value: Any, length: int) -> tuple[Any, ...]:
    # a decoded array always has its full length; a hand-built message may not
    items = tuple(value) if isinstance(value, list | tuple | bytes | bytearray) else (value,)
    if len(items) >= length:
        return items[:length]
    return items + (None,) * (length - len(items))
